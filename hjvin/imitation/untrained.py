"""The untrained row: every planner of a run as its training starts, before any step.

A claim about learning is only as good as what the start already does. Each scratch planner is
built exactly as :func:`hjvin.imitation.stages.fit_planner` builds it (the same seed, the same
constructor), and each transfer planner (HJ-VIN) is built from the untrained source with the
same transfer and margin calibration as stage 2 (:func:`hjvin.imitation.transfer.start_stage2`).
So an evaluation of these nets is what the run's init and transfer alone achieve; rows carry the
model name ``<planner>@init`` and the display "<display>, untrained".
"""

from __future__ import annotations

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from hjvin.data.splits import GridData
from hjvin.imitation.lit import PlannerModule
from hjvin.imitation.transfer import start_stage2
from hjvin.metrics.schema import UNTRAINED_SUFFIX
from hjvin.planners.registry import PlannerSpec

TRANSFER_KEYS = ("transfer_vi", "calibration_maps")  # start_stage2's own arguments


def initial_module(cfg: DictConfig, spec: PlannerSpec) -> PlannerModule:
    """``spec``'s LightningModule as :func:`hjvin.imitation.stages.fit_planner` makes it before fitting."""
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    optim = OmegaConf.to_container(cfg.optim, resolve=True) | spec.optim  # (no step is taken)
    return PlannerModule(spec.name, spec.net, optim,
                         OmegaConf.to_container(cfg.eval, resolve=True), spec.display)


def untrained_nets(cfg: DictConfig, specs: list[PlannerSpec], train: GridData,
                   sources: dict[str, torch.nn.Module] | None = None) -> dict[str, torch.nn.Module]:
    """``{"<name>@init": net}`` for every planner of ``specs`` (pipeline order), untrained; a
    transfer planner whose source is not one of ``specs`` (``stage2.vin_checkpoint``) starts from
    that trained source in ``sources``."""
    nets: dict[str, torch.nn.Module] = {}
    built: dict[str, torch.nn.Module] = dict(sources or {})
    for spec in specs:
        net = initial_module(cfg, spec).net
        if spec.role == "transfer":
            node = {k: v for k, v in (spec.transfer or {}).items() if k != "_target_"}
            kept = {k: node.pop(k) for k in TRANSFER_KEYS if k in node}
            start_stage2(net, built[spec.source], train, **kept, **node)
        net.eval()
        built[spec.name] = net
        nets[spec.name + UNTRAINED_SUFFIX] = net
    return nets
