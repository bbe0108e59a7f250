"""``world=rooms``: rooms joined by doorways, checked against the test's own graph computations (a
BFS, a heapq Dijkstra over the 8 moves without corner cutting), their splits built through the
conf tree, their cache keys, the bound on small grids, and the registry that found the kind."""

from __future__ import annotations

import heapq
import math
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from reference import check_labels_and_paths, check_splits_disjoint

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin.config import ConfigError, data_params
from hjvin.data import cache
from hjvin.data.splits import SPLITS, DataParams, generate_split
from hjvin.worlds.experts import goal_distances, optimal_actions
from hjvin.worlds.gridworld import World
from hjvin.worlds.kinds import kind_names, map_kind
from hjvin.worlds.rooms import generate_rooms, rooms_maps_bound

CONF = Path(__file__).resolve().parents[2] / "conf"
# the action order N S E W NE NW SE SW, written out again rather than imported
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
STEPS4 = MOVES[:4]
ROOMS16 = ["world=rooms", "data.grid_size=16", "data.n_train=12", "data.n_val=4", "data.n_test=5",
           "data.n_detour=5"]


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def free_list(walls):
    return [(int(r), int(c)) for r, c in np.argwhere(~walls)]


def reachable(walls, start):
    """The cells a BFS over the 4 straight moves reaches from ``start``."""
    h, w = walls.shape
    seen, todo = {start}, deque([start])
    while todo:
        r, c = todo.popleft()
        for dr, dc in STEPS4:
            nxt = (r + dr, c + dc)
            if 0 <= nxt[0] < h and 0 <= nxt[1] < w and not walls[nxt] and nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def moves_from(walls, cell):
    """(action, next cell, cost) of every move allowed from ``cell``, without corner cutting:
    onto a free cell, and a diagonal one only past two free side cells."""
    (r, c), h, w = cell, *walls.shape
    out = []
    for a, (dr, dc) in enumerate(MOVES):
        nr, nc = r + dr, c + dc
        if not (0 <= nr < h and 0 <= nc < w) or walls[nr, nc]:
            continue
        if dr and dc and (walls[nr, c] or walls[r, nc]):
            continue
        out.append((a, (nr, nc), math.sqrt(2) if dr and dc else 1.0))
    return out


def dijkstra(walls, goal):
    """Cost to the goal of every free cell, a textbook heapq Dijkstra from the goal (the moves are
    symmetric: u reaches v exactly when v reaches u, at the same cost)."""
    dist = {goal: 0.0}
    heap = [(0.0, goal)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for _, v, cost in moves_from(walls, u):
            if d + cost < dist.get(v, math.inf):
                dist[v] = d + cost
                heapq.heappush(heap, (d + cost, v))
    return dist


def optimal_sets(walls, goal):
    """{cell: the actions whose move lowers the Dijkstra cost by exactly its own cost}."""
    dist = dijkstra(walls, goal)
    return {u: {a for a, v, cost in moves_from(walls, u) if abs(dist[u] - cost - dist[v]) < 1e-9}
            for u in dist if u != goal}


# ---------------------------------------------------------------- the maps themselves


@pytest.mark.parametrize("size", [16, 28, 8, 13])
def test_rooms_are_walled_and_every_free_cell_reaches_every_other(size):
    walls, goals = generate_rooms(40, size, np.random.default_rng(size))
    assert walls.shape == (40, size, size) and walls.dtype == bool and goals.shape == (40, 2)
    for room_map, goal in zip(walls, goals, strict=True):
        assert room_map[0].all() and room_map[-1].all()
        assert room_map[:, 0].all() and room_map[:, -1].all()
        goal = tuple(int(x) for x in goal)
        assert not room_map[goal]
        assert reachable(room_map, goal) == set(free_list(room_map))  # connected, straight moves
        inner = room_map[1:-1, 1:-1]
        # at least one wall line across the interior, less its one or two doorways
        assert inner.sum() >= size - 2 - 2
        # wall lines on even rows and columns only, so no doorway (odd) is ever blocked
        rows, cols = np.nonzero(room_map[1:-1, 1:-1])
        assert np.all(((rows + 1) % 2 == 0) | ((cols + 1) % 2 == 0))


def test_rooms_come_from_the_generator_passed_in():
    a = generate_rooms(60, 16, np.random.default_rng(3))
    b = generate_rooms(60, 16, np.random.default_rng(3))
    c = generate_rooms(60, 16, np.random.default_rng(4))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])
    assert len({m.tobytes() for m in a[0]}) == 60  # 16x16: no two alike
    sizes = {int((~m[1:-1, 1:-1]).sum()) for m in a[0]}
    assert len(sizes) > 10  # rooms and doorways vary: so do the free cells
    with pytest.raises(ValueError, match="8x8"):
        generate_rooms(1, 7, np.random.default_rng(0))


def test_goals_are_uniform_free_cells():
    walls, goals = generate_rooms(3000, 16, np.random.default_rng(0))
    flat = ~walls.reshape(len(walls), -1)
    goal_flat = goals[:, 0] * 16 + goals[:, 1]
    # the goal's rank among its map's free cells, as a fraction: uniform on [0, 1)
    share = np.array([flat[m, :g].sum() / flat[m].sum() for m, g in enumerate(goal_flat)])
    assert abs(share.mean() - 0.5) < 0.02
    assert np.histogram(share, bins=4, range=(0, 1))[0].min() > 3000 / 4 * 0.9


def test_small_grids_draw_no_more_maps_than_the_bound():
    walls, goals = generate_rooms(20000, 8, np.random.default_rng(0))
    distinct = {w.tobytes() + g.tobytes() for w, g in zip(walls, goals, strict=True)}
    assert len(distinct) <= rooms_maps_bound(8)
    assert rooms_maps_bound(8) < 6500 <= rooms_maps_bound(10)  # the default splits: 10x10 and up
    assert rooms_maps_bound(28) == math.inf


# ---------------------------------------------------------------- the independent expert


@pytest.mark.parametrize("size", [16, 11])
def test_the_expert_matches_an_independent_dijkstra(size):
    walls, goals = generate_rooms(6, size, np.random.default_rng(size + 100))
    world = World(corner_cutting=False)  # as conf/world/rooms.yaml sets it
    dist, allowed = goal_distances(walls, goals, world)
    opt = optimal_actions(dist, allowed)
    for m in range(len(walls)):
        goal = tuple(int(x) for x in goals[m])
        ref = dijkstra(walls[m], goal)
        sets = optimal_sets(walls[m], goal)
        for r in range(size):
            for c in range(size):
                if (r, c) in ref:
                    assert dist[m, r, c] == pytest.approx(ref[(r, c)], abs=1e-9)
                else:  # a wall: no free cell is unreachable
                    assert walls[m, r, c] and not np.isfinite(dist[m, r, c])
                if (r, c) in sets:
                    assert set(np.flatnonzero(opt[m, :, r, c]).tolist()) == sets[(r, c)]
                else:
                    assert not opt[m, :, r, c].any()


@pytest.fixture(scope="module")
def rooms_splits(tmp_path_factory):
    out = tmp_path_factory.mktemp("rooms")
    params = data_params(make_cfg(*ROOMS16))
    return params, cache.load_splits(params, SPLITS, out / "data"), out


def test_rooms_config_composes_and_builds_every_split(rooms_splits):
    params, splits, _ = rooms_splits
    assert (params.world_kind, params.grid_size, params.corner_cutting) == ("rooms", 16, False)
    check_splits_disjoint(params, splits)


def test_every_rooms_label_is_optimal_and_every_path_reaches_the_goal(rooms_splits):
    params, splits, _ = rooms_splits
    check_labels_and_paths(params, splits, optimal_sets)


def test_rooms_splits_are_cached_and_reproducible(rooms_splits, monkeypatch):
    params, splits, out = rooms_splits
    again = generate_split(params, "train")
    for name, a in splits["train"].arrays().items():
        assert a.tobytes() == again.arrays()[name].tobytes(), name

    def fail(*args, **kwargs):
        raise AssertionError("generate_split called although the cache holds the split")

    monkeypatch.setattr(cache, "generate_split", fail)
    cached = cache.load_splits(params, SPLITS, out / "data")
    for split in SPLITS:
        for name, a in cached[split].arrays().items():
            assert a.tobytes() == splits[split].arrays()[name].tobytes(), (split, name)
    other = generate_split(DataParams(**{**params.__dict__, "seed": 1}), "train")
    assert not np.array_equal(other.obstacles, splits["train"].obstacles)


# ---------------------------------------------------------------- registry, config, cache keys


def test_the_registry_found_the_rooms_module():
    assert {"obstacles", "maze", "rooms"} <= set(kind_names())
    kind = map_kind("rooms")
    assert kind.draw.__module__ == "hjvin.worlds.rooms" and not kind.obstacle_counts


def test_rooms_cache_keys_are_their_own_and_leave_out_the_squares():
    rooms = DataParams(world_kind="rooms", corner_cutting=False)
    for split in SPLITS:
        key = rooms.cache_key(split)
        assert key == DataParams(**{**rooms.__dict__, "max_obstacles": 3,
                                    "max_obstacle_size": 5}).cache_key(split)
        for world in ("obstacles", "maze"):
            assert key != DataParams(**{**rooms.__dict__, "world_kind": world}).cache_key(split)
        assert key != DataParams(**{**rooms.__dict__, "seed": 1}).cache_key(split)
    assert len({DataParams(world_kind=w).cache_key("train") for w in kind_names()}) == len(kind_names())


@pytest.mark.parametrize("overrides, key", [
    (["world=rooms", "data.grid_size=8"], "data.grid_size"),  # 5000 maps: too few 8x8 rooms maps
    (["world=rooms", "data.paths_per_domain=200"], "data.paths_per_domain"),
    (["world=rooms", "data.detour.min_extra_steps=183"], "data.detour.min_extra_steps"),
])
def test_bad_rooms_configs_name_their_key(overrides, key):
    with pytest.raises(ConfigError) as err:
        data_params(make_cfg(*overrides))
    assert key in str(err.value) and "\n" not in str(err.value)


def test_rooms_configs_pass_the_checks():
    for overrides in (["world=rooms"], ["world=rooms", "data.grid_size=28"],
                      ["+experiment=smoke", "world=rooms"]):
        params = data_params(make_cfg(*overrides))
        assert params.world_kind == "rooms" and not params.corner_cutting
