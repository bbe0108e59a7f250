"""The rows of the slip table and the slip figure (``eval.slips``, docs/method.md#slip-and-the-robust-oracle):
one row per family (the configuration up to its name and the expert whose labels its planners
imitated, collect.families), planner, labels, split and slip p, averaged over seeds.

A Dijkstra-trained sweep and a max_reach-trained one of the same setting are one family: their
planners are rows side by side ("VIN", "VIN (max-reach labels)"), and the reference rows both
measured on the true map (the expert, the robust oracle, the max-reach limit) are kept once per
seed. Reads result rows only (collect.load_runs' frame), no training code."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from hjvin.metrics.schema import REFERENCES, SETTING, SHIELD_SUFFIX
from hjvin.reporting.collect import FAMILY_FREE, aggregate, has_prefix, label, text
from hjvin.reporting.provenance import DEFAULT_LABELS

# The order of the rows: the references first (the limit bounds every policy), then the planners
# by the labels they were trained on, each planner beside its filtered row
REFERENCE_ORDER = ("max_reach", "oracle", "expert")
LABELS_ORDER = (DEFAULT_LABELS, "max_reach", "robust")
SAME = ("success_rate", "violation_rate")  # two copies of a reference row must agree on these
TOLERANCE = 1e-9


def swept(ok: pd.DataFrame) -> pd.DataFrame:
    """The result rows at their run's own grid size and K of every family with a row under
    one of eval.slips (not its run's own eval.slip)."""
    rows = ok[ok["model"].notna() & ok["split"].notna() & ok["native"]].copy()  # defragmented
    return rows[rows["family"].isin(rows.loc[~rows["own_slip"], "family"])]


def once_per_seed(rows: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """One row per family, labels, model, split, setting, slip and seed: a reference row that
    two groups of a family measured (the expert beside a Dijkstra-trained and a max_reach-trained
    VIN) is kept from the Dijkstra-trained group (else the first run folder), and a note says
    where two copies disagree (other maps, or two planners of one name)."""
    key = ["family", "labels", "model", "split", *SETTING, "slip", "seed"]
    trained = rows["data.expert"] if "data.expert" in rows else pd.Series(DEFAULT_LABELS, rows.index)
    ordered = rows.assign(_other=trained.ne(DEFAULT_LABELS)).sort_values(
        ["_other", "run_dir"], kind="stable")
    duplicate = ordered.duplicated(key, keep="first")
    kept = ordered[~duplicate]
    notes = []
    first = {tuple(text(r[k]) for k in key): r for _, r in kept.iterrows()}
    for _, copy in ordered[duplicate].iterrows():
        keep = first[tuple(text(copy[k]) for k in key)]
        differ = [m for m in SAME if not (pd.isna(copy[m]) and pd.isna(keep[m]))
                  and not abs(float(copy[m]) - float(keep[m])) <= TOLERANCE]
        if differ:
            notes.append(f"slip: {copy['display']} {copy['split']} p={copy['slip']:g} seed "
                         f"{copy['seed']}: {copy['run_dir']} and {keep['run_dir']} differ in "
                         f"{', '.join(differ)}; the table keeps {keep['run_dir']}")
    return kept.drop(columns="_other"), notes


def row_order(stats: pd.DataFrame) -> pd.Series:
    """A sort key per row: the references (REFERENCE_ORDER), then by labels (LABELS_ORDER), the
    run's planner order, each planner's filtered row (``<planner>+shield``) after it."""
    base = stats["model"].str.removesuffix(SHIELD_SUFFIX)
    rank = stats.groupby("model")["_model"].min()
    keys = []
    for model, own, labels in zip(stats["model"], base, stats["labels"], strict=True):
        if model in REFERENCES:
            where = REFERENCE_ORDER.index(model) if model in REFERENCE_ORDER else len(REFERENCES)
            keys.append((0, where, 0, 0))
            continue
        labels = labels if isinstance(labels, str) else DEFAULT_LABELS
        order = LABELS_ORDER.index(labels) if labels in LABELS_ORDER else len(LABELS_ORDER)
        keys.append((1, order, float(rank.get(own, rank[model])), model != own))
    return pd.Series(keys, index=stats.index)


def slip_stats(ok: pd.DataFrame, config_keys: Sequence[str]) -> tuple[pd.DataFrame, list[str]]:
    """Mean, std, min and max over seeds (collect.aggregate) of every family's slip rows, with
    `context` (the family's label without the keys its groups may differ in) and `_row` (the
    planner's place, :func:`row_order`); and the notes of :func:`once_per_seed`. Empty where
    no family was evaluated under eval.slips."""
    rows, notes = once_per_seed(swept(ok))
    if rows.empty:
        return rows.assign(context=[], _row=[]), notes
    stats = aggregate(rows.assign(group=rows["family"]), config_keys)
    context = pd.Series([label(r, [k for k in str(r["label_keys"]).split("|") if k
                                   and not has_prefix(k, (*FAMILY_FREE, "planner"))], r["group"])
                         for _, r in stats.iterrows()], index=stats.index)
    # two families that differ only in keys left out read by their whole labels
    shared = context.groupby(context).transform(lambda c: stats.loc[c.index, "group"].nunique() > 1)
    context = context.where(~shared.astype(bool), stats["label"].astype(str))
    return stats.assign(context=context, _row=row_order(stats)), notes
