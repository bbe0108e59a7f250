"""The stage-1 cache: a sweep over stage-2 settings only trains its VIN once. A run whose
stage-1 config (and data) an earlier run trained reuses that VIN, says so in its record, and
gets the numbers it would have got training it itself; another stage-1 config, or a checkpoint
replaced since, is trained afresh."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from hydra import compose, initialize_config_dir
from test_train import CONF, TINY, main_in, run_in

from hjvin import evaluate
from hjvin.imitation.reuse import stage1_key
from hjvin.planners.registry import planner_specs

REUSE = ("stage2.reuse_vin=true", "trainer.max_epochs=1")


def vin_key(*overrides: str) -> str:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, *overrides])
    return stage1_key(cfg, planner_specs(cfg)[0])


def test_the_key_is_what_trains_stage_1():
    base = vin_key()
    assert vin_key("model.lam=0.5", "stage2.max_epochs=3", "stage2.lr=0.01") == base  # stage 2
    assert vin_key("name=other", "eval.splits=[test,detour]", "data.n_test=2") == base
    for changed in ("model.l_h=3", "seed=1", "optim.lr=0.01", "data.n_train=8",
                    "trainer.max_epochs=2", "callbacks.best_checkpoint.monitor=val/loss"):
        assert vin_key(changed) != base, changed


def test_a_stage2_only_sweep_reuses_the_identical_vin(tmp_path):
    first = run_in(tmp_path / "a", *REUSE, "model.lam=0.9")
    assert "reused" not in first and len(list((tmp_path / "data" / "stage1").glob("*.json"))) == 1
    second = run_in(tmp_path / "b", *REUSE, "model.lam=0.99")
    reused = second["reused"]["vin"]
    assert reused["run"] == str((tmp_path / "a").resolve())
    assert reused["checkpoint"] == str((tmp_path / "a" / "vin" / "checkpoints" / "best.ckpt").resolve())
    own = tmp_path / "b" / "vin"  # not trained here: the cache's checkpoint copied in, no more
    assert sorted(p.name for p in (own / "checkpoints").iterdir()) == ["best.ckpt"]
    assert json.loads((own / "done.json").read_text())["reused_from"] == reused["run"]
    fresh = run_in(tmp_path / "c", "trainer.max_epochs=1", "model.lam=0.99")  # reuse off
    assert "reused" not in fresh and (tmp_path / "c" / "vin" / "done.json").exists()
    assert second["results"] == fresh["results"]  # VIN's rows and HJ-VIN's, to the last digit
    ev = main_in(evaluate.main, tmp_path / "ev", f"data.dir={tmp_path / 'data'}",
                 f"eval.run={tmp_path / 'b'}")  # its evaluation finds the VIN it reused
    trained = [r for r in second["results"] if not r["model"].endswith("@init")]
    assert ev["results"] == trained  # (evaluate scores the checkpoints, not their inits)
    # the checkpoint replaced since: not that VIN any more, so it is trained afresh
    best = tmp_path / "a" / "vin" / "checkpoints" / "best.ckpt"
    best.write_bytes(Path(tmp_path / "c" / "hjvin" / "checkpoints" / "best.ckpt").read_bytes())
    third = run_in(tmp_path / "d", *REUSE, "model.lam=0.95")
    assert "reused" not in third and (tmp_path / "d" / "vin" / "done.json").exists()
    # the run that reused it reads its own copy: its evaluation is what it was
    shutil.rmtree(tmp_path / "a")
    again = main_in(evaluate.main, tmp_path / "ev2", f"data.dir={tmp_path / 'data'}",
                    f"eval.run={tmp_path / 'b'}")
    assert again["results"] == ev["results"]


def test_an_uncommitted_change_to_the_code_is_another_key(monkeypatch):
    # the commit alone would reuse a VIN that code edited since (not yet committed) trained
    from hjvin.imitation import reuse

    base = vin_key()
    monkeypatch.setattr(reuse, "source_sha256", lambda: "0" * 64)
    assert vin_key() != base

