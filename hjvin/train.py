"""``python -m hjvin.train +experiment=case1``: stage 1 trains VIN, stage 2 trains HJ-VIN on top
of it (thesis 3.3), both are evaluated with the expert as a sanity row, and ``metrics.json`` is
written into the Hydra run folder. Restarted in the same folder, a run resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.datamodule import GridDataModule
from hjvin.datasets import DataParams
from hjvin.lit import EpochSummary, PlannerModule
from hjvin.results import RunRecord, run_dir, write_json_atomic
from hjvin.rollout import evaluate_policy, expert_table, greedy_policy
from hjvin.transfer import RewardTransfer, load_vin

log = logging.getLogger(__name__)
EVAL_SPLITS = ("test", "detour")


def validate(cfg: DictConfig) -> None:
    """Every key the run uses, checked before any work starts."""
    DataParams.from_config(cfg)
    C.check_int(cfg, "data.batch_size", 1)
    C.check_int(cfg, "model.k", 1, 1000)
    C.check_int(cfg, "model.l_h", 1)
    C.check_int(cfg, "model.l_q", 1)
    C.check_choice(cfg, "model.w_init", ("shift", "zeros", "default"))
    C.check_choice(cfg, "model.reward_init", ("obstacle", "default"))
    C.check_choice(cfg, "model.margin", ("calibrated", "thesis"))
    C.check_choice(cfg, "model.zero_level", ("fixed", "learned"))
    C.check_choice(cfg, "model.backup", ("safety", "reach_avoid"))
    C.check_choice(cfg, "model.lam_schedule", ("fixed", "anneal"))
    C.check_float(cfg, "model.lam", 0.0, 1.0, lo_open=True)
    C.check_float(cfg, "model.lam_start", 0.0, 1.0, lo_open=True)
    C.check_int(cfg, "model.lam_halving_steps", 1)
    C.check_int(cfg, "model.calibration.maps", 1)
    C.check_float(cfg, "model.calibration.headroom", 0.0, 1e6, lo_open=True)
    C.check_float(cfg, "model.calibration.obstacle_level", 0.0, 1e6, lo_open=True)
    C.check_float(cfg, "model.calibration.value_quantile", 0.0, 1.0)
    C.check_choice(cfg, "optim.name", ("rmsprop", "adam"))
    C.check_choice(cfg, "optim.scheduler", ("cosine", "none"))
    C.check_float(cfg, "optim.lr", 0.0, 10.0, lo_open=True)
    C.check_float(cfg, "stage2.lr", 0.0, 10.0, lo_open=True)
    C.check_int(cfg, "trainer.max_epochs", 1)
    C.check_int(cfg, "stage2.max_epochs", 1)
    C.check_int(cfg, "trainer.num_threads", 0)
    C.check_float(cfg, "eval.horizon_factor", 0.0, 1e3, lo_open=True)
    eval_splits(cfg)
    monitor_splits(cfg)
    ckpt = cfg.stage2.vin_checkpoint
    if ckpt is not None and not Path(ckpt).is_file():
        raise C.ConfigError(f"stage2.vin_checkpoint={ckpt!r}: no such checkpoint file")


def _split_list(cfg: DictConfig, key: str, empty_ok: bool) -> tuple[str, ...]:
    """The list of test / detour splits at ``key``, checked."""
    splits = tuple((OmegaConf.select(cfg, key) if empty_ok else C.get(cfg, key)) or ())
    if (not splits and not empty_ok) or any(s not in EVAL_SPLITS for s in splits):
        kind = "list" if empty_ok else "non-empty list"
        raise C.ConfigError(f"{key}={list(splits)}: must be a {kind} of test, detour")
    return splits


def eval_splits(cfg: DictConfig) -> tuple[str, ...]:
    """``eval.splits``: a non-empty list of test, detour."""
    return _split_list(cfg, "eval.splits", empty_ok=False)


def monitor_splits(cfg: DictConfig) -> tuple[str, ...]:
    """``eval.monitor_splits``: a (possibly empty) list of test, detour."""
    return _split_list(cfg, "eval.monitor_splits", empty_ok=True)


def stage_trainer(cfg: DictConfig, out: Path, kind: str, max_epochs: int, callbacks: list):
    checkpoints = ModelCheckpoint(dirpath=out / kind / "checkpoints", filename="best",
                                  monitor="val/acc", mode="max", save_last=True)
    t = cfg.trainer
    trainer = L.Trainer(
        max_epochs=max_epochs, accelerator=t.accelerator, devices=t.devices, strategy=t.strategy,
        deterministic=t.deterministic, log_every_n_steps=t.log_every_n_steps,
        enable_progress_bar=t.enable_progress_bar, limit_train_batches=t.limit_train_batches,
        limit_val_batches=t.limit_val_batches, gradient_clip_val=t.gradient_clip_val,
        logger=TensorBoardLogger(save_dir=str(out), name="tb", version=kind),
        callbacks=[checkpoints, EpochSummary(kind), *callbacks], default_root_dir=str(out / kind),
        enable_model_summary=False, num_sanity_val_steps=0,
    )
    return trainer, checkpoints


def stage1_checkpoint(cfg: DictConfig, out: Path) -> str:
    """The VIN that stage 2 starts from: ``stage2.vin_checkpoint``, else this run's stage 1."""
    return cfg.stage2.vin_checkpoint or json.loads((out / "vin" / "done.json").read_text())["best"]


def fit_stage(cfg: DictConfig, dm: GridDataModule, out: Path, kind: str) -> Path:
    """Train one stage (resuming from ``last.ckpt`` if present); return the best checkpoint."""
    done = out / kind / "done.json"
    if done.exists():  # finished before an interruption: keep it
        return Path(json.loads(done.read_text())["best"])
    model = OmegaConf.to_container(cfg.model, resolve=True)
    optim = OmegaConf.to_container(cfg.optim, resolve=True)
    callbacks, max_epochs = [], cfg.trainer.max_epochs
    if kind == "hjvin":
        optim["lr"] = cfg.stage2.lr
        max_epochs = cfg.stage2.max_epochs
        vin_ckpt = stage1_checkpoint(cfg, out)
        load_vin(vin_ckpt)  # a bad checkpoint fails here, before any training
        cal = cfg.model.calibration
        callbacks.append(RewardTransfer(vin_ckpt, cfg.model.transfer_vi, cal.maps, cal.headroom,
                                        cal.obstacle_level, cal.value_quantile, bool(cal.floor)))
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = PlannerModule(kind, model, optim, OmegaConf.to_container(cfg.eval, resolve=True))
    trainer, checkpoints = stage_trainer(cfg, out, kind, max_epochs, callbacks)
    last = out / kind / "checkpoints" / "last.ckpt"
    trainer.fit(module, datamodule=dm, ckpt_path=str(last) if last.exists() else None)
    if trainer.interrupted:  # Ctrl-C: Lightning returns normally; the stage is not done
        raise KeyboardInterrupt(f"{kind} stage interrupted; rerun in {out} to resume")
    best = Path(checkpoints.best_model_path or last)
    if callbacks:
        write_json_atomic(out / kind / "transfer.json", callbacks[0].report)
    score = float(checkpoints.best_model_score or math.nan)
    write_json_atomic(done, {"best": str(best), "best_val_acc": score})
    return best


def evaluate_all(cfg: DictConfig, datasets: dict, record: RunRecord, nets: dict) -> None:
    """Expert sanity rows, then each trained net, on every split in ``datasets``."""
    corner = cfg.data.corner_cutting
    hf = C.check_float(cfg, "eval.horizon_factor", 0.0, 1e3, lo_open=True)
    for split, data in datasets.items():
        record.add("expert", split, evaluate_policy(expert_table(data, corner), data, hf, corner))
        for name, net in nets.items():
            m = evaluate_policy(greedy_policy(net, data), data, hf, corner)
            record.add(name, split, m)
            log.info("%s on %s: %s", name, split, {k: round(v, 4) for k, v in m.items()})


def log_hparams(cfg: DictConfig, out: Path, record: RunRecord) -> None:
    """Hyperparameters with final metrics, for TensorBoard's HParams tab."""
    from torch.utils.tensorboard import SummaryWriter

    flat = {}
    for key in ("seed", "name", "data.grid_size", "data.n_train", "data.batch_size", "model.k",
                "model.lam", "model.margin", "model.backup", "model.failure_padding",
                "model.lam_schedule", "optim.lr", "trainer.max_epochs"):
        flat[key] = OmegaConf.select(cfg, key)
    metrics = {f"hp/{r['model']}/{r['split']}/{m}": r[m] for r in record.payload["results"]
               for m in ("accuracy", "success_rate", "violation_rate")}
    with SummaryWriter(str(out / "tb" / "hparams")) as writer:
        writer.add_hparams(flat, metrics, run_name=".")


def run(cfg: DictConfig) -> float:
    """One job: returns HJ-VIN's success rate on the first eval split (for sweepers)."""
    out = run_dir()
    record = RunRecord(cfg, out / "metrics.json")
    try:
        validate(cfg)
        if cfg.trainer.num_threads:
            torch.set_num_threads(cfg.trainer.num_threads)
        extra = dict.fromkeys((*cfg.eval.splits, *monitor_splits(cfg)))  # ordered, no repeats
        dm = GridDataModule(cfg, splits=("train", "val", *extra))
        dm.setup()
        if cfg.stage2.vin_checkpoint is None:
            fit_stage(cfg, dm, out, "vin")
        hj_best = fit_stage(cfg, dm, out, "hjvin")
        nets = {"vin": load_vin(stage1_checkpoint(cfg, out)),
                "hjvin": PlannerModule.load_from_checkpoint(hj_best, map_location="cpu").net}
        evaluate_all(cfg, {s: dm.data[s] for s in cfg.eval.splits}, record, nets)
        record.finish()
        log_hparams(cfg, out, record)
    except Exception as err:
        record.finish(err)
        if HydraConfig.get().mode == RunMode.MULTIRUN:  # one failed job must not end the sweep
            log.error("job failed (recorded in %s): %s", record.path, err)
            return float("nan")
        if isinstance(err, C.ConfigError | FileNotFoundError):
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
        raise
    rows = [r for r in record.payload["results"] if r["model"] == "hjvin"]
    return rows[0]["success_rate"] if rows else float("nan")


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    return run(cfg)


if __name__ == "__main__":
    main()
