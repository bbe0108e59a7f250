"""Splits, the detour criterion, the cache and the DataModule, on small 8x8 configs composed
from the real conf tree."""

from __future__ import annotations

import logging
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin.config import ConfigError, data_params
from hjvin.data import cache
from hjvin.data.splits import SPLITS, DataParams, generate_split
from hjvin.imitation.batches import GridDataModule
from hjvin.worlds.gridworld import World

CONF = Path(__file__).resolve().parents[2] / "conf"
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
SMALL = [
    "data.grid_size=8",
    "data.n_train=30",
    "data.n_val=8",
    "data.n_test=8",
    "data.n_detour=6",
    "data.paths_per_domain=3",
    "data.max_obstacles=10",
    "data.detour.min_extra_steps=4",
]


def make_cfg(tmp_path, *overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*SMALL, f"data.dir={tmp_path / 'data'}", *overrides])


def map_keys(data):
    """The test's own map identity: raw obstacle bytes plus the goal."""
    return [o.tobytes() + g.astype(np.int64).tobytes() for o, g in zip(data.obstacles, data.goals,
                                                                        strict=True)]


def assert_same(a, b):
    arrays_a, arrays_b = a.arrays(), b.arrays()
    assert arrays_a.keys() == arrays_b.keys()
    for name in arrays_a:
        assert arrays_a[name].dtype == arrays_b[name].dtype, name
        assert arrays_a[name].shape == arrays_b[name].shape, name
        assert arrays_a[name].tobytes() == arrays_b[name].tobytes(), name


@pytest.fixture
def params(tmp_path):
    return data_params(make_cfg(tmp_path))


# ---------------------------------------------------------------- determinism and disjointness


def test_same_seed_same_bytes_other_seed_differs(params):
    train = generate_split(params, "train")
    assert_same(train, generate_split(params, "train"))
    exclude = set(train.map_hashes())
    detour = generate_split(params, "detour", exclude)
    assert_same(detour, generate_split(params, "detour", exclude))
    other = generate_split(DataParams(**{**params.__dict__, "seed": 1}), "train")
    assert not np.array_equal(other.obstacles, train.obstacles)


def test_splits_are_disjoint_by_map(params, tmp_path):
    data = cache.load_splits(params, SPLITS, tmp_path / "data")
    keys = {s: map_keys(d) for s, d in data.items()}
    for split, k in keys.items():
        assert len(k) == params.split_size(split)
        assert len(set(k)) == len(k), f"{split} repeats a map"
    for earlier in ("train", "val"):
        for later in SPLITS[SPLITS.index(earlier) + 1 :]:
            assert not set(keys[earlier]) & set(keys[later]), (earlier, later)


def test_every_detour_instance_meets_the_criterion(params, tmp_path):
    data = cache.load_splits(params, ("detour",), tmp_path / "data")["detour"]
    assert data.n_maps == params.n_detour
    assert set(data.traj_map.tolist()) == set(range(data.n_maps))  # every map has a detour
    for t in range(len(data.traj_map)):
        m = data.traj_map[t]
        start = tuple(int(x) for x in data.traj_start[t])
        goal = tuple(int(x) for x in data.goals[m])
        rows = np.flatnonzero(data.pair_traj == t)
        cell = start  # walk the stored path by hand, and with the safety-checked step
        for j in rows:
            assert tuple(int(x) for x in data.pair_pos[j]) == cell
            a = int(data.pair_action[j])
            _, violation = World(params.corner_cutting).step(
                data.obstacles[m][None], np.array([0]), np.array([cell]), np.array([a]))
            assert not violation[0]
            cell = (cell[0] + MOVES[a][0], cell[1] + MOVES[a][1])
        assert cell == goal
        length = len(rows)
        d = max(abs(start[0] - goal[0]), abs(start[1] - goal[1]))
        assert data.traj_steps[t] == length
        assert 1 <= d <= params.detour_max_start_distance
        assert length >= params.detour_min_ratio * d
        assert length >= d + params.detour_min_extra_steps


# ---------------------------------------------------------------- the cache


def fail(*args, **kwargs):
    raise AssertionError("generate_split called although the cache holds the split")


def test_second_load_reads_the_cache(params, tmp_path, monkeypatch):
    first = cache.load_splits(params, ("train", "test"), tmp_path / "data")
    files = sorted(p.name for p in (tmp_path / "data").iterdir())
    assert len(files) == 3 and not [f for f in files if f.endswith(".tmp")]  # train, val, test
    monkeypatch.setattr(cache, "generate_split", fail)
    second = cache.load_splits(params, ("train", "test"), tmp_path / "data")
    for split in first:
        assert_same(first[split], second[split])


def test_only_needed_splits_are_built(params, tmp_path):
    cache.load_splits(params, ("train",), tmp_path / "data")
    assert [p.name.split("-")[0] for p in (tmp_path / "data").iterdir()] == ["train"]


def truncate(path: Path) -> None:
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def flip_bit(path: Path) -> None:
    """Flip one bit inside the stored obstacle array's data (not in a zip header)."""
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("obstacles.npy")
    raw = bytearray(path.read_bytes())
    at = info.header_offset  # local file header: 30 bytes, then name and extra field
    name_len, extra_len = (int.from_bytes(raw[at + i : at + i + 2], "little") for i in (26, 28))
    member = at + 30 + name_len + extra_len
    assert raw[member : member + 8] == b"\x93NUMPY\x01\x00"
    npy_header = 10 + int.from_bytes(raw[member + 8 : member + 10], "little")
    raw[member + npy_header + 7] ^= 0x01
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("damage", [truncate, flip_bit])
def test_damaged_cache_is_regenerated(params, tmp_path, monkeypatch, caplog, damage):
    first = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    path = cache.cache_path(tmp_path / "data", params, "train")
    damage(path)
    with caplog.at_level(logging.WARNING, logger="hjvin.data.cache"):
        again = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    assert any(str(path) in r.getMessage() and r.levelno == logging.WARNING
               for r in caplog.records)
    assert_same(first, again)
    caplog.clear()
    monkeypatch.setattr(cache, "generate_split", fail)  # the rewritten file is intact
    assert_same(first, cache.load_splits(params, ("train",), tmp_path / "data")["train"])
    assert not caplog.records


def test_a_cache_file_copied_onto_another_splits_name_is_not_taken(params, tmp_path, caplog):
    # the checksum covers a file's own arrays only: the stored key says which split it is
    splits = cache.load_splits(params, ("train", "test"), tmp_path / "data")
    train = cache.cache_path(tmp_path / "data", params, "train")
    test = cache.cache_path(tmp_path / "data", params, "test")
    train.write_bytes(test.read_bytes())  # the test maps under the training split's name
    with caplog.at_level(logging.WARNING, logger="hjvin.data.cache"):
        again = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    assert any("is not this split" in r.getMessage() for r in caplog.records)
    assert_same(splits["train"], again)


def test_a_keyless_cache_file_is_checked_by_its_shapes(params, tmp_path, caplog):
    import dataclasses

    data = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    other = dataclasses.replace(params, grid_size=params.grid_size + 2)
    path = cache.cache_path(tmp_path / "data", other, "train")
    cache.save_npz_atomic(path, data.arrays())  # as files were written before the key: none
    with caplog.at_level(logging.WARNING, logger="hjvin.data.cache"):
        assert cache.load_cached(other, "train", tmp_path / "data") is None
    assert any(f"not {other.grid_size}x{other.grid_size}" in r.getMessage() for r in caplog.records)
    assert cache.load_cached(params, "train", tmp_path / "data") is not None


def test_a_cache_file_with_a_valid_checksum_but_half_its_maps_is_drawn_again(params, tmp_path,
                                                                             caplog):
    # its key and checksum are right (rewritten after the cut), its map count is not
    full = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    path = cache.cache_path(tmp_path / "data", params, "train")
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files if k != "checksum"}
    n = len(arrays["obstacles"]) // 2
    kept_paths, kept_pairs = arrays["traj_map"] < n, arrays["pair_map"] < n
    for k in ("obstacles", "goals"):
        arrays[k] = arrays[k][:n]
    for k in ("traj_map", "traj_start", "traj_steps", "traj_cost"):
        arrays[k] = arrays[k][kept_paths]
    for k in ("pair_map", "pair_pos", "pair_action", "pair_opt", "pair_traj"):
        arrays[k] = arrays[k][kept_pairs]
    cache.save_npz_atomic(path, arrays)
    with caplog.at_level(logging.WARNING, logger="hjvin.data.cache"):
        assert cache.load_cached(params, "train", tmp_path / "data") is None
    assert any(f"{n} maps, not {params.n_train}" in r.getMessage() for r in caplog.records)
    again = cache.load_splits(params, ("train",), tmp_path / "data")["train"]
    assert again.n_maps == full.n_maps == params.n_train


# ---------------------------------------------------------------- config errors


@pytest.mark.parametrize(
    "override, key",
    [
        ("data.grid_size=7", "data.grid_size"),
        ("data.grid_size=65", "data.grid_size"),
        ("data.grid_size=big", "data.grid_size"),
        ("data.n_train=0", "data.n_train"),
        ("data.n_val=-1", "data.n_val"),
        ("data.n_test=0", "data.n_test"),
        ("data.n_detour=0", "data.n_detour"),
        ("data.paths_per_domain=0", "data.paths_per_domain"),
        ("data.paths_per_domain=36", "data.paths_per_domain"),  # 8x8: 36 interior cells
        ("data.max_obstacle_size=0", "data.max_obstacle_size"),
        ("data.max_obstacles=-1", "data.max_obstacles"),
        ("data.corner_cutting=maybe", "data.corner_cutting"),
        ("data.detour.min_extra_steps=1000", "data.detour.min_extra_steps"),
        ("data.detour.min_ratio=40", "data.detour.min_ratio"),
        ("data.detour.max_start_distance=0", "data.detour.max_start_distance"),
        ("data.max_draws_factor=0", "data.max_draws_factor"),
    ],
)
def test_bad_values_name_their_key(tmp_path, override, key):
    with pytest.raises(ConfigError) as err:
        data_params(make_cfg(tmp_path, override))
    assert key in str(err.value) and "\n" not in str(err.value)


def test_unknown_split_name(params, tmp_path):
    with pytest.raises(ConfigError, match="bogus"):
        params.split_size("bogus")
    with pytest.raises(ConfigError, match="bogus"):
        cache.load_splits(params, ("test", "bogus"), tmp_path / "data")


@pytest.mark.parametrize(
    "overrides, split, key",
    [  # criteria a grid could meet in principle, but not within the allowed draws
        (["data.paths_per_domain=35", "data.max_obstacles=30"], "train", "data.paths_per_domain"),
        (["data.detour.min_extra_steps=30"], "detour", "data.detour"),
    ],
)
def test_unmeetable_criteria_stop_with_a_config_error(tmp_path, overrides, split, key):
    params = data_params(make_cfg(tmp_path, "data.max_draws_factor=2", *overrides))
    with pytest.raises(ConfigError) as err:
        generate_split(params, split)
    message = str(err.value)
    assert key in message and "data.max_draws_factor" in message and "\n" not in message


# ---------------------------------------------------------------- the DataModule


def epoch(loader):
    return list(loader)


def test_datamodule_batches(tmp_path):
    cfg = make_cfg(tmp_path, "data.batch_size=4")
    dm = GridDataModule(cfg)
    dm.setup("fit")
    data = dm.data["train"]
    seen = Counter()
    batches = epoch(dm.train_dataloader())
    assert len(batches) == -(-data.n_maps // 4)
    for b in batches:
        n_maps, n_states = len(b.maps), len(b.actions)
        assert b.images.shape == (n_maps, 2, 8, 8) and str(b.images.dtype) == "torch.float32"
        for name in ("map_index", "rows", "cols", "actions"):
            t = getattr(b, name)
            assert t.shape == (n_states,) and str(t.dtype) == "torch.int64", name
        assert b.optimal.shape == (n_states, 8) and str(b.optimal.dtype) == "torch.bool"
        assert b.maps.shape == (n_maps,) and str(b.maps.dtype) == "torch.int64"
        maps = b.maps.numpy()
        np.testing.assert_array_equal(b.images[:, 0].numpy(), data.obstacles[maps])
        for i, m in enumerate(maps):
            goal = np.zeros((8, 8), dtype=np.float32)
            goal[tuple(data.goals[m])] = 10
            np.testing.assert_array_equal(b.images[i, 1].numpy(), goal)
        state_map = maps[b.map_index.numpy()]  # each state's map, in split indices
        for m, r, c, a, opt in zip(state_map, b.rows.tolist(), b.cols.tolist(),
                                   b.actions.tolist(), b.optimal.numpy(), strict=True):
            assert not data.obstacles[m, r, c]
            seen[(int(m), r, c, a, opt.tobytes())] += 1
    stored = Counter(
        (int(m), int(p[0]), int(p[1]), int(a), o.tobytes())
        for m, p, a, o in zip(data.pair_map, data.pair_pos, data.pair_action, data.optimal_mask,
                              strict=True)
    )
    assert seen == stored  # every labelled pair exactly once per epoch, under its own map
    assert sum(seen.values()) == len(data.pair_map)


def map_order(loader):
    return [m for b in loader for m in b.maps.tolist()]


def test_datamodule_shuffling(tmp_path):
    cfg = make_cfg(tmp_path, "data.batch_size=4")
    loaders = [GridDataModule(cfg).train_dataloader() for _ in range(2)]

    def epoch(loader, e):  # what Lightning does before each epoch
        loader.sampler.set_epoch(e)
        return map_order(loader)

    first = [epoch(loaders[0], 0), epoch(loaders[0], 1)]
    second = [epoch(loaders[1], 0), epoch(loaders[1], 1)]
    assert first == second  # same seed: the same order, epoch by epoch
    assert first[0] != first[1]  # a new order each epoch
    assert epoch(loaders[1], 1) == first[1]  # a function of (seed, epoch): resumable anywhere
    # the order a seeded shuffling DataLoader gives under Lightning (base seed, then the
    # permutation, each epoch), computed here with torch directly
    g = torch.Generator().manual_seed(0)
    for e in range(3):
        torch.empty((), dtype=torch.int64).random_(generator=g)
        assert epoch(loaders[0], e) == torch.randperm(30, generator=g).tolist()
    assert sorted(first[0]) == list(range(30))
    other = map_order(GridDataModule(make_cfg(tmp_path, "data.batch_size=4", "seed=1"))
                      .train_dataloader())
    assert other != first[0]
    val = GridDataModule(cfg, splits=("train", "val")).val_dataloader()
    assert map_order(val) == list(range(8))  # evaluation order is fixed
