"""The kernel filter (``safety``): S = V_s, the discriminating kernel of {l >= 0},
V_s = min(l, max_a V_s(s + a)) iterated to its fixed point (thesis eq. 3.7 at lam = 1, with the
world's moves), so that a cell from which every move leaves the safe set is unsafe too. The goal
ends a rollout: V_s = l there."""

from __future__ import annotations

import torch

from hjvin.filters.base import Filter, register_filter
from hjvin.filters.moves import safety_value


@register_filter
class KernelFilter(Filter):
    name = "safety"

    def from_margin(self, l: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return safety_value(l, self.corner_cutting, terminal=goal, slip=self.slip)
