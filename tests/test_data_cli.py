"""`python -m hjvin.draw` end to end, in a subprocess: statistics, export, one-line errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hjvin.core.errors import ConfigError
from hjvin.data.vin_format import import_vin
from hjvin.worlds.gridworld import World

ROOT = Path(__file__).resolve().parents[1]


def run_data(*overrides):
    return subprocess.run(
        [sys.executable, "-m", "hjvin.draw", *overrides],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )


def test_the_old_name_still_runs_and_says_it_is_deprecated():
    """`python -m hjvin.data`, the name before hjvin.draw, runs the same command for one release."""
    out = subprocess.run([sys.executable, "-m", "hjvin.data", "--help"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "deprecated: use python -m hjvin.draw" in out.stderr and "Draw the splits" in out.stdout


def test_builds_prints_stats_and_exports(tmp_path):
    out = run_data(
        "data.grid_size=8", "data.n_train=20", "data.n_val=5", "data.n_test=5",
        "data.n_detour=5", "data.max_obstacles=10", "data.detour.min_extra_steps=4",
        f"data.dir={tmp_path / 'data'}", f"hydra.run.dir={tmp_path / 'run'}",
        f"export.path={tmp_path / 'x.npz'}", "export.split=detour", "export.with_train=true",
        "+data.splits=[train,val,test,detour]",
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["split", "(8x8)", "train", "val", "test", "detour"]
    domains = next(line for line in lines if line.startswith("domains")).split()
    assert domains[1:] == ["20", "5", "5", "5"]
    for row in ("labelled pairs", "trajectories", "mean path length", "obstacle density",
                "mean detour ratio", "draws needed"):
        assert any(line.startswith(row) for line in lines), row
    detour = import_vin(tmp_path / "x.npz", World(), "test")
    train = import_vin(tmp_path / "x.npz", World(), "train")
    assert (detour.n_maps, train.n_maps) == (5, 20)
    pairs = next(line for line in lines if line.startswith("labelled pairs")).split()
    assert len(train.pair_map) == int(pairs[2]) and len(detour.pair_map) == int(pairs[5])
    assert (detour.traj_steps >= 1 + 4).all()  # d >= 1, plus min_extra_steps
    assert len(list((tmp_path / "data").glob("*.npz"))) == 4  # the cache
    assert "exported train (" in out.stdout and "and detour (" in out.stdout


def test_export_of_one_split_builds_and_writes_that_split_only(tmp_path):
    """export.split alone writes that split only (arr_4..7). The training and validation maps
    are still built (or read from the cache): the test maps are drawn disjoint from them."""
    out = run_data(
        "data.grid_size=8", "data.n_train=20", "data.n_val=5", "data.n_test=5",
        "data.n_detour=5", "data.max_obstacles=10", f"data.dir={tmp_path / 'data'}",
        f"hydra.run.dir={tmp_path / 'run'}", f"export.path={tmp_path / 'x.npz'}",
        "export.split=test",
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].split() == ["split", "(8x8)", "test"]
    with np.load(tmp_path / "x.npz") as f:
        assert sorted(f.files) == [f"arr_{i}" for i in range(4, 8)]
    assert import_vin(tmp_path / "x.npz", World(), "test").n_maps == 5
    with pytest.raises(ConfigError, match="missing arr_0"):
        import_vin(tmp_path / "x.npz", World(), "train")


def test_bad_grid_size_is_one_line_and_exit_2(tmp_path):
    out = run_data("data.grid_size=5", f"data.dir={tmp_path / 'data'}",
                   f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "data.grid_size" in lines[0], out.stderr
    assert not (tmp_path / "data").exists()


def test_unknown_split_names_data_splits(tmp_path):
    out = run_data("+data.splits=[test,bogus]", f"data.dir={tmp_path / 'data'}",
                   f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "data.splits" in lines[0], out.stderr
