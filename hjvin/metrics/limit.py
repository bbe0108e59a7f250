"""The exact limit under slip (docs/method.md#the-max-reach-limit): the policy on the true map
that maximises the probability of reaching the goal without a violation within the horizon.

Finite-horizon dynamic programming per map, with k the moves left (g: the goal's indicator;
for action a, the moves d it executes with probability w_d under slip p, O_p(a), from the
world's :meth:`World.outcome_table`; v_d, s_d: :meth:`World.step`'s violation flag and the cell it
lands on):

    P_0 = g,  P_{k+1}(s) = g(s) + (1 - g(s)) max_a sum_d w_d (1 - v_d) P_k(s_d)

a*_{k+1}(s) is the maximising action, ties going to the one least likely to violate, and that
(time-varying) policy's violation probability is

    U_0 = 0,  U_{k+1}(s) = (1 - g(s)) sum_{d in O_p(a*)} w_d (v_d + (1 - v_d) U_k(s_d)).

A start with horizon h (the split's, :func:`hjvin.metrics.rollout.horizon_of`) reads P_h and U_h. P_h is
the largest success probability any policy, learned or not, can have from that start within h
moves: the ceiling of every row of a slip table. Pure numpy, vectorised across maps; the recursion
itself (:func:`max_reach_steps`) lives in :mod:`hjvin.worlds.slip_experts`, where the data floor
also labels splits with it (``data.expert=max_reach``).
"""

from __future__ import annotations

import numpy as np

from hjvin.data.splits import GridData
from hjvin.metrics.oracle import at_horizons
from hjvin.metrics.rollout import horizon_of
from hjvin.worlds.slip_experts import max_reach_steps


def max_reach_probabilities(data: GridData, horizon_factor: float, p: float) -> np.ndarray:
    """``T x 3``: each start's probabilities of success, violation and timeout under the
    max-reach policy with the split's horizon, exactly (no sampling)."""
    def recursion(part: slice, obs: np.ndarray, goals: np.ndarray, k_max: int):
        return max_reach_steps(obs, goals, data.world, p, k_max)

    return at_horizons(data, horizon_of(data, horizon_factor), recursion)


def max_reach_row(data: GridData, horizon_factor: float, p: float) -> dict[str, float]:
    """The limit's result row metrics on a split: its exact success, violation and timeout
    probabilities (means over starts). It has no policy table, so no accuracy."""
    probs = max_reach_probabilities(data, horizon_factor, p)
    mean = probs.mean(0) if len(probs) else np.zeros(3)
    return {"success_rate": float(mean[0]), "violation_rate": float(mean[1]),
            "timeout_rate": float(max(mean[2], 0.0)), "n_trajectories": int(len(probs)),
            "slip": float(p)}
