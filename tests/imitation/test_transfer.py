"""Two-stage training (thesis 3.3) with the real config tree and Lightning: stage 2 loads and
freezes the stage-1 VIN's h and r, keeps them out of the optimizer, trains the rest; bad
checkpoints fail before any step. Plus the entry point end to end in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers the config tree uses)
from hjvin.config import ConfigError
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import PlannerModule
from hjvin.imitation.transfer import RewardTransfer

ROOT = Path(__file__).resolve().parents[2]
CONF = ROOT / "conf"
TINY = ["+experiment=smoke", "model.l_h=8", "trainer.max_epochs=1",
        "trainer.enable_progress_bar=false", "data.n_train=40", "data.n_val=8", "eval.image_maps=0"]


def make_cfg(data_dir: Path, *extra: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*TINY, f"data.dir={data_dir}", *extra])


def module_of(cfg, name: str) -> PlannerModule:
    c = OmegaConf.to_container(cfg, resolve=True)
    return PlannerModule(name, c["planner"][name]["net"], c["optim"], c["eval"],
                         c["planner"][name]["display"])


def tiny_trainer(callbacks=(), **kw) -> L.Trainer:
    return L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, accelerator="cpu",
                     devices=1, enable_progress_bar=False, enable_model_summary=False,
                     num_sanity_val_steps=0, callbacks=list(callbacks), **kw)


class Probe(L.Callback):
    """Records what stage 2 looks like when training starts, and counts training batches."""

    def __init__(self):
        self.batches = 0
        self.start: dict[str, torch.Tensor] = {}
        self.optimized: list[torch.Tensor] = []

    def on_train_start(self, trainer, pl_module):
        self.start = {k: v.detach().clone() for k, v in pl_module.net.state_dict().items()}
        self.start.update(theta=pl_module.net.theta.detach().clone(),
                          b=pl_module.net.b.detach().clone())
        self.optimized = [p for g in trainer.optimizers[0].param_groups for p in g["params"]]

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.batches += 1




@pytest.fixture(scope="module")
def stage1(tmp_path_factory):
    """A stage-1 VIN trained for one epoch on a tiny 8x8 set, saved as a checkpoint."""
    tmp = tmp_path_factory.mktemp("stage1")
    cfg = make_cfg(tmp / "data")
    dm = GridDataModule(cfg, ("train", "val"))
    L.seed_everything(0, verbose=False)
    vin = module_of(cfg, "vin")
    trainer = tiny_trainer()
    trainer.fit(vin, datamodule=dm)
    assert trainer.global_step == 5  # 40 maps / 8 per batch
    trainer.save_checkpoint(tmp / "vin.ckpt")
    return {"cfg": cfg, "dm": dm, "ckpt": tmp / "vin.ckpt", "tmp": tmp}


def test_stage2_loads_freezes_and_trains_the_rest(stage1):
    cfg, dm, ckpt = stage1["cfg"], stage1["dm"], stage1["ckpt"]
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    hj = module_of(cfg, "hjvin")
    transfer, probe = RewardTransfer(ckpt, transfer_vi=True, calibration_maps=16), Probe()
    trainer = tiny_trainer([transfer, probe])
    trainer.fit(hj, datamodule=dm)
    assert probe.batches == 5 and trainer.global_step == 5
    net = hj.net

    frozen = {f"{layer}.{p}": t for layer in ("h", "r")
              for p, t in getattr(net, layer).named_parameters()}
    assert set(frozen) == {"h.weight", "h.bias", "r.weight"}
    for name, tensor in frozen.items():
        assert torch.equal(tensor, saved[f"net.{name}"]), name  # unchanged by training
        assert not tensor.requires_grad, name

    optimized = {id(p) for g in trainer.optimizers[0].param_groups for p in g["params"]}
    assert optimized == {id(p) for p in probe.optimized}
    assert not optimized & {id(t) for t in frozen.values()}
    trainable = {id(p) for p in hj.parameters() if p.requires_grad}
    assert optimized == trainable  # everything else is trained
    assert {id(net.vi.q.weight), id(net.vi.w), id(net.fc.weight), id(net.theta)} <= optimized
    assert net.zero_level == "fixed" and id(net.b) not in optimized  # the default: c is fixed

    # transfer_vi: stage 2 started from the VIN's q, w, fc, and from the calibrated margin
    for name in ("vi.q.weight", "vi.w", "fc.weight"):
        assert torch.equal(probe.start[name], saved[f"net.{name}"]), name
    cal = transfer.report["calibration"]
    assert float(probe.start["theta"]) == pytest.approx(cal["theta"], rel=1e-6)
    assert float(probe.start["b"]) == pytest.approx(cal["b"], rel=1e-6, abs=1e-6)
    assert sorted(transfer.report["loaded"]) == sorted(
        ["h.weight", "h.bias", "r.weight", "vi.q.weight", "vi.w", "fc.weight"])

    # one epoch of stage 2 moved the trainable parts
    now = net.state_dict()
    for name in ("vi.q.weight", "vi.w", "fc.weight"):
        assert not torch.equal(now[name], probe.start[name]), name
    assert net.theta.item() != probe.start["theta"].item()
    # the fixed zero level: the cells with l < 0 are the ones calibrated, whatever theta became
    assert net.r_zero.item() == pytest.approx(cal["r_zero"])
    assert net.b.item() == probe.start["b"].item()


def test_monitor_splits_are_evaluated_every_epoch_and_logged(stage1):
    # the monitored split's numbers equal an evaluation of the trained net done here
    from hjvin.metrics.protocol import evaluate_policy
    from hjvin.metrics.rollout import greedy_policy

    cfg = make_cfg(stage1["tmp"] / "data", "eval.monitor_splits=[test]")
    dm = GridDataModule(cfg, ("train", "val", "test"))
    hj = module_of(cfg, "hjvin")
    trainer = tiny_trainer([RewardTransfer(stage1["ckpt"], calibration_maps=16)])
    trainer.fit(hj, datamodule=dm)
    logged = trainer.callback_metrics
    m = evaluate_policy(greedy_policy(hj.net, dm.data["test"]), dm.data["test"], 2.0)
    for key in ("accuracy", "success_rate", "violation_rate"):
        assert float(logged[f"monitor/test/{key}"]) == pytest.approx(m[key], abs=1e-6)
    assert float(logged["margin/theta"]) == pytest.approx(hj.net.theta.item())
    # the fixed zero level: bias = -theta * c, so l's zero stays at R = c
    assert float(logged["margin/bias"]) == pytest.approx(-hj.net.theta.item() * hj.net.r_zero.item())


def test_stage2_without_vi_transfer_keeps_its_own_q_w_fc(stage1):
    cfg, dm, ckpt = stage1["cfg"], stage1["dm"], stage1["ckpt"]
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    L.seed_everything(1, verbose=False)
    hj = module_of(cfg, "hjvin")
    own_q = hj.net.vi.q.weight.detach().clone()
    probe = Probe()
    trainer = tiny_trainer([RewardTransfer(ckpt, transfer_vi=False, calibration_maps=16), probe],
                           limit_train_batches=1, limit_val_batches=0)
    trainer.fit(hj, datamodule=dm)
    assert torch.equal(probe.start["vi.q.weight"], own_q)
    assert torch.equal(hj.net.h.weight, saved["net.h.weight"])
    assert not hj.net.h.weight.requires_grad


def fit_once(module, path: Path, dm) -> Path:
    trainer = tiny_trainer(limit_train_batches=1, limit_val_batches=0)
    trainer.fit(module, datamodule=dm)
    trainer.save_checkpoint(path)
    return path


def bad_checkpoint(which: str, stage1) -> Path:
    dm, tmp = stage1["dm"], stage1["tmp"]
    if which == "missing":
        return tmp / "missing.ckpt"
    if which == "garbage":
        path = tmp / "garbage.ckpt"
        path.write_bytes(b"not a checkpoint")
        return path
    if which == "hjvin":
        thesis = make_cfg(tmp / "data", "model.margin=thesis")
        return fit_once(module_of(thesis, "hjvin"), tmp / "hjvin.ckpt", dm)
    assert which == "shape"
    other = make_cfg(tmp / "data", "model.l_h=4")
    return fit_once(module_of(other, "vin"), tmp / "vin_lh4.ckpt", dm)


@pytest.mark.parametrize("which,match", [
    ("missing", "no such checkpoint"),
    ("garbage", "not a hjvin checkpoint"),
    ("hjvin", "not a VIN"),
    ("shape", "h.weight has shape"),
])
def test_bad_checkpoint_fails_before_any_training_step(which, match, stage1):
    path = bad_checkpoint(which, stage1)
    hj = module_of(stage1["cfg"], "hjvin")
    before = {k: v.clone() for k, v in hj.state_dict().items()}
    probe = Probe()
    trainer = tiny_trainer([RewardTransfer(path, calibration_maps=16), probe])
    with pytest.raises(ConfigError, match=match) as err:
        trainer.fit(hj, datamodule=stage1["dm"])
    assert "stage2.vin_checkpoint" in str(err.value)
    assert "\n" not in str(err.value).split(" (")[0]  # one line (before any nested detail)
    assert probe.batches == 0 and trainer.global_step == 0
    assert trainer.optimizers == []  # failed in setup, before the optimizer was built
    after = hj.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


# ---------------------------------------------------------------- the entry point


def run_train(tmp: Path, run: str, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "hjvin.train", "+experiment=smoke", f"data.dir={tmp / 'data'}",
           f"hydra.run.dir={tmp / run}", "trainer.enable_progress_bar=false", *extra]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.slow  # 35 s; test_evaluate_run and test_experiments train end to end in make test
def test_train_end_to_end(tmp_path, capsys):
    # the smoke experiment as `make run` runs it (about 10 s on one core)
    proc = run_train(tmp_path, "run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["status"] == "ok" and metrics["error"] is None
    rows = {(r["model"], r["split"]): r for r in metrics["results"]}
    assert set(rows) == {(m, s) for m in ("expert", "vin", "hjvin") for s in ("test", "detour")}
    for key, row in rows.items():
        rates = [row[k] for k in ("accuracy", "optimal_accuracy", "success_rate",
                                  "violation_rate", "timeout_rate")]
        assert all(0.0 <= x <= 1.0 for x in rates), (key, row)
        total = row["success_rate"] + row["violation_rate"] + row["timeout_rate"]
        assert total == pytest.approx(1.0), key
        assert row["n_trajectories"] > 0
        assert row["optimal_accuracy"] >= row["accuracy"] - 1e-12
    for split in ("test", "detour"):
        expert = rows[("expert", split)]
        assert expert["success_rate"] == 1.0 and expert["violation_rate"] == 0.0
        assert expert["accuracy"] == 1.0
    assert rows[("vin", "test")]["n_trajectories"] == 32 * 7  # n_test maps x 7 starts
    assert (tmp_path / "run" / "hjvin" / "transfer.json").is_file()
    # stage 2 alone from that VIN: the source is evaluated too, under its own display name
    vin = tmp_path / "run" / "vin" / "checkpoints" / "best.ckpt"
    proc = run_train(tmp_path, "stage2", "planner=[hjvin]", f"stage2.vin_checkpoint={vin}",
                     "eval.splits=[test]")
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = json.loads((tmp_path / "stage2" / "metrics.json").read_text())
    assert metrics["planners"] == {"vin": "VIN", "hjvin": "HJ-VIN", "expert": "Expert"}
    assert {r["model"] for r in metrics["results"]} == {"vin", "hjvin", "expert"}
    assert not (tmp_path / "stage2" / "vin").exists()  # the source was not trained again
    # the stage-2 probe on that run, with a config override: one report per learning rate and
    # network; a folder that is not a run, or a key the run's config lacks, is a one-line error
    from hjvin import stage2_probe

    stage2_probe.main([str(tmp_path / "run"), "model.lam=0.999", "--steps", "2", "--lr", "0.005",
                       "1e-4", "--control", "--val-maps", "4"])
    out = capsys.readouterr().out
    assert "lam 0.999" in out
    assert out.count("HJ-VIN, Adam lr") == 2 and out.count("VIN (control), Adam lr") == 2
    assert out.count("\n     2 ") == 4  # the last step of each of the four reports
    for bad, said in ((["nope"], "no .hydra/config.yaml"), ([str(tmp_path / "run"), "model.x=1"],
                                                             "model.x=1")):
        with pytest.raises(SystemExit) as stopped:
            stage2_probe.main(bad)
        assert stopped.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and said in err


@pytest.mark.parametrize("override,key", [
    ("model.k=0", "model.k"),
    ("model.lam=1.5", "model.lam"),
    ("stage2.vin_checkpoint={tmp}/missing.ckpt", "stage2.vin_checkpoint"),
    ("eval.monitor_splits=[train]", "eval.monitor_splits"),
])
def test_train_rejects_bad_values_in_one_line(tmp_path, override, key):
    proc = run_train(tmp_path, "run", override.format(tmp=tmp_path))
    assert proc.returncode != 0
    lines = [x for x in proc.stderr.strip().splitlines() if x.strip()]
    assert lines, "no error message on stderr"
    assert key in lines[-1] and lines[-1].startswith("error:"), lines[-1]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists()  # refused at validation, before Hydra made the folder
