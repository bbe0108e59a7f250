"""The Dijkstra expert (thesis ch. 4): shortest distances to the goal, optimal-action sets,
the expert's policy, and its paths from random starts. Vectorised across domains.

Distances are the fixed point of Bellman-Ford relaxation over the 8-connected free graph
(costs 1 and sqrt 2), run on many maps at once; on a graph with positive costs that fixed point
is exactly what Dijkstra returns, without a priority queue per map. The relaxation runs as
directional sweeps (Gauss-Seidel: row by row down, then up, column by column right, then left,
each row taking the values its neighbour row got in the same sweep), so a path needs one sweep
per change of direction rather than one Jacobi round per move: about 20 sweeps on 64x64 maps
where Jacobi rounds needed a hundred. Every update is the same ``neighbour + move cost`` sum a
Jacobi round makes, so both reach the same fixed point (bit for bit on the maps compared, at
most an ulp apart where the Jacobi rounds stopped within ``TIE_TOL`` of it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hjvin.worlds.gridworld import COSTS, DELTAS, N_ACTIONS, World, shift

TIE_TOL = 1e-9  # two path costs this close are equal: s + d*sqrt(2) sums of the same (s, d)
SWEEP_CELLS = 1 << 19  # map cells relaxed together (~64 bytes a cell): larger is no faster


def goal_distances(obstacles: np.ndarray, goals: np.ndarray, world: World):
    """Shortest path cost from every cell to the goal under ``world``'s moves, ``N x H x W``
    float64 (inf: unreachable, or an obstacle). Also returns the move table ``N x A x H x W``
    of :meth:`World.move_allowed`."""
    n, h, w = obstacles.shape
    allowed = world.move_allowed(obstacles)
    dist = np.empty(obstacles.shape)
    per = max(1, SWEEP_CELLS // (h * w))
    for lo in range(0, n, per):
        part = slice(lo, lo + per)
        dist[part] = _sweep(obstacles[part], goals[part], allowed[part], world)
    return dist, allowed


def _move_tables(obstacles, goals, allowed, world):
    """Per move, an ``H x W x N`` float64 table: the move's cost where it is allowed, inf
    elsewhere, so that neighbour + table is the candidate distance. Moves allowed exactly
    between two free cells (all with corner cutting, the straight ones without) share one table
    per cost, inf on blocked cells only: a blocked neighbour's own distance is inf, as long as
    no move leaves a blocked cell and no goal is blocked (checked). Returns the stacked tables
    and the table of each move."""
    free = ~obstacles
    free_t = np.ascontiguousarray(free.transpose(1, 2, 0))
    n = len(obstacles)
    shareable = not (allowed & obstacles[:, None]).any() and free[np.arange(n), goals[:, 0],
                                                                  goals[:, 1]].all()
    tables, index, shared = [], [], {}
    for a, (dr, dc) in enumerate(world.deltas):
        cost = float(world.costs[a])
        if shareable and np.array_equal(allowed[:, a], free & shift(free, dr, dc, False)):
            if cost not in shared:
                shared[cost] = len(tables)
                tables.append(np.where(free_t, cost, np.inf))
            index.append(shared[cost])
        else:
            index.append(len(tables))
            tables.append(np.where(allowed[:, a].transpose(1, 2, 0), cost, np.inf))
    return np.stack(tables), index


def _sweep(obstacles, goals, allowed, world) -> np.ndarray:
    """:func:`goal_distances` of a few maps, maps last (``H x W x N``) so that every update is
    one vector operation over a row (or column) of all maps; maps that stop changing are
    dropped (when half of them have: compacting costs a copy)."""
    n, h, w = obstacles.shape
    tables, table_of = _move_tables(obstacles, goals, allowed, world)
    v = np.full((h, w, n), np.inf)
    v[goals[:, 0], goals[:, 1], np.arange(n)] = 0.0
    out = np.empty((h, w, n))
    cols = np.arange(n)  # the map of each column of v
    buf = np.empty((max(h, w), n))
    # (axis, direction): a sweep along rows (axis 0) or columns, forwards (+1) or backwards,
    # and the moves it relaxes: those toward the row/column it has just finished
    sweeps = [(axis, step, [a for a in range(len(world.deltas)) if world.deltas[a][axis] == -step])
              for axis, step in ((0, 1), (0, -1), (1, 1), (1, -1))]
    while True:
        m = len(cols)
        before = v.copy()
        for axis, step, moves in sweeps:
            size, across = (h, w) if axis == 0 else (w, h)
            for i in range(1, size) if step > 0 else range(size - 2, -1, -1):
                prev = i - step
                for a in moves:
                    d = int(world.deltas[a][1 - axis])
                    lo, hi = max(0, -d), min(across, across - d)
                    cand = buf[lo:hi, :m]
                    if axis == 0:
                        src, dst, cost = v[prev, lo + d : hi + d], v[i, lo:hi], tables[table_of[a], i, lo:hi]
                    else:
                        src, dst, cost = v[lo + d : hi + d, prev], v[lo:hi, i], tables[table_of[a], lo:hi, i]
                    np.add(src, cost, out=cand)
                    np.minimum(dst, cand, out=dst)
        changed = (v < before - TIE_TOL).reshape(-1, m).any(0)
        n_changed = int(changed.sum())
        if n_changed == 0:
            out[:, :, cols] = v
            return np.ascontiguousarray(out.transpose(2, 0, 1))
        if n_changed <= m // 2:
            out[:, :, cols[~changed]] = v[:, :, ~changed]
            cols = cols[changed]
            v = np.ascontiguousarray(v[:, :, changed])
            tables = np.ascontiguousarray(tables[..., changed])


def optimal_actions(dist: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """``N x A x H x W`` bool: the moves that lower the distance by exactly their cost.
    Empty at the goal, on obstacles and on cells that cannot reach the goal."""
    opt = np.empty(allowed.shape, dtype=bool)
    finite = np.isfinite(dist) & (dist > 0)
    with np.errstate(invalid="ignore"):  # inf - inf off the reachable set: masked by `finite`
        for a, (dr, dc) in enumerate(DELTAS):
            nxt = shift(dist, dr, dc, np.inf)
            opt[:, a] = allowed[:, a] & finite & (np.abs(dist - COSTS[a] - nxt) < 1e-6)
    return opt


def expert_policy(opt: np.ndarray) -> np.ndarray:
    """The expert's action at every cell, ``N x H x W`` int64 (-1 where there is none).
    Ties between equally short moves go to the first in action order N S E W NE NW SE SW."""
    return np.where(opt.any(1), opt.argmax(1), -1)


def random_tie_policy(opt: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Like :func:`expert_policy`, but each cell's action is drawn uniformly among its optimal
    ones (``data.tie_break=random``): one ``rng.random()`` per cell, in ``N x H x W`` order, so
    drawing a stack of maps in parts gives the same policies."""
    n_opt = opt.sum(1)
    pick = np.minimum((rng.random(n_opt.shape) * n_opt).astype(np.int64), np.maximum(n_opt - 1, 0))
    rank = np.cumsum(opt, axis=1, dtype=np.int8) - 1  # rank of each optimal action in its cell
    chosen = opt & (rank == pick[:, None])
    return np.where(n_opt > 0, chosen.argmax(1), -1)


def expert_cells(obstacles: np.ndarray, goals: np.ndarray, world: World,
                 rng: np.random.Generator | None = None):
    """The expert at every cell of some maps: its distances and policy (``N x H x W``; ``rng``:
    ties drawn by :func:`random_tie_policy`, else the first), and for every free cell that
    reaches its goal, the goal aside, in map, row, column order: the cell ``(m, r, c)``, the
    expert's action there and its optimal set as bits (:func:`mask_to_bits`)."""
    dist, allowed = goal_distances(obstacles, goals, world)
    opt = optimal_actions(dist, allowed)
    policy = expert_policy(opt) if rng is None else random_tie_policy(opt, rng)
    m, r, c = np.nonzero(np.isfinite(dist) & (dist > 0))
    return dist, policy, (m, r, c), policy[m, r, c], mask_to_bits(opt[m, :, r, c])


def policy_steps(policy: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Number of moves the expert policy needs from each cell, ``N x H x W`` (-1: never)."""
    n, h, w = policy.shape
    flat = policy.reshape(n, -1)
    cells = np.arange(h * w)
    succ = np.where(
        flat >= 0,
        cells + DELTAS[np.maximum(flat, 0), 0] * w + DELTAS[np.maximum(flat, 0), 1],
        cells,
    )
    steps = np.full((n, h * w), -1, dtype=np.int64)
    steps[np.arange(n), goals[:, 0] * w + goals[:, 1]] = 0
    while True:
        nxt = np.take_along_axis(steps, succ, axis=1)
        new = np.where((steps < 0) & (flat >= 0) & (nxt >= 0), nxt + 1, steps)
        if np.array_equal(new, steps):
            return steps.reshape(n, h, w)
        steps = new


@dataclass
class Paths:
    """Expert trajectories, one row per (map, start); their labelled (state, action) pairs."""

    traj_map: np.ndarray  # T           map of each trajectory
    traj_start: np.ndarray  # T x 2     start cell
    traj_steps: np.ndarray  # T         number of moves to the goal
    traj_cost: np.ndarray  # T          Dijkstra cost of the path
    pair_traj: np.ndarray  # M          trajectory of each labelled pair
    pair_pos: np.ndarray  # M x 2       the labelled state (row, col)
    pair_action: np.ndarray  # M        the expert action


def rollout_expert(
    policy: np.ndarray,
    dist: np.ndarray,
    traj_map: np.ndarray,
    traj_start: np.ndarray,
    goals: np.ndarray,
) -> Paths:
    """Follow the expert policy from every start at once; split paths into (state, action)."""
    pos = traj_start.astype(np.int64).copy()
    t = np.arange(len(traj_map))
    alive = policy[traj_map, pos[:, 0], pos[:, 1]] >= 0
    steps = np.zeros(len(t), dtype=np.int64)
    pair_traj, pair_pos, pair_action = [], [], []
    while alive.any():
        i = t[alive]
        a = policy[traj_map[i], pos[i, 0], pos[i, 1]]
        pair_traj.append(i)
        pair_pos.append(pos[i].copy())
        pair_action.append(a)
        pos[i] += DELTAS[a]
        steps[i] += 1
        at_goal = (pos[i] == goals[traj_map[i]]).all(1)
        alive[i[at_goal]] = False
    pair_traj = np.concatenate(pair_traj) if pair_traj else np.zeros(0, np.int64)
    order = np.argsort(pair_traj, kind="stable")  # pairs grouped by trajectory, in path order
    return Paths(
        traj_map=traj_map,
        traj_start=traj_start,
        traj_steps=steps,
        traj_cost=dist[traj_map, traj_start[:, 0], traj_start[:, 1]],
        pair_traj=pair_traj[order],
        pair_pos=(np.concatenate(pair_pos) if pair_pos else np.zeros((0, 2), np.int64))[order],
        pair_action=(np.concatenate(pair_action) if pair_action else np.zeros(0, np.int64))[order],
    )


def sample_starts(candidates: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k distinct random cells per map among ``candidates`` (``N x H x W`` bool, each map with
    at least k of them). Returns ``N x k x 2`` (row, col)."""
    n, h, w = candidates.shape
    scores = rng.random((n, h * w))
    scores[~candidates.reshape(n, -1)] = -1.0
    flat = np.argsort(-scores, axis=1, kind="stable")[:, :k]
    return np.stack([flat // w, flat % w], axis=-1)


def mask_to_bits(opt_cells: np.ndarray) -> np.ndarray:
    """``M x A`` bool -> ``M`` uint8 bitmask (bit a set: action a is optimal)."""
    return (opt_cells.astype(np.uint8) << np.arange(N_ACTIONS, dtype=np.uint8)).sum(1).astype(np.uint8)


def bits_to_mask(bits: np.ndarray) -> np.ndarray:
    """Inverse of :func:`mask_to_bits`."""
    return (bits[:, None] >> np.arange(N_ACTIONS, dtype=np.uint8)) & 1 == 1


def move_counts(obstacles: np.ndarray, goals: np.ndarray, world: World) -> np.ndarray:
    """The fewest moves from every cell to its map's goal under ``world``'s allowed moves, every
    move one step whatever its cost (``N x H x W`` int64; -1: blocked or unreachable)."""
    allowed = world.move_allowed(obstacles)  # N x A x H x W, from the cell
    dist = np.full(obstacles.shape, -1, dtype=np.int64)
    front = np.zeros(obstacles.shape, dtype=bool)
    front[np.arange(len(obstacles)), goals[:, 0], goals[:, 1]] = True
    dist[front] = 0
    step = 0
    while front.any():
        step += 1
        reached = np.zeros_like(front)
        for a, (dr, dc) in enumerate(world.deltas):  # a cell whose move a lands on the front
            reached |= allowed[:, a] & shift(front, int(dr), int(dc), False)
        front = reached & (dist < 0)
        dist[front] = step
    return dist


def hop_distances(obstacles: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """The fewest moves from every cell to the goal through free cells, ignoring costs and the
    corner rule (``N x H x W`` int64; -1: blocked or unreachable). This is the number of value
    iterations after which the goal's reward can have reached a cell through a 3x3 kernel: the
    depth at which DT-VIN's highway loss starts to supervise it (:mod:`hjvin.imitation.lit`)."""
    return move_counts(obstacles, goals, World(corner_cutting=True))
