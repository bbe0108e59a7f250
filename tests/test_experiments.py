"""Every experiment file composes and runs one tiny step; a multirun feeds the tables."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

import hjvin.config  # noqa: F401  (resolvers)
from hjvin import tables
from hjvin.train import run

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))

TINY = [
    "data.grid_size=8", "data.n_train=12", "data.n_val=3", "data.n_test=3", "data.n_detour=2",
    "data.detour.min_ratio=2", "data.detour.min_extra_steps=3", "model.k=3", "model.l_h=4",
    "trainer.max_epochs=1", "trainer.limit_train_batches=1", "trainer.enable_progress_bar=false",
    "eval.image_maps=0",
]


def test_every_experiment_is_listed():
    assert {"smoke", "case1", "case2", "paper"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_runs_one_tiny_step(experiment, tmp_path):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True,
                      overrides=[f"+experiment={experiment}", *TINY, f"data.dir={tmp_path}/data"])
    assert cfg.name == experiment
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(tmp_path / "run")
        cfg.hydra.job.num = 0
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    run(cfg)
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "ok", record["error"]
    models = {(r["model"], r["split"]) for r in record["results"]}
    for split in cfg.eval.splits:
        assert {("vin", split), ("hjvin", split), ("expert", split)} <= models


def test_multirun_sweep_feeds_the_tables(tmp_path):
    """Two seeds x two K values plus a failing K: each job writes its own metrics.json, the
    failure does not stop the sweep, and the tables keep K values apart with n = 2."""
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "hjvin.train", "-m", "+experiment=smoke", *TINY,
           "trainer.limit_train_batches=2", "eval.splits=[test]", f"data.dir={tmp_path}/data",
           f"hydra.sweep.dir={sweep}", "seed=0,1", "model.k=3,4,0"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    # every job ran and wrote its record; the sweep says that two failed, and exits non-zero
    assert done.returncode == 1, done.stderr[-2000:]
    assert "2 of 6 jobs" in done.stderr and "4 (failed), 5 (failed)" in done.stderr
    records = [json.loads(p.read_text()) for p in sweep.glob("*/metrics.json")]
    assert len(records) == 6
    failed = [r for r in records if r["status"] == "failed"]
    assert len(failed) == 2 and all("model.k" in r["error"] for r in failed)
    # the sweep's summary: a line per job and planner (a failed job: its error), what to run next
    lines = done.stdout.strip().splitlines()
    assert f"sweep {sweep}: 6 jobs, 4 ok" in lines and lines[-1] == f"next: make tables OUT={sweep}"
    assert [line.split()[:3] for line in lines if line.startswith(("0 ", "4 "))] == [
        ["0", "model.k=3", "seed=0"], ["0", "model.k=3", "seed=0"], ["4", "model.k=0", "seed=0"]]

    df, problems = tables.load_runs([sweep])
    built = tables.build_tables(df, problems)
    assert "sweep_k" in built
    csv = built["sweep_k"].numbers
    for k in (3, 4):
        rows = csv[(csv["model.k"] == k) & (csv["model"] == "hjvin")]
        assert len(rows) == 1 and int(rows["n"].iloc[0]) == 2
        expected = [r["results"] for r in records
                    if r["status"] == "ok" and r["config"]["model"]["k"] == k]
        mean = sum(next(x["success_rate"] for x in res if x["model"] == "hjvin")
                   for res in expected) / len(expected)
        assert rows["success_rate_mean"].iloc[0] == pytest.approx(mean)
    notes = "\n".join(built["sweep_k"].notes)
    assert "failed" in notes.lower()
    assert tables.main([str(sweep), "--out", str(tmp_path / "tables")]) == 0
    for ext in ("md", "csv", "tex"):
        assert (tmp_path / "tables" / f"table_4_1.{ext}").exists()
