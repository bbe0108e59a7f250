"""Every key a training config uses, checked before any work starts (one-line ConfigErrors
naming the key and value): what ``python -m hjvin.train`` checks first, and what
``python -m hjvin.stage2_probe`` checks of a run's config after its overrides."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from hjvin import config as C
from hjvin.filters import FILTERS, NO_FILTER
from hjvin.imitation.fitting import check_callbacks, check_logger, check_trainer
from hjvin.imitation.scoring import eval_options
from hjvin.imitation.transfer import SOURCES
from hjvin.metrics.protocol import shield_guard
from hjvin.planners.networks import HJ_BACKUPS, W_FORMS
from hjvin.planners.registry import PlannerSpec, planner_specs


def validate(cfg: DictConfig) -> list[PlannerSpec]:
    """Every key the run uses, checked before any work starts; returns the planners."""
    C.check_int(cfg, "seed", 0)
    C.data_params(cfg)
    C.check_int(cfg, "data.batch_size", 1)
    C.check_int(cfg, "model.k", 1, 1000)
    C.check_int(cfg, "model.l_h", 1)
    C.check_int(cfg, "model.l_q", 1)
    C.check_choice(cfg, "model.w_init", ("shift", "zeros", "default"))
    C.check_choice(cfg, "model.w_form", W_FORMS)
    C.check_choice(cfg, "model.reward_init", ("obstacle", "default"))
    C.check_choice(cfg, "model.margin", ("calibrated", "thesis"))
    C.check_choice(cfg, "model.zero_level", ("fixed", "learned"))
    C.check_choice(cfg, "model.backup", HJ_BACKUPS)
    C.check_choice(cfg, "model.shield", (NO_FILTER, *FILTERS))
    C.check_float(cfg, "model.backup_slip", 0.0, 1.0)
    C.check_choice(cfg, "model.lam_schedule", ("fixed", "anneal"))
    C.check_float(cfg, "model.lam", 0.0, 1.0, lo_open=True)
    C.check_float(cfg, "model.lam_start", 0.0, 1.0, lo_open=True)
    C.check_int(cfg, "model.lam_halving_steps", 1)
    C.check_float(cfg, "model.failure_gap", 0.0, 1e6, lo_open=True)
    C.check_int(cfg, "model.calibration.maps", 1)
    C.check_choice(cfg, "model.calibration.source", SOURCES)
    C.check_float(cfg, "model.calibration.headroom", 0.0, 1e6, lo_open=True)
    C.check_float(cfg, "model.calibration.obstacle_level", 0.0, 1e6, lo_open=True)
    C.check_float(cfg, "model.calibration.value_quantile", 0.0, 1.0)
    C.check_float(cfg, "model.calibration.reward_quantile", 0.0, 0.5)
    C.check_choice(cfg, "optim.name", ("rmsprop", "adam"))
    C.check_choice(cfg, "optim.scheduler", ("cosine", "none"))
    C.check_float(cfg, "optim.lr", 0.0, 10.0, lo_open=True)
    C.check_int(cfg, "optim.restart", 0)
    C.check_int(cfg, "optim.restarts", 0)
    C.check_float(cfg, "optim.restart_below", 0.0, 1.0)
    C.check_float(cfg, "stage2.lr", 0.0, 10.0, lo_open=True)
    check_trainer(cfg)  # the trainer, logger and callbacks nodes check their own keys
    check_logger(cfg)
    check_callbacks(cfg)
    C.check_int(cfg, "stage2.max_epochs", 1)
    options = eval_options(cfg, [s.name for s in planner_specs(cfg)])
    C.eval_splits(cfg)
    C.monitor_splits(cfg)
    C.plan_sizes(cfg)
    ckpt = cfg.stage2.vin_checkpoint
    if ckpt is not None and not Path(ckpt).is_file():
        raise C.ConfigError(f"stage2.vin_checkpoint={ckpt!r}: no such checkpoint file")
    specs = planner_specs(cfg)
    nets = {spec.name: spec.build() for spec in specs}  # a bad planner argument fails here
    if options.shield is not None:  # eval.shield=margin on a VIN-only run: before training
        shield_guard(nets, options.shield, options.shield_from)
    return specs
