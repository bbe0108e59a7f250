"""The training entry point in-process: determinism given the seed, and resuming a run."""

from __future__ import annotations

import json
import logging
import signal
import weakref
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

import hjvin.config  # noqa: F401  (resolvers)
import hjvin.imitation.lit
from hjvin.imitation.lit import EpochSummary
from hjvin.train import run

CONF = Path(__file__).resolve().parent.parent / "conf"
TINY = [
    "+experiment=smoke", "data.n_train=16", "data.n_val=4", "data.n_test=4", "eval.splits=[test]",
    "model.k=4", "model.l_h=4", "trainer.enable_progress_bar=false", "eval.image_maps=0",
    "stage2.reuse_vin=false",  # each test trains what it tests (tests/imitation/test_stage1_cache.py: reuse)
]


def main_in(main, out: Path, *overrides: str) -> dict:
    """An entry point's Hydra ``main`` run in this process with its output folder ``out`` (the
    TINY config plus ``overrides``); its metrics.json."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True, overrides=[*TINY, *overrides])
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(out)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    main(cfg)
    return json.loads((out / "metrics.json").read_text())


def run_in(out: Path, *overrides: str) -> dict:
    return main_in(run, out, f"data.dir={out.parent}/data", *overrides)


def test_same_seed_same_metrics_and_seed_zero_counts(tmp_path):
    a = run_in(tmp_path / "a", "seed=0", "trainer.max_epochs=1")
    b = run_in(tmp_path / "b", "seed=0", "trainer.max_epochs=1")
    c = run_in(tmp_path / "c", "seed=1", "trainer.max_epochs=1")
    assert a["status"] == b["status"] == c["status"] == "ok"
    assert a["results"] == b["results"]
    assert a["seed"] == 0 and c["seed"] == 1
    assert a["results"] != c["results"]  # seed 1 differs: seed 0 was not skipped as falsy


class InterruptAt(EpochSummary):
    """The per-epoch log callback, which here also presses Ctrl-C at the end of one epoch."""

    at: tuple[str, int] = ("", 0)

    def on_train_epoch_end(self, trainer, module):
        super().on_train_epoch_end(trainer, module)
        if (self.display, trainer.current_epoch + 1) == self.at:
            raise KeyboardInterrupt


class SwallowedCtrlC(EpochSummary):
    """Presses Ctrl-C at the end of VIN's epoch 1 while a weakref callback runs: Python prints
    the KeyboardInterrupt as "Exception ignored in ..." and drops it."""

    def on_train_epoch_end(self, trainer, module):
        super().on_train_epoch_end(trainer, module)
        if (self.display, trainer.current_epoch + 1) == ("VIN", 1):
            box = type("Box", (), {})()
            weakref.finalize(box, signal.getsignal(signal.SIGINT), signal.SIGINT, None)
            del box  # the finalizer runs here, and its exception is swallowed


def test_a_ctrl_c_python_swallowed_still_stops_the_run(tmp_path, monkeypatch, capfd):
    monkeypatch.setattr(hjvin.imitation.lit, "EpochSummary", SwallowedCtrlC)
    out = tmp_path / "cut"
    with pytest.raises(SystemExit) as stopped:
        run_in(out, "trainer.max_epochs=3")
    assert stopped.value.code == 130
    assert "Exception ignored" not in capfd.readouterr().err  # no traceback for it either
    record = json.loads((out / "metrics.json").read_text())
    assert record["status"] == "interrupted"
    assert record["interrupted"] == {"planner": "vin", "epoch": 1}


@pytest.mark.parametrize("planner,epoch", [("VIN", 2), ("HJ-VIN", 2)])
def test_interrupted_and_resumed_equals_uninterrupted(tmp_path, monkeypatch, planner, epoch):
    straight = run_in(tmp_path / "straight", "trainer.max_epochs=3")
    monkeypatch.setattr(hjvin.imitation.lit, "EpochSummary", InterruptAt)  # conf/callbacks: _target_
    monkeypatch.setattr(InterruptAt, "at", (planner, epoch))
    out = tmp_path / "cut"
    with pytest.raises(SystemExit) as stopped:
        run_in(out, "trainer.max_epochs=3")
    assert stopped.value.code == 130  # SIGINT's exit status, not 0
    record = json.loads((out / "metrics.json").read_text())
    name = {"VIN": "vin", "HJ-VIN": "hjvin"}[planner]
    assert record["status"] == "interrupted"
    assert record["interrupted"] == {"planner": name, "epoch": epoch}
    assert record["resume"].endswith(f"hydra.run.dir={out}")
    monkeypatch.setattr(InterruptAt, "at", ("", 0))
    resumed = run_in(out, "trainer.max_epochs=3")
    assert resumed["status"] == "ok"
    assert resumed["results"] == straight["results"]  # the same numbers, to the last digit
    for stage in ("vin", "hjvin"):  # and the same weights: every batch came in the same order
        a, b = (torch.load(tmp_path / run / stage / "checkpoints" / "last.ckpt",
                           weights_only=False)["state_dict"] for run in ("straight", "cut"))
        assert all(torch.equal(a[k], b[k]) for k in a), stage
    assert resumed["started"] == record["started"] and len(resumed["resumes"]) == 1


def test_a_changed_config_is_refused_in_an_existing_folder(tmp_path, capsys):
    out = tmp_path / "run"
    first = run_in(out, "trainer.max_epochs=1")
    with pytest.raises(SystemExit) as stopped:
        run_in(out, "trainer.max_epochs=2", "model.lam=0.5")
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trainer.max_epochs=1 (now 2)" in err[0] and "model.lam" in err[0]
    assert json.loads((out / "metrics.json").read_text()) == first  # the record is untouched
    again = run_in(out, "trainer.max_epochs=1", "eval.horizon_factor=3.0")  # evaluation-only
    assert again["status"] == "ok"


def test_finished_stages_are_not_trained_again(tmp_path, caplog):
    out = tmp_path / "run"
    first = run_in(out, "trainer.max_epochs=1")
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="hjvin.imitation.lit"):
        second = run_in(out, "trainer.max_epochs=1")
    assert not [r for r in caplog.records if r.name == "hjvin.imitation.lit"]
    assert first["results"] == second["results"]


def test_non_finite_loss_names_the_model_and_step():

    from hjvin.data.splits import DataParams, generate_split
    from hjvin.imitation.batches import MapCollate
    from hjvin.imitation.lit import PlannerModule

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=TINY)
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True)
    module = PlannerModule("hjvin", c["planner"]["hjvin"]["net"], c["optim"], c["eval"], "HJ-VIN")
    data = generate_split(DataParams(grid_size=8, n_train=4, max_obstacles=10), "train")
    batch = MapCollate(data)([0, 1])
    with torch.no_grad():
        module.net.fc.weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match=r"HJ-VIN: train loss is nan at step 0"):
        module.step(batch, "train")


def test_slip_sweep_with_the_robust_hj_vin_one_run_and_its_table(tmp_path):
    # +experiment=slip in small: VIN, HJ-VIN and the robust HJ-VIN trained once, evaluated at the
    # run's own slip (0) and under eval.slips; the tables put the sweep in a table of its own
    from hjvin import tables

    out = run_in(tmp_path / "s", "trainer.max_epochs=1", "planner=[vin,hjvin,rhjvin]",
                 "eval.slips=[0,0.3]", "eval.slip_samples=2", "eval.untrained=true")
    assert out["status"] == "ok"
    assert out["planners"]["rhjvin"] == "Robust HJ-VIN"
    models = {p: [r["model"] for r in out["results"] if r["slip"] == p] for p in (0.0, 0.3)}
    planners = ["vin", "hjvin", "rhjvin"]
    untrained = [p + "@init" for p in planners]  # eval.untrained: each planner as it started
    assert models == {0.0: ["expert", *planners, *untrained],
                      0.3: ["expert", "oracle", "max_reach", *planners, *untrained]}
    oracle = next(r for r in out["results"] if r["model"] == "oracle")
    assert 0 <= oracle["robust_start_fraction"] <= 1 and oracle["slip_samples"] == 2
    assert out["config"]["planner"]["rhjvin"]["net"]["backup"] == "robust"
    df, problems = tables.load_runs([tmp_path / "s"])
    built = tables.build_tables(df, problems)
    shown = built["slip"].shown  # planners as rows, one column per slip p (25c3000)
    assert [c for c in shown if c.startswith("p = ")] == ["p = 0", "p = 0.3"]
    assert "Robust HJ-VIN" in set(shown["Planner"])
    assert len(built["table_4_1"].shown) == 7  # own slip: 3 planners, their untrained rows, expert


def test_a_planner_that_starts_over_leaves_one_best_checkpoint_its_own(tmp_path):
    # the advice for a truncated last.ckpt is to delete it: the planner then trains again from
    # epoch 1, and a best.ckpt of the earlier start must not stand for it (nor a best-v1 appear)
    from hjvin.imitation.lit import load_module

    out = tmp_path / "run"
    first = run_in(out, "trainer.max_epochs=1", "planner=[vin]")
    folder = out / "vin" / "checkpoints"
    (out / "vin" / "done.json").unlink()
    (folder / "last.ckpt").unlink()
    (folder / "best.ckpt").write_bytes(b"a best of an earlier start")
    again = run_in(out, "trainer.max_epochs=1", "planner=[vin]")
    assert sorted(p.name for p in folder.iterdir()) == ["best.ckpt", "last.ckpt"]
    load_module(folder / "best.ckpt")  # the new one
    assert again["results"] == first["results"]


def test_eval_shield_on_a_vin_only_run_is_refused_before_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:
        run_in(tmp_path / "run", "planner=[vin]", "eval.shield=margin")
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "eval.shield='margin': needs an HJ-VIN" in err[-1]
    assert not (tmp_path / "run" / "vin").exists()  # nothing trained


def test_the_interrupt_callback_pickles_for_ddp_workers():
    # ddp's spawn pickles every callback: a closure here broke trainer=ddp (tests/test_ddp.py,
    # marked slow, caught it; this is the fast guard)
    import pickle

    from hjvin.imitation.fitting import PendingInterrupt
    from hjvin.imitation.stages import Progress

    progress = Progress()
    copy = pickle.loads(pickle.dumps(PendingInterrupt(progress)))
    copy.check()  # no Ctrl-C: nothing raised
    copy.progress.sigint = True
    with pytest.raises(KeyboardInterrupt):
        copy.check()


def test_a_ctrl_c_after_the_record_cannot_rewrite_it_as_interrupted(tmp_path, monkeypatch):
    # a real SIGINT while the hyperparameters go to TensorBoard, after metrics.json says "ok":
    # it was caught as an interruption and the complete record rewritten "interrupted"
    import os

    from hjvin import train
    from hjvin.core import finished

    monkeypatch.setattr(train, "log_hparams", lambda *a: os.kill(os.getpid(), signal.SIGINT))
    record = run_in(tmp_path / "late", "trainer.max_epochs=1")
    assert record["status"] == "ok" and record["results"]
    assert finished.late_interrupt() == ("interrupted by SIGINT after the results were complete: "
                                         f"they are in {tmp_path / 'late' / 'metrics.json'}")
    with pytest.raises(KeyboardInterrupt):  # a sweep's next job would raise it
        finished.reopen()


def test_the_record_says_whether_the_code_that_ran_is_the_commits(tmp_path):
    # a run from a tree with uncommitted changes named the commit alone (second probe round)
    import subprocess

    from hjvin.core.digest import source_sha256

    record = run_in(tmp_path / "run", "trainer.max_epochs=1")
    assert record["source_sha256"] == source_sha256()
    root = Path(__file__).resolve().parent.parent
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "hjvin",
                             "conf"], cwd=root, capture_output=True, text=True)
    want = bool(status.stdout.strip()) if status.returncode == 0 else None
    assert record["git_dirty"] is want
