"""The max-reach limit (hjvin/metrics/limit.py) against independent computations: known probabilities
on a hand-made corridor, a plain-Python recursion on small random maps, Monte Carlo rollouts of
the same time-varying policy, breadth-first reachability at p = 0, and every stationary policy
it must dominate."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from hjvin.data.splits import DataParams, generate_split
from hjvin.metrics.limit import max_reach_probabilities
from hjvin.metrics.oracle import oracle_policy, slip_outcome_probabilities
from hjvin.metrics.protocol import evaluate_planners, expert_table
from hjvin.metrics.rollout import horizon_of
from hjvin.metrics.schema import LIMIT
from hjvin.worlds.gridworld import DELTAS, SLIP_NEIGHBOURS, World
from hjvin.worlds.slip_experts import max_reach_steps

E = 2


def corridor(length: int) -> tuple[np.ndarray, np.ndarray]:
    """A one-cell-wide corridor on row 1 of a 3 x (length + 2) map, walls around it; the goal
    at its east end."""
    obs = np.ones((1, 3, length + 2), dtype=bool)
    obs[0, 1, 1 : length + 1] = False
    return obs, np.array([[1, length]])


@pytest.mark.parametrize("p", [0.0, 0.1, 0.3])
def test_corridor_probabilities_are_known(p):
    """From the west end, every move but east is a violation, and east slips into a wall with
    probability p: success (1 - p)^n within n moves, the rest violations."""
    obs, goal = corridor(5)
    n = 4  # moves from (1, 1) to (1, 5)
    steps = {k: (s, u) for k, s, u, _ in max_reach_steps(obs, goal, World(), p, n + 2)}
    cell = 1 * obs.shape[2] + 1
    for k in range(n):
        assert steps[k][0][0, cell] == 0.0  # too few moves left
    for k in (n, n + 2):
        assert steps[k][0][0, cell] == pytest.approx((1 - p) ** n)
        assert steps[k][1][0, cell] == pytest.approx(1 - (1 - p) ** n)


def reference(obstacles, goal, p, k_max, corner_cutting=True):
    """max over actions by plain recursion on (cell, moves left): (success, violation) per
    cell, ties to the least likely to violate, as the module defines the policy."""
    h, w = obstacles.shape
    outcomes = [[(a, 1.0)] if p == 0 else [(a, 1 - p), (SLIP_NEIGHBOURS[a][0], p / 2),
                                           (SLIP_NEIGHBOURS[a][1], p / 2)] for a in range(8)]

    def land(r, c, d):
        dr, dc = DELTAS[d]
        nr, nc = r + dr, c + dc
        if not (0 <= nr < h and 0 <= nc < w) or obstacles[nr, nc]:
            return None
        if not corner_cutting and dr and dc and (obstacles[nr, c] or obstacles[r, nc]):
            return None
        return nr, nc

    @functools.cache
    def value(r, c, k):
        if (r, c) == goal:
            return 1.0, 0.0
        if k == 0:
            return 0.0, 0.0
        best = None
        for a in range(8):
            s = u = 0.0
            for d, wt in outcomes[a]:
                if wt == 0:
                    continue
                to = land(r, c, d)
                if to is None:
                    u += wt
                else:
                    ps, pu = value(*to, k - 1)
                    s, u = s + wt * ps, u + wt * pu
            if best is None or s > best[0] + 1e-12 or (abs(s - best[0]) <= 1e-12 and u < best[1]):
                best = (s, u)
        return best

    return {(r, c, k): value(r, c, k) for r in range(h) for c in range(w)
            for k in range(k_max + 1) if not obstacles[r, c]}


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("p", [0.1, 0.25])
def test_max_reach_equals_a_plain_recursion(p, corner_cutting):
    data = generate_split(DataParams(grid_size=6, n_test=4, max_obstacles=5,
                                     corner_cutting=corner_cutting), "test")
    k_max = 7
    got = {k: (s, u) for k, s, u, _ in max_reach_steps(
        data.obstacles, data.goals, data.world, p, k_max)}
    for i in range(data.n_maps):
        ref = reference(data.obstacles[i], tuple(data.goals[i].tolist()), p, k_max,
                        corner_cutting)
        for (r, c, k), (s, u) in ref.items():
            assert got[k][0][i, r * 6 + c] == pytest.approx(s, abs=1e-12)
            assert got[k][1][i, r * 6 + c] == pytest.approx(u, abs=1e-12)


def test_monte_carlo_rollouts_of_the_same_policy_agree():
    """The time-varying policy a*_k, rolled out 4000 times a start with real slips, succeeds
    and violates as often as P_h and U_h say (within 4 standard errors)."""
    data = generate_split(DataParams(grid_size=8, n_test=3, max_obstacles=10), "test")
    p, samples = 0.2, 4000
    horizon = horizon_of(data, 2.0)
    k_max = int(horizon.max())
    steps = list(max_reach_steps(data.obstacles, data.goals, data.world, p, k_max,
                                 keep_policy=True))
    exact = max_reach_probabilities(data, 2.0, p)
    rng = np.random.default_rng(0)
    w = data.obstacles.shape[2]
    world = data.world
    for t in range(len(data.traj_map)):
        m, h = int(data.traj_map[t]), int(horizon[t])
        pos = np.repeat(data.traj_start[t][None].astype(np.int64), samples, 0)
        alive = np.ones(samples, bool)
        outcome = np.zeros(samples, int)  # 0 timeout, 1 success, 2 violation
        goal = data.goals[m].astype(np.int64)
        alive &= ~(pos == goal).all(1)
        outcome[~alive] = 1
        for left in range(h, 0, -1):
            i = np.flatnonzero(alive)
            if not len(i):
                break
            a = steps[left][3][m, pos[i, 0] * w + pos[i, 1]]
            u = rng.random(len(i))
            side = world.slip_neighbours[a]
            a = np.where(u < p / 2, side[:, 0], np.where(u < p, side[:, 1], a))
            new, bad = world.step(data.obstacles, np.full(len(i), m), pos[i], a)
            outcome[i[bad]] = 2
            alive[i[bad]] = False
            pos[i[~bad]] = new[~bad]
            done = i[~bad][(new[~bad] == goal).all(1)]
            outcome[done] = 1
            alive[done] = False
        for col, code in ((0, 1), (1, 2)):
            freq = (outcome == code).mean()
            se = max(np.sqrt(exact[t, col] * (1 - exact[t, col]) / samples), 1e-3)
            assert abs(freq - exact[t, col]) < 4 * se


def test_at_p_zero_every_reachable_start_succeeds():
    data = generate_split(DataParams(grid_size=8, n_test=20, max_obstacles=12), "test")
    probs = max_reach_probabilities(data, 1.0, 0.0)  # horizon = the expert's own steps
    assert np.allclose(probs[:, 0], 1.0) and np.allclose(probs[:, 1], 0.0)
    short = max_reach_probabilities(data, 0.5, 0.0)  # half the moves: only starts at 0 steps
    assert (short[:, 0] <= 1.0).all() and short[:, 0].mean() < 1.0


@pytest.mark.parametrize("p", [0.05, 0.2])
def test_the_limit_dominates_the_expert_and_the_robust_oracle(p):
    data = generate_split(DataParams(grid_size=8, n_test=25, max_obstacles=12), "test")
    limit = max_reach_probabilities(data, 2.0, p)
    for policy in (expert_table(data), oracle_policy(data, p)):
        exact = slip_outcome_probabilities(policy, data, 2.0, p)
        assert (limit[:, 0] >= exact[:, 0] - 1e-9).all()


def test_slip_rows_include_the_limit():
    from hjvin.planners.networks import VIN

    data = generate_split(DataParams(grid_size=8, n_test=6, max_obstacles=10), "test")
    rows = evaluate_planners({"vin": VIN(k=3, l_h=4)}, {"test": data}, 2.0, slips=(0.1,),
                             slip_samples=4)
    limit = [r for r in rows if r["model"] == LIMIT]
    assert len(limit) == 1 and limit[0]["slip"] == 0.1
    row = limit[0]
    assert row["success_rate"] + row["violation_rate"] + row["timeout_rate"] == pytest.approx(1)
    assert row["success_rate"] == pytest.approx(max_reach_probabilities(data, 2.0, 0.1)[:, 0].mean())
    assert row.get("accuracy") is None  # a time-varying policy has no table to score
