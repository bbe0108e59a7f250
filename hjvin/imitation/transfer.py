"""Two-stage training (thesis 3.3): load the stage-1 VIN's h and r into HJ-VIN, freeze them,
and set the safety margin from the VIN's reward and value statistics.

In the spirit of Lightning's ``BaseFinetuning``: frozen layers have ``requires_grad=False``
before ``configure_optimizers`` runs, so they never enter the optimizer.
"""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
import numpy as np
import torch

from hjvin.core.errors import ConfigError
from hjvin.data.splits import GridData
from hjvin.planners.networks import FIT, HJVIN, VIN
from hjvin.worlds.gridworld import network_input

log = logging.getLogger(__name__)

FROZEN = ("h", "r")  # the layers that map the input image to the reward R
VI_PARTS = ("vi.q", "vi.w", "vi.w_logits", "fc")  # optionally initialised from the VIN, left trainable


def transfer_line(report: dict) -> str:
    """The stage-2 report in one readable line: what was loaded and frozen, then the margin's
    calibration, numbers to 4 significant digits (the record and transfer.json keep them all)."""
    def say(value):
        if isinstance(value, float):
            return f"{value:.4g}"
        if isinstance(value, list | tuple):
            return ",".join(map(str, value))
        return str(value)

    calibration = report.get("calibration") or {}
    words = [f"{k}={say(v)}" for k, v in report.items() if k != "calibration"]
    words += [f"{k}={say(v)}" for k, v in calibration.items()]
    return " ".join(words)


def load_source(path: str | Path) -> VIN:
    """The stage-1 VIN a transfer starts from, or a one-line ConfigError saying what is wrong."""
    from hjvin.imitation.lit import load_module

    module = load_module(path, "stage2.vin_checkpoint")
    if not isinstance(module.net, VIN):
        raise ConfigError(f"stage2.vin_checkpoint={str(path)!r}: holds a "
                          f"{type(module.net).__name__} ({module.hparams.name}), not a VIN")
    return module.net


def _quantile(x: torch.Tensor, q: float) -> float:
    return float(np.quantile(x.double().numpy(), q))


SOURCES = ("obstacles", "fitted", "reward")  # model.calibration.source


def fit_kernel(reward: torch.Tensor, obstacle: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """The FIT x FIT kernel k (``1 x 1 x FIT x FIT``) whose conv(R, k) + beta best predicts -1 on
    obstacles and +1 on free cells among ``cells`` (least squares over the calibration maps;
    replicate padding as :meth:`hjvin.planners.networks.HJVIN.aligned`)."""
    n, half = FIT * FIT, FIT // 2
    padded = torch.nn.functional.pad(reward, (half,) * 4, mode="replicate")
    taps = torch.nn.functional.unfold(padded, FIT).transpose(1, 2)  # B x HW x n
    x = taps.reshape(-1, n)[cells.flatten()].double()
    x = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], 1)
    y = torch.where(obstacle.flatten()[cells.flatten()], -1.0, 1.0).double()[:, None]
    solution = torch.linalg.lstsq(x, y).solution
    return solution[:n, 0].to(reward.dtype).view(1, 1, FIT, FIT)


def otsu_threshold(x: torch.Tensor, bins: int = 256) -> float:
    """The threshold that splits the values ``x`` into two groups of least within-group
    variance (Otsu's method on a ``bins``-bin histogram)."""
    x = x.double().flatten()
    lo, hi = float(x.min()), float(x.max())
    if hi <= lo:
        return lo
    counts = torch.histc(x, bins, lo, hi)
    centres = lo + (torch.arange(bins, dtype=torch.float64) + 0.5) * (hi - lo) / bins
    w0 = counts.cumsum(0)[:-1]
    w1 = counts.sum() - w0
    m0 = (counts * centres).cumsum(0)[:-1] / w0.clamp(min=1)
    m1 = ((counts * centres).sum() - (counts * centres).cumsum(0)[:-1]) / w1.clamp(min=1)
    between = w0 * w1 * (m0 - m1) ** 2
    i = int(between.argmax())
    return float(lo + (i + 1) * (hi - lo) / bins)


def learned_failure_set(reward: torch.Tensor, value: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The cells a VIN's own reward and value mark as failures, with no label read: R split in
    two by :func:`otsu_threshold`, and the failure side is the group of lower mean value V
    (whichever sign the VIN gave its reward, it plans away from what it values least)."""
    cells = ~goal
    t = otsu_threshold(reward[cells])
    high = reward >= t
    v_high, v_low = value[high & cells], value[~high & cells]
    if not len(v_high) or not len(v_low):
        return torch.zeros_like(high)
    return ~high if float(v_low.mean()) <= float(v_high.mean()) else high


@torch.no_grad()
def calibrate_margin(hjvin: HJVIN, vin: VIN, images: torch.Tensor, headroom: float = 1.25,
                     obstacle_level: float = 0.05, value_quantile: float = 1.0,
                     floor: bool = True, reward_quantile: float = 0.05,
                     source: str = "obstacles") -> dict:
    """Set l = theta * R + b from the stage-1 VIN's reward R and value V on ``images``.

    Free cells (from the ``reward_quantile`` of their R up) get l >= ``level`` = headroom x the
    ``value_quantile`` of V on non-obstacle cells, so that min(l, max_a Q) leaves value
    iteration alone there; obstacles (up to the 1 - ``reward_quantile`` of their R) get
    l <= -obstacle_level x level. Why these levels: docs/method.md#the-margin.

    ``source``: which cells count as obstacles here. ``obstacles``: the input's obstacle
    channel, the failure set HJ analysis assumes known (a declared variant: the calibration
    reads the training maps' obstacles). ``fitted``: the same, with the margin read from
    conv(R, k), k a 3x3 kernel fitted to that channel (:func:`fit_kernel`), for a VIN whose R
    marks obstacles one cell off. ``reward``: the cells the VIN's own reward and value
    mark (:func:`learned_failure_set`), so the margin comes from the learned reward alone, as
    the thesis claims. At test time every margin reads R only.
    """
    if source not in SOURCES:
        raise ConfigError(f"model.calibration.source={source!r}: must be {' or '.join(SOURCES)}")
    out = vin.plan(images)
    reward, value = hjvin.margin_source(images, out["reward"]), out["value"]  # h, r are the VIN's
    goal = images[:, 1:2] > 0
    if source == "fitted":
        hjvin.l_kernel.copy_(fit_kernel(reward, images[:, 0:1] > 0.5, ~goal))
        hjvin.l_fitted.fill_(True)
        reward = hjvin.aligned(reward)
    obstacle = images[:, 0:1] > 0.5 if source != "reward" else \
        learned_failure_set(reward, value, goal)
    free = ~obstacle & ~goal
    r_obs, r_free = reward[obstacle], reward[free]
    # a VIN may reward obstacles above free cells (its w is free to flip the sign): take the
    # percentiles on the sides that face each other (sign -1: 5th of obstacles, 95th of free)
    sign = 1.0 if float(r_free.mean()) >= float(r_obs.mean()) else -1.0
    r_obs_hi = sign * _quantile(sign * r_obs, 1 - reward_quantile)
    r_free_lo = sign * _quantile(sign * r_free, reward_quantile)
    if sign * r_obs_hi >= sign * r_free_lo:  # the reward does not separate the two sets cleanly
        log.warning("stage-1 reward overlaps on obstacles and free cells; using class means")
        r_obs_hi, r_free_lo = float(r_obs.mean()), float(r_free.mean())
    level = headroom * max(_quantile(value[~obstacle], value_quantile), 1.0)
    gap = r_free_lo - r_obs_hi  # negative theta when obstacles are rewarded above free cells
    theta = level * (1 + obstacle_level) / (gap if abs(gap) > 1e-6 else 1e-6)
    b = level - theta * r_free_lo
    truth = images[:, 0:1] > 0.5  # reported, not used, where the source is the reward
    stats = {
        "source": source,
        "failure_set_agreement": float((obstacle == truth).float().mean()),
        "reward_obstacle_mean": float(r_obs.mean()),
        "reward_free_mean": float(r_free.mean()),
        "value_level": level,
        "theta": theta,
        "b": b,
        "kappa": level,
    }
    hjvin.theta.fill_(theta)
    hjvin.b.fill_(b)
    stats["r_zero"] = -b / theta  # l = theta * (R - c) = theta * R + b: the same margin
    hjvin.r_zero.fill_(stats["r_zero"])
    hjvin.kappa.fill_(level)
    stats["l_floor"] = -obstacle_level * level if floor else None  # None: l stays linear
    hjvin.l_floor.fill_(stats["l_floor"] if floor else float("-inf"))
    return stats


def start_stage2(net: HJVIN, vin: VIN, train: GridData, transfer_vi: bool = True,
                 calibration_maps: int = 256, **calibration) -> dict:
    """Stage 2's starting point, in place: copy h, r (and, with ``transfer_vi``, q, w, fc) from
    ``vin`` into ``net``, freeze h and r, and calibrate the margin (keyword arguments of
    :func:`calibrate_margin`) on the first ``calibration_maps`` maps of ``train``. Returns what
    was loaded, frozen and calibrated."""
    parts = FROZEN + (VI_PARTS if transfer_vi else ())
    source = vin.state_dict()
    target = net.state_dict()
    loaded = {}
    for name, tensor in source.items():
        if name.split(".")[0] in parts or ".".join(name.split(".")[:2]) in parts:
            if target[name].shape != tensor.shape:
                raise ConfigError(
                    f"stage2.vin_checkpoint: {name} has shape {tuple(tensor.shape)}, HJ-VIN "
                    f"expects {tuple(target[name].shape)} (model.l_h / model.l_q differ?)"
                )
            loaded[name] = tensor
    net.load_state_dict(loaded, strict=False)
    for name in FROZEN:
        getattr(net, name).requires_grad_(False)
    report = {"loaded": sorted(loaded), "frozen": list(FROZEN)}
    if net.margin == "calibrated":
        n = min(calibration_maps, train.n_maps)
        images = torch.from_numpy(network_input(train.obstacles[:n], train.goals[:n]))
        report["calibration"] = calibrate_margin(net, vin, images, **calibration)
    return report


class RewardTransfer(L.Callback):
    """At the start of stage 2, :func:`start_stage2` from the VIN at ``source_checkpoint`` on the
    run's training split."""

    def __init__(self, source_checkpoint: str | Path, transfer_vi: bool = True,
                 calibration_maps: int = 256, **calibration):
        self.source_checkpoint = source_checkpoint
        self.transfer_vi = transfer_vi
        self.calibration_maps = calibration_maps
        self.calibration = calibration
        self.report: dict = {}

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self.report = start_stage2(pl_module.net, load_source(self.source_checkpoint),
                                   trainer.datamodule.data["train"], self.transfer_vi,
                                   self.calibration_maps, **self.calibration)
        log.info("stage 2 from %s: %s", self.source_checkpoint, transfer_line(self.report))
        if trainer.logger is not None and "calibration" in self.report:  # any logger (tb, csv)
            trainer.logger.log_metrics({f"calibration/{key}": value for key, value
                                        in self.report["calibration"].items()
                                        if isinstance(value, int | float)},
                                       step=0)
