"""``world=maze``: perfect mazes checked against the test's own graph computations (a BFS, an edge
count, a heapq Dijkstra), their splits, cache keys, VIN-format export and one tiny training run;
the obstacles world left exactly as it was; the density shift of evaluation."""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from reference import check_labels_and_paths, check_splits_disjoint
from reference import optimal_sets as reference_sets
from test_train import run_in

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin import draw as data_cli
from hjvin.config import ConfigError, data_params
from hjvin.data import cache
from hjvin.data.splits import SPLITS, DataParams, generate_split
from hjvin.data.vin_format import import_vin
from hjvin.worlds.gridworld import World
from hjvin.worlds.mazes import generate_mazes, maze_maps_bound


def optimal_sets(obstacles, goal):
    return reference_sets(obstacles, goal, corner_cutting=False)  # mazes: no corner cutting

CONF = Path(__file__).resolve().parents[2] / "conf"
# the action order N S E W NE NW SE SW, written out again rather than imported
MOVES = [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)]
STEPS4 = [(-1, 0), (1, 0), (0, 1), (0, -1)]
MAZE15 = ["world=maze", "data.grid_size=15", "data.n_train=12", "data.n_val=4", "data.n_test=5",
          "data.n_detour=5"]
# cache keys of the default obstacle splits, as the code before data.world computed them
KEYS_BEFORE = {"train": "ced6423f6ed7ba0e", "val": "507620afcdec3338",
               "test": "5e1084264a4c9302", "detour": "3f14bfe4c9fed1cd"}


def make_cfg(*overrides, hydra_config=False):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=hydra_config)


def free_list(obstacles):
    return [(int(r), int(c)) for r, c in np.argwhere(~obstacles)]


# ---------------------------------------------------------------- the mazes themselves


@pytest.mark.parametrize("size", [15, 28, 16, 9])
def test_a_maze_is_a_spanning_tree_on_the_odd_lattice(size):
    obstacles, goals = generate_mazes(30, size, np.random.default_rng(size))
    assert obstacles.shape == (30, size, size) and obstacles.dtype == bool
    odd = size if size % 2 else size - 1  # the lattice; an even grid keeps its last row/col wall
    rooms = (odd - 1) // 2
    for maze, goal in zip(obstacles, goals, strict=True):
        assert maze[0].all() and maze[:, 0].all() and maze[odd - 1].all() and maze[:, odd - 1].all()
        assert maze[odd - 1 :].all() and maze[:, odd - 1 :].all()
        free = free_list(maze)
        assert not maze[tuple(goal)]
        assert all(r % 2 or c % 2 for r, c in free)  # no (even, even) cell is ever open
        assert all(not maze[r, c] for r in range(1, odd, 2) for c in range(1, odd, 2))  # rooms
        # 4-connected: a BFS from one free cell reaches them all
        seen, todo = {free[0]}, deque([free[0]])
        while todo:
            r, c = todo.popleft()
            for dr, dc in STEPS4:
                nxt = (r + dr, c + dc)
                if 0 <= nxt[0] < size and 0 <= nxt[1] < size and not maze[nxt] and nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        assert seen == set(free)
        # a connected graph with one edge fewer than nodes is a tree
        pairs = sum(1 for r, c in free for dr, dc in ((1, 0), (0, 1))
                    if r + dr < size and c + dc < size and not maze[r + dr, c + dc])
        assert len(free) - pairs == 1
        assert len(free) == 2 * rooms**2 - 1  # every room, and the walls between tree neighbours


def test_mazes_come_from_the_generator_passed_in():
    a = generate_mazes(50, 15, np.random.default_rng(3))
    b = generate_mazes(50, 15, np.random.default_rng(3))
    c = generate_mazes(50, 15, np.random.default_rng(4))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])
    assert len({m.tobytes() for m in a[0]}) == 50  # 15x15: no two alike


def test_goals_are_uniform_free_cells():
    obstacles, goals = generate_mazes(3000, 15, np.random.default_rng(0))
    at_room = (goals % 2 == 1).all(1)  # 49 rooms of the 97 free cells
    assert abs(at_room.mean() - 49 / 97) < 0.03
    assert len({tuple(g) for g in goals}) > 90  # nearly every free cell serves as a goal


# ---------------------------------------------------------------- the independent expert


@pytest.fixture(scope="module")
def maze_splits(tmp_path_factory):
    out = tmp_path_factory.mktemp("maze")
    params = data_params(make_cfg(*MAZE15))
    return params, cache.load_splits(params, SPLITS, out / "data"), out


def test_maze_config_composes_and_builds_every_split(maze_splits):
    params, splits, _ = maze_splits
    assert (params.world_kind, params.grid_size, params.corner_cutting) == ("maze", 15, False)
    check_splits_disjoint(params, splits)


def test_every_maze_label_is_optimal_and_every_path_reaches_the_goal(maze_splits):
    params, splits, _ = maze_splits

    def tree(action, ref):  # a tree: one shortest path, straight moves
        assert len(ref) == 1 and action < 4

    check_labels_and_paths(params, splits, optimal_sets, also=tree)


def test_maze_splits_are_cached_and_reproducible(maze_splits, monkeypatch):
    params, splits, out = maze_splits
    again = generate_split(params, "train")
    for name, a in splits["train"].arrays().items():
        assert a.tobytes() == again.arrays()[name].tobytes(), name

    def fail(*args, **kwargs):
        raise AssertionError("generate_split called although the cache holds the split")

    monkeypatch.setattr(cache, "generate_split", fail)
    cached = cache.load_splits(params, SPLITS, out / "data")
    for split in SPLITS:
        assert cached[split].arrays().keys() == splits[split].arrays().keys()
        for name, a in cached[split].arrays().items():
            assert a.tobytes() == splits[split].arrays()[name].tobytes(), (split, name)
    other = generate_split(DataParams(**{**params.__dict__, "seed": 1}), "train")
    assert not np.array_equal(other.obstacles, splits["train"].obstacles)


def test_vin_export_of_a_maze_split_round_trips(maze_splits, capsys):
    params, splits, out = maze_splits
    path = out / "maze-vin.npz"
    cfg = make_cfg(*MAZE15, f"data.dir={out / 'data'}", f"export.path={path}", "export.split=test",
                   "export.with_train=true", "+data.splits=[test]")
    data_cli.run(cfg)  # `python -m hjvin.draw world=maze export.path=...`, from the cache
    assert "obstacle density" in capsys.readouterr().out
    for part, want in (("train", splits["train"]), ("test", splits["test"])):
        got = import_vin(path, World(corner_cutting=False), part)
        for name in ("obstacles", "goals", "pair_map", "pair_pos", "pair_action", "pair_opt",
                     "traj_map", "traj_start", "traj_steps", "traj_cost", "pair_traj"):
            a, b = getattr(got, name), getattr(want, name)
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=f"{part}: {name}")


# ---------------------------------------------------------------- config and cache keys


def test_the_obstacles_world_is_as_before():
    cfg = make_cfg()
    assert "world" not in cfg.data  # the default world adds no key: configs compose as before
    assert make_cfg("world=obstacles") == cfg
    assert data_params(cfg) == DataParams()
    for split, key in KEYS_BEFORE.items():
        assert DataParams().cache_key(split) == key
    hydra_cfg = make_cfg(hydra_config=True)
    assert hydra_cfg.hydra.runtime.choices.world == "obstacles"


def test_maze_cache_keys_leave_out_the_squares():
    maze = DataParams(world_kind="maze", grid_size=15, corner_cutting=False)
    for split in SPLITS:
        key = maze.cache_key(split)
        assert key == DataParams(**{**maze.__dict__, "max_obstacles": 3,
                                    "max_obstacle_size": 5}).cache_key(split)
        assert key != DataParams(**{**maze.__dict__, "world_kind": "obstacles"}).cache_key(split)
        assert key != DataParams(**{**maze.__dict__, "seed": 1}).cache_key(split)
    with pytest.raises(ConfigError, match="data.world"):
        DataParams(world_kind="mazes")


@pytest.mark.parametrize("overrides, key", [
    (["+data.world=mazes"], "data.world"),
    (["world=maze", "data.grid_size=8"], "data.grid_size"),  # 5000 maps: too few 8x8 mazes
    (["world=maze", "data.grid_size=15", "data.paths_per_domain=97"], "data.paths_per_domain"),
    (["world=maze", "data.grid_size=15", "data.detour.min_extra_steps=96"],
     "data.detour.min_extra_steps"),
])
def test_bad_maze_configs_name_their_key(overrides, key):
    with pytest.raises(ConfigError) as err:
        data_params(make_cfg(*overrides))
    assert key in str(err.value) and "\n" not in str(err.value)


def test_the_bound_on_small_mazes():
    # spanning trees of the 3 x 3 and 4 x 4 grid graphs (OEIS A007341), times the free cells
    assert maze_maps_bound(8) == 192 * 17 and maze_maps_bound(10) == 100352 * 31
    assert maze_maps_bound(15) == math.inf


def test_maze_configs_pass_the_checks():
    for overrides in (["world=maze"], ["world=maze", "data.grid_size=28"],
                      ["+experiment=smoke", "world=maze"],
                      ["world=maze", "data.grid_size=15", "data.paths_per_domain=96"]):
        params = data_params(make_cfg(*overrides))
        assert params.world_kind == "maze" and not params.corner_cutting


# ---------------------------------------------------------------- density shift (evaluation)


def test_a_denser_test_split_is_fresh_and_recorded(tmp_path):
    """``python -m hjvin.evaluate eval.checkpoint=PATH data.max_obstacles=80``: the test maps
    are drawn at that density (their own cache key) and the recorded config says so."""
    from hjvin.imitation.eval_setup import ran_config

    small = ["data.n_train=4", "data.n_val=2", "data.n_test=40", "eval.checkpoint=x.ckpt"]
    base, dense = make_cfg(*small), make_cfg(*small, "data.max_obstacles=80")
    pb, pd = data_params(base), data_params(dense)
    assert (pb.max_obstacles, pd.max_obstacles) == (50, 80)
    assert pb.cache_key("test") != pd.cache_key("test")
    density = [generate_split(p, "test").stats()["obstacle_density"] for p in (pb, pd)]
    assert density[1] > density[0] + 0.05
    module = SimpleNamespace(display="VIN", hparams=SimpleNamespace(
        name="vin", net={"_target_": "hjvin.planners.networks.VIN", "k": 20}))
    recorded = OmegaConf.to_container(ran_config(dense, module), resolve=True)
    assert recorded["data"]["max_obstacles"] == 80


# ---------------------------------------------------------------- training end to end


def test_one_tiny_training_run_on_mazes(tmp_path):
    record = run_in(tmp_path / "run", "world=maze", "trainer.max_epochs=1")
    assert record["status"] == "ok"
    assert record["config"]["data"]["world"] == "maze"
    assert record["config"]["data"]["corner_cutting"] is False
    models = {row["model"] for row in record["results"]}
    assert {"vin", "hjvin"} <= models
