"""The LightningModule that trains VIN or HJ-VIN by imitation (cross-entropy on expert actions)."""

from __future__ import annotations

import logging
import math
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F

from hjvin.datamodule import MapBatch
from hjvin.modules import HJVIN, VIN, Planner
from hjvin.rollout import evaluate_policy, greedy_policy

log = logging.getLogger(__name__)
MODEL_NAMES = {"vin": "VIN", "hjvin": "HJ-VIN"}
MONITORED = ("accuracy", "success_rate", "violation_rate")


def build_net(kind: str, model: dict[str, Any]) -> Planner:
    """VIN or HJ-VIN from the ``model`` config node (a plain dict)."""
    common = dict(k=int(model["k"]), l_h=model["l_h"], l_q=model["l_q"], w_init=model["w_init"],
                  reward_init=model.get("reward_init", "default"))
    if kind == "vin":
        return VIN(**common)
    if kind == "hjvin":
        return HJVIN(**common, margin=model["margin"], theta_init=model["theta_init"],
                     zero_level=model.get("zero_level", "learned"),  # older runs: learned
                     backup=model["backup"], failure_padding=model["failure_padding"],
                     lam=model["lam"] if model["lam_schedule"] == "fixed" else model["lam_start"])
    raise ValueError(f"model kind {kind!r}: must be vin or hjvin")


class PlannerModule(L.LightningModule):
    """Trains one planner. ``kind`` is "vin" or "hjvin"; ``model``/``optim`` are config dicts."""

    def __init__(self, kind: str, model: dict, optim: dict, eval: dict | None = None):
        super().__init__()
        self.save_hyperparameters()
        self.net = build_net(kind, model)
        self.eval_cfg = eval or {"horizon_factor": 2.0, "image_maps": 0}

    # --- lam schedule (METHOD.md 3): the gap to 1 halves every lam_halving_steps steps ---
    def lam_at(self, step: int) -> float:
        m = self.hparams.model
        if m["lam_schedule"] == "fixed":
            return float(m["lam"])
        lam = 1 - (1 - m["lam_start"]) * 0.5 ** (step / m["lam_halving_steps"])
        return float(min(lam, m["lam"]))

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if self.hparams.kind == "hjvin" and self.hparams.model["lam_schedule"] == "anneal":
            self.net.vi.lam.fill_(self.lam_at(self.global_step))

    def step(self, batch: MapBatch, stage: str) -> torch.Tensor:
        logits = self.net(batch.images, batch.map_index, batch.rows, batch.cols)
        loss = F.cross_entropy(logits, batch.actions)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"{MODEL_NAMES[self.hparams.kind]}: {stage} loss is {loss.item()} at step "
                f"{self.global_step} (epoch {self.current_epoch}); lower optim.lr or check the data"
            )
        acc = (logits.argmax(1) == batch.actions).float().mean()
        n = len(batch)
        sync = stage == "val"  # epoch-level: averaged over DDP ranks (no-op on one device)
        self.log(f"{stage}/loss", loss, batch_size=n, prog_bar=stage == "train", sync_dist=sync)
        self.log(f"{stage}/acc", acc, batch_size=n, prog_bar=True, sync_dist=sync)
        return loss

    def training_step(self, batch: MapBatch, batch_idx: int) -> torch.Tensor:
        loss = self.step(batch, "train")
        if self.hparams.kind == "hjvin":
            self.log("train/lam", self.net.vi.lam, batch_size=len(batch))
        return loss

    def validation_step(self, batch: MapBatch, batch_idx: int) -> None:
        self.step(batch, "val")

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking or self.trainer.datamodule is None:
            return
        data = self.trainer.datamodule.data

        def rollouts(split: str) -> dict:
            return evaluate_policy(greedy_policy(self.net, data[split]), data[split],
                                   self.eval_cfg["horizon_factor"])

        m = rollouts("val")
        self.log("val/success_rate", m["success_rate"], sync_dist=True)
        self.log("val/violation_rate", m["violation_rate"], sync_dist=True)
        # eval.monitor_splits: watch test / detour during training (logged only; checkpoints
        # are still chosen on val/acc), e.g. to see stage 2 trade safety for accuracy
        for split in self.eval_cfg.get("monitor_splits") or ():
            m = rollouts(split)
            for key in MONITORED:
                self.log(f"monitor/{split}/{key}", m[key], sync_dist=True)
        if self.hparams.kind == "hjvin":  # the margin l = theta * R + bias as training moves it
            self.log("margin/theta", self.net.theta.detach(), sync_dist=True)
            self.log("margin/bias", self.net.margin_bias().detach(), sync_dist=True)
        if self.eval_cfg.get("image_maps", 0) and self.logger is not None:
            from hjvin.plots import planner_figure  # matplotlib only when images are wanted

            fig = planner_figure(self.net, data["val"], range(self.eval_cfg["image_maps"]),
                                 self.eval_cfg["horizon_factor"])
            self.logger.experiment.add_figure("val/maps", fig, self.global_step)

    def configure_optimizers(self):
        o = self.hparams.optim
        params = [p for p in self.parameters() if p.requires_grad]  # frozen layers stay out
        if o["name"] == "rmsprop":
            opt = torch.optim.RMSprop(params, lr=o["lr"], eps=o["eps"])
        elif o["name"] == "adam":
            opt = torch.optim.Adam(params, lr=o["lr"], eps=o["eps"])
        else:
            raise ValueError(f"optim.name={o['name']!r}: must be rmsprop or adam")
        if o["scheduler"] == "none":
            return opt
        total = max(1, int(self.trainer.estimated_stepping_batches))
        cosine = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total))
        )
        return {"optimizer": opt, "lr_scheduler": {"scheduler": cosine, "interval": "step"}}


class EpochSummary(L.Callback):
    """One log line per epoch (progress without a progress bar, e.g. in sweeps and CI logs)."""

    def __init__(self, kind: str):
        self.kind = kind
        self.started = 0.0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        import time

        self.started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        import time  # runs after the epoch's validation, so its metrics are this epoch's

        m = trainer.callback_metrics
        keys = ("train/loss", "val/acc", "val/success_rate", "val/violation_rate",
                *sorted(k for k in m if k.startswith(("monitor/", "margin/"))))
        shown = " ".join(f"{k}={float(m[k]):.4f}" for k in keys if k in m)
        log.info("%s epoch %d/%d: %s (%.1f s)", MODEL_NAMES[self.kind], trainer.current_epoch + 1,
                 trainer.max_epochs, shown, time.perf_counter() - self.started)


def load_module(path, key: str = "eval.checkpoint") -> PlannerModule:
    """A trained planner from a checkpoint, or a one-line ConfigError naming ``key``."""
    from pathlib import Path

    from hjvin.config import ConfigError

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{key}={str(path)!r}: no such checkpoint file")
    try:
        return PlannerModule.load_from_checkpoint(path, map_location="cpu")
    except Exception as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"{key}={str(path)!r}: not a hjvin checkpoint ({first})") from None
