"""The robust filter: the kernel against the slip (the robust backup's game, Fisac et al. 2019),
V_s = min(l, max_a min_{d in O(a)} V_s(s + d)), O(a) the moves action a may execute under the
slip the filter assumes (the world's model, :meth:`hjvin.worlds.gridworld.World.outcome_table`:
for 0 < p < 1 the move and the two at 45 degrees either side). A move is allowed only when
every one of its slip outcomes is: whatever the slip does, the agent stays where S >= 0."""

from __future__ import annotations

import torch

from hjvin.filters.base import Filter, register_filter
from hjvin.filters.moves import safe_moves, safety_value


@register_filter
class RobustFilter(Filter):
    name = "robust"

    def from_margin(self, l: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return safety_value(l, self.corner_cutting, robust=True, terminal=goal, slip=self.slip)

    def moves(self, value: torch.Tensor, goal: torch.Tensor,
              world_slip: float | None = None) -> torch.Tensor:
        return safe_moves(value, self.corner_cutting, robust=True, slip=self.slip)
