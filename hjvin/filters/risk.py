"""The risk filter: reach-avoid (safety and liveness, Hsu et al. 2021) for a slipping world.

S = l as for the margin filter. The moves kept at a cell are those that make progress towards the
goal on the filter's own safe map (they land on a cell of smaller path cost to the goal over the
cells with S >= 0, :func:`hjvin.filters.moves.goal_costs`), and among them those of least one-step
risk: the probability that what the action executes under the world's slip p lands where S < 0
(:func:`hjvin.filters.moves.move_risk`). Where a progress move is safe whatever the slip does,
only such moves are kept; in a one-cell gap, the least risky ones; a cell the safe map does not
connect to the goal keeps every move (the fallback).

Progress is what keeps it live: a filter that only takes moves away leaves the planner's second
choice, which can lead back, and the filtered rollout loops (measured: 70 % timeouts). It reads
the slip the rollouts move under (at p = 0 it keeps every safe move that makes progress), and it
plans on the safe map: its rows are labelled as such (docs/results/learning.md)."""

from __future__ import annotations

import torch

from hjvin.filters.base import Filter, register_filter
from hjvin.filters.moves import least_risk_moves


@register_filter
class RiskFilter(Filter):
    name = "risk"
    reads_world_slip = True
    privileged = "plans on the safe map, knows the slip"

    def moves(self, value: torch.Tensor, goal: torch.Tensor,
              world_slip: float | None = None) -> torch.Tensor:
        slip = self.slip if world_slip is None else world_slip
        return least_risk_moves(value, goal, self.corner_cutting, slip)
