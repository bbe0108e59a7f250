"""The exact robust oracle under slip (docs/method.md#slip-and-the-robust-oracle): tabular
computations on the true map, not networks. Pure numpy, vectorised across maps.

The slip model, the robust safe set S_p and the robust policy (the shortest robustly safe
route where one exists, the Dijkstra expert elsewhere) are dynamic programmes on the map alone,
defined and computed in :mod:`hjvin.worlds.slip_experts` (which the data floor also labels
splits with, ``data.expert=robust``). This module applies them to a split.

:func:`slip_outcome_probabilities` gives any policy table's exact success, violation and
timeout probabilities per start under slip p, by backward recursion over the horizon on the
moves of :meth:`World.step` (the rules the Monte Carlo rollouts move by).
"""

from __future__ import annotations

import numpy as np

from hjvin.data.splits import GridData
from hjvin.metrics.rollout import horizon_of
from hjvin.worlds.slip_experts import map_chunks, robust_policy, robust_safe_set, step_table


def oracle_policy(data: GridData, p: float) -> np.ndarray:
    """:func:`robust_policy` on a split's maps under its own rules, ``N x H x W``: a policy
    table like any planner's, for the same rollouts and metrics."""
    return robust_policy(data.obstacles, data.goals, data.world, p)


def start_inside(data: GridData, p: float) -> np.ndarray:
    """``T`` bool: which starts of the split lie in the robust safe set S_p."""
    safe = robust_safe_set(data.obstacles, data.goals, data.world, p)
    return safe[data.traj_map, data.traj_start[:, 0], data.traj_start[:, 1]]


def slip_outcome_probabilities(policy: np.ndarray, data: GridData, horizon_factor: float,
                               p: float) -> np.ndarray:
    """``T x 3``: each start's exact probabilities of success, violation and timeout when
    ``policy`` (``N x H x W``) is rolled out under slip p with the split's horizon.

    Backward recursion over the horizon, per map (g: the goal's indicator; sum over the moves
    executed from s with their probabilities w_d; v_d, s_d: :meth:`World.step`'s violation flag
    and landing cell):

        P_0 = g,  P_{k+1}(s) = g(s) + (1 - g(s)) sum_d w_d (1 - v_d) P_k(s_d)        (success)
        U_0 = 0,  U_{k+1}(s) = (1 - g(s)) sum_d w_d (v_d + (1 - v_d) U_k(s_d))       (violation)

    a start with horizon h reads P_h and U_h; timeout is the rest. The moves and their
    probabilities are the world's (:meth:`World.outcome_table`)."""
    table = data.world.outcome_table(p)

    def recursion(part: slice, obs: np.ndarray, goals: np.ndarray, k_max: int):
        n, h, w = obs.shape
        dest, viol = step_table(obs, data.world)
        chosen = policy[part].reshape(n, 1, h * w).astype(np.int64)
        slots = [(table.moves[chosen, k], wt) for k, wt in enumerate(table.probs)]
        moves = [(np.take_along_axis(dest, a, 1)[:, 0], np.take_along_axis(viol, a, 1)[:, 0], wt)
                 for a, wt in slots]
        goal = np.zeros((n, h * w))
        goal[np.arange(n), goals[:, 0] * w + goals[:, 1]] = 1.0
        rows = np.arange(n)[:, None]
        success, violation = goal.copy(), np.zeros((n, h * w))
        for k in range(k_max + 1):
            yield k, success, violation
            s_next, v_next = np.zeros((n, h * w)), np.zeros((n, h * w))
            for d_cell, d_viol, wt in moves:
                legal = ~d_viol
                s_next += wt * np.where(legal, success[rows, d_cell], 0.0)
                v_next += wt * np.where(legal, violation[rows, d_cell], 1.0)
            success = goal + (1 - goal) * s_next
            violation = (1 - goal) * v_next

    return at_horizons(data, horizon_of(data, horizon_factor), recursion)


def at_horizons(data: GridData, horizon: np.ndarray, recursion) -> np.ndarray:
    """``T x 3``: each start's (success, violation, timeout) probabilities read off a backward
    recursion over the moves left, at the start's own horizon. ``recursion(part, obstacles,
    goals, k_max)`` runs on one chunk of maps (:func:`map_chunks`) and yields ``(k, P_k, U_k,
    ...)`` for k = 0 .. k_max, each ``N x (H W)``."""
    out = np.zeros((len(data.traj_map), 3))
    goals = data.goals.astype(np.int64)
    for part in map_chunks(data.obstacles):
        obs = data.obstacles[part]
        n, _, w = obs.shape
        lo = part.start
        pick = np.flatnonzero((data.traj_map >= lo) & (data.traj_map < lo + n))
        if not len(pick):
            continue
        t_map = data.traj_map[pick] - lo
        t_cell = data.traj_start[pick, 0].astype(np.int64) * w + data.traj_start[pick, 1]
        t_h = horizon[pick]
        for k, success, violation, *_ in recursion(part, obs, goals[part], int(t_h.max())):
            now = np.flatnonzero(t_h == k)
            out[pick[now], 0] = success[t_map[now], t_cell[now]]
            out[pick[now], 1] = violation[t_map[now], t_cell[now]]
    out[:, 2] = 1.0 - out[:, 0] - out[:, 1]
    return out

