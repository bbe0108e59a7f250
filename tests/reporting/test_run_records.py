"""Records that never lie: evaluate records the network that ran, odd values and divergence fail
with a record, SIGTERM is recorded and exits non-zero, and a sweep with a bad job exits non-zero."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from test_train import TINY, run_in

import hjvin.imitation.lit
from hjvin.imitation.lit import EpochSummary
from hjvin.reporting.run_record import SweepStatus

ROOT = Path(__file__).resolve().parents[2]


def cli(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", f"hjvin.{module}", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("trained") / "run"
    return out, run_in(out, "trainer.max_epochs=1")


def test_evaluate_records_the_checkpoints_network_and_matches_training(trained, tmp_path):
    out, record = trained
    data_dir = out.parent / "data"
    done = cli("evaluate", *TINY, f"data.dir={data_dir}", f"eval.checkpoint={out}/vin/checkpoints/best.ckpt",
               "model.l_h=3", "model.lam=0.5", f"hydra.run.dir={tmp_path}/ev")
    assert done.returncode == 0, done.stderr[-2000:]
    ev = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert ev["status"] == "ok"
    assert ev["config"]["model"]["l_h"] == 4  # the network that ran (TINY: model.l_h=4), not 3
    assert ev["config"]["model"]["k"] == 4  # and its K (model.k, not given, would change it)
    assert "lam" not in ev["config"]["model"]  # a VIN has no lam: not filed under lam=0.5
    said = done.stdout + done.stderr
    assert "model.l_h=3 ignored" in said and "model.lam=0.5 ignored" in said
    train_rows = {(r["model"], r["split"]): r for r in record["results"]}
    for row in ev["results"]:  # the same checkpoint on the same split: training's numbers
        assert row == train_rows[row["model"], row["split"]]


def test_evaluate_on_a_vin_format_file_gives_the_splits_numbers(trained, tmp_path):
    out, record = trained
    data_dir = out.parent / "data"
    npz = tmp_path / "test.npz"
    done = cli("data", *TINY, f"data.dir={data_dir}", "export.split=test", f"export.path={npz}",
               f"hydra.run.dir={tmp_path}/d")
    assert done.returncode == 0, done.stderr[-2000:]
    done = cli("evaluate", *TINY, f"data.dir={data_dir}", f"eval.npz={npz}",
               f"eval.checkpoint={out}/hjvin/checkpoints/best.ckpt", f"hydra.run.dir={tmp_path}/ev")
    assert done.returncode == 0, done.stderr[-2000:]
    rows = json.loads((tmp_path / "ev" / "metrics.json").read_text())["results"]
    train_rows = {(r["model"], r["split"]): r for r in record["results"]}
    for row in rows:  # the exported test split imported back: the same maps, starts and labels
        assert row["data_hash"] != train_rows[row["model"], "test"]["data_hash"]  # from a file
        assert row == train_rows[row["model"], "test"] | {"split": "test",
                                                           "data_hash": row["data_hash"]}


def test_a_seed_list_fails_in_one_line_with_a_valid_record(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:
        run_in(tmp_path / "run", "seed=[0,1]")
    assert stopped.value.code == 2
    assert capsys.readouterr().err.strip().startswith("error: seed=")
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "failed" and record["seed"] == "[0, 1]"


def test_no_training_batches_is_refused_up_front(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run_in(tmp_path / "run", "trainer.limit_train_batches=0")
    assert "trainer.limit_train_batches=0" in capsys.readouterr().err
    assert not (tmp_path / "run" / "vin").exists()  # nothing trained, no done.json


def test_a_diverging_run_fails_with_the_reason(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:  # one line, not a traceback (test_clean_output)
        run_in(tmp_path / "run", "optim.lr=10", "trainer.max_epochs=2")
    assert stopped.value.code == 1
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "failed"
    assert "lower optim.lr" in record["error"]
    assert "blew up" in record["error"] or "nan" in record["error"]


def test_a_truncated_last_checkpoint_is_named_with_the_way_out(tmp_path, capsys):
    out = tmp_path / "run"
    run_in(out, "trainer.max_epochs=1")
    (out / "hjvin" / "done.json").unlink()
    last = out / "hjvin" / "checkpoints" / "last.ckpt"
    last.write_bytes(last.read_bytes()[:100])
    with pytest.raises(SystemExit) as stopped:
        run_in(out, "trainer.max_epochs=1")
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(last) in err and "delete it" in err


class TermAt(EpochSummary):
    """Sends this process SIGTERM (as SLURM does before a time limit) at the end of VIN epoch 1."""

    def on_train_epoch_end(self, trainer, module):
        super().on_train_epoch_end(trainer, module)
        if self.display == "VIN" and trainer.current_epoch == 0:
            os.kill(os.getpid(), signal.SIGTERM)


def test_sigterm_is_recorded_and_exits_non_zero(tmp_path, monkeypatch):
    monkeypatch.setattr(hjvin.imitation.lit, "EpochSummary", TermAt)  # conf/callbacks: _target_
    with pytest.raises(SystemExit) as stopped:
        run_in(tmp_path / "run", "trainer.max_epochs=2")
    assert stopped.value.code == 143  # not 0: a scheduler must see that the job did not finish
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "interrupted" and record["interrupted"]["planner"] == "vin"
    assert "hydra.run.dir=" in record["resume"]


def test_a_sweep_with_a_job_not_ok_exits_non_zero(tmp_path):
    sweep = tmp_path / "sweep"
    for job, status in (("0", "ok"), ("1", "interrupted"), ("2", None)):
        (sweep / job / ".hydra").mkdir(parents=True)
        if status:
            (sweep / job / "metrics.json").write_text(json.dumps({"status": status}))
    config = OmegaConf.create({"hydra": {"job": {"name": "train"}, "sweep": {"dir": str(sweep)}}})
    with pytest.raises(SystemExit) as stopped:
        SweepStatus().on_multirun_end(config)
    assert stopped.value.code == 1
    (sweep / "1" / "metrics.json").write_text(json.dumps({"status": "ok"}))
    (sweep / "2" / "metrics.json").write_text(json.dumps({"status": "ok"}))
    SweepStatus().on_multirun_end(config)  # all ok: returns


def test_a_folder_locked_before_the_trainer_node_named_its_class_still_resumes(tmp_path):
    """run_config.json of a run started before trainer._target_, the logger and the callbacks
    were config keys: a rerun with today's config (the same training) is a rerun, not a new
    config; one that really changes a training key is still refused."""
    from hydra import compose, initialize_config_dir

    import hjvin.config as C
    from hjvin.core.errors import ConfigError
    from hjvin.reporting.run_record import RUN_CONFIG, check_run_folder, training_config

    with initialize_config_dir(str(C.CONF), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=smoke"])
        changed = compose("config", overrides=["+experiment=smoke", "optim.lr=0.1"])
    old = {k: v for k, v in training_config(cfg).items()
           if k not in ("trainer._target_", "trainer.enable_model_summary",
                        "trainer.num_sanity_val_steps")}
    (tmp_path / RUN_CONFIG).write_text(json.dumps(old))
    assert check_run_folder(cfg, tmp_path) is True
    with pytest.raises(ConfigError, match="optim.lr"):
        check_run_folder(changed, tmp_path)


def test_evaluating_on_a_file_of_another_size_says_so_in_the_record(trained, tmp_path):
    out, record = trained
    npz = tmp_path / "g10.npz"
    done = cli("data", *TINY, "data.grid_size=10", f"data.dir={tmp_path}/data",
               "export.split=test", f"export.path={npz}", f"hydra.run.dir={tmp_path}/d")
    assert done.returncode == 0, done.stderr[-2000:]
    done = cli("evaluate", f"eval.run={out}", f"eval.npz={npz}", f"hydra.run.dir={tmp_path}/ev")
    assert done.returncode == 0, done.stderr[-2000:]
    ev = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    trained_at = record["config"]["data"]["grid_size"]
    assert ev["config"]["data"]["grid_size"] == 10 != trained_at
    assert ev["evaluated"]["data_changed"]["data.grid_size"] == {"trained": trained_at,
                                                                 "evaluated": 10}
    assert f"holds 10x10 maps; the run trained at {trained_at}x{trained_at}" in done.stdout + done.stderr
