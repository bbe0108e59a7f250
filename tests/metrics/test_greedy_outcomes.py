"""The every-cell outcomes from the walk graph (``greedy_outcomes``) against rolling every start
out step by step (``rollout_split``), outcome by outcome, on obstacle maps with and without
corner cutting and on mazes, for trained-like and random policies and horizons that cut."""

from __future__ import annotations

import numpy as np
import pytest

from hjvin.data.splits import DataParams, generate_split
from hjvin.metrics.protocol import evaluate_policy, every_cell, every_cell_metrics
from hjvin.metrics.rollout import (
    SUCCESS,
    TIMEOUT,
    VIOLATION,
    _path_ends,
    greedy_outcomes,
    rollout_split,
)
from hjvin.worlds.experts import expert_policy, goal_distances, optimal_actions


def split(world: str, corner_cutting: bool, size: int = 12, n: int = 6):
    params = DataParams(seed=3, grid_size=size, n_test=n, world_kind=world,
                        corner_cutting=corner_cutting,
                        max_obstacles=20 if world == "obstacles" else 50)
    return every_cell(generate_split(params, "test"))


def policies(cells, rng):
    """The expert's policy, the expert's with a fifth of its cells randomised (walks that
    loop, violate or come late), and a uniformly random one."""
    dist, allowed = goal_distances(cells.obstacles, cells.goals.astype(np.int64), cells.world)
    expert = np.maximum(expert_policy(optimal_actions(dist, allowed)), 0)
    noisy = np.where(rng.random(expert.shape) < 0.2, rng.integers(0, 8, expert.shape), expert)
    return {"expert": expert, "noisy": noisy, "random": rng.integers(0, 8, expert.shape)}


@pytest.mark.parametrize("world,corner_cutting", [("obstacles", True), ("obstacles", False),
                                                  ("maze", False)])
@pytest.mark.parametrize("factor", [0.5, 1.0, 2.0, 3.0])
def test_outcomes_equal_the_step_by_step_rollouts(world, corner_cutting, factor):
    cells = split(world, corner_cutting)
    assert cells.n_maps and len(cells.traj_map) > 100
    for name, policy in policies(cells, np.random.default_rng(int(factor * 10))).items():
        want = rollout_split(policy, cells, factor).outcome
        got = greedy_outcomes(policy, cells, factor)
        np.testing.assert_array_equal(got, want, err_msg=name)
        if name == "noisy":  # the case mixes every outcome
            assert {SUCCESS, VIOLATION, TIMEOUT} <= set(want.tolist())


def test_every_cell_metrics_equal_the_rollouts_metrics():
    cells = split("obstacles", True)
    policy = policies(cells, np.random.default_rng(0))["noisy"]
    row = evaluate_policy(policy, cells, 2.0)
    metrics = every_cell_metrics(policy, cells, 2.0)
    assert {k: metrics[k] for k in ("optimal_all", "success_all")} == {
        "optimal_all": row["optimal_accuracy"], "success_all": row["success_rate"]}
    # and the GPPN authors' own pair, tested in tests/worlds/test_decimated_mazes.py
    assert set(metrics) == {"optimal_all", "success_all", "gppn_optimal", "gppn_success"}


def test_path_ends_by_hand():
    """0 -> 1 -> 2 (goal); 3 -> 4 -> 3 (a cycle); 5 -> 3 (into it); 6 violates; 7 -> 6."""
    nxt = np.array([1, 2, 2, 4, 3, 3, -1, 6])
    goal = np.zeros(8, bool)
    goal[2] = True
    end, length = _path_ends(nxt, goal)
    assert end.tolist() == [1, 1, 1, 3, 3, 3, 2, 2]
    assert length[[0, 1, 2, 6, 7]].tolist() == [2, 1, 0, 0, 1]
