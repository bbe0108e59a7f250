"""Demonstrations from the experts that know the dynamics (``data.expert=robust|max_reach``,
docs/method.md#experts-that-know-the-dynamics): paths that follow the robust policy or the
time-varying max-reach policy of :mod:`hjvin.worlds.slip_experts` from given starts, each
intended move executed without slip, split into labelled (state, action) pairs.

**The horizon rule.** Each start has a horizon H0 (the split's rollout horizon for it, which the
caller passes). At move t of its path the state is labelled with the expert's action for H0 - t
moves left: for max-reach, the a*_{H0 - t} of the recursion; the robust policy is stationary.

**The fallback.** The label is the Dijkstra expert's move (the caller's ``fallback`` policy)
where the expert has no use: no action has a positive success probability with the moves left
(max-reach), the expert's move would violate (max-reach, where only a slip could succeed), or the
path has made H0 moves without reaching the goal. From a cell that reaches the goal the Dijkstra
expert reaches it, and no legal move leaves the cells that reach it (moves are reversible), so
every path ends at the goal after at most H0 + (Dijkstra moves) moves. ``pair_fallback`` marks
those pairs; their optimal set is the Dijkstra expert's.

**The labels' sets.** ``pair_opt`` holds the actions the expert counts as equally good there:
for max-reach those whose success probability with the moves left ties the best within
``TIE`` (the label is one of them: the least likely to violate, ties within ``TIE`` to the
Dijkstra expert's own move, then to the least Dijkstra cost after the move, then the first);
for the robust policy the safe actions of least expected cost inside S_p, the Dijkstra optimal
set outside it (:func:`robust_choices`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hjvin.worlds.experts import Paths
from hjvin.worlds.gridworld import DELTAS, N_ACTIONS, World
from hjvin.worlds.slip_experts import TIE, max_reach_values, robust_choices, step_table

# entries (map cell x moves left) of the max-reach label tables held at once, 2 bytes each
LABEL_ENTRIES = 1 << 24


@dataclass
class SlipPaths:
    """Labelled paths of a slip-aware expert: ``paths`` (its ``traj_steps`` and ``traj_cost``
    are the labelled paths' own moves and cost), and per pair its set and fallback flag."""

    paths: Paths
    pair_opt: np.ndarray  # M uint8       the expert's equally good actions (bit a: action a)
    pair_fallback: np.ndarray  # M bool   labelled by the Dijkstra expert (the fallback)


def action_bits(sets: np.ndarray, axis: int = 1) -> np.ndarray:
    """Boolean action sets (``A`` along ``axis``) as uint8 bitmasks (bit a: action a)."""
    weights = (1 << np.arange(N_ACTIONS, dtype=np.uint16)).reshape(
        [-1 if i == axis else 1 for i in range(sets.ndim)])
    return (sets * weights).sum(axis).astype(np.uint8)


def follow(choose: Callable, fallback: np.ndarray, fallback_bits: np.ndarray,
           traj_map: np.ndarray, traj_start: np.ndarray, goals: np.ndarray,
           horizon: np.ndarray) -> SlipPaths:
    """Roll every start out at once. ``choose(maps, rows, cols, left)`` gives the expert's
    action (-1: fall back) and set bits with ``left`` >= 1 moves left; ``fallback`` (``N x H x
    W``, the Dijkstra expert) and its sets' bits label the rest (see the module docstring)."""
    pos = traj_start.astype(np.int64).copy()
    horizon = np.asarray(horizon, dtype=np.int64)
    t = np.arange(len(traj_map))
    alive = ~(pos == goals[traj_map]).all(1)
    steps = np.zeros(len(t), dtype=np.int64)
    cost = np.zeros(len(t))
    got: dict[str, list] = {k: [] for k in ("traj", "pos", "action", "bits", "fallback")}
    while alive.any():
        i = t[alive]
        m, r, c = traj_map[i], pos[i, 0], pos[i, 1]
        left = horizon[i] - steps[i]
        action = np.full(len(i), -1, dtype=np.int64)
        bits = np.zeros(len(i), dtype=np.uint8)
        now = left >= 1
        if now.any():
            action[now], bits[now] = choose(m[now], r[now], c[now], left[now])
        back = action < 0
        action[back] = fallback[m[back], r[back], c[back]]
        bits[back] = fallback_bits[m[back], r[back], c[back]]
        if (action < 0).any():
            raise RuntimeError("slip expert: a path reached a cell with no move to the goal")
        for key, value in (("traj", i), ("pos", pos[i].copy()), ("action", action),
                           ("bits", bits), ("fallback", back)):
            got[key].append(value)
        pos[i] += DELTAS[action]
        steps[i] += 1
        cost[i] += np.where(np.abs(DELTAS[action]).sum(1) == 2, np.sqrt(2.0), 1.0)
        alive[i[(pos[i] == goals[m]).all(1)]] = False
    empty = {"traj": np.zeros(0, np.int64), "pos": np.zeros((0, 2), np.int64),
             "action": np.zeros(0, np.int64), "bits": np.zeros(0, np.uint8),
             "fallback": np.zeros(0, bool)}
    cat = {k: np.concatenate(v) if v else empty[k] for k, v in got.items()}
    order = np.argsort(cat["traj"], kind="stable")  # pairs grouped by trajectory, in path order
    paths = Paths(traj_map=traj_map, traj_start=traj_start, traj_steps=steps, traj_cost=cost,
                  pair_traj=cat["traj"][order], pair_pos=cat["pos"][order],
                  pair_action=cat["action"][order])
    return SlipPaths(paths, cat["bits"][order], cat["fallback"][order])


def robust_paths(obstacles, goals, world: World, p: float, traj_map, traj_start, horizon,
                 fallback, fallback_bits) -> SlipPaths:
    """Paths that follow :func:`robust_choices`' policy under slip ``p`` (stationary), with the
    module's horizon rule and fallback."""
    policy, ties = robust_choices(obstacles, goals, world, p)
    bits = action_bits(ties)

    def choose(m, r, c, left):
        return policy[m, r, c], bits[m, r, c]

    return follow(choose, fallback, fallback_bits, traj_map, traj_start, goals, horizon)


def max_reach_tables(obstacles, goals, world: World, p: float, dist, fallback, k_max: int):
    """The max-reach labels of a few maps for every number of moves left 1 .. ``k_max``:
    actions ``(k_max + 1) x N x (H W)`` int8 (-1: fall back; row 0 unused) and their sets'
    bits (uint8), by the module docstring's rule (``dist``: the Dijkstra distances,
    ``fallback``: the Dijkstra expert's policy)."""
    n, h, w = obstacles.shape
    dest, viol = step_table(obstacles, world)  # N x A x HW
    landing = np.take_along_axis(dist.reshape(n, 1, h * w), dest, 2)
    to_go = np.where(viol, np.inf, world.costs[None, :, None] + landing)  # Dijkstra cost after a
    own = fallback.reshape(n, 1, h * w).astype(np.int64)
    actions = np.full((k_max + 1, n, h * w), -1, dtype=np.int8)
    bits = np.zeros((k_max + 1, n, h * w), dtype=np.uint8)
    for k, _, _, q_success, q_violation, _ in max_reach_values(obstacles, goals, world, p, k_max):
        best = q_success.max(1, keepdims=True)
        tied = q_success >= best - TIE
        least = np.where(tied, q_violation, np.inf).min(1, keepdims=True)
        keep = tied & (q_violation <= least + TIE)
        score = np.where(keep, to_go, np.inf)
        action = score.argmin(1)
        own_kept = np.take_along_axis(keep, np.maximum(own, 0), 1)[:, 0] & (own[:, 0] >= 0)
        action = np.where(own_kept, own[:, 0], action)
        usable = (best[:, 0] > TIE) & np.isfinite(np.take_along_axis(score, action[:, None], 1)[:, 0])
        actions[k] = np.where(usable, action, -1)
        bits[k] = action_bits(tied)
    return actions, bits


def max_reach_paths(obstacles, goals, world: World, p: float, traj_map, traj_start, horizon,
                    dist, fallback, fallback_bits) -> SlipPaths:
    """Paths that follow the time-varying max-reach policy under slip ``p`` with the module's
    horizon rule and fallback. The label tables are built a few maps at a time
    (``LABEL_ENTRIES``), each for its own trajectories' longest horizon."""
    n, h, w = obstacles.shape
    horizon = np.asarray(horizon, dtype=np.int64)
    k_top = int(horizon.max()) if len(horizon) else 0
    per = max(1, LABEL_ENTRIES // (h * w * (k_top + 1)))
    parts = []
    for lo in range(0, n, per):
        pick = np.flatnonzero((traj_map >= lo) & (traj_map < lo + per))
        if not len(pick):
            continue
        sub = slice(lo, lo + per)
        k_max = int(horizon[pick].max())
        actions, bits = max_reach_tables(obstacles[sub], goals[sub], world, p, dist[sub],
                                         fallback[sub], k_max)

        def choose(m, r, c, left, actions=actions, bits=bits):
            cell = r * w + c
            return actions[left, m, cell].astype(np.int64), bits[left, m, cell]

        got = follow(choose, fallback[sub], fallback_bits[sub], traj_map[pick] - lo,
                     traj_start[pick], goals[sub], horizon[pick])
        parts.append((pick, got))
    return _merge(parts, traj_map, traj_start)


def _merge(parts, traj_map, traj_start) -> SlipPaths:
    """One :class:`SlipPaths` over all trajectories from those of disjoint groups of them
    (``(trajectory indices, paths)``), pairs grouped by trajectory in path order."""
    steps, cost = np.zeros(len(traj_map), np.int64), np.zeros(len(traj_map))
    traj, pos, action, bits, back = [np.zeros(0, np.int64)], [np.zeros((0, 2), np.int64)], \
        [np.zeros(0, np.int64)], [np.zeros(0, np.uint8)], [np.zeros(0, bool)]
    for pick, got in parts:
        steps[pick], cost[pick] = got.paths.traj_steps, got.paths.traj_cost
        traj.append(pick[got.paths.pair_traj])
        pos.append(got.paths.pair_pos)
        action.append(got.paths.pair_action)
        bits.append(got.pair_opt)
        back.append(got.pair_fallback)
    traj = np.concatenate(traj)
    order = np.argsort(traj, kind="stable")
    paths = Paths(traj_map=traj_map, traj_start=traj_start, traj_steps=steps, traj_cost=cost,
                  pair_traj=traj[order], pair_pos=np.concatenate(pos)[order],
                  pair_action=np.concatenate(action)[order])
    return SlipPaths(paths, np.concatenate(bits)[order], np.concatenate(back)[order])
