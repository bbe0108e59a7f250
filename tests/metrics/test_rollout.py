"""Greedy rollouts and metrics on hand-built maps with hand-written policy tables, and against a
plain-Python step-by-step reference on random maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hjvin.data.splits import DataParams, GridData, generate_split
from hjvin.metrics.protocol import evaluate_policy, expert_table
from hjvin.metrics.rollout import SUCCESS, TIMEOUT, VIOLATION, horizon_of, rollout
from hjvin.worlds.gridworld import World

N, S, E, W, NE, NW, SE, SW = range(8)
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
SQ2 = math.sqrt(2)


def ringed(h=6, w=6):
    """An h x w map whose outer ring is wall, interior free."""
    obs = np.zeros((h, w), dtype=bool)
    obs[[0, -1], :] = True
    obs[:, [0, -1]] = True
    return obs


def ref_rollout(obstacles, goal, policy, start, horizon, corner_cutting=True):
    """One rollout, one move at a time: (outcome, steps, cost, visited cells)."""
    h, w = obstacles.shape
    r, c = start
    path, cost = [(r, c)], 0.0
    if (r, c) == goal:
        return SUCCESS, 0, 0.0, path
    for t in range(horizon):
        dr, dc = MOVES[policy[r][c]]
        nr, nc = r + dr, c + dc
        if not (0 <= nr < h and 0 <= nc < w) or obstacles[nr][nc]:
            return VIOLATION, t, cost, path
        if not corner_cutting and dr and dc and (obstacles[nr][c] or obstacles[r][nc]):
            return VIOLATION, t, cost, path
        r, c = nr, nc
        cost += SQ2 if dr and dc else 1.0
        path.append((r, c))
        if (r, c) == goal:
            return SUCCESS, t + 1, cost, path
    return TIMEOUT, horizon, cost, path


# ---------------------------------------------------------------- hand-built cases


def hand_cases():
    """(obstacles, goal, policy, start, horizon, outcome, steps, cost, path) per map."""
    cases = []
    # 0: success, NE along the diagonal, optimal (3 diagonal moves)
    obs = ringed()
    pol = np.full((6, 6), NE)
    cases.append((obs, (1, 4), pol, (4, 1), 10, SUCCESS, 3, 3 * SQ2,
                  [(4, 1), (3, 2), (2, 3), (1, 4)]))
    # 1: wall hit, N from the top interior row into the outer ring
    pol = np.full((6, 6), N)
    cases.append((ringed(), (4, 4), pol, (1, 2), 10, VIOLATION, 0, 0.0, [(1, 2)]))
    # 2: obstacle hit after one move E
    obs = ringed()
    obs[3, 3] = True
    pol = np.full((6, 6), E)
    cases.append((obs, (1, 1), pol, (3, 1), 10, VIOLATION, 1, 1.0, [(3, 1), (3, 2)]))
    # 3: off the grid: no ring, an obstacle inside, two moves W then off the left edge
    obs = np.zeros((6, 6), dtype=bool)
    obs[4, 4] = True
    pol = np.full((6, 6), W)
    cases.append((obs, (0, 5), pol, (2, 2), 10, VIOLATION, 2, 2.0, [(2, 2), (2, 1), (2, 0)]))
    # 4: off the grid diagonally at once (SW from the bottom row)
    pol = np.full((6, 6), SW)
    cases.append((obs, (0, 5), pol, (5, 3), 10, VIOLATION, 0, 0.0, [(5, 3)]))
    # 5: timeout, E at (2, 1) and W at (2, 2) loop; horizon 5
    pol = np.full((6, 6), N)
    pol[2, 1], pol[2, 2] = E, W
    cases.append((ringed(), (4, 4), pol, (2, 1), 5, TIMEOUT, 5, 5.0,
                  [(2, 1), (2, 2), (2, 1), (2, 2), (2, 1), (2, 2)]))
    # 6: start on the goal, even with a policy pointing into the wall
    pol = np.full((6, 6), N)
    cases.append((ringed(), (1, 1), pol, (1, 1), 10, SUCCESS, 0, 0.0, [(1, 1)]))
    # 7: horizon 0 off the goal: a timeout with no move
    pol = np.full((6, 6), S)
    cases.append((ringed(), (4, 1), pol, (1, 1), 0, TIMEOUT, 0, 0.0, [(1, 1)]))
    # 8: success with a corner: S, S, then E, E
    pol = np.full((6, 6), E)
    pol[1:3, 1] = S
    cases.append((ringed(), (3, 3), pol, (1, 1), 10, SUCCESS, 4, 4.0,
                  [(1, 1), (2, 1), (3, 1), (3, 2), (3, 3)]))
    return cases


CASES = hand_cases()


def stack(cases):
    obstacles = np.stack([c[0] for c in cases])
    goals = np.array([c[1] for c in cases])
    policy = np.stack([c[2] for c in cases])
    starts = np.array([c[3] for c in cases])
    horizon = np.array([c[4] for c in cases])
    return obstacles, goals, policy, np.arange(len(cases)), starts, horizon


def test_hand_cases_match_the_reference_stepper():
    # the hand-written expectations themselves, checked against the plain stepper
    for obs, goal, pol, start, hor, outcome, steps, cost, path in CASES:
        got = ref_rollout(obs, goal, pol.tolist(), start, hor)
        assert got[:2] == (outcome, steps) and got[2] == pytest.approx(cost) and got[3] == path


@pytest.mark.parametrize("keep_paths", [False, True])
def test_known_outcomes_steps_costs_and_paths(keep_paths):
    obstacles, goals, policy, traj_map, starts, horizon = stack(CASES)
    ro = rollout(obstacles, goals, policy, traj_map, starts, horizon, World(), keep_paths)
    np.testing.assert_array_equal(ro.outcome, [c[5] for c in CASES])
    np.testing.assert_array_equal(ro.steps, [c[6] for c in CASES])
    np.testing.assert_allclose(ro.cost, [c[7] for c in CASES], atol=1e-12)
    if keep_paths:
        assert len(ro.paths) == len(CASES)
        for got, case in zip(ro.paths, CASES, strict=True):
            assert [tuple(p) for p in got.tolist()] == case[8]
    else:
        assert ro.paths is None


def test_each_case_alone_equals_the_batch():
    obstacles, goals, policy, traj_map, starts, horizon = stack(CASES)
    batch = rollout(obstacles, goals, policy, traj_map, starts, horizon, World(), True)
    for i in range(len(CASES)):
        one = rollout(obstacles[i : i + 1], goals[i : i + 1], policy[i : i + 1], np.array([0]),
                      starts[i : i + 1], horizon[i : i + 1], World(), keep_paths=True)
        assert one.outcome[0] == batch.outcome[i] and one.steps[0] == batch.steps[i]
        np.testing.assert_array_equal(one.paths[0], batch.paths[i])


def test_several_starts_on_one_map():
    # one map, one policy, four starts: success, timeout loop, wall hit, start on the goal
    obs = ringed(7, 7)
    pol = np.full((7, 7), N)
    pol[5, 1:5] = E  # bottom row runs E to the goal (5, 5)
    pol[3, 2], pol[3, 3] = E, W  # a loop in the middle
    starts = np.array([(5, 1), (3, 2), (2, 4), (5, 5)])
    ro = rollout(obs[None], np.array([(5, 5)]), pol[None], np.zeros(4, np.int64), starts,
                 np.array([8, 7, 8, 8]), World(), keep_paths=True)
    np.testing.assert_array_equal(ro.outcome, [SUCCESS, TIMEOUT, VIOLATION, SUCCESS])
    np.testing.assert_array_equal(ro.steps, [4, 7, 1, 0])
    assert [tuple(p) for p in ro.paths[2].tolist()] == [(2, 4), (1, 4)]
    assert len(ro.paths[1]) == 8


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_diagonal_squeeze_follows_corner_cutting(corner_cutting):
    obs = ringed()
    obs[1, 2] = obs[2, 1] = True  # (1, 1) -> (2, 2) squeezes between two obstacles
    pol = np.full((6, 6), SE)
    ro = rollout(obs[None], np.array([(4, 4)]), pol[None], np.array([0]), np.array([(1, 1)]),
                 np.array([10]), World(corner_cutting))
    if corner_cutting:
        assert ro.outcome[0] == SUCCESS and ro.steps[0] == 3
        assert ro.cost[0] == pytest.approx(3 * SQ2)
    else:
        assert ro.outcome[0] == VIOLATION and ro.steps[0] == 0


# ---------------------------------------------------------------- against the reference stepper


def random_world(rng, n, h, w, ring):
    obstacles = rng.random((n, h, w)) < 0.2
    if ring:
        obstacles[:, [0, -1], :] = True
        obstacles[:, :, [0, -1]] = True
    goals, policy, starts, traj_map = [], [], [], []
    for i in range(n):
        free = np.argwhere(~obstacles[i])
        goals.append(tuple(free[rng.integers(len(free))]))
        pol = rng.integers(0, 8, size=(h, w))
        for r in range(h):  # mostly safe moves, so that rollouts run for a while
            for c in range(w):
                safe = [a for a, (dr, dc) in enumerate(MOVES)
                        if 0 <= r + dr < h and 0 <= c + dc < w and not obstacles[i, r + dr, c + dc]]
                if safe and rng.random() < 0.9:
                    pol[r, c] = safe[rng.integers(len(safe))]
        policy.append(pol)
        for _ in range(5):
            starts.append(tuple(free[rng.integers(len(free))]))
            traj_map.append(i)
    return (obstacles, np.array(goals), np.stack(policy), np.array(traj_map),
            np.array(starts), rng.integers(0, 25, size=len(traj_map)))


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("ring", [True, False])
def test_rollout_equals_reference_on_random_policies(ring, corner_cutting):
    rng = np.random.default_rng(int(ring) * 2 + int(corner_cutting))
    obstacles, goals, policy, traj_map, starts, horizon = random_world(rng, 12, 7, 8, ring)
    ro = rollout(obstacles, goals, policy, traj_map, starts, horizon, World(corner_cutting), True)
    outcomes = set()
    for t in range(len(traj_map)):
        m = traj_map[t]
        out, steps, cost, path = ref_rollout(obstacles[m], tuple(goals[m]), policy[m].tolist(),
                                             tuple(starts[t]), int(horizon[t]), corner_cutting)
        assert (ro.outcome[t], ro.steps[t]) == (out, steps), t
        assert ro.cost[t] == pytest.approx(cost, abs=1e-9)
        assert [tuple(p) for p in ro.paths[t].tolist()] == path
        outcomes.add(out)
    assert outcomes == {SUCCESS, VIOLATION, TIMEOUT}  # the draw exercises every outcome


# ---------------------------------------------------------------- metrics on a hand-built split


def hand_split(traj_steps):
    """A GridData of the first six hand cases (one trajectory each, expert steps given) with
    two labelled pairs per map: pair 0 labelled with the policy's own action, pair 1 not."""
    cases = CASES[:6] + [CASES[8]]
    obstacles, goals, policy, traj_map, starts, _ = stack(cases)
    n = len(cases)
    pair_map = np.repeat(np.arange(n), 2)
    pair_pos = np.array([cases[i // 2][3] for i in range(2 * n)])
    own = policy[pair_map, pair_pos[:, 0], pair_pos[:, 1]]
    pair_action = np.where(np.arange(2 * n) % 2 == 0, own, (own + 1) % 8)
    # optimal set: the labelled action plus, for odd pairs, the policy's action too
    opt = np.zeros((2 * n, 8), dtype=bool)
    opt[np.arange(2 * n), pair_action] = True
    opt[np.arange(1, 2 * n, 2), own[1::2]] = True
    bits = (opt.astype(np.uint8) << np.arange(8, dtype=np.uint8)).sum(1).astype(np.uint8)
    data = GridData(
        obstacles=obstacles, goals=goals.astype(np.int16), traj_map=traj_map.astype(np.int32),
        traj_start=starts.astype(np.int16), traj_steps=np.asarray(traj_steps, np.int16),
        traj_cost=np.array([3 * SQ2, 1, 1, 3, 1, 1, 4], np.float32),
        pair_map=pair_map.astype(np.int32),
        pair_pos=pair_pos.astype(np.int16), pair_action=pair_action.astype(np.int8),
        pair_opt=bits, pair_traj=pair_map.astype(np.int32), world=World(),
    )
    return data, policy


def test_evaluate_policy_on_hand_split():
    # expert steps 3 for the diagonal (case 0) and the corner path (case 8): horizon 6 each
    data, policy = hand_split([3, 4, 4, 4, 4, 3, 3])
    m = evaluate_policy(policy, data, horizon_factor=2.0)
    # outcomes: success, wall, obstacle, off grid, off grid, timeout, success (4 moves <= 6)
    assert m["success_rate"] == pytest.approx(2 / 7)
    assert m["violation_rate"] == pytest.approx(4 / 7)
    assert m["timeout_rate"] == pytest.approx(1 / 7)
    assert m["success_rate"] + m["violation_rate"] + m["timeout_rate"] == pytest.approx(1.0)
    # case 0 optimal (ratio 1), case 8 costs 4 against an expert cost of 4 (ratio 1)
    assert m["path_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert m["accuracy"] == pytest.approx(0.5)  # even pairs match, odd ones do not
    assert m["optimal_accuracy"] == pytest.approx(1.0)  # the policy's action is in every set
    assert m["n_trajectories"] == 7


def test_path_ratio_of_a_longer_path():
    data, policy = hand_split([3, 4, 4, 4, 4, 3, 3])
    data.traj_cost[6] = 2 * SQ2  # pretend the corner case had a 2-diagonal optimum
    m = evaluate_policy(policy, data, horizon_factor=2.0)
    assert m["path_ratio"] == pytest.approx((1.0 + 4 / (2 * SQ2)) / 2, rel=1e-6)


@pytest.mark.parametrize("factor,outcome", [(1.0, TIMEOUT), (1.2, SUCCESS), (1.5, SUCCESS)])
def test_horizon_is_ceil_of_factor_times_expert_steps(factor, outcome):
    # the corner path needs 4 moves; expert steps 3: horizon ceil(3 f) = 3, 4, 5
    data, policy = hand_split([3, 4, 4, 4, 4, 3, 3])
    hor = horizon_of(data, factor)
    np.testing.assert_array_equal(hor, [math.ceil(factor * s) for s in data.traj_steps.tolist()])
    m = evaluate_policy(policy, data, horizon_factor=factor)
    # case 0 (3 moves) succeeds for every factor; case 8 decides the rate
    assert m["success_rate"] == pytest.approx((1 + (outcome == SUCCESS)) / 7)
    assert m["timeout_rate"] == pytest.approx((1 + (outcome == TIMEOUT)) / 7)


def test_horizon_of_rounds_up():
    data, _ = hand_split([3, 5, 1, 0, 7, 2, 4])
    np.testing.assert_array_equal(horizon_of(data, 1.5), [5, 8, 2, 0, 11, 3, 6])
    np.testing.assert_array_equal(horizon_of(data, 2.0), [6, 10, 2, 0, 14, 4, 8])


# ---------------------------------------------------------------- the expert table


@pytest.mark.parametrize("split,corner_cutting", [("train", True), ("train", False),
                                                   ("detour", True)])
def test_expert_table_scores_success_one(split, corner_cutting):
    params = DataParams(grid_size=8, n_train=24, n_detour=6, max_obstacles=12,
                        corner_cutting=corner_cutting, detour_min_ratio=2.0,
                        detour_min_extra_steps=3)
    data = generate_split(params, split)
    assert data.world == World(corner_cutting)  # the rules travel with the data
    table = expert_table(data)
    m = evaluate_policy(table, data, horizon_factor=1.0)
    assert m["success_rate"] == 1.0 and m["violation_rate"] == 0.0 and m["timeout_rate"] == 0.0
    assert m["accuracy"] == 1.0 and m["optimal_accuracy"] == 1.0
    assert m["path_ratio"] == pytest.approx(1.0, abs=1e-5)
    # the expert's own rollout with the horizon of exactly its steps, checked by the stepper
    for t in range(0, len(data.traj_map), 5):
        mp = data.traj_map[t]
        out, steps, cost, _ = ref_rollout(
            data.obstacles[mp], tuple(data.goals[mp].tolist()), table[mp].tolist(),
            tuple(data.traj_start[t].tolist()), int(data.traj_steps[t]), corner_cutting)
        assert out == SUCCESS and steps == data.traj_steps[t]
        assert cost == pytest.approx(float(data.traj_cost[t]), abs=1e-5)
