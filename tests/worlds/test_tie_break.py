"""``data.tie_break``: the random-tie expert against an independent heapq Dijkstra, its paths,
its reproducibility, its VIN-format export; and ``first`` left exactly as it was."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from reference import optimal_sets

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin.config import ConfigError, data_params
from hjvin.data.splits import DataParams, generate_split
from hjvin.data.vin_format import export_vin
from hjvin.worlds.experts import random_tie_policy

CONF = Path(__file__).resolve().parents[2] / "conf"
# the action order N S E W NE NW SE SW, written out again rather than imported
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
SMALL = dict(n_train=200, n_val=20, n_test=40, n_detour=20)  # 16x16, 50 obstacles
# cache keys of the default splits, as the code before data.tie_break computed them
KEYS_BEFORE = {"train": "ced6423f6ed7ba0e", "val": "507620afcdec3338",
               "test": "5e1084264a4c9302", "detour": "3f14bfe4c9fed1cd"}


# ---------------------------------------------------------------- the independent reference


def reference_sets(data, corner_cutting=True):
    return [optimal_sets(data.obstacles[m], tuple(int(x) for x in data.goals[m]), corner_cutting)
            for m in range(data.n_maps)]


def assert_same(a, b):
    arrays_a, arrays_b = a.arrays(), b.arrays()
    assert arrays_a.keys() == arrays_b.keys()
    for name in arrays_a:
        assert arrays_a[name].dtype == arrays_b[name].dtype, name
        assert arrays_a[name].tobytes() == arrays_b[name].tobytes(), name


@pytest.fixture(scope="module")
def random_train():
    return generate_split(DataParams(**SMALL, tie_break="random"), "train")


@pytest.fixture(scope="module")
def first_train():
    return generate_split(DataParams(**SMALL), "train")


# ---------------------------------------------------------------- random ties


def test_every_random_label_is_optimal_and_many_are_not_the_first(random_train):
    data, sets = random_train, reference_sets(random_train)
    ties = not_first = 0
    for m, (r, c), a, bits in zip(data.pair_map, data.pair_pos, data.pair_action, data.pair_opt,
                                  strict=True):
        ref = sets[m][(int(r), int(c))]
        assert int(a) in ref
        assert {b for b in range(8) if bits >> b & 1} == ref  # the stored optimal set too
        if len(ref) > 1:
            ties += 1
            not_first += int(a) != min(ref)
    assert ties > 0.1 * len(data.pair_map)  # 16x16 maps: about a fifth of the states tie
    assert not_first > 0.3 * ties  # a uniform draw among two picks the second half the time


def test_random_paths_follow_their_labels(random_train):
    data = random_train
    for t in range(len(data.traj_map)):
        rows = np.flatnonzero(data.pair_traj == t)
        assert len(rows) == data.traj_steps[t] > 0
        assert np.all(np.diff(rows) == 1)  # grouped by trajectory, in path order
        cell = tuple(int(x) for x in data.traj_start[t])
        for j in rows:
            assert tuple(int(x) for x in data.pair_pos[j]) == cell
            dr, dc = MOVES[int(data.pair_action[j])]
            cell = (cell[0] + dr, cell[1] + dc)  # the next labelled state is where it leads
        assert cell == tuple(int(x) for x in data.goals[data.traj_map[t]])


def test_random_ties_change_only_the_labels(random_train, first_train):
    """Same maps, starts and path lengths and costs as ``first`` (optimal paths tie in their
    numbers of straight and diagonal moves); only the choices among tied moves differ."""
    for name in ("obstacles", "goals", "traj_map", "traj_start", "traj_steps", "traj_cost"):
        np.testing.assert_array_equal(getattr(random_train, name), getattr(first_train, name))
    assert not np.array_equal(random_train.pair_action, first_train.pair_action)


def test_random_ties_are_reproducible_from_the_seed(random_train):
    assert_same(random_train, generate_split(DataParams(**SMALL, tie_break="random"), "train"))
    other = generate_split(DataParams(**SMALL, seed=1, tie_break="random"), "train")
    assert other.pair_action.tobytes() != random_train.pair_action.tobytes()


def test_random_detour_split(first_train):
    params = DataParams(**SMALL, tie_break="random")
    exclude = set(first_train.map_hashes())
    data = generate_split(params, "detour", exclude)
    first = generate_split(DataParams(**SMALL), "detour", exclude)
    np.testing.assert_array_equal(data.obstacles, first.obstacles)  # the same maps chosen
    np.testing.assert_array_equal(data.traj_start, first.traj_start)
    sets = reference_sets(data)
    for t in range(len(data.traj_map)):
        m = data.traj_map[t]
        start, goal = data.traj_start[t].astype(int), data.goals[m].astype(int)
        d = np.abs(start - goal).max()
        rows = np.flatnonzero(data.pair_traj == t)
        assert len(rows) == data.traj_steps[t]
        assert len(rows) >= params.detour_min_ratio * d and len(rows) >= d + params.detour_min_extra_steps
        for j in rows:
            assert int(data.pair_action[j]) in sets[m][tuple(int(x) for x in data.pair_pos[j])]


def test_random_tie_policy_is_uniform_among_the_optimal_moves():
    opt = np.zeros((4000, 8, 1, 3), dtype=bool)
    opt[:, [0, 5], 0, 0] = True  # N or NW
    opt[:, [1, 2, 7], 0, 1] = True  # S, E or SW
    policy = random_tie_policy(opt, np.random.default_rng(0))
    assert np.all(policy[:, 0, 2] == -1)  # no optimal move: no action
    for col, moves in ((0, [0, 5]), (1, [1, 2, 7])):
        counts = np.bincount(policy[:, 0, col], minlength=8)
        assert counts[moves].sum() == 4000
        share = counts[moves] / 4000
        assert np.all(np.abs(share - 1 / len(moves)) < 0.04), share


def test_vin_export_of_random_ties_is_optimal(tmp_path, random_train):
    test = generate_split(DataParams(**SMALL, tie_break="random"), "test",
                          set(random_train.map_hashes()))
    path = tmp_path / "vin.npz"
    export_vin(path, random_train, test)
    with np.load(path) as f:
        parts = [[f[f"arr_{i}"] for i in range(at, at + 4)] for at in (0, 4)]
    for x, s1, s2, labels in parts:
        cache = {}
        for j in range(len(x)):
            obstacles = x[j, 0] == 1
            goal = tuple(int(v) for v in np.argwhere(x[j, 1] > 0)[0])
            key = (obstacles.tobytes(), goal)
            if key not in cache:
                cache[key] = optimal_sets(obstacles, goal, True)
            assert int(labels[j, 0]) in cache[key][(int(s1[j, 0]), int(s2[j, 0]))], j


def test_random_ties_without_corner_cutting():
    params = DataParams(grid_size=8, n_train=60, max_obstacles=12, paths_per_domain=3,
                        corner_cutting=False, tie_break="random")
    data = generate_split(params, "train")
    sets = reference_sets(data, corner_cutting=False)
    for m, (r, c), a in zip(data.pair_map, data.pair_pos, data.pair_action, strict=True):
        assert int(a) in sets[m][(int(r), int(c))]


# ---------------------------------------------------------------- first: as before


def test_first_keeps_the_cache_keys_and_the_data(first_train):
    for split, key in KEYS_BEFORE.items():
        assert DataParams().cache_key(split) == DataParams(tie_break="first").cache_key(split) == key
        assert DataParams(tie_break="random").cache_key(split) != key
    assert_same(first_train, generate_split(DataParams(**SMALL, tie_break="first"), "train"))
    opt = first_train.optimal_mask  # first: the lowest optimal action index, everywhere
    np.testing.assert_array_equal(first_train.pair_action, opt.argmax(1))


# ---------------------------------------------------------------- config


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_config_key():
    assert data_params(make_cfg()).tie_break == "first"
    assert data_params(make_cfg("data.tie_break=random")).tie_break == "random"
    for bad in ("last", "Random", "1"):
        with pytest.raises(ConfigError) as err:
            data_params(make_cfg(f"data.tie_break={bad}"))
        message = str(err.value)
        assert "data.tie_break" in message and "first, random" in message and "\n" not in message
    with pytest.raises(ConfigError, match="data.tie_break"):
        DataParams(tie_break="last")
