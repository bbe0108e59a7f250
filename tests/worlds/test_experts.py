"""The Dijkstra expert against an independent reference: a heapq Dijkstra over a dict graph
built cell by cell in plain Python, plus hand-made maps for the move rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from reference import MOVES, ref_dijkstra, ref_graph, ref_optimal_sets, ref_successor  # noqa: E402,F401

from hjvin.data.splits import DataParams, generate_split
from hjvin.worlds.experts import (
    bits_to_mask,
    expert_policy,
    goal_distances,
    mask_to_bits,
    optimal_actions,
    policy_steps,
    rollout_expert,
    sample_starts,
)
from hjvin.worlds.gridworld import DELTAS, World, generate_maps

# ---------------------------------------------------------------- maps


def random_maps(rng, n, h, w, density, border=True):
    """Independent of generate_maps: i.i.d. obstacle cells, optional wall ring, free goal."""
    obstacles = rng.random((n, h, w)) < density
    if border:
        obstacles[:, 0, :] = obstacles[:, -1, :] = True
        obstacles[:, :, 0] = obstacles[:, :, -1] = True
    goals = np.zeros((n, 2), dtype=np.int64)
    for i in range(n):
        free = np.argwhere(~obstacles[i])
        if len(free) == 0:
            obstacles[i, h // 2, w // 2] = False
            free = np.argwhere(~obstacles[i])
        goals[i] = free[rng.integers(len(free))]
    return obstacles, goals


def map_sets():
    rng = np.random.default_rng(7)
    obs8, goals8 = generate_maps(12, 8, 12, 2, rng)
    obs_ns, goals_ns = random_maps(rng, 8, 10, 12, 0.3)  # non-square
    obs_nb, goals_nb = random_maps(rng, 6, 7, 9, 0.25, border=False)  # moves off the grid
    return [(obs8, goals8), (obs_ns, goals_ns), (obs_nb, goals_nb)]


MAP_SETS = map_sets()


# ---------------------------------------------------------------- distances and optimal sets


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("which", range(len(MAP_SETS)))
def test_goal_distances_equal_reference_dijkstra(which, corner_cutting):
    obstacles, goals = MAP_SETS[which]
    dist, _ = goal_distances(obstacles, goals, World(corner_cutting))
    assert dist.shape == obstacles.shape
    for i in range(len(obstacles)):
        ref, _ = ref_dijkstra(obstacles[i], tuple(goals[i]), corner_cutting)
        np.testing.assert_array_equal(np.isinf(dist[i]), np.isinf(ref))
        finite = np.isfinite(ref)
        np.testing.assert_allclose(dist[i][finite], ref[finite], rtol=0, atol=1e-9)


def test_corner_cutting_changes_distances():
    # two obstacles touching at a corner: the diagonal squeeze is the only short way
    obstacles = np.zeros((1, 4, 4), dtype=bool)
    obstacles[0, 0, 1] = obstacles[0, 1, 0] = True
    goal = np.array([[0, 0]])
    with_cut, _ = goal_distances(obstacles, goal, World(True))
    without, _ = goal_distances(obstacles, goal, World(False))
    assert with_cut[0, 1, 1] == pytest.approx(math.sqrt(2))
    assert np.isinf(without[0, 1, 1])  # the goal is sealed off without the squeeze


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("which", range(len(MAP_SETS)))
def test_optimal_actions_and_ties_match_reference(which, corner_cutting):
    obstacles, goals = MAP_SETS[which]
    dist, allowed = goal_distances(obstacles, goals, World(corner_cutting))
    opt = optimal_actions(dist, allowed)
    policy = expert_policy(opt)
    for i in range(len(obstacles)):
        sets = ref_optimal_sets(obstacles[i], tuple(goals[i]), corner_cutting)
        for (r, c), ref in sets.items():
            assert list(np.flatnonzero(opt[i, :, r, c])) == ref, (i, r, c)
            assert policy[i, r, c] == (ref[0] if ref else -1)  # ties: lowest action index


def test_tie_goes_to_first_action_in_order():
    # open 6x6 grid, goal (1, 1); from (3, 2) both N then NW and NW then N cost 1 + sqrt 2
    obstacles = np.zeros((1, 6, 6), dtype=bool)
    goals = np.array([[1, 1]])
    dist, allowed = goal_distances(obstacles, goals, World())
    opt = optimal_actions(dist, allowed)
    assert dist[0, 3, 2] == pytest.approx(1 + math.sqrt(2))
    assert list(np.flatnonzero(opt[0, :, 3, 2])) == [0, 5]  # N, NW
    assert expert_policy(opt)[0, 3, 2] == 0


def test_move_allowed_matches_reference():
    for corner_cutting in (True, False):
        for obstacles, _ in MAP_SETS:
            allowed = World(corner_cutting).move_allowed(obstacles)
            n, h, w = obstacles.shape
            for i in range(n):
                for r in range(h):
                    for c in range(w):
                        for a in range(8):
                            ref = ref_successor(obstacles[i], (r, c), a, corner_cutting)
                            assert allowed[i, a, r, c] == (ref is not None)


# ---------------------------------------------------------------- expert paths


def replay(obstacles, goal, start, actions, corner_cutting):
    """Replay actions with gridworld.step; return the visited cells, asserting no violation."""
    pos = np.array([start], dtype=np.int64)
    cells = [tuple(pos[0])]
    for a in actions:
        pos, violation = World(corner_cutting).step(obstacles[None], np.array([0]), pos, np.array([a]))
        assert not violation[0], f"action {a} from {cells[-1]} violates"
        cells.append(tuple(pos[0]))
    return cells


def check_paths(obstacles, goals, traj_map, traj_start, traj_steps, traj_cost,
                pair_traj, pair_pos, pair_action, corner_cutting):
    for t in range(len(traj_map)):
        i = traj_map[t]
        goal = tuple(int(g) for g in goals[i])
        rows = np.flatnonzero(pair_traj == t)
        actions = [int(a) for a in pair_action[rows]]
        cells = replay(obstacles[i], goal, traj_start[t], actions, corner_cutting)
        assert cells[0] == tuple(int(s) for s in traj_start[t])
        assert cells[-1] == goal
        assert [tuple(int(x) for x in p) for p in pair_pos[rows]] == cells[:-1]
        assert traj_steps[t] == len(actions)
        cost = sum(math.sqrt(2) if all(MOVES[a]) else 1.0 for a in actions)
        ref, _ = ref_dijkstra(obstacles[i], goal, corner_cutting)
        assert cost == pytest.approx(ref[cells[0]], abs=1e-5)  # optimal
        assert traj_cost[t] == pytest.approx(ref[cells[0]], abs=1e-5)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_rollout_expert_paths_are_optimal_and_replay(corner_cutting):
    rng = np.random.default_rng(3)
    for obstacles, goals in MAP_SETS:
        dist, allowed = goal_distances(obstacles, goals, World(corner_cutting))
        policy = expert_policy(optimal_actions(dist, allowed))
        reachable = policy >= 0
        keep = reachable.reshape(len(obstacles), -1).sum(1) >= 3
        obstacles, goals, dist, policy = obstacles[keep], goals[keep], dist[keep], policy[keep]
        starts = sample_starts(policy >= 0, 3, rng)
        traj_map = np.repeat(np.arange(len(obstacles)), 3)
        paths = rollout_expert(policy, dist, traj_map, starts.reshape(-1, 2), goals)
        check_paths(obstacles, goals, paths.traj_map, paths.traj_start, paths.traj_steps,
                    paths.traj_cost, paths.pair_traj, paths.pair_pos, paths.pair_action,
                    corner_cutting)


def test_sample_starts_distinct_candidates():
    rng = np.random.default_rng(0)
    candidates = rng.random((20, 6, 7)) < 0.4
    candidates[:, 0, :4] = True  # at least 4 per map
    starts = sample_starts(candidates, 4, rng)
    for i in range(20):
        cells = {tuple(s) for s in starts[i]}
        assert len(cells) == 4
        assert all(candidates[i, r, c] for r, c in cells)


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_generated_split_paths(corner_cutting):
    params = DataParams(grid_size=8, n_train=15, n_val=1, n_test=1, n_detour=1,
                        paths_per_domain=3, max_obstacles=12, corner_cutting=corner_cutting)
    data = generate_split(params, "train")
    check_paths(data.obstacles, data.goals, data.traj_map, data.traj_start, data.traj_steps,
                data.traj_cost, data.pair_traj, data.pair_pos, data.pair_action, corner_cutting)
    assert np.array_equal(data.pair_map, data.traj_map[data.pair_traj])
    for m in range(data.n_maps):
        sets = ref_optimal_sets(data.obstacles[m], tuple(data.goals[m]), corner_cutting)
        rows = np.flatnonzero(data.pair_map == m)
        for j in rows:
            r, c = data.pair_pos[j]
            ref = sets[(int(r), int(c))]
            assert list(np.flatnonzero(data.optimal_mask[j])) == ref
            assert data.pair_action[j] == ref[0]


def test_policy_steps_count_moves_to_goal():
    for obstacles, goals in MAP_SETS:
        dist, allowed = goal_distances(obstacles, goals, World())
        policy = expert_policy(optimal_actions(dist, allowed))
        steps = policy_steps(policy, goals)
        n, h, w = obstacles.shape
        for i in range(n):
            for r in range(h):
                for c in range(w):
                    cell, k = (r, c), 0  # follow the policy by hand
                    while policy[i][cell] >= 0 and k <= h * w:
                        dr, dc = MOVES[policy[i][cell]]
                        cell, k = (cell[0] + dr, cell[1] + dc), k + 1
                    reaches = cell == tuple(goals[i])
                    assert steps[i, r, c] == (k if reaches else -1)


# ---------------------------------------------------------------- the step function


def test_step_flags_every_unsafe_move():
    # 5x6, no wall ring: (0, 0) can leave the grid; obstacles at (2, 2) and (1, 3)
    obstacles = np.zeros((1, 5, 6), dtype=bool)
    obstacles[0, 2, 2] = obstacles[0, 1, 3] = True
    cases = [  # (pos, action, corner-cutting violation, no-corner-cutting violation)
        ((0, 0), 0, True, True),  # N off the grid
        ((0, 0), 3, True, True),  # W off the grid
        ((4, 5), 6, True, True),  # SE off the grid
        ((4, 5), 1, True, True),  # S off the grid
        ((2, 1), 2, True, True),  # E into the obstacle
        ((1, 1), 6, True, True),  # SE into the obstacle
        ((2, 3), 4, False, True),  # NE: lands on (1, 4), squeezes past (1, 3)
        ((1, 2), 6, False, True),  # SE: (2, 3), squeezes past (2, 2) and (1, 3)
        ((3, 3), 4, False, False),  # NE: (2, 4); sides (2, 3), (3, 4) free
        ((0, 4), 1, False, False),  # S: free
        ((3, 3), 5, True, True),  # NW into (2, 2)
    ]
    for corner_cutting, col in ((True, 2), (False, 3)):
        pos = np.array([c[0] for c in cases])
        actions = np.array([c[1] for c in cases])
        new, violation = World(corner_cutting).step(obstacles, np.zeros(len(cases), dtype=np.int64),
                                                    pos, actions)
        assert list(violation) == [c[col] for c in cases], corner_cutting
        moved = pos + DELTAS[actions]
        np.testing.assert_array_equal(new, np.where(violation[:, None], pos, moved))


def test_step_with_walls_matches_reference_on_every_move():
    obstacles, _ = MAP_SETS[0]
    n, h, w = obstacles.shape
    for corner_cutting in (True, False):
        cells = [(i, r, c, a) for i in range(n) for r in range(h) for c in range(w)
                 for a in range(8) if not obstacles[i, r, c]]
        arr = np.array(cells)
        _, violation = World(corner_cutting).step(obstacles, arr[:, 0], arr[:, 1:3], arr[:, 3])
        ref = [ref_successor(obstacles[i], (r, c), a, corner_cutting) is None
               for i, r, c, a in cells]
        assert list(violation) == ref


# ---------------------------------------------------------------- bit masks


def test_mask_bits_round_trip():
    every = np.array([[(b >> a) & 1 == 1 for a in range(8)] for b in range(256)])
    bits = mask_to_bits(every)
    assert bits.dtype == np.uint8
    assert list(bits) == list(range(256))
    np.testing.assert_array_equal(bits_to_mask(bits), every)
