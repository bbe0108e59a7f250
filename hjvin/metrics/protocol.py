"""Evaluation (docs/method.md#evaluation-protocol): planners on splits -> result rows.

The one home of the metric schema and of the evaluation splits. Hydra-free: training, the
``evaluate`` entry point, the LightningModule, tables and figures all read it from here.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from hjvin.core.errors import ConfigError
from hjvin.data.splits import SPLITS, GridData
from hjvin.filters import FILTERS
from hjvin.filters.diagnostics import margin_errors
from hjvin.metrics.limit import max_reach_row
from hjvin.metrics.opt_suc import gppn_rates
from hjvin.metrics.oracle import oracle_policy, start_inside
from hjvin.metrics.rollout import (
    SUCCESS,
    TIMEOUT,
    VIOLATION,
    Rollouts,
    greedy_outcomes,
    greedy_policy,
    margin_table,
    rollout_split,
    shielded_policy,
)
from hjvin.metrics.schema import (
    EXPERT,
    HEADLINE,
    LIMIT,
    ORACLE,
    SETTING,
    SHIELD_SUFFIX,
    SLIP_SAMPLES,
    STANDARD_ERRORS,
    UNTRAINED_SUFFIX,
)
from hjvin.planners.contracts import NO_FILTER, SafetyValued, at_k, own_filter, planning_k
from hjvin.worlds.experts import (
    expert_cells,
    expert_policy,
    goal_distances,
    optimal_actions,
    policy_steps,
)

if TYPE_CHECKING:
    import torch

SLIP_STREAM = 0x511D  # tags the slip draws' seed, apart from the data's streams


def check_slip(eval_cfg: Mapping, seed: int = 0) -> dict:
    """``eval.slip`` (a probability) and ``eval.slip_samples`` (an integer >= 1) from the eval
    config, checked (one-line ConfigError naming the key and value), as the keyword arguments
    of :func:`evaluate_planners` with the run's ``seed``. Missing keys take the defaults."""
    slip, samples = eval_cfg.get("slip", 0.0), eval_cfg.get("slip_samples", SLIP_SAMPLES)
    if isinstance(slip, bool) or not isinstance(slip, int | float) or not 0 <= slip <= 1:
        raise ConfigError(f"eval.slip={slip!r}: must be a number in [0, 1]")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ConfigError(f"eval.slip_samples={samples!r}: must be an integer >= 1")
    return {"slip": float(slip), "slip_samples": samples, "seed": seed}


def check_slips(eval_cfg: Mapping) -> tuple[float, ...]:
    """``eval.slips``: the further slip probabilities a run evaluates its splits under after
    ``eval.slip`` (the slip sweep, ``+experiment=slip``), checked; ``eval.slip`` itself and
    repeats are left out."""
    slips = eval_cfg.get("slips") or []
    if isinstance(slips, str) or not isinstance(slips, Iterable):
        raise ConfigError(f"eval.slips={slips!r}: must be a list of numbers in [0, 1]")
    out: list[float] = []
    for p in slips:
        if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 1:
            raise ConfigError(f"eval.slips={list(slips)!r}: {p!r} is not a number in [0, 1]")
        if float(p) != float(eval_cfg.get("slip", 0.0)) and float(p) not in out:
            out.append(float(p))
    return tuple(out)




def check_shield(eval_cfg: Mapping, names: Sequence[str] = ()) -> dict:
    """``eval.shield`` (null, or a filter of :data:`hjvin.filters.FILTERS`) and
    ``eval.shield_from`` (the planner whose safety value filters, default the first with one;
    checked against ``names`` where given), as keyword arguments of :func:`evaluate_planners`."""
    kind, source = eval_cfg.get("shield"), eval_cfg.get("shield_from")
    if kind is not None and kind not in FILTERS:
        raise ConfigError(f"eval.shield={kind!r}: must be null or one of {', '.join(FILTERS)}")
    if source is not None and names and source not in names:
        raise ConfigError(f"eval.shield_from={source!r}: not a planner of this run "
                          f"({', '.join(names)})")
    return {"shield": kind, "shield_from": source}


def shield_displays(planners: Mapping[str, str], rows: Iterable[Mapping],
                    kind: str | None = None) -> dict[str, str]:
    """Display names of the planners and of their filtered rows (``VIN + filter``). The risk
    filter's rows say that they are a planner of their own: it plans least-risk moves on the
    safe map and is told the world's slip (privileged: not a measure of the network)."""
    out = dict(planners)
    label = FILTERS[kind].privileged if kind in FILTERS else None
    what = f"{kind} filter ({label})" if label else "filter"
    for row in rows:
        name = row["model"]
        if name.endswith(SHIELD_SUFFIX) and name not in out:
            base = name[: -len(SHIELD_SUFFIX)]
            out[name] = f"{planners.get(base, base)} + {what}"
    return out


def slip_rng(seed: int, split: str) -> np.random.Generator:
    """The slip draws' Generator for a split: from the run seed and the split, a stream apart
    from the data's. Every planner's rollouts on the split start from a fresh one, so they see
    the same draws (common random numbers)."""
    index = SPLITS.index(split) if split in SPLITS else len(SPLITS) + sum(map(ord, split))
    return np.random.default_rng([int(seed), SLIP_STREAM, index])


def rollout_metrics(ro: Rollouts, traj_cost: np.ndarray) -> dict[str, float]:
    """Success, violation and timeout rates (they sum to 1) and the path ratio of successes.

    Under slip (``ro.samples`` rollouts per start) the rates are probabilities, the mean over
    starts and samples, and the path ratio the mean over successful rollouts; each rate's
    standard error (``*_se``) is the std over starts (ddof 1) of each start's mean over its
    samples, over sqrt(starts); NaN with fewer than two starts. ``n_trajectories``: starts."""
    ok = ro.outcome == SUCCESS
    n = len(ok)
    samples = ro.samples
    if samples != 1:
        traj_cost = np.repeat(traj_cost, samples)
    ratio = ro.cost[ok] / np.maximum(traj_cost[ok], 1e-9)
    starts = n // samples
    out = {
        "success_rate": float(ok.mean()) if n else 0.0,
        "violation_rate": float((ro.outcome == VIOLATION).mean()) if n else 0.0,
        "timeout_rate": float((ro.outcome == TIMEOUT).mean()) if n else 0.0,
        "path_ratio": float(ratio.mean()) if ok.any() else float("nan"),
        "n_trajectories": int(starts),
    }
    if ro.changed is not None:  # a filtered policy: its interventions per decision
        decisions = int((ro.steps + (ro.outcome == VIOLATION)).sum())
        out["intervention_rate"] = float(ro.changed.sum() / decisions) if decisions else 0.0
        out["fallback_rate"] = float(ro.fallback.sum() / decisions) if decisions else 0.0
    for name, outcome in zip(STANDARD_ERRORS, (SUCCESS, VIOLATION, TIMEOUT), strict=True):
        per_start = (ro.outcome == outcome).reshape(starts, samples).mean(1)
        out[name] = (float(per_start.std(ddof=1) / np.sqrt(starts)) if starts > 1
                     else float("nan"))
    return out


def chosen_actions(policy: np.ndarray, data: GridData) -> np.ndarray:
    """The policy's action at each labelled state of a split."""
    return policy[data.pair_map, data.pair_pos[:, 0], data.pair_pos[:, 1]]


def optimal_share(chosen: np.ndarray, data: GridData) -> float:
    """The share of a split's labelled states where ``chosen`` is an optimal action."""
    return float(data.optimal_mask[np.arange(len(chosen)), chosen].mean())


def evaluate_policy(policy: np.ndarray, data: GridData, horizon_factor: float,
                    slip: float = 0.0, slip_samples: int = SLIP_SAMPLES,
                    rng: np.random.Generator | None = None,
                    marks: np.ndarray | None = None) -> dict[str, float]:
    """Every metric of a policy table (``N x H x W`` actions) on a split, under its rules.

    ``slip`` > 0: the rollout metrics are Monte Carlo estimates from ``slip_samples`` slipping
    rollouts per start drawn from ``rng`` (default: seed 0); accuracies do not depend on it.
    ``marks``: a safety filter's (:func:`hjvin.metrics.rollout.shielded_policy`), adding its
    intervention and fallback rates."""
    chosen = chosen_actions(policy, data)
    if slip > 0 and rng is None:
        rng = np.random.default_rng(0)
    ro = rollout_split(policy, data, horizon_factor, slip=slip, samples=slip_samples, rng=rng,
                       marks=marks)
    return {
        "accuracy": float((chosen == data.pair_action).mean()),
        "optimal_accuracy": optimal_share(chosen, data),
        **rollout_metrics(ro, data.traj_cost),
        "slip": float(slip),
        "slip_samples": ro.samples,
    }

def every_cell(data: GridData) -> GridData:
    """The split's maps with every free cell that reaches its goal (the goal aside) as a start
    and as a labelled state, labelled with the expert's action and optimal set, its path the
    expert's. The GPPN paper's %Opt (the greedy action is optimal) and %Suc (the rollout reaches
    the goal) count all free cells: they are this split's optimal-action accuracy and success."""
    goals = data.goals.astype(np.int64)
    dist, policy, (m, r, c), action, opt = expert_cells(data.obstacles, goals, data.world)
    steps = policy_steps(policy, goals)
    pos = np.stack([r, c], 1).astype(np.int16)
    return GridData(
        obstacles=data.obstacles, goals=data.goals, traj_map=m.astype(np.int32), traj_start=pos,
        traj_steps=steps[m, r, c].astype(np.int32), traj_cost=dist[m, r, c].astype(np.float32),
        pair_map=m.astype(np.int32), pair_pos=pos, pair_action=action.astype(np.int8),
        pair_opt=opt, pair_traj=np.arange(len(m), dtype=np.int32),
        world=data.world)


def every_cell_metrics(policy: np.ndarray, cells: GridData, horizon_factor: float) -> dict:
    """%Opt and %Suc (``optimal_all``, ``success_all``) of a policy table on :func:`every_cell`:
    the greedy action's optimality at each cell, and the rollouts' success from one walk
    graph (:func:`hjvin.metrics.rollout.greedy_outcomes`) rather than a rollout per cell; and
    the GPPN authors' own (``gppn_optimal``, ``gppn_success``: :mod:`hjvin.metrics.opt_suc`)."""
    outcome = greedy_outcomes(policy, cells, horizon_factor)
    return {"optimal_all": optimal_share(chosen_actions(policy, cells), cells),
            "success_all": float((outcome == SUCCESS).mean()) if len(outcome) else 0.0,
            **gppn_rates(policy, cells.obstacles, cells.goals, cells.world)}


def expert_table(data: GridData) -> np.ndarray:
    """The Dijkstra expert's policy table under the split's rules (``N x H x W``)."""
    dist, allowed = goal_distances(data.obstacles, data.goals.astype(np.int64), data.world)
    return np.maximum(expert_policy(optimal_actions(dist, allowed)), 0)


def shield_guard(nets: Mapping[str, torch.nn.Module], shield: str | None,
           shield_from: str | None) -> torch.nn.Module | None:
    """The planner whose safety value filters under ``eval.shield`` (None: no filter)."""
    if shield is None:
        return None
    if shield_from is not None:
        if shield_from not in nets or not isinstance(nets[shield_from], SafetyValued):
            raise ConfigError(f"eval.shield_from={shield_from!r}: not an HJ-VIN of this "
                              f"evaluation ({', '.join(nets)})")
        return nets[shield_from]
    guards = [net for net in nets.values() if isinstance(net, SafetyValued)]
    if not guards:
        raise ConfigError(f"eval.shield={shield!r}: needs an HJ-VIN among the planners to read "
                          f"its safety value ({', '.join(nets)} {'has' if len(nets) == 1 else 'have'} none)")
    return guards[0]


def evaluate_planners(nets: Mapping[str, torch.nn.Module], datasets: Mapping[str, GridData],
                      horizon_factor: float, k: int | None = None, slip: float = 0.0,
                      slip_samples: int = SLIP_SAMPLES, seed: int = 0,
                      slips: Sequence[float] = (), shield: str | None = None,
                      shield_from: str | None = None) -> list[dict]:
    """Result rows ``{"model", "split", "grid_size", "k", *metrics}``: the expert, then each net,
    on each split. ``k``: plan with this K instead of each net's own (:func:`at_k`; the nets
    themselves are not changed).
    ``slip``, ``slip_samples``: slipping rollouts under the world's slip (``eval.slip``, not the
    slip a planner assumes, ``model.backup_slip``; see :func:`evaluate_policy`), each policy's
    drawn from :func:`slip_rng` of ``seed`` and the split; ``slips``: the same policy tables
    rolled out again under each of these (``eval.slips``, :func:`check_slips`), planned once.
    Under slip (> 0) an oracle row comes
    after the expert's: the robust oracle's policy (:func:`hjvin.metrics.oracle.oracle_policy`), rolled
    out the same way, with the fraction of starts inside the robust safe set; then the
    max-reach limit's exact probabilities (:func:`hjvin.metrics.limit.max_reach_row`). Without slip every
    row has %Opt and %Suc over every free cell (:func:`every_cell`).

    ``shield`` (``eval.shield``): every planner again under the safety filter of ``shield_from``
    (an HJ-VIN of ``nets``, default the first), as model ``<name>+shield``
    (:data:`SHIELD_SUFFIX`), with the filter's intervention rate and its safety value's
    classification errors. A planner with a filter of its own (HJ-VIN's ``shield``) is always
    rolled out under it, with its interventions. Planners with a margin add its errors."""
    nets = {name: at_k(net, k, name) for name, net in nets.items()}
    guard = shield_guard(nets, shield, shield_from)
    rows = []
    ks = {name: planning_k(net) for name, net in nets.items()}
    common = set(ks.values())
    ks[EXPERT] = ks[ORACLE] = ks[LIMIT] = common.pop() if len(common) == 1 else None
    for split, data in datasets.items():
        expert = expert_table(data)
        planned, marks, errors = {}, {}, {}
        for n, net in nets.items():
            own = own_filter(net)
            if own != NO_FILTER:  # the risk filter's moves read the world's slip
                planned[n], marks[n], _ = shielded_policy(net, data, net, own, world_slip=slip)
            else:
                planned[n] = greedy_policy(net, data)
            margin = margin_table(net, data)
            if margin is not None:
                errors[n] = margin_errors(margin, data.obstacles, data.goals)
        if guard is not None:
            for n, net in nets.items():
                name = n + SHIELD_SUFFIX
                planned[name], marks[name], value = shielded_policy(net, data, guard, shield,
                                                                    world_slip=slip)
                errors[name] = margin_errors(value, data.obstacles, data.goals)
        size = int(data.obstacles.shape[-1])
        for p in (slip, *slips):
            if guard is not None and FILTERS[shield].reads_world_slip and p != slip:
                for n, net in nets.items():
                    name = n + SHIELD_SUFFIX
                    planned[name], marks[name], _ = shielded_policy(net, data, guard, shield,
                                                                    world_slip=p)
            for n, net in nets.items():  # an HJ-VIN's own filter that reads p, likewise
                own = own_filter(net)
                if p != slip and own in FILTERS and FILTERS[own].reads_world_slip:
                    planned[n], marks[n], _ = shielded_policy(net, data, net, own, world_slip=p)
            tables = {EXPERT: expert, **({ORACLE: oracle_policy(data, p)} if p > 0 else {}),
                      **planned}
            cells = every_cell(data) if p == 0 else None
            for name, policy in tables.items():
                k_of = ks.get(name, ks.get(name.removesuffix(SHIELD_SUFFIX)))
                row = {"model": name, "split": split, "grid_size": size, "k": k_of,
                       **evaluate_policy(policy, data, horizon_factor, p, slip_samples,
                                         slip_rng(seed, split), marks.get(name)),
                       **errors.get(name, {})}
                if cells is not None:
                    row |= every_cell_metrics(policy, cells, horizon_factor)
                if name == ORACLE:
                    row["robust_start_fraction"] = float(start_inside(data, p).mean())
                rows.append(row)
                if name == ORACLE:  # the ceiling of every success row, computed exactly
                    rows.append({"model": LIMIT, "split": split, "grid_size": size,
                                 "k": ks[LIMIT], **max_reach_row(data, horizon_factor, p)})
    return rows


def training_gains(rows: Sequence[Mapping]) -> str:
    """One line: what training added to each planner's success over its untrained row
    (``<name>@init``, eval.untrained), split by split, in points; "" without untrained rows.
    Rows at another grid size, K or slip than the first row's are left out."""
    keys = (*SETTING, "slip")
    first = tuple(rows[0].get(k) for k in keys) if rows else None
    own = [r for r in rows if tuple(r.get(k) for k in keys) == first]
    cell = {(r["model"], r["split"]): r for r in own}
    gains: dict[str, list[str]] = {}  # a planner's display name -> "+12.72 test", ...
    for (model, split), start in cell.items():
        if not model.endswith(UNTRAINED_SUFFIX):
            continue
        trained = cell.get((model.removesuffix(UNTRAINED_SUFFIX), split))
        if None in (trained and trained.get("success_rate"), start.get("success_rate")):
            continue
        gain = 100 * (trained["success_rate"] - start["success_rate"])
        gains.setdefault(trained.get("display", trained["model"]), []).append(f"{gain:+.2f} {split}")
    said = "; ".join(f"{name} {' / '.join(parts)}" for name, parts in gains.items())
    return f"gained by training (success, points): {said}" if said else ""


def headline(rows: Sequence[Mapping]) -> str:
    """The thesis' three metrics side by side, one line per planner, one block per split:

    ``         test: acc  success  violations | detour: ...``; rows may carry a ``display``.
    Rows of several grid sizes, K (``eval.plan_sizes``) or slips (``eval.slips``) get one such
    table each, titled."""
    keys = (*SETTING, "slip")
    settings = list(dict.fromkeys(tuple(r.get(s) for s in keys) for r in rows))
    if len(settings) > 1:
        return "\n\n".join(f"{size}x{size}, K={k}" + (f", slip {p:g}" if p else "") + ":\n"
                           + headline([r for r in rows if tuple(r.get(s) for s in keys) == (size, k, p)])
                           for size, k, p in settings)
    splits = list(dict.fromkeys(r["split"] for r in rows))
    ordered = sorted(rows, key=lambda r: r["model"] == EXPERT)  # the sanity row last
    models = list(dict.fromkeys(r.get("display", r["model"]) for r in ordered))
    cell = {(r.get("display", r["model"]), r["split"]): r for r in rows}
    short = {"accuracy": "accuracy", "success_rate": "success", "violation_rate": "violations"}
    width = max(len(m) for m in models) if models else 5
    block = " ".join(f"{short[m]:>10}" for m in HEADLINE)
    lines = [" " * width + " | " + " | ".join(f"{s + ' (%)':^{len(block)}}" for s in splits),
             " " * width + " | " + " | ".join(block for _ in splits)]
    for model in models:
        parts = []
        for split in splits:
            row = cell.get((model, split))
            parts.append(" ".join(f"{100 * row[m]:>10.2f}" if row and row.get(m) is not None
                                  else f"{'':>10}" for m in HEADLINE))  # the limit: no accuracy
        lines.append(f"{model:<{width}} | " + " | ".join(parts))
    return "\n".join(lines)
