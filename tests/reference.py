"""The independent reference for the expert, shared by the tests: a textbook Dijkstra over the
free 8-connected grid in plain Python (sets, dicts, heapq), written without the package's code."""

from __future__ import annotations

import heapq
import math

import numpy as np

# the thesis' action order, written out again rather than imported
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]


def ref_successor(obstacles, cell, a, corner_cutting):
    """The cell that move a reaches from ``cell``, or None if the move is unsafe."""
    h, w = obstacles.shape
    (r, c), (dr, dc) = cell, MOVES[a]
    nr, nc = r + dr, c + dc
    if not (0 <= nr < h and 0 <= nc < w) or obstacles[r, c] or obstacles[nr, nc]:
        return None
    if not corner_cutting and dr and dc and (obstacles[nr, c] or obstacles[r, nc]):
        return None
    return (nr, nc)


def ref_graph(obstacles, corner_cutting):
    """Forward edges {cell: [(next cell, action, cost)]} of the free 8-connected graph."""
    h, w = obstacles.shape
    graph = {}
    for r in range(h):
        for c in range(w):
            edges = []
            for a, (dr, dc) in enumerate(MOVES):
                nxt = ref_successor(obstacles, (r, c), a, corner_cutting)
                if nxt is not None:
                    edges.append((nxt, a, math.sqrt(2) if dr and dc else 1.0))
            graph[(r, c)] = edges
    return graph


def ref_dijkstra(obstacles, goal, corner_cutting):
    """Cost-to-goal of every cell (inf where the goal cannot be reached), by a textbook
    Dijkstra from the goal over the reversed edges."""
    graph = ref_graph(obstacles, corner_cutting)
    reverse = {cell: [] for cell in graph}
    for u, edges in graph.items():
        for v, _, cost in edges:
            reverse[v].append((u, cost))
    dist = {cell: math.inf for cell in graph}
    dist[goal] = 0.0
    heap = [(0.0, goal)]
    while heap:
        d, v = heapq.heappop(heap)
        if d > dist[v]:
            continue
        for u, cost in reverse[v]:
            if d + cost < dist[u]:
                dist[u] = d + cost
                heapq.heappush(heap, (d + cost, u))
    out = np.full(obstacles.shape, math.inf)
    for (r, c), d in dist.items():
        if not obstacles[r, c]:
            out[r, c] = d
    return out, graph


def ref_optimal_sets(obstacles, goal, corner_cutting):
    """{cell: sorted list of actions that lower the reference distance by their cost}."""
    dist, graph = ref_dijkstra(obstacles, goal, corner_cutting)
    sets = {}
    for (r, c), edges in graph.items():
        if (r, c) == goal or not math.isfinite(dist[r, c]):
            sets[(r, c)] = []
            continue
        sets[(r, c)] = sorted(
            a for v, a, cost in edges if abs(dist[r, c] - cost - dist[v]) < 1e-9
        )
    return sets




def optimal_sets(obstacles, goal, corner_cutting=True):
    """{cell: set of optimal actions} for every cell that has one (not the goal, not obstacles,
    not cells that cannot reach the goal)."""
    return {cell: set(acts) for cell, acts in ref_optimal_sets(obstacles, goal, corner_cutting).items()
            if acts}


# ---------------------------------------------------------------- checks on a world's splits


def check_splits_disjoint(params, splits) -> None:
    """Every split of a world has its size, trajectories, distinct maps and the rules of the
    world it was drawn for (no corner cutting here), and val/test/detour share no map with
    the splits built before them."""
    from hjvin.data.splits import SPLITS
    from hjvin.worlds.gridworld import World

    seen = {}
    for split, data in splits.items():
        assert data.n_maps == params.split_size(split) and data.world == World(False)
        assert len(data.traj_map) > 0
        seen[split] = {o.tobytes() + g.tobytes() for o, g in zip(data.obstacles, data.goals,
                                                                 strict=True)}
        assert len(seen[split]) == data.n_maps
    for earlier in ("train", "val"):
        for later in SPLITS[SPLITS.index(earlier) + 1 :]:
            assert not seen[earlier] & seen[later], (earlier, later)


def check_labels_and_paths(params, splits, optimal_sets, also=None) -> None:
    """Every label is optimal and names every optimal action, as ``optimal_sets(obstacles,
    goal)`` (an independent Dijkstra) gives them (``also(action, optimal)`` checks more per
    label); every trajectory's labelled moves walk from its start to the goal in its step count;
    detour starts meet the detour criterion."""
    for split, data in splits.items():
        sets = [optimal_sets(data.obstacles[m], tuple(int(x) for x in data.goals[m]))
                for m in range(data.n_maps)]
        for m, (r, c), a, bits in zip(data.pair_map, data.pair_pos, data.pair_action,
                                      data.pair_opt, strict=True):
            ref = sets[m][(int(r), int(c))]
            assert int(a) in ref and {b for b in range(8) if bits >> b & 1} == ref, split
            if also is not None:
                also(int(a), ref)
        for t in range(len(data.traj_map)):
            rows = np.flatnonzero(data.pair_traj == t)
            cell = tuple(int(x) for x in data.traj_start[t])
            for j in rows:
                assert tuple(int(x) for x in data.pair_pos[j]) == cell
                dr, dc = MOVES[int(data.pair_action[j])]
                cell = (cell[0] + dr, cell[1] + dc)
            goal = tuple(int(x) for x in data.goals[data.traj_map[t]])
            assert cell == goal and len(rows) == data.traj_steps[t]
            if split == "detour":
                d = max(abs(int(x) - y) for x, y in zip(data.traj_start[t], goal, strict=True))
                assert 1 <= d <= params.detour_max_start_distance
                assert len(rows) >= params.detour_min_ratio * d
                assert len(rows) >= d + params.detour_min_extra_steps
