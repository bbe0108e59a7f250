"""Evaluation (docs/method.md#evaluation-protocol): planners on splits -> result rows.

The one home of the metric schema and of the evaluation splits. Hydra-free: training, the
``evaluate`` entry point, the LightningModule, tables and figures all read it from here.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hjvin.datasets import GridData
from hjvin.errors import ConfigError
from hjvin.experts import expert_policy, goal_distances, optimal_actions
from hjvin.rollout import SUCCESS, TIMEOUT, VIOLATION, Rollouts, greedy_policy, rollout_split

if TYPE_CHECKING:
    import torch

EVAL_SPLITS = ("test", "detour")  # the thesis' Case I (Table 4.1) and Case II (Table 4.2)
EXPERT = "expert"  # the sanity row: the Dijkstra expert must score success 1


@dataclass(frozen=True)
class Metric:
    name: str  # key in result rows and metrics.json
    display: str  # column header in tables and plots
    rate: bool  # a fraction in [0, 1], shown in percent


METRICS = (
    Metric("accuracy", "Testing accuracy", True),
    Metric("optimal_accuracy", "Optimal-action accuracy", True),
    Metric("success_rate", "Success rate", True),
    Metric("violation_rate", "Safety violation rate", True),
    Metric("timeout_rate", "Timeout rate", True),
    Metric("path_ratio", "Path ratio", False),  # successful paths' cost / the expert's
    Metric("n_trajectories", "Rollouts", False),
)
METRIC = {m.name: m for m in METRICS}
HEADLINE = ("accuracy", "success_rate", "violation_rate")  # the thesis' three columns
# What a result row ran at, beside its model and split: the evaluated maps' grid size and the
# K the planners planned with (the expert's row: the planners' common K, so that it belongs to
# that evaluation). A row is identified by all four.
SETTING = ("grid_size", "k")
ROW_KEY = ("model", "split", *SETTING)


def check_splits(value: Iterable[str] | None, key: str, empty_ok: bool = False) -> tuple[str, ...]:
    """A list of evaluation splits from config key ``key``, checked (one-line ConfigError)."""
    splits = tuple(value or ())
    if (not splits and not empty_ok) or any(s not in EVAL_SPLITS for s in splits):
        kind = "list" if empty_ok else "non-empty list"
        raise ConfigError(f"{key}={list(splits)}: must be a {kind} of {', '.join(EVAL_SPLITS)}")
    return splits


def rollout_metrics(ro: Rollouts, traj_cost: np.ndarray) -> dict[str, float]:
    """Success, violation and timeout rates (they sum to 1) and the path ratio of successes."""
    ok = ro.outcome == SUCCESS
    n = len(ok)
    ratio = ro.cost[ok] / np.maximum(traj_cost[ok], 1e-9)
    return {
        "success_rate": float(ok.mean()) if n else 0.0,
        "violation_rate": float((ro.outcome == VIOLATION).mean()) if n else 0.0,
        "timeout_rate": float((ro.outcome == TIMEOUT).mean()) if n else 0.0,
        "path_ratio": float(ratio.mean()) if ok.any() else float("nan"),
        "n_trajectories": int(n),
    }


def evaluate_policy(policy: np.ndarray, data: GridData, horizon_factor: float) -> dict[str, float]:
    """Every metric of a policy table (``N x H x W`` actions) on a split, under its rules."""
    r, c = data.pair_pos[:, 0], data.pair_pos[:, 1]
    chosen = policy[data.pair_map, r, c]
    return {
        "accuracy": float((chosen == data.pair_action).mean()),
        "optimal_accuracy": float(data.optimal_mask[np.arange(len(chosen)), chosen].mean()),
        **rollout_metrics(rollout_split(policy, data, horizon_factor), data.traj_cost),
    }


def expert_table(data: GridData) -> np.ndarray:
    """The Dijkstra expert's policy table under the split's rules (``N x H x W``)."""
    dist, allowed = goal_distances(data.obstacles, data.goals.astype(np.int64), data.world)
    return np.maximum(expert_policy(optimal_actions(dist, allowed)), 0)


def planning_k(net: torch.nn.Module) -> int | None:
    """The K a planner plans with (its value-iteration or recurrence steps), None if it has none."""
    k = getattr(net, "k", None)
    return k if isinstance(k, int) and not isinstance(k, bool) else None


@contextmanager
def planning_with(nets: Mapping[str, torch.nn.Module], k: int | None) -> Iterator[None]:
    """Plan with ``k`` steps inside the block (None: each net's own K), then restore each K.

    K is a property of planning, not of the weights: the VIN family's layers are convolutions
    (docs/method.md#vin), so a planner trained at one grid size and K runs at any other. A net
    without a K cannot be told one: ConfigError."""
    if k is None:
        yield
        return
    before = {}
    for name, net in nets.items():
        if planning_k(net) is None:
            raise ConfigError(f"k={k}: planner {name!r} has no K to plan with")
        before[name] = net.k
    try:
        for net in nets.values():
            net.k = k
        yield
    finally:
        for name, net in nets.items():
            net.k = before[name]


def evaluate_planners(nets: Mapping[str, torch.nn.Module], datasets: Mapping[str, GridData],
                      horizon_factor: float, k: int | None = None) -> list[dict]:
    """Result rows ``{"model", "split", "grid_size", "k", *metrics}``: the expert, then each net,
    on each split. ``k``: plan with this K instead of each net's own (see :func:`planning_with`)."""
    rows = []
    with planning_with(nets, k):
        ks = {name: planning_k(net) for name, net in nets.items()}
        common = set(ks.values())
        ks[EXPERT] = common.pop() if len(common) == 1 else None
        for split, data in datasets.items():
            tables = {EXPERT: expert_table(data)} | {n: greedy_policy(net, data)
                                                     for n, net in nets.items()}
            size = int(data.obstacles.shape[-1])
            for name, policy in tables.items():
                rows.append({"model": name, "split": split, "grid_size": size, "k": ks[name],
                             **evaluate_policy(policy, data, horizon_factor)})
    return rows


def json_row(row: Mapping) -> dict:
    """A result row with exactly the schema's keys; NaN (not JSON) becomes null."""
    out = {"model": row["model"], "split": row["split"], **{s: row.get(s) for s in SETTING}}
    for name in METRIC:
        value = row[name]
        out[name] = None if isinstance(value, float) and value != value else value
    return out


def headline(rows: Sequence[Mapping]) -> str:
    """The thesis' three metrics side by side, one line per planner, one block per split:

    ``         test: acc  success  violations | detour: ...``; rows may carry a ``display``.
    Rows of several grid sizes or K (``eval.plan_sizes``) get one such table each, titled."""
    settings = list(dict.fromkeys(tuple(r.get(s) for s in SETTING) for r in rows))
    if len(settings) > 1:
        return "\n\n".join(f"{size}x{size}, K={k}:\n" + headline(
            [r for r in rows if tuple(r.get(s) for s in SETTING) == (size, k)])
            for size, k in settings)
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
            parts.append(" ".join(f"{100 * row[m]:>10.2f}" if row else f"{'':>10}" for m in HEADLINE))
        lines.append(f"{model:<{width}} | " + " | ".join(parts))
    return "\n".join(lines)
