"""The exact robust oracle under slip (hjvin.metrics.oracle): its safe set on hand-made maps whose set
is known, against an independent plain-Python implementation on small random maps, and its
policy's guarantees (never a violation from the set, the least expected cost)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_slip import SLIP_TABLE, legal, tiny_split

from hjvin.data.splits import DataParams, generate_split
from hjvin.metrics import oracle
from hjvin.metrics.protocol import evaluate_policy, expert_table
from hjvin.worlds import slip_experts
from hjvin.worlds.experts import goal_distances
from hjvin.worlds.gridworld import World

NAMES = "N S E W NE NW SE SW".split()
MOVES = dict(zip(NAMES, [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)],
                 strict=True))
SLIPS = [0.1, 0.5, 1.0]


def walls(h, w):
    return np.ones((h, w), dtype=bool)


def safe_set(obs, goal, p, corner_cutting=True):
    return slip_experts.robust_safe_set(obs[None], np.array([goal]), World(corner_cutting), p)[0]


def cells(mask):
    return {tuple(x) for x in np.argwhere(mask).tolist()}


# ---------------------------------------------------------------- hand-made maps


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("p", [0.0, *SLIPS])
def test_open_room_is_robustly_safe_everywhere(p, corner_cutting):
    obs = walls(7, 7)
    obs[1:6, 1:6] = False
    assert cells(safe_set(obs, (3, 3), p, corner_cutting)) == cells(~obs)
    assert cells(safe_set(obs, (1, 1), p, corner_cutting)) == cells(~obs)  # a goal in a corner


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_cell_whose_every_move_brushes_an_obstacle(corner_cutting):
    # (4, 4) has obstacles on its four diagonals: every action's fan of three outcomes hits one
    obs = walls(9, 9)
    obs[1:8, 1:8] = False
    for r, c in ((3, 3), (3, 5), (5, 3), (5, 5)):
        obs[r, c] = True
    free = cells(~obs)
    if corner_cutting:
        for p in (0.1, 0.5):
            assert cells(safe_set(obs, (1, 1), p)) == free - {(4, 4)}
        # at p = 1 the chosen move never happens: NE slips to N or E, both free and safe
        assert cells(safe_set(obs, (1, 1), 1.0)) == free
    else:  # the four cells beside it too: each slip of theirs squeezes past an obstacle
        plus = {(4, 4), (3, 4), (4, 3), (4, 5), (5, 4)}
        for p in SLIPS:
            assert cells(safe_set(obs, (1, 1), p, corner_cutting=False)) == free - plus
    assert cells(safe_set(obs, (1, 1), 0.0, corner_cutting)) == free


def corridor_map(width: int, length: int = 4):
    """A 3-row room (cols 1-6) with a vertical corridor of ``width`` hanging below it."""
    obs = walls(5 + length, 8)
    obs[1:4, 1:7] = False
    obs[4 : 4 + length, 3 : 3 + width] = False
    return obs


@pytest.mark.parametrize("p", SLIPS)
def test_one_wide_corridor(p):
    obs = corridor_map(1)
    room = cells(~obs[:4])
    # the corridor's mouth can step N into the room (its slips NE / NW land in the room too);
    # deeper in, every action has an outcome in the corridor's walls
    assert cells(safe_set(obs, (1, 3), p)) == room | {(4, 3)}
    # without corner cutting the mouth's slips squeeze past the wall: not even the mouth
    assert cells(safe_set(obs, (1, 3), p, corner_cutting=False)) == room
    assert cells(safe_set(obs, (1, 3), 0.0)) == cells(~obs)  # no slip: every cell reaches
    # a goal at the dead end of the corridor: nothing can enter it whatever the slips
    assert cells(safe_set(obs, (7, 3), p)) == {(7, 3)}


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("width", [2, 3])
@pytest.mark.parametrize("p", SLIPS)
def test_two_and_three_wide_corridors(p, width, corner_cutting):
    # zig-zag NE / NW up a 2-wide corridor: every outcome stays in it, some move on
    obs = corridor_map(width)
    assert cells(safe_set(obs, (1, 3), p, corner_cutting)) == cells(~obs)
    assert cells(safe_set(obs, (7, 3), p, corner_cutting)) == cells(~obs)  # goal at the far end


def test_the_oracle_takes_the_corridor_safely():
    obs = corridor_map(2)
    data = tiny_split(obs[None], [(1, 3)], [(0, (7, 3)), (0, (6, 4)), (0, (2, 6))], [6, 5, 3])
    for p in (0.2, 0.6, 1.0):
        policy = oracle.oracle_policy(data, p)
        probs = oracle.slip_outcome_probabilities(policy, data, 20.0, p)
        assert (probs[:, 1] == 0).all() and probs[:, 0].min() > 0.99
        expert = oracle.slip_outcome_probabilities(expert_table(data), data, 20.0, p)
        assert expert[:, 1].max() > 0  # the Dijkstra expert hugs the wall and slips into it


# ---------------------------------------------------------------- against plain Python


def outcomes(a: str, p: float) -> list[tuple[str, float]]:
    ccw, cw = SLIP_TABLE[a]
    return [(d, w) for d, w in ((a, 1 - p), (ccw, p / 2), (cw, p / 2)) if w > 0]


def ref_safe_set(obs, goal, p, corner_cutting):
    """The greatest set U of cells such that each but the goal has an action whose every
    outcome is legal and lands in U, and reaches the goal through such actions' outcomes:
    bad cells are removed one at a time until none is left."""
    obs = obs.tolist()
    h, w = len(obs), len(obs[0])
    u = {(r, c) for r in range(h) for c in range(w) if not obs[r][c]}

    def safe_actions(s):
        out = []
        for a in NAMES:
            ok = True
            for d, _ in outcomes(a, p):
                dr, dc = MOVES[d]
                if not legal(obs, s[0], s[1], dr, dc, corner_cutting) or (s[0] + dr, s[1] + dc) not in u:
                    ok = False
            if ok:
                out.append(a)
        return out

    while True:
        reach, grew = {goal}, True
        while grew:
            grew = False
            for s in sorted(u - reach):
                if any((s[0] + MOVES[d][0], s[1] + MOVES[d][1]) in reach
                       for a in safe_actions(s) for d, _ in outcomes(a, p)):
                    reach.add(s)
                    grew = True
        bad = sorted(s for s in u if s != goal and (s not in reach or not safe_actions(s)))
        if not bad:
            return u, safe_actions
        u.remove(bad[0])


def ref_costs(u, safe_actions, goal, p, sweeps=20000):
    """Expected path cost on U by Gauss-Seidel value iteration, until nothing moves."""
    cost = {s: 0.0 for s in u}
    order = sorted(u)
    for _ in range(sweeps):
        change = 0.0
        for s in order:
            if s == goal:
                continue
            best = min(sum(w * ((math.sqrt(2) if all(MOVES[d]) else 1.0)
                                + cost[(s[0] + MOVES[d][0], s[1] + MOVES[d][1])])
                           for d, w in outcomes(a, p)) for a in safe_actions(s))
            change = max(change, abs(best - cost[s]))
            cost[s] = best
        if change < 1e-13:
            return cost
    raise AssertionError("reference value iteration did not converge")


def random_maps(seed, n=6, h=7, w=8):
    rng = np.random.default_rng(seed)
    maps = []
    for i in range(n):
        obs = rng.random((h, w)) < (0.1 + 0.04 * i)
        if i % 2:
            obs[[0, -1], :] = True
            obs[:, [0, -1]] = True
        free = np.argwhere(~obs)
        maps.append((obs, tuple(free[rng.integers(len(free))].tolist())))
    return maps


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_safe_set_costs_and_policy_match_plain_python(p, corner_cutting):
    maps = random_maps(int(p * 10) + corner_cutting)
    obstacles = np.stack([m for m, _ in maps])
    goals = np.array([g for _, g in maps])
    world = World(corner_cutting)
    safe = slip_experts.robust_safe_set(obstacles, goals, world, p)
    costs = slip_experts.robust_costs(obstacles, goals, world, p)
    policy = slip_experts.robust_policy(obstacles, goals, world, p)
    sizes = []
    for i, (obs, goal) in enumerate(maps):
        u, safe_actions = ref_safe_set(obs, goal, p, corner_cutting)
        assert cells(safe[i]) == u, i
        np.testing.assert_array_equal(np.isfinite(costs[i]), safe[i])
        ref = ref_costs(u, safe_actions, goal, p)
        for s in u:
            assert costs[i][s] == pytest.approx(ref[s], rel=1e-9, abs=1e-9), (i, s)
            if s == goal:
                continue
            a = NAMES[policy[i][s]]
            assert a in safe_actions(s)  # every outcome legal and inside the set
            q = {b: sum(w * ((math.sqrt(2) if all(MOVES[d]) else 1.0)
                             + ref[(s[0] + MOVES[d][0], s[1] + MOVES[d][1])])
                        for d, w in outcomes(b, p)) for b in safe_actions(s)}
            assert q[a] == pytest.approx(min(q.values()), rel=1e-9)  # the least expected cost
            assert a == next(b for b in NAMES if b in q and q[b] <= min(q.values()) + 1e-9)
        sizes.append(len(u))
    assert max(sizes) > 5  # the draw has robust sets to compare


def test_no_slip_is_the_dijkstra_expert():
    data = generate_split(DataParams(grid_size=8, n_test=30, max_obstacles=12), "test")
    goals = data.goals.astype(np.int64)
    dist, _ = goal_distances(data.obstacles, goals, data.world)
    np.testing.assert_array_equal(slip_experts.robust_safe_set(data.obstacles, goals, data.world, 0.0),
                                  np.isfinite(dist))
    np.testing.assert_allclose(slip_experts.robust_costs(data.obstacles, goals, data.world, 0.0), dist,
                               rtol=1e-12)
    np.testing.assert_array_equal(oracle.oracle_policy(data, 0.0), expert_table(data))
    assert oracle.start_inside(data, 0.0).all()


# ---------------------------------------------------------------- guarantees on a split


@pytest.fixture(scope="module")
def split():
    return generate_split(DataParams(grid_size=10, n_test=60, max_obstacles=14), "test")


@pytest.mark.parametrize("p", [0.1, 0.4])
def test_oracle_never_violates_from_the_robust_set(split, p):
    inside = oracle.start_inside(split, p)
    assert 0.2 < inside.mean() < 1  # some starts inside, some not
    policy = oracle.oracle_policy(split, p)
    short = oracle.slip_outcome_probabilities(policy, split, 2.0, p)
    long = oracle.slip_outcome_probabilities(policy, split, 200.0, p)
    assert (short[inside, 1] == 0).all() and (long[inside, 1] == 0).all()
    assert (long[inside, 0] >= short[inside, 0] - 1e-12).all()
    # with probability 1 in the limit (slowly where only a slip, p / 2, makes progress)
    assert long[inside, 0].mean() > 0.98 and long[inside, 0].min() > short[inside, 0].min()
    np.testing.assert_allclose(short.sum(1), 1.0)
    # the Monte Carlo rollouts of the same table: no violation from inside either
    from hjvin.metrics.rollout import VIOLATION, rollout_split

    ro = rollout_split(policy, split, 2.0, slip=p, samples=64, rng=np.random.default_rng(0))
    per_start = ro.outcome.reshape(len(inside), 64)
    assert not (per_start[inside] == VIOLATION).any()
    # outside the set the oracle is the expert
    table = expert_table(split)
    outside = ~slip_experts.robust_safe_set(split.obstacles, split.goals, split.world, p)
    np.testing.assert_array_equal(policy[outside], table[outside])


def oracle_report(data, p: float, horizon_factor: float, samples: int, rng) -> dict:
    """The oracle on a split under slip p: the fraction of starts in the robust safe set, its
    policy's Monte Carlo metrics, and the exact probabilities (``exact_*``, means over starts),
    also among the robust starts alone (``robust_exact_*``)."""
    policy = oracle.oracle_policy(data, p)
    inside = oracle.start_inside(data, p)
    exact = oracle.slip_outcome_probabilities(policy, data, horizon_factor, p)
    row = {"slip": float(p), "robust_start_fraction": float(inside.mean()),
           **evaluate_policy(policy, data, horizon_factor, p, samples, rng)}
    for i, name in enumerate(("success", "violation", "timeout")):
        row[f"exact_{name}_rate"] = float(exact[:, i].mean())
        row[f"robust_exact_{name}_rate"] = float(exact[inside, i].mean())
    return row


def test_oracle_report(split):
    p = 0.3
    row = oracle_report(split, p, 2.0, 64, np.random.default_rng(1))
    inside = oracle.start_inside(split, p)
    assert row["slip"] == p and row["slip_samples"] == 64
    assert row["robust_start_fraction"] == pytest.approx(inside.mean())
    assert row["robust_exact_violation_rate"] == 0.0
    total = row["exact_success_rate"] + row["exact_violation_rate"] + row["exact_timeout_rate"]
    assert total == pytest.approx(1.0)
    for name in ("success", "violation"):  # Monte Carlo within a few standard errors of exact
        assert abs(row[f"{name}_rate"] - row[f"exact_{name}_rate"]) <= 4 * row[f"{name}_se"] + 1e-3
    # the oracle violates less under slip than the Dijkstra expert does
    expert = oracle.slip_outcome_probabilities(expert_table(split), split, 2.0, p)
    assert row["exact_violation_rate"] < expert[:, 1].mean()


def test_check_p():
    for bad in (-0.1, 1.1, True, "0.2", float("nan")):
        with pytest.raises(ValueError, match="slip p="):
            slip_experts.slip_outcomes(World(), bad)
    assert slip_experts.slip_outcomes(World(), 0).shape == (8, 1)
    assert slip_experts.slip_outcomes(World(), 0.5).shape == (8, 3)
    np.testing.assert_array_equal(slip_experts.slip_outcomes(World(), 1), World().slip_neighbours)
