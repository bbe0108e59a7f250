"""Chunked generation: the same bytes as the generator before chunking (checksums of splits it
produced, recorded before the change), whatever the chunk sizes, in memory that does not grow
with the number of maps beyond the split itself."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hjvin.data import splits
from hjvin.data.cache import checksum
from hjvin.data.splits import DRAW_BATCH, DRAWS_PER_KEPT, SPLITS, DataParams, draw_batch, generate_split
from hjvin.worlds import experts
from hjvin.worlds.gridworld import World

PARAMS = {
    "default": DataParams(),
    "small8": DataParams(grid_size=8, n_train=30, n_val=8, n_test=8, n_detour=6, paths_per_domain=3,
                         max_obstacles=10, detour_min_extra_steps=4),
    "small8nocc": DataParams(grid_size=8, n_train=200, n_val=20, n_test=20, n_detour=20,
                             paths_per_domain=3, max_obstacles=10, detour_min_extra_steps=4,
                             corner_cutting=False),
    "g16s1": DataParams(seed=1, n_train=300, n_val=50, n_test=50, n_detour=50),
    "g16nocc": DataParams(seed=2, n_train=2000, n_val=50, n_test=50, n_detour=100,
                          corner_cutting=False),
    "g64": DataParams(grid_size=64, max_obstacles=800, n_train=60, n_val=10, n_test=10, n_detour=5),
}
# store.checksum of every split (train, val, test, detour in turn, each excluding the maps of
# train and val) as the generator before chunking wrote them
BEFORE = {
    "default/train": "0708a3bc6f4c6e4f13ab5430e1e76b5ec32477a5ca3ae55334c004ed32c48650",
    "default/val": "c9801c9a254d42f0d7a0366c22081c205b044078a2b665cc66ce3ae2996c83ac",
    "default/test": "7257910dfc5ec0de3ee0e1596ce26bf82a465a86f86fae2d71de9882d59fed61",
    "default/detour": "4795bec2e53a26ffb51f9c928285fb867a6029d3e52732fd37e66bc917f641d0",
    "small8/train": "d5c1a783b487a7ee67885a17825c3be76e3eab12de26d8329be76e3aba2a1b37",
    "small8/val": "39f1314361957ddbbf3c126cd5e1e5f2e7484973f05e7a83454a224d91b1936d",
    "small8/test": "035a41c780634b73024bd807dd31dd1fae630a692de2730a05ca9aaa1516d108",
    "small8/detour": "1c560f599ef55c94cd690276b21a354521e6ceab6566d02d986f90597160a389",
    "small8nocc/train": "4f90f2c909fb3b8f8168a9f9f62dbbc3574b85f4d18de5635db4604d22908fc0",
    "small8nocc/val": "ef4281f41639f06c4536ca263217725b6581ac4c1046696c5bb758b99381f606",
    "small8nocc/test": "a611de185343d12f35b3342857e3bc23e61526d87e5d024d1fb218f3a5c1fa43",
    "small8nocc/detour": "0df30a2a19565f5125855acd3c7074d1fd0f7e51ae48854e432733fe91d5840d",
    "g16s1/train": "3fa403ca35bead0482f559ddd7bac4a5708f2bd96973084e69f1839c8fe83802",
    "g16s1/val": "66cd1c5ef6d5b3176292402379340c6350c63a2cbb785bda89556250be924dc5",
    "g16s1/test": "c1baffc3f61fe5cc7220031c9a039c54fb1fcff94cae2c0359f08a71b9b3620b",
    "g16s1/detour": "4b5f34cceaab897ad9237f08e235b9d8efb560a3293bf13f6f912129dc748cb9",
    "g16nocc/train": "908408655c70bfac570a81d775099f98dabee6eabb7a9d9c4dd13c39b616477e",
    "g16nocc/val": "a1fa81529dcf867a7a4d410b1c3d96e51d0fad6acd0ed48029d040844fdf3e6c",
    "g16nocc/test": "72c644572fe3fbf76603dfdf77470419dc0505f9199e874541e5a013d900e2c7",
    "g16nocc/detour": "7e4c43163f50f6037bea96463a901967ccf70503488f807532d496fe03d5a325",
    "g64/train": "3be5a4ffb25e2800b8297bda7833144ad3323dd34f3a444a78caf84e6c65813b",
    "g64/val": "acd92d74d3521d3b42a3448bad824a0dd34d2b178961286bf920845c6b5fe72b",
    "g64/test": "5da50d6e92cbc03a37b24624c43b861bd449301c8420bc71052ffce0508a3628",
    "g64/detour": "be283ee708bce03dc2e78057f3b2bf90748ad6557037f24d9ca8fc5d91981ca7",
}


def checksums(name, splits=SPLITS):
    params, exclude, out = PARAMS[name], set(), {}
    for split in splits:
        data = generate_split(params, split, exclude)
        out[f"{name}/{split}"] = checksum(data.arrays())
        if split in ("train", "val"):
            exclude |= set(data.map_hashes())
    return out


def before(name, splits=SPLITS):
    return {f"{name}/{s}": BEFORE[f"{name}/{s}"] for s in splits}


@pytest.mark.parametrize("name", ["small8", "small8nocc", "g16s1", "g64"])
def test_same_bytes_as_before(name):
    assert checksums(name) == before(name)


def test_default_general_splits_same_bytes_as_before():
    splits = ("train", "val", "test")
    assert checksums("default", splits) == before("default", splits)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["default", "g16nocc"])
def test_every_split_same_bytes_as_before(name):
    assert checksums(name) == before(name)


@pytest.mark.parametrize("name, maps, sweep", [("small8", 3, 2), ("small8nocc", 7, 5), ("g16s1", 37, 11)])
def test_chunk_sizes_do_not_change_the_bytes(monkeypatch, name, maps, sweep):
    """A handful of maps per judged or labelled chunk and per relaxation sweep: the chunks'
    rng draws in order are the whole's."""
    cells = PARAMS[name].grid_size ** 2
    monkeypatch.setattr(splits, "CHUNK_CELLS", maps * cells)
    monkeypatch.setattr(experts, "SWEEP_CELLS", sweep * cells)
    assert checksums(name) == before(name)


def test_draw_rounds():
    lo, hi = DRAW_BATCH
    for size, obstacles in ((8, 12), (16, 50), (28, 153), (64, 800)):  # the default density
        params = DataParams(grid_size=size, max_obstacles=obstacles)
        for split in SPLITS:
            for wanted in (1, 50, 1000, 5000, 15000, 10**6):
                uncut = int(min(max(lo, wanted * DRAWS_PER_KEPT[split]), hi))  # as before
                assert draw_batch(params, split, wanted) == uncut, (size, split, wanted)


def test_cut_rounds_still_give_a_valid_split(monkeypatch):
    monkeypatch.setattr(splits, "DRAW_BATCH", (10, 70))  # at most 70 maps a round
    params = PARAMS["small8"]
    params = DataParams(**{**params.__dict__, "n_train": 300})
    data = generate_split(params, "train")
    assert data.n_maps == 300 and data.draws >= 300
    assert len(set(data.map_hashes())) == 300
    assert np.array_equal(data.pair_map, data.traj_map[data.pair_traj])
    moves = np.array([(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)])
    nxt = data.pair_pos.astype(int) + moves[data.pair_action]
    same_path = data.pair_traj[1:] == data.pair_traj[:-1]
    np.testing.assert_array_equal(nxt[:-1][same_path], data.pair_pos[1:][same_path])


def traced_peak(params) -> tuple[float, float]:
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    data = generate_split(params, "train")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20, sum(a.nbytes for a in data.arrays().values()) / 2**20


def test_memory_grows_with_the_split_only(monkeypatch):
    """Small rounds and chunks: four times the maps cost what the larger split itself takes
    (and its assembly at the end), not the experts' tables of every map."""
    monkeypatch.setattr(splits, "DRAW_BATCH", (50, 50))  # 50 maps a round
    monkeypatch.setattr(splits, "CHUNK_CELLS", 32 * 32 * 16)
    small, _ = traced_peak(DataParams(grid_size=32, max_obstacles=200, n_train=50))
    large, output = traced_peak(DataParams(grid_size=32, max_obstacles=200, n_train=200))
    assert large < small + 4 * output, (small, large, output)


def jacobi_distances(obstacles, goals, world):
    """The relaxation as it ran before the sweeps: every move of every cell each round."""
    allowed = world.move_allowed(obstacles)
    dist = np.full(obstacles.shape, np.inf)
    dist[np.arange(len(goals)), goals[:, 0], goals[:, 1]] = 0.0
    h, w = obstacles.shape[1:]
    while True:
        best = dist.copy()
        for a, (dr, dc) in enumerate(world.deltas):
            cand = np.full(dist.shape, np.inf)
            rs, re, cs, ce = max(0, -dr), min(h, h - dr), max(0, -dc), min(w, w - dc)
            cand[:, rs:re, cs:ce] = dist[:, rs + dr : re + dr, cs + dc : ce + dc] + world.costs[a]
            best = np.minimum(best, np.where(allowed[:, a], cand, np.inf))
        if np.array_equal(best, dist):
            return dist
        dist = best


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_sweeps_reach_the_relaxation_fixed_point(monkeypatch, corner_cutting):
    rng = np.random.default_rng(5)
    obstacles = rng.random((40, 9, 13)) < 0.3  # non-square, no wall ring: moves off the grid
    goals = np.stack([rng.integers(0, 9, 40), rng.integers(0, 13, 40)], axis=1)
    obstacles[np.arange(40), goals[:, 0], goals[:, 1]] = False
    obstacles[0, goals[0, 0], goals[0, 1]] = True  # a blocked goal: no shared move tables
    monkeypatch.setattr(experts, "SWEEP_CELLS", 7 * 9 * 13)  # chunks of 7 maps
    world = World(corner_cutting)
    dist, _ = experts.goal_distances(obstacles, goals, world)
    ref = jacobi_distances(obstacles, goals, world)
    np.testing.assert_array_equal(np.isinf(dist), np.isinf(ref))
    np.testing.assert_allclose(dist[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=0, atol=1e-12)
    assert np.isinf(dist[0]).sum() == dist[0].size - 1  # nothing steps onto a blocked goal
