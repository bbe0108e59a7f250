"""``data.train_labels=all_cells``: the training pairs are every free cell that reaches the
goal, each labelled with the expert's move, checked against an independent heapq Dijkstra on
obstacle maps (with and without corner cutting) and on mazes; the other splits, the maps and
the starts stay the paths' own; bad values and a slip-aware expert are one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf, open_dict
from reference import optimal_sets

import hjvin.config  # noqa: F401  registers the resolvers the conf tree uses
from hjvin.config import ConfigError, train_labels
from hjvin.data.every_cell import every_cell_labels
from hjvin.data.splits import DataParams, generate_split
from hjvin.imitation.batches import GridDataModule

CONF = Path(__file__).resolve().parents[2] / "conf"
SMALL = ["data.n_train=12", "data.n_val=4", "data.n_test=4", "data.n_detour=2"]


def make_cfg(tmp_path, *overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose("config", overrides=[*SMALL, f"paths.output_dir={tmp_path}", *overrides])


def check_every_cell(data) -> None:
    """Every pair against the reference: one pair per cell with an optimal move, the label
    among them (the first in action order for the default tie rule), the optimal set exact."""
    seen = set()
    for i in range(len(data.pair_map)):
        seen.add((int(data.pair_map[i]), *map(int, data.pair_pos[i])))
    want = set()
    for m in range(data.n_maps):
        sets = optimal_sets(data.obstacles[m], tuple(int(x) for x in data.goals[m]),
                            data.world.corner_cutting)
        want |= {(m, *cell) for cell in sets}
        for i in np.nonzero(data.pair_map == m)[0]:
            cell = tuple(int(x) for x in data.pair_pos[i])
            assert set(np.nonzero(data.optimal_mask[i])[0]) == sets[cell]
            assert int(data.pair_action[i]) == min(sets[cell])
    assert seen == want and len(seen) == len(data.pair_map)  # each cell once
    assert (data.pair_traj == -1).all()


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_obstacle_maps_every_cell(corner_cutting):
    params = DataParams(seed=3, grid_size=10, n_train=6, max_obstacles=20,
                        corner_cutting=corner_cutting)
    paths = generate_split(params, "train")
    cells = every_cell_labels(paths, params)
    check_every_cell(cells)
    # more states than the paths label, and the paths' own states among them
    assert len(cells.pair_map) > len(np.unique(np.c_[paths.pair_map, paths.pair_pos], axis=0))
    for name in ("obstacles", "goals", "traj_map", "traj_start", "traj_steps", "traj_cost"):
        assert np.array_equal(getattr(cells, name), getattr(paths, name)), name


def test_mazes_every_cell():
    params = DataParams(seed=1, grid_size=11, n_train=5, world_kind="maze", corner_cutting=False)
    check_every_cell(every_cell_labels(generate_split(params, "train"), params))


def test_random_ties_are_optimal_and_reproducible():
    params = DataParams(seed=2, grid_size=10, n_train=6, max_obstacles=10, tie_break="random")
    data = generate_split(params, "train")
    a, b = every_cell_labels(data, params), every_cell_labels(data, params)
    assert np.array_equal(a.pair_action, b.pair_action)
    mask = a.optimal_mask
    assert mask[np.arange(len(mask)), a.pair_action.astype(int)].all()
    first = every_cell_labels(data, DataParams(seed=2, grid_size=10, n_train=6, max_obstacles=10))
    assert not np.array_equal(a.pair_action, first.pair_action)  # ties do go elsewhere


def test_datamodule_relabels_train_only(tmp_path):
    cfg = make_cfg(tmp_path, "data.grid_size=8", "data.max_obstacles=6")
    paths = GridDataModule(cfg)
    paths.setup()
    cfg.data.train_labels = "all_cells"
    cells = GridDataModule(cfg)
    cells.setup()
    check_every_cell(cells.data["train"])
    # validation (checkpoint choice, rollouts) keeps its paths; the maps are the same
    assert np.array_equal(cells.data["val"].pair_pos, paths.data["val"].pair_pos)
    assert np.array_equal(cells.data["train"].obstacles, paths.data["train"].obstacles)
    batch = next(iter(cells.train_dataloader()))
    first = cells.data["train"].pair_map[np.isin(cells.data["train"].pair_map, batch.maps.numpy())]
    assert len(batch) == len(first)  # every labelled cell of the batch's maps


def test_bad_value_and_slip_expert_are_one_line(tmp_path):
    cfg = make_cfg(tmp_path, "data.train_labels=everywhere")
    with pytest.raises(ConfigError, match=r"data.train_labels='everywhere': must be one of paths, all_cells"):
        GridDataModule(cfg)
    params = DataParams(seed=0, grid_size=8, n_train=2, max_obstacles=4, expert="max_reach",
                        expert_slip=0.1)
    data = generate_split(DataParams(seed=0, grid_size=8, n_train=2, max_obstacles=4), "train")
    with pytest.raises(ConfigError, match="data.expert='max_reach' labels paths only"):
        every_cell_labels(data, params)


def test_old_config_without_the_key_trains_on_paths(tmp_path):
    cfg = make_cfg(tmp_path, "data.grid_size=8", "data.max_obstacles=6")
    with open_dict(cfg):
        del cfg.data["train_labels"]
    assert GridDataModule(cfg).train_labels == "paths"
    with pytest.raises(ConfigError, match="data.train_labels=.x.: must be one of"):
        train_labels(OmegaConf.create({"data": {"train_labels": "x"}}))


def test_data_cli_counts_the_labels_training_uses(tmp_path, capsys):
    """`python -m hjvin.draw data.train_labels=all_cells` shows the pairs training reads."""
    from hjvin import draw as cli

    cfg = make_cfg(tmp_path, "data.grid_size=8", "data.max_obstacles=6", "data.train_labels=all_cells",
                   "+data.splits=[train,val]")
    data = cli.run(cfg)
    pairs = next(line for line in capsys.readouterr().out.splitlines()
                 if line.startswith("labelled pairs")).split()
    module = GridDataModule(cfg)
    module.setup()
    assert int(pairs[2]) == len(data["train"].pair_map) == len(module.data["train"].pair_map)
    assert (data["train"].pair_traj == -1).all()
