"""The one evaluation of trained planners: ``python -m hjvin.train`` after training and
``python -m hjvin.evaluate`` on saved checkpoints both read the ``eval.*`` options here (checked
once), evaluate with :func:`hjvin.metrics.protocol.evaluate_planners`, and put the rows into the
run's record with the display names of the filtered planners. A new ``eval.*`` option is read in
:func:`eval_options` and passed on in :func:`evaluate_into`, once for both entry points."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig

from hjvin import config as C
from hjvin.data.cache import load_splits
from hjvin.data.splits import DataParams, GridData
from hjvin.metrics.protocol import check_shield, check_slip, check_slips, evaluate_planners, shield_displays
from hjvin.metrics.schema import EXPERT, LIMIT, ORACLE, UNTRAINED_SUFFIX
from hjvin.reporting.run_record import RunRecord


@dataclass(frozen=True)
class EvalOptions:
    """How trained planners are evaluated: the rollout horizon (``eval.horizon_factor``), the slip
    (``eval.slip``, ``eval.slip_samples``, draws seeded by the run's ``seed``), the slip sweep
    (``eval.slips``) and the safety filter (``eval.shield``, ``eval.shield_from``)."""

    horizon_factor: float
    slip: float
    slip_samples: int
    seed: int
    slips: tuple[float, ...]
    shield: str | None
    shield_from: str | None

    def arguments(self) -> dict:
        """The keyword arguments of :func:`evaluate_planners` every evaluation shares."""
        return {"slip": self.slip, "slip_samples": self.slip_samples, "seed": self.seed,
                "shield": self.shield, "shield_from": self.shield_from}


def eval_options(cfg: DictConfig, planners: Sequence[str] = ()) -> EvalOptions:
    """The ``eval.*`` options of an evaluation, checked (one-line ConfigError naming the key and
    value); ``planners``: the names ``eval.shield_from`` may name (empty: not checked here)."""
    horizon = C.check_float(cfg, "eval.horizon_factor", 0.0, 1e3, lo_open=True)
    slip = check_slip(cfg.eval, cfg.seed)  # eval.slip, eval.slip_samples and the seed
    slips = check_slips(cfg.eval)
    shield = check_shield(cfg.eval, list(planners))
    return EvalOptions(horizon, **slip, slips=slips, **shield)


def other_sizes(cfg: DictConfig, own: Mapping[str, GridData], own_params: DataParams
                ) -> Iterable[tuple[int, Mapping[str, GridData]]]:
    """``eval.plan_sizes`` but the run's own setting: each entry's K and its evaluation splits
    (``eval.splits``), drawn (or read from the cache) when its turn comes; an entry whose data
    config is the run's own plans on the run's own maps (``own``)."""
    for plan in C.plan_sizes(cfg):
        if plan.own:
            continue
        params = C.data_params(plan.cfg)
        yield plan.k, ({s: own[s] for s in cfg.eval.splits} if params == own_params else
                       load_splits(params, tuple(cfg.eval.splits), cfg.data.dir))


def evaluate_into(record: RunRecord, options: EvalOptions, nets: Mapping[str, torch.nn.Module],
                  datasets: Mapping[str, GridData], k: int | None = None,
                  other_sizes: Iterable[tuple[int, Mapping[str, GridData]]] = (),
                  references: bool = True) -> list[dict]:
    """Evaluate ``nets`` on ``datasets`` (planning with ``k``; None: each net's own K) under
    ``options``, the slip sweep included, then on each ``(K, datasets)`` of ``other_sizes``
    (``eval.plan_sizes``: at ``eval.slip`` only); add the rows to ``record``, whose planners gain
    the display names of their filtered rows (``VIN + filter``). ``references=False``: the
    expert's, oracle's and limit's rows are not added again (a second pass over the same maps,
    the untrained planners', would otherwise replace and reorder them). Returns the rows."""
    rows = evaluate_planners(nets, datasets, options.horizon_factor, k, slips=options.slips,
                             **options.arguments())
    for size_k, data in other_sizes:  # the same weights, other maps
        rows += evaluate_planners(nets, data, options.horizon_factor, size_k, **options.arguments())
    if not references:
        rows = [r for r in rows if r["model"] not in (EXPERT, ORACLE, LIMIT)]
    record.planners = shield_displays(record.planners, rows, options.shield)
    for row in rows:
        record.add(row)
    return rows


def evaluate_trained(cfg: DictConfig, record: RunRecord, specs: Sequence, checkpoints: Mapping,
                     dm) -> None:
    """A training run's evaluation: its planners from their best ``checkpoints`` (an external
    source first), on ``eval.splits`` and ``eval.plan_sizes`` (:func:`evaluate_into`), then, with
    ``eval.untrained``, the same planners as their training starts (the init and, for a transfer,
    its transfer and calibration from the untrained source), as ``<name>@init`` rows."""
    from hjvin.imitation.lit import load_module
    from hjvin.imitation.untrained import untrained_nets

    displays = {s.name: s.display for s in specs}
    order = [*(n for n in checkpoints if n not in displays), *displays]  # external source first
    modules = {n: load_module(checkpoints[n]) for n in order}
    nets = {n: m.net for n, m in modules.items()}
    record.planners = {n: displays.get(n, m.display) for n, m in modules.items()}  # a source
    evaluate_into(record, eval_options(cfg, list(nets)), nets,
                  {s: dm.data[s] for s in cfg.eval.splits},
                  other_sizes=other_sizes(cfg, dm.data, dm.params))
    if cfg.eval.get("untrained", False):  # what the init (and transfer) alone achieve
        external = {n: nets[n] for n in nets if n not in displays}
        start = untrained_nets(cfg, specs, dm.data["train"], external)
        record.planners |= {n + UNTRAINED_SUFFIX: f"{d} (untrained)" for n, d in displays.items()}
        evaluate_into(record, eval_options(cfg, list(start)), start,
                      {s: dm.data[s] for s in cfg.eval.splits}, references=False)
