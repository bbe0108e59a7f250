"""The metric schema: what a result row holds, the evaluation splits and the reference rows.
Plain Python, so that the tables and figures read it without importing torch."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from hjvin.core.errors import ConfigError

EVAL_SPLITS = ("test", "detour")  # the thesis' Case I (Table 4.1) and Case II (Table 4.2)
EXPERT = "expert"  # the sanity row: the Dijkstra expert must score success 1
ORACLE = "oracle"  # under slip: the exact robust oracle on the true map (hjvin/metrics/oracle.py)
LIMIT = "max_reach"  # under slip: the exact max-reach limit (hjvin/metrics/limit.py), no policy table
# rows from the true map: display names
REFERENCES = {EXPERT: "Expert", ORACLE: "Robust oracle", LIMIT: "Max-reach limit"}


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
    # the GPPN paper's (Lee et al. 2018) %Opt and %Suc: over every free cell that reaches the
    # goal, not the split's starts and labels (:func:`every_cell`; without slip only)
    Metric("optimal_all", "%Opt (every free cell)", True),
    Metric("success_all", "%Suc (every free cell)", True),
    # the same two as the GPPN authors compute them (hjvin/metrics/opt_suc.py): the policy's path
    # as short as the shortest, and reaching the goal at all, over every free cell
    Metric("gppn_optimal", "%Opt (GPPN's way)", True),
    Metric("gppn_success", "%Suc (GPPN's way)", True),
    # the safety filter (hjvin/filters): the share of decisions along the rollouts where it
    # changed the planner's move, and where it allowed no move (the fallback kept the argmax)
    Metric("intervention_rate", "Filter interventions", True),
    Metric("fallback_rate", "Filter fallbacks", True),
    # a safety value against the true map (:func:`hjvin.filters.diagnostics.margin_errors`): an HJ-VIN row's
    # own margin l, a filtered row's filter value
    Metric("margin_false_safe", "Margin false-safe", True),
    Metric("margin_false_unsafe", "Margin false-unsafe", True),
    Metric("margin_false_safe_goal", "Margin false-safe (goal)", True),
    Metric("margin_false_unsafe_goal", "Margin false-unsafe (goal)", True),
    Metric("n_trajectories", "Rollouts", False),
)
METRIC = {m.name: m for m in METRICS}
HEADLINE = ("accuracy", "success_rate", "violation_rate")  # the thesis' three columns
# What a result row ran at, beside its model and split: the evaluated maps' grid size and the
# K the planners planned with (the expert's row: the planners' common K, so that it belongs to
# that evaluation). A row is identified by all four.
SETTING = ("grid_size", "k")
ROW_KEY = ("model", "split", *SETTING, "slip")  # a run evaluates under eval.slip and eval.slips
# What produced a row, beside its model (the planner's key), split, grid size and K: the
# planner's display name, the world its maps came from (data.world), a hash of the data
# parameters they were generated from and the experiment (the run's ``name``). The record's
# writer fills them from the run's config (hjvin/reporting/provenance.py); docs/configuration.md.
PROVENANCE = ("display", "world", "data_hash", "experiment")
# What a row ran under, recorded by the writer (3: since schema 3; older rows gain them on
# reading): ``native``, at its run's own grid size and K (not one of eval.plan_sizes, not an
# eval.k of another K); ``own_slip``, under its run's own eval.slip (not one of eval.slips);
# ``filter``, the safety filter its moves ran under (eval.shield for a ``+shield`` row, the
# planner's own filter otherwise; null for none).
MARKS = ("native", "own_slip", "filter")
# metrics.json's version, its "schema" (2: the version itself and the rows' PROVENANCE; 3: the
# rows' MARKS). A record of an older version is brought up to date on reading (collect.migrate).
RECORD_SCHEMA = 3
# Carried in result rows (and metrics.json) beside the schema, not averaged by the tables: the
# slip the rollouts ran under, the Monte Carlo rollouts per start (1 at slip 0, where a rollout
# is deterministic), and each rate's standard error over starts
# (docs/method.md#slip-and-the-robust-oracle).
# The oracle's row adds the fraction of starts inside the robust safe set.
STANDARD_ERRORS = ("success_se", "violation_se", "timeout_se")
EXTRAS = ("slip", "slip_samples", *STANDARD_ERRORS, "robust_start_fraction")
SLIP_SAMPLES = 32  # eval.slip_samples' default
UNTRAINED_SUFFIX = "@init"  # a planner as its training starts (eval.untrained): name + this
SHIELD_SUFFIX = "+shield"  # a planner under eval.shield: its result rows' model key is name + this


def check_eval_splits(value: Iterable[str] | None, key: str, empty_ok: bool = False) -> tuple[str, ...]:
    """A list of evaluation splits from config key ``key``, checked (one-line ConfigError)."""
    splits = tuple(value or ())
    if (not splits and not empty_ok) or any(s not in EVAL_SPLITS for s in splits):
        kind = "list" if empty_ok else "non-empty list"
        raise ConfigError(f"{key}={list(splits)}: must be a {kind} of {', '.join(EVAL_SPLITS)}")
    return splits


def json_row(row: Mapping) -> dict:
    """A result row with exactly the schema's keys (model, split, setting, PROVENANCE, MARKS,
    metrics), then those of ``EXTRAS`` it has; NaN (not JSON) and a field the row lacks become
    null."""
    out = {"model": row["model"], "split": row["split"], **{s: row.get(s) for s in SETTING},
           **{p: row.get(p) for p in PROVENANCE}, **{m: row.get(m) for m in MARKS}}
    for name in (*METRIC, *(e for e in EXTRAS if e in row)):
        value = row.get(name)  # a metric not measured (%Opt, %Suc under slip) is null
        out[name] = None if isinstance(value, float) and value != value else value
    return out
