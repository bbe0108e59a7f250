"""Slipping dynamics at evaluation (``eval.slip``): the 45-degree slip table, Monte Carlo
rollouts against exact probabilities enumerated slip by slip in plain Python, slip 0 against a
frozen copy of the evaluation code from before slip, seeding, and the config checks."""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch

from hjvin.core.errors import ConfigError
from hjvin.data.splits import DataParams, GridData, generate_split
from hjvin.metrics.oracle import slip_outcome_probabilities
from hjvin.metrics.protocol import (
    check_slip,
    check_slips,
    evaluate_planners,
    evaluate_policy,
    expert_table,
    rollout_metrics,
    slip_rng,
)
from hjvin.metrics.rollout import SUCCESS, TIMEOUT, VIOLATION, Rollouts, horizon_of, rollout, rollout_split
from hjvin.metrics.schema import EXTRAS, json_row
from hjvin.worlds.gridworld import DELTAS, World, network_input

N, S, E, W, NE, NW, SE, SW = range(8)
NAMES = "N S E W NE NW SE SW".split()
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
# by hand: the moves 45 degrees counter-clockwise and clockwise of each (row 0 at the top)
SLIP_TABLE = {"N": ("NW", "NE"), "S": ("SE", "SW"), "E": ("NE", "SE"), "W": ("SW", "NW"),
              "NE": ("N", "E"), "NW": ("W", "N"), "SE": ("E", "S"), "SW": ("S", "W")}
CONF = Path(__file__).resolve().parents[2] / "conf"


# ---------------------------------------------------------------- the slip table


def test_slip_table_by_hand():
    got = World().slip_neighbours
    assert got.shape == (8, 2) and got.dtype.kind == "i"
    assert {NAMES[a]: (NAMES[ccw], NAMES[cw]) for a, (ccw, cw) in enumerate(got)} == SLIP_TABLE
    np.testing.assert_array_equal(World(corner_cutting=False).slip_neighbours, got)


def test_slip_neighbours_are_45_degrees_away():
    for a, pair in enumerate(World().slip_neighbours):
        u = np.array(DELTAS[a], float)
        for b in pair:
            v = np.array(DELTAS[b], float)
            cos = u @ v / (np.linalg.norm(u) * np.linalg.norm(v))
            assert cos == pytest.approx(math.cos(math.pi / 4))
        # counter-clockwise first, as drawn (x = col, y = -row): the cross product is positive
        (r0, c0), (r1, c1) = DELTAS[a], DELTAS[pair[0]]
        assert c0 * (-r1) - (-r0) * c1 > 0


def test_world_stays_frozen_and_equal():
    assert [f.name for f in dataclasses.fields(World)] == ["corner_cutting", "moves"]
    assert World() == World(True) and World(False) != World(True)
    assert hash(World()) == hash(World(True))
    with pytest.raises(dataclasses.FrozenInstanceError):
        World().corner_cutting = False  # type: ignore[misc]


# ---------------------------------------------------------------- plain-Python exact probabilities


def legal(obs, r, c, dr, dc, corner_cutting):
    h, w = len(obs), len(obs[0])
    nr, nc = r + dr, c + dc
    if not (0 <= nr < h and 0 <= nc < w) or obs[nr][nc]:
        return False
    return corner_cutting or not (dr and dc) or not (obs[nr][c] or obs[r][nc])


def exact(obs, goal, policy, start, horizon, p, corner_cutting=True):
    """(P success, P violation) of one rollout, enumerating every slip outcome step by step."""
    obs = [list(map(bool, row)) for row in obs]

    @cache
    def go(r, c, left):
        if (r, c) == goal:
            return 1.0, 0.0
        if left == 0:
            return 0.0, 0.0
        a = NAMES[int(policy[r][c])]
        ccw, cw = SLIP_TABLE[a]
        succ = viol = 0.0
        for name, prob in ((a, 1 - p), (ccw, p / 2), (cw, p / 2)):
            if prob == 0:
                continue
            dr, dc = MOVES[NAMES.index(name)]
            if not legal(obs, r, c, dr, dc, corner_cutting):
                viol += prob
            else:
                s, v = go(r + dr, c + dc, left - 1)
                succ, viol = succ + prob * s, viol + prob * v
        return succ, viol

    return go(*start, horizon)


def ringed(h=7, w=7):
    obs = np.zeros((h, w), dtype=bool)
    obs[[0, -1], :] = True
    obs[:, [0, -1]] = True
    return obs


def tiny_split(obstacles, goals, starts, steps, corner_cutting=True) -> GridData:
    """A GridData of hand-made maps: trajectories (map, start, expert steps), one dummy pair."""
    return GridData(
        obstacles=np.asarray(obstacles, bool), goals=np.asarray(goals, np.int16),
        traj_map=np.array([m for m, _ in starts], np.int32),
        traj_start=np.array([s for _, s in starts], np.int16),
        traj_steps=np.asarray(steps, np.int16), traj_cost=np.asarray(steps, np.float32),
        pair_map=np.zeros(1, np.int32), pair_pos=np.array([starts[0][1]], np.int16),
        pair_action=np.zeros(1, np.int8), pair_opt=np.ones(1, np.uint8),
        pair_traj=np.zeros(1, np.int32), world=World(corner_cutting),
    )


def hand_world():
    """Two 7x7 maps with a fixed policy each, and starts on them."""
    a = ringed()
    a[2, 3] = a[4, 2] = True
    pol_a = np.full((7, 7), E)
    pol_a[:, 5] = N  # east, then north to the goal in the top-right corner
    pol_a[1, 5] = N
    b = ringed()
    b[3, 3] = True
    pol_b = np.full((7, 7), SE)  # the diagonal toward the goal, past the obstacle
    pol_b[5, :] = E
    pol_b[:, 5] = S
    goals = [(1, 5), (5, 5)]
    starts = [(0, (5, 1)), (0, (3, 1)), (0, (1, 1)), (0, (1, 5)), (1, (1, 1)), (1, (2, 4)),
              (1, (5, 2))]
    steps = [5, 4, 3, 0, 4, 3, 3]
    return np.stack([a, b]), goals, np.stack([pol_a, pol_b]), starts, steps


@pytest.mark.parametrize("corner_cutting", [True, False])
@pytest.mark.parametrize("p", [0.2, 0.5, 1.0])
def test_monte_carlo_matches_exact_enumeration(p, corner_cutting):
    obstacles, goals, policy, starts, steps = hand_world()
    data = tiny_split(obstacles, goals, starts, steps, corner_cutting)
    factor, samples = 2.0, 20000
    horizon = horizon_of(data, factor)
    want = np.array([exact(obstacles[m].tolist(), goals[m], policy[m].tolist(), tuple(s),
                           int(horizon[t]), p, corner_cutting) for t, (m, s) in enumerate(starts)])
    if p < 1:  # not all certain (at p = 1 on these maps most are)
        assert ((0 < want[:, :2]) & (want[:, :2] < 1)).all(1).sum() >= 3
    # the oracle module's vectorised exact recursion agrees with the enumeration
    got_exact = slip_outcome_probabilities(policy, data, factor, p)
    np.testing.assert_allclose(got_exact[:, :2], want, atol=1e-12)
    ro = rollout_split(policy, data, factor, slip=p, samples=samples, rng=np.random.default_rng(7))
    assert ro.samples == samples and len(ro.outcome) == len(starts) * samples
    per_start = ro.outcome.reshape(len(starts), samples)
    for col, outcome in ((0, SUCCESS), (1, VIOLATION)):
        est = (per_start == outcome).mean(1)
        se = np.sqrt(want[:, col] * (1 - want[:, col]) / samples)
        assert np.all(np.abs(est - want[:, col]) <= 4 * se + 1e-12), (outcome, est, want[:, col])
    # the metrics: means over starts and samples, within a few standard errors of the exact mean
    m = evaluate_policy(policy, data, factor, p, samples, np.random.default_rng(8))
    assert m["success_rate"] == pytest.approx(want[:, 0].mean(), abs=4 * m["success_se"] + 2e-3)
    assert m["violation_rate"] == pytest.approx(want[:, 1].mean(), abs=4 * m["violation_se"] + 2e-3)
    assert m["success_rate"] + m["violation_rate"] + m["timeout_rate"] == pytest.approx(1.0)
    assert m["slip"] == p and m["slip_samples"] == samples and m["n_trajectories"] == len(starts)


def test_slipped_move_is_judged_like_a_chosen_one():
    # N along a wall-side column: the slip to NW enters the wall, the slip to NE is free
    obs = ringed()
    pol = np.full((7, 7), N)
    data = tiny_split(obs[None], [(1, 1)], [(0, (5, 1))], [4])
    u = [0.01]  # below p / 2: the counter-clockwise neighbour, NW, into the wall

    class Fixed:
        def random(self, n):
            return np.full(n, u[0])

    ro = rollout(data.obstacles, data.goals, pol[None], data.traj_map, data.traj_start,
                 np.array([8]), data.world, True, 0.5, Fixed())
    assert ro.outcome[0] == VIOLATION and ro.steps[0] == 0
    u[0] = 0.3  # between p / 2 and p: NE, legal; then NE again from (4, 2)...
    ro = rollout(data.obstacles, data.goals, pol[None], data.traj_map, data.traj_start,
                 np.array([3]), data.world, True, 0.5, Fixed())
    assert [tuple(x) for x in ro.paths[0].tolist()] == [(5, 1), (4, 2), (3, 3), (2, 4)]
    assert ro.outcome[0] == TIMEOUT and ro.cost[0] == pytest.approx(3 * math.sqrt(2))
    u[0] = 0.6  # above p: the chosen move
    ro = rollout(data.obstacles, data.goals, pol[None], data.traj_map, data.traj_start,
                 np.array([8]), data.world, False, 0.5, Fixed())
    assert ro.outcome[0] == SUCCESS and ro.steps[0] == 4


def test_standard_error_over_starts():
    # 3 starts x 4 samples: per-start success means 1, 0.5, 0
    outcome = np.array([SUCCESS] * 4 + [SUCCESS, VIOLATION, SUCCESS, TIMEOUT] + [VIOLATION] * 4)
    ro = Rollouts(outcome, np.ones(12, np.int64), np.ones(12), samples=4)
    m = rollout_metrics(ro, np.ones(3))
    assert m["success_rate"] == pytest.approx(6 / 12) and m["n_trajectories"] == 3
    assert m["success_se"] == pytest.approx(np.std([1, 0.5, 0], ddof=1) / math.sqrt(3))
    assert m["violation_se"] == pytest.approx(np.std([0, 0.25, 1], ddof=1) / math.sqrt(3))
    assert m["timeout_se"] == pytest.approx(np.std([0, 0.25, 0], ddof=1) / math.sqrt(3))
    one = rollout_metrics(Rollouts(outcome[:4], np.ones(4, np.int64), np.ones(4), samples=4),
                          np.ones(1))
    assert math.isnan(one["success_se"])  # one start: no spread to estimate


# ---------------------------------------------------------------- slip 0 is today's evaluation


def legacy_rollout(obstacles, goals, policy, traj_map, traj_start, horizon, world):
    """hjvin.metrics.rollout.rollout as it was before slip (frozen copy, keep_paths dropped)."""
    t = len(traj_map)
    pos = traj_start.astype(np.int64).copy()
    outcome = np.full(t, TIMEOUT)
    steps = np.zeros(t, dtype=np.int64)
    cost = np.zeros(t)
    at_goal = (pos == goals[traj_map]).all(1)
    outcome[at_goal] = SUCCESS
    alive = ~at_goal & (horizon > 0)
    while alive.any():
        i = np.flatnonzero(alive)
        a = policy[traj_map[i], pos[i, 0], pos[i, 1]]
        new, violated = world.step(obstacles, traj_map[i], pos[i], a)
        outcome[i[violated]] = VIOLATION
        moved = i[~violated]
        pos[moved] = new[~violated]
        steps[moved] += 1
        cost[moved] += world.costs[a[~violated]]
        done = (pos[moved] == goals[traj_map[moved]]).all(1)
        outcome[moved[done]] = SUCCESS
        alive[i[violated]] = False
        alive[moved[done]] = False
        alive &= steps < horizon
    return outcome, steps, cost


def legacy_evaluate_policy(policy, data, horizon_factor):
    """hjvin.metrics.protocol.evaluate_policy as it was before slip (frozen copy)."""
    r, c = data.pair_pos[:, 0], data.pair_pos[:, 1]
    chosen = policy[data.pair_map, r, c]
    outcome, _, cost_made = legacy_rollout(data.obstacles, data.goals, policy, data.traj_map,
                                           data.traj_start, horizon_of(data, horizon_factor),
                                           data.world)
    ok = outcome == SUCCESS
    n = len(ok)
    ratio = cost_made[ok] / np.maximum(data.traj_cost[ok], 1e-9)
    return {
        "accuracy": float((chosen == data.pair_action).mean()),
        "optimal_accuracy": float(data.optimal_mask[np.arange(len(chosen)), chosen].mean()),
        "success_rate": float(ok.mean()) if n else 0.0,
        "violation_rate": float((outcome == VIOLATION).mean()) if n else 0.0,
        "timeout_rate": float((outcome == TIMEOUT).mean()) if n else 0.0,
        "path_ratio": float(ratio.mean()) if ok.any() else float("nan"),
        "n_trajectories": int(n),
    }


@pytest.fixture(scope="module", params=[True, False], ids=["cut", "nocut"])
def small_split(request):
    params = DataParams(grid_size=8, n_test=40, max_obstacles=12, corner_cutting=request.param)
    return generate_split(params, "test")


def noisy_policy(data, seed, share=0.3):
    """The expert's table with a share of cells set to random actions: every outcome occurs."""
    rng = np.random.default_rng(seed)
    table = expert_table(data)
    flip = rng.random(table.shape) < share
    return np.where(flip, rng.integers(0, 8, table.shape), table)


def same(a, b):
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("samples", [1, 32])
def test_slip_zero_equals_todays_evaluation_bit_for_bit(small_split, samples):
    for policy in (expert_table(small_split), noisy_policy(small_split, 0),
                   noisy_policy(small_split, 1, 0.8)):
        want = legacy_evaluate_policy(policy, small_split, 2.0)
        got = evaluate_policy(policy, small_split, 2.0, 0.0, samples, np.random.default_rng(3))
        assert all(same(got[k], v) for k, v in want.items()), (got, want)
        assert set(got) - set(want) == set(EXTRAS) - {"robust_start_fraction"}  # oracle rows only
        assert got["slip"] == 0.0 and got["slip_samples"] == 1  # deterministic: one per start
        default = evaluate_policy(policy, small_split, 2.0)  # the keywords' defaults: no slip
        assert all(same(default[k], got[k]) for k in got)
    outcomes = legacy_rollout(small_split.obstacles, small_split.goals, policy,
                              small_split.traj_map, small_split.traj_start,
                              horizon_of(small_split, 2.0), small_split.world)
    ro = rollout_split(policy, small_split, 2.0, slip=0.0, samples=samples)
    for want_arr, got_arr in zip(outcomes, (ro.outcome, ro.steps, ro.cost), strict=True):
        np.testing.assert_array_equal(got_arr, want_arr)
    assert {SUCCESS, VIOLATION, TIMEOUT} <= set(outcomes[0].tolist())


class TableNet(torch.nn.Module):
    """A planner stub whose greedy policy is a fixed table, looked up by map image."""

    def __init__(self, data, table):
        super().__init__()
        self.p = torch.nn.Parameter(torch.zeros(()))
        self.tables = {im.tobytes(): t for im, t in
                       zip(network_input(data.obstacles, data.goals), table, strict=True)}

    def policy_logits(self, images):
        tables = np.stack([self.tables[im.numpy().tobytes()] for im in images])
        return torch.nn.functional.one_hot(torch.from_numpy(tables), 8).permute(0, 3, 1, 2).float()


def test_evaluate_planners_rows(small_split):
    table = noisy_policy(small_split, 2)
    nets = {"vin": TableNet(small_split, table)}
    splits = {"test": small_split}
    plain = evaluate_planners(nets, splits, 2.0)
    for row, policy in zip(plain, (expert_table(small_split), table), strict=True):
        want = legacy_evaluate_policy(policy, small_split, 2.0)
        assert all(same(row[k], v) for k, v in want.items())
        assert row["slip"] == 0.0 and row["slip_samples"] == 1
    a = evaluate_planners(nets, splits, 2.0, slip=0.2, slip_samples=8, seed=5)
    b = evaluate_planners(nets, splits, 2.0, slip=0.2, slip_samples=8, seed=5)
    c = evaluate_planners(nets, splits, 2.0, slip=0.2, slip_samples=8, seed=6)
    assert [json_row(r) for r in a] == [json_row(r) for r in b]  # reproducible from the seed
    assert [r["success_rate"] for r in a] != [r["success_rate"] for r in c]
    assert [r["model"] for r in plain] == ["expert", "vin"]
    # under slip, the oracle and the limit too
    assert [r["model"] for r in a] == ["expert", "oracle", "max_reach", "vin"]
    for row, zero in zip([a[0], a[3]], plain, strict=True):
        assert row["slip"] == 0.2 and row["slip_samples"] == 8
        assert row["accuracy"] == zero["accuracy"]  # the greedy actions do not slip
        assert row["optimal_accuracy"] == zero["optimal_accuracy"]
        assert row["n_trajectories"] == zero["n_trajectories"]
    assert a[0]["violation_rate"] > 0  # even the expert hits obstacles when it slips
    assert 0 < a[1]["robust_start_fraction"] < 1 and "robust_start_fraction" not in a[3]
    out = json_row(a[1])
    assert list(out)[-len(EXTRAS):] == list(EXTRAS) and out["slip_samples"] == 8


def test_reproducible_from_the_seed_and_split(small_split):
    policy = noisy_policy(small_split, 4)
    first = evaluate_policy(policy, small_split, 2.0, 0.3, 16, slip_rng(0, "test"))
    again = evaluate_policy(policy, small_split, 2.0, 0.3, 16, slip_rng(0, "test"))
    assert first == again
    other = evaluate_policy(policy, small_split, 2.0, 0.3, 16, slip_rng(0, "detour"))
    assert other["success_rate"] != first["success_rate"]
    # common random numbers: each rollout's t-th draw is the same whatever the other rollouts
    # do, so two policies that differ on map 0 only agree on every rollout of the other maps
    changed = policy.copy()
    changed[0] = (changed[0] + 1) % 8
    one = rollout_split(policy, small_split, 2.0, slip=0.3, samples=4, rng=slip_rng(0, "test"))
    two = rollout_split(changed, small_split, 2.0, slip=0.3, samples=4, rng=slip_rng(0, "test"))
    elsewhere = np.repeat(small_split.traj_map != 0, 4)
    np.testing.assert_array_equal(one.outcome[elsewhere], two.outcome[elsewhere])
    np.testing.assert_array_equal(one.cost[elsewhere], two.cost[elsewhere])
    assert not np.array_equal(one.outcome[~elsewhere], two.outcome[~elsewhere])


def test_rollout_needs_an_rng_to_slip(small_split):
    with pytest.raises(ValueError, match="rng"):
        rollout_split(expert_table(small_split), small_split, 2.0, slip=0.1, samples=2)


# ---------------------------------------------------------------- config


@pytest.mark.parametrize("cfg,message", [
    ({"slip": -0.1}, "eval.slip=-0.1: must be a number in [0, 1]"),
    ({"slip": 1.5}, "eval.slip=1.5: must be a number in [0, 1]"),
    ({"slip": "0.1"}, "eval.slip='0.1'"),
    ({"slip": True}, "eval.slip=True"),
    ({"slip": float("nan")}, "eval.slip=nan"),
    ({"slip": 0.1, "slip_samples": 0}, "eval.slip_samples=0: must be an integer >= 1"),
    ({"slip": 0.1, "slip_samples": 2.0}, "eval.slip_samples=2.0"),
    ({"slip": 0.1, "slip_samples": False}, "eval.slip_samples=False"),
])
def test_check_slip_rejects(cfg, message):
    with pytest.raises(ConfigError) as err:
        check_slip(cfg)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_check_slip_accepts():
    assert check_slip({"slip": 0, "slip_samples": 1}, 3) == {"slip": 0.0, "slip_samples": 1,
                                                             "seed": 3}
    assert check_slip({"slip": 1}) == {"slip": 1.0, "slip_samples": 32, "seed": 0}
    assert check_slip({}) == {"slip": 0.0, "slip_samples": 32, "seed": 0}


@pytest.mark.parametrize("cfg,message", [
    ({"slips": 0.1}, "eval.slips=0.1: must be a list"),
    ({"slips": "0.1"}, "eval.slips='0.1': must be a list"),
    ({"slips": [0.1, 1.5]}, "eval.slips=[0.1, 1.5]: 1.5 is not a number in [0, 1]"),
    ({"slips": [True]}, "eval.slips=[True]: True is not"),
])
def test_check_slips_rejects(cfg, message):
    with pytest.raises(ConfigError) as err:
        check_slips(cfg)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_check_slips_leaves_out_the_runs_own_slip_and_repeats():
    assert check_slips({}) == () and check_slips({"slips": None}) == ()
    assert check_slips({"slip": 0.1, "slips": [0, 0.1, 0.2, 0.2, 1]}) == (0.0, 0.2, 1.0)


def test_config_defaults_and_validate():
    from hydra import compose, initialize_config_dir

    import hjvin.config  # noqa: F401  (resolvers)
    from hjvin.train import validate

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config")
        bad = compose("config", overrides=["eval.slip=1.5"])
        few = compose("config", overrides=["eval.slip=0.1", "eval.slip_samples=0"])
    assert cfg.eval.slip == 0.0 and cfg.eval.slip_samples == 32 and list(cfg.eval.slips) == []
    assert check_slip(cfg.eval, cfg.seed) == {"slip": 0.0, "slip_samples": 32, "seed": 0}
    with pytest.raises(ConfigError, match=r"^eval\.slip=1\.5: "):
        validate(bad)
    with pytest.raises(ConfigError, match=r"^eval\.slip_samples=0: "):
        validate(few)
