"""The LightningModule that trains any registered planner by imitation (cross-entropy on the
expert's actions), with per-epoch rollouts on the validation maps under the data's own rules."""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from lightning.pytorch.callbacks import TQDMProgressBar
from tqdm import tqdm

from hjvin.filters.diagnostics import margin_errors
from hjvin.imitation.batches import MapBatch
from hjvin.imitation.highway import highway_loss, hop_distances
from hjvin.imitation.loader import not_a_checkpoint, read_checkpoint
from hjvin.metrics.protocol import evaluate_policy
from hjvin.metrics.rollout import greedy_policy, margin_table
from hjvin.metrics.schema import HEADLINE
from hjvin.planners.contracts import NO_FILTER, Diagnosed, PlannerNet, Scheduled, own_filter
from hjvin.planners.registry import build_net

log = logging.getLogger(__name__)
# A train loss this many times its first value (or a uniform guess's, ln 8, if that is larger)
# has blown up: Adam at optim.lr=10, or model.k=1000 on 8x8, drive it to 1e19-1e27 and leave a
# constant policy that would otherwise be recorded as ok.
BLOW_UP = 100.0


class PlannerModule(L.LightningModule):
    """Trains one planner. ``name``: its registry name; ``net``: its config node (``_target_``
    and arguments); ``optim``, ``eval``: the optim and eval config nodes (plain dicts)."""

    def __init__(self, name: str, net: dict, optim: dict, eval: dict, display: str | None = None):
        super().__init__()
        self.save_hyperparameters()
        self.net = build_net(net, f"planner.{name}.net")
        self.display = display or name
        self.eval_cfg = eval
        self.first_loss: float | None = None  # the blow-up reference; kept in checkpoints
        self.lr_key = "optim.lr"  # the learning rate's config key, that a blow-up names
        self.val_policy: dict[int, Any] = {}  # this validation's greedy policy, map by map

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["first_loss"] = self.first_loss

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        self.first_loss = checkpoint.get("first_loss")

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> None:
        if isinstance(self.net, Scheduled):  # e.g. HJ-VIN's lam annealing
            self.net.schedule(self.global_step)

    def logits(self, batch: MapBatch, stage: str) -> torch.Tensor:
        """The planner's logits at the batch's labelled states. In validation, from the same
        plan, the greedy policy of the batch's maps is kept for the epoch's rollouts: one value
        iteration a map instead of two (at 64x64 that second pass was 4 s an epoch)."""
        if own_filter(self.net) != NO_FILTER:  # HJ-VIN's own filter: the label kept
            return self.net(batch.images, batch.map_index, batch.rows, batch.cols, batch.actions)
        if stage != "val" or not isinstance(self.net, PlannerNet):  # a bare net: forward only
            return self.net(batch.images, batch.map_index, batch.rows, batch.cols)
        plan = self.net.plan(batch.images)
        policy = self.net.logits_everywhere(plan).argmax(1).cpu().numpy()
        self.val_policy.update(zip(batch.maps.tolist(), policy, strict=True))
        return self.net.logits_at(plan, batch.map_index, batch.rows, batch.cols)

    def highway_weight(self) -> float:
        """``optim.highway``: the weight of the highway loss (:mod:`hjvin.imitation.highway`)."""
        return float(self.hparams.optim.get("highway", 0.0) or 0.0)

    @staticmethod
    def hops(batch: MapBatch) -> torch.Tensor:
        """``S``: each labelled state's hop distance to the goal (the collate's, else computed)."""
        if batch.hops is not None:
            return batch.hops
        return hop_distances(batch.images)[batch.map_index, batch.rows, batch.cols]

    def curriculum_reach(self, images: torch.Tensor) -> float | None:
        """``optim.curriculum`` (E epochs): the hop distance up to which training states count,
        growing linearly from 2 at the start to the map's width plus height after E epochs
        (None: every state counts). Near the goal an action needs one step of planning, so the
        value kernel's moves are learned there first."""
        epochs = float(self.hparams.optim.get("curriculum", 0) or 0)
        if not epochs:
            return None
        batches = max(1, int(self.trainer.num_training_batches or 1))
        progress = (self.global_step / batches) / epochs
        if progress >= 1:
            return None
        return 2 + progress * sum(images.shape[-2:])

    def step(self, batch: MapBatch, stage: str) -> torch.Tensor:
        reach = self.curriculum_reach(batch.images) if stage == "train" else None
        near = None
        if reach is not None:  # the states beyond the curriculum's reach drop out of this step
            near = self.hops(batch) <= reach
        if near is not None and bool(near.any()):
            batch = MapBatch(batch.images, batch.map_index[near], batch.rows[near],
                             batch.cols[near], batch.actions[near], batch.optimal[near],
                             batch.maps, self.hops(batch)[near])
        highway = self.highway_weight() if stage == "train" else 0.0
        if highway:
            plan = self.net.plan(batch.images, iterates=True)
            logits = self.net.logits_at(plan, batch.map_index, batch.rows, batch.cols)
            extra = highway_loss(self.net.fc, plan["q_iterates"], batch.map_index, batch.rows,
                                 batch.cols, batch.actions, self.hops(batch))
            self.log("train/highway", extra, batch_size=len(batch))
        else:
            logits = self.logits(batch, stage)
        loss = F.cross_entropy(logits, batch.actions)
        if stage == "train" and self.first_loss is None:
            self.first_loss = loss.item()
        bound = BLOW_UP * max(math.log(logits.shape[1]), self.first_loss or 0.0)  # log A: chance
        if not torch.isfinite(loss) or (stage == "train" and loss.item() > bound):
            what = (f"is {loss.item()}" if not torch.isfinite(loss) else
                    f"blew up to {loss.item():.3g} (over {BLOW_UP:.0f}x its first value)")
            raise FloatingPointError(
                f"{self.display}: {stage} loss {what} at step {self.global_step} (epoch "
                f"{self.current_epoch + 1}); lower {self.lr_key} (or model.k) or check the data"
            )
        if highway:
            loss = loss + highway * extra
        acc = (logits.argmax(1) == batch.actions).float().mean()
        n = len(batch)
        sync = stage == "val"  # epoch-level: averaged over DDP ranks (no-op on one device)
        self.log(f"{stage}/loss", loss, batch_size=n, prog_bar=stage == "train", sync_dist=sync)
        self.log(f"{stage}/acc", acc, batch_size=n, prog_bar=True, sync_dist=sync)
        return loss

    def training_step(self, batch: MapBatch, batch_idx: int) -> torch.Tensor:
        return self.step(batch, "train")

    def on_validation_epoch_start(self) -> None:
        self.val_policy = {}

    def validation_step(self, batch: MapBatch, batch_idx: int) -> None:
        self.step(batch, "val")

    def greedy(self, data, split: str):
        """The greedy policy on a split's maps: the validation steps' where they planned every
        map of it (not under limit_val_batches, nor on one DDP rank's share), else planned here."""
        n = data[split].n_maps
        if split == "val" and len(self.val_policy) == n and n:
            return np.stack([self.val_policy[i] for i in range(n)])
        return greedy_policy(self.net, data[split])

    def on_validation_epoch_end(self) -> None:
        if self.trainer.sanity_checking or self.trainer.datamodule is None:
            return
        data = self.trainer.datamodule.data

        def rollouts(split: str) -> dict:  # judged by the split's own World
            return evaluate_policy(self.greedy(data, split), data[split],
                                   self.eval_cfg["horizon_factor"])

        m = rollouts("val")
        self.log("val/success_rate", m["success_rate"], sync_dist=True)
        self.log("val/violation_rate", m["violation_rate"], sync_dist=True)
        # eval.monitor_splits: watch test / detour during training (logged only; checkpoints
        # are still chosen on val/acc), e.g. to see stage 2 trade safety for accuracy
        for split in self.eval_cfg.get("monitor_splits") or ():
            m = rollouts(split)
            for key in HEADLINE:
                self.log(f"monitor/{split}/{key}", m[key], sync_dist=True)
        diagnostics = self.net.diagnostics() if isinstance(self.net, Diagnosed) else {}  # lam, margin
        margin = margin_table(self.net, data["val"])
        if margin is not None:  # how the margin classifies the true maps (hjvin/filters/diagnostics.py)
            errors = margin_errors(margin, data["val"].obstacles, data["val"].goals)
            diagnostics |= {f"margin/{k.removeprefix('margin_')}": v for k, v in errors.items()}
        for key, value in diagnostics.items():
            self.log(key, value, sync_dist=True)
        if self.eval_cfg.get("image_maps", 0) and self.trainer.is_global_zero and hasattr(
                getattr(self.logger, "experiment", None), "add_figure"):  # TensorBoard's (not CSV)
            # rank 0 only: ddp's other workers hold a dummy writer that would never close a figure
            from hjvin.reporting.pictures import planner_figure  # matplotlib only when images are wanted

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
    """One log line per epoch (progress without a progress bar, e.g. in sweeps and CI logs),
    headed by ``display``: by default the trained planner's display name."""

    def __init__(self, display: str | None = None):
        self.display = display
        self.started = 0.0
        self.log_to = log_destinations()  # where the launching process logs (for ddp's workers)

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if self.display is None:
            self.display = getattr(pl_module, "display", type(pl_module).__name__)
        if trainer.global_rank == 0:  # a worker ddp spawned logs nowhere until told
            log_like_the_launcher(*self.log_to)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        m = trainer.callback_metrics  # after the epoch's validation: its metrics are this epoch's
        keys = ("train/loss", "val/acc", "val/success_rate", "val/violation_rate",
                *sorted(k for k in m if k.startswith(("monitor/", "margin/"))))
        shown = " ".join(f"{k}={float(m[k]):.4f}" for k in keys if k in m)
        with bar_aside(trainer):
            log.info("%s epoch %d/%d: %s (%.1f s)", self.display, trainer.current_epoch + 1,
                     trainer.max_epochs, shown, time.perf_counter() - self.started)


def log_destinations() -> tuple[list[str], str | None]:
    """The root logger's files (Hydra's ``train.log``) and its format, in this process."""
    handlers = logging.getLogger().handlers
    files = [h.baseFilename for h in handlers if isinstance(h, logging.FileHandler)]
    shown = next((h.formatter for h in handlers if h.formatter is not None), None)
    return files, getattr(shown, "_fmt", None)


def log_like_the_launcher(files: list[str], fmt: str | None) -> None:
    """In a process whose root logger has no handler (a worker that ``trainer=ddp`` spawned, a
    fresh interpreter): log as the process that launched it did, to its files and the console,
    so that the epoch lines reach ``train.log``. Elsewhere nothing changes."""
    root = logging.getLogger()
    if root.handlers:
        return
    formatter = logging.Formatter(fmt) if fmt else None
    for handler in [*(logging.FileHandler(f, mode="a") for f in files), logging.StreamHandler()]:
        handler.setFormatter(formatter)
        root.addHandler(handler)
    root.setLevel(logging.INFO)
    for name in ("lightning.pytorch", "lightning.fabric", "lightning"):  # as fitting.quiet_lightning
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*treespec.*LeafSpec.*")
    warnings.filterwarnings("ignore", message=r".*smaller than the logging interval.*")


def bar_aside(trainer: L.Trainer):
    """Where the trainer draws a progress bar (tqdm's, on a terminal): a context in which the
    bars are cleared, so that a line written to the terminal starts a line of its own, and
    drawn again below it after; elsewhere nothing."""
    bar = getattr(trainer, "progress_bar_callback", None)
    if isinstance(bar, TQDMProgressBar) and bar.is_enabled:
        return tqdm.external_write_mode(file=sys.stderr)
    return contextlib.nullcontext()


def load_module(path, key: str = "eval.checkpoint") -> PlannerModule:
    """A trained planner from a checkpoint, or a one-line ConfigError naming ``key``.

    The file is read by :func:`hjvin.imitation.loader.read_checkpoint` (``weights_only=True``),
    and the module is rebuilt by hand rather than by Lightning's ``load_from_checkpoint``: its
    net node goes through the registry (``build_net``), which instantiates nothing a file
    names."""
    hp, ckpt = read_checkpoint(path, key)
    display = hp.get("display")
    module = PlannerModule(hp["name"], hp["net"], hp["optim"], hp["eval"],
                           display if isinstance(display, str) else None)
    try:
        module.load_state_dict(ckpt["state_dict"])
    except RuntimeError as err:
        raise not_a_checkpoint(Path(path), key, " ".join(str(err).split())[:300]) from None
    module.on_load_checkpoint(ckpt)
    return module
