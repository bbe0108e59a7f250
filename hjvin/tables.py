"""Tables 4.1 and 4.2, the sweep tables, the ablation table, the table of planning at other
grid sizes and K (eval.plan_sizes), the safety table and the slip sweep (eval.slips), from
every metrics.json below ROOT, for each experiment (the runs of one name) on its own.

Which tables an experiment has is declared in hjvin/reporting/specs.py. A folder of one
experiment gives <out>/<table>.md, .csv and .tex; a folder of several gives
<out>/<experiment>/<table>.* for each, and notes.md for what belongs to none.
Reads result files only and never imports training code, so it runs wherever pandas does.
Usage: python -m hjvin.tables [ROOT ...] [--out DIR] [--merge]
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from hjvin.core.atomic import write_text_atomic
from hjvin.metrics.schema import HEADLINE, METRIC, REFERENCES, SHIELD_SUFFIX, UNTRAINED_SUFFIX
from hjvin.reporting.collect import (
    METRICS,
    RESULT_COLUMNS,
    RUN_COLUMNS,
    Problem,
    aggregate,
    find_metrics,
    label,
    load_runs,
    text,
    varying_keys,
)
from hjvin.reporting.per_seed import per_seed
from hjvin.reporting.provenance import SETTING_KEYS
from hjvin.reporting.specs import spec_for, table_sweeps, variants
from hjvin.reporting.under_slip import slip_stats

# The thesis' published numbers in percent: (accuracy, success rate, violation rate).
THESIS = {
    "table_4_1": {"vin": (97.65, 96.99, 3.00), "hjvin": (95.42, 91.00, 0.00)},
    "table_4_2": {"vin": (97.65, 69.31, 23.54), "hjvin": (94.42, 64.23, 0.23)},
}
THESIS_HEADERS = ("Thesis accuracy", "Thesis success", "Thesis violation")  # beside MAIN's
# ... measured on 16x16 obstacle worlds, trained on the paths' cells of the Dijkstra expert,
# without slip: a row at another setting (28x28, mazes, every-cell labels) gets no thesis cells
THESIS_SETTING = {"data.world": "obstacles", "data.train_labels": "paths"}
# ... and from the papers' random init: the thesis columns stand beside recipe=thesis only, not
# beside recipe=prior, whose init holds the obstacle map (runs from before recipes: prior)
RECIPE = "recipe"


def at_thesis_setting(row: pd.Series) -> bool:
    """True for a row measured where the thesis measured its numbers (THESIS_SETTING)."""
    slip = row.get("slip")
    return (row.get("grid_size") == 16 and (pd.isna(slip) or slip == 0)
            and row.get("labels") in (None, "dijkstra") and text(row.get(RECIPE)) == "thesis"
            and all(text(row.get(k, v)) == text(v) for k, v in THESIS_SETTING.items()))
MAIN = tuple((METRIC[m].display, m) for m in HEADLINE)
EXTRA = tuple((METRIC[m].display, m) for m in ("optimal_accuracy", "timeout_rate", "optimal_all",
                                               "success_all", "intervention_rate",
                                               "margin_false_safe"))
# The worst seed beside the mean: a mean over lucky seeds hides a seed that fails. (header,
# metric, which end is worst)
WORST = (("Worst accuracy", "accuracy", "min"), ("Worst success", "success_rate", "min"),
         ("Worst violation", "violation_rate", "max"))
PLAN = (("success", "success_rate"), ("violations", "violation_rate"))  # per planner, plan_sizes
HINT = ("Produce results with `python -m hjvin.train +experiment=case1` (one run) "
        "or `make reproduce` (the paper sweep).")


@dataclass
class Table:
    """One table: `shown` holds the formatted cells, `numbers` plain numeric columns for CSV."""

    name: str
    title: str
    shown: pd.DataFrame
    numbers: pd.DataFrame
    notes: list[str] = field(default_factory=list)
    grid: bool = True  # False: a page of notes only (NOTES), written as Markdown alone

    def markdown(self) -> str:
        lines = [f"### {self.title}", *(["", markdown_grid(self.shown)] if self.grid else [])]
        if self.notes:
            lines += ["", *(f"- {note}" for note in self.notes)]
        return "\n".join(lines) + "\n"

    def latex(self) -> str:
        """A booktabs table with the title as its caption and ``tab:<name>`` as its label; columns
        of numbers right-aligned, of text left-aligned."""
        columns = "".join("r" if numeric(self.shown[c]) else "l" for c in self.shown.columns)
        body = self.shown.to_latex(index=False, escape=True, column_format=columns,
                                   caption=self.title, label=f"tab:{self.name.replace('/', ':')}",
                                   position="t")
        # Escaping first keeps "_" and "%" safe; the plus-minus sign is then typeset as maths.
        comments = "".join(f"% {note}\n" for note in self.notes)
        return f"% {self.title}\n{comments}" + body.replace("±", r"$\pm$")


def numeric(column: pd.Series) -> bool:
    """True for a column of numbers as the tables show them ("99.50 ± 0.20", "12", blanks)."""
    cells = [str(c) for c in column if str(c).strip()]
    return bool(cells) and all(re.fullmatch(r"[-+]?[0-9.]+( ± [0-9.]+)?( \(n=\d+\))?", c)
                               for c in cells)


def without_empty_columns(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` less the columns whose every cell is blank (the thesis' numbers beside rows of
    another setting, a filter's columns in a run without one, the worst seed of one seed)."""
    blank = [c for c in frame.columns if frame[c].astype(str).str.strip().eq("").all()]
    return frame.drop(columns=blank)


# A note and the experiment it belongs to (None: no run's, e.g. an unreadable file)
Note = tuple[str | None, str]
NOTES = "notes"  # the page of notes that belong to no experiment's tables


def _drop_duplicate_seeds(ok: pd.DataFrame) -> tuple[pd.DataFrame, list[Note]]:
    """Reruns of one config and seed would count twice: keep the newest, say so."""
    runs = ok.drop_duplicates("run_dir").sort_values("finished", na_position="first")
    newest = runs.drop_duplicates(["group", "seed"], keep="last")
    notes = [(r["experiment"], f"duplicate: {r['run_dir']} (seed {r['seed']}) ignored, a newer "
              "run of the same config and seed exists")
             for _, r in runs[~runs.index.isin(newest.index)].iterrows()]
    return ok[ok["run_dir"].isin(newest["run_dir"])], notes


def _run_notes(df: pd.DataFrame, problems: Sequence[Problem]) -> list[Note]:
    """Failed runs (folder, seed, first line of the error), then the `problems`' notes, each
    with the experiment of the run it is about (a dropped row's, a failed sweep job's)."""
    runs = df.drop_duplicates("run_dir")
    experiment_at = dict(zip(runs["run_dir"], runs["experiment"], strict=True))
    notes = []
    for _, run in runs[runs["status"] != "ok"].iterrows():
        lines = [] if pd.isna(run["error"]) else str(run["error"]).strip().splitlines()
        error = lines[0] if lines else "no error message"
        notes.append((run["experiment"], f"failed: {run['run_dir']} (seed {run['seed']}): {error}"))
    for problem in problems:
        at = experiment_at.get(problem.path, experiment_at.get(str(Path(problem.path).parent)))
        notes.append((at, problem.note()))
    return notes


def _missing_seed_notes(stats: pd.DataFrame, expected: set[int]) -> list[str]:
    """One line per group and set of missing seeds, naming the rows unless it is all of them."""
    lines: dict[tuple[str, tuple], list[str]] = {}
    for _, row in stats.iterrows():
        missing = tuple(sorted(expected - set(row["seeds"])))
        if missing:
            where = f"{row['display']} {row['split']}"
            lines.setdefault((row["label"], missing), []).append(where)
    sizes = stats["label"].value_counts()
    return [f"missing seeds {', '.join(map(str, seeds))} in {label}"
            + ("" if len(rows) == sizes[label] else f" ({', '.join(rows)})")
            for (label, seeds), rows in lines.items()]


def _pct(mean: float, std: float) -> str:
    if pd.isna(mean):
        return ""
    return f"{100 * mean:.2f}" if pd.isna(std) else f"{100 * mean:.2f} ± {100 * std:.2f}"


def _cell(row: pd.Series, metric: str, n: int | None = None) -> str:
    """A metric's mean ± std, with its own count where that differs from the row's n (or `n`)."""
    shown, count = _pct(row[f"{metric}_mean"], row[f"{metric}_std"]), int(row[f"{metric}_n"])
    return f"{shown} (n={count})" if shown and count != (row["n"] if n is None else n) else shown


def markdown_grid(frame: pd.DataFrame) -> str:
    """A pipe table padded for the terminal (pandas' to_markdown needs `tabulate`)."""
    if frame.empty:
        return "(no results)"
    cells = [[str(c).replace("|", r"\|") for c in row]
             for row in [list(frame.columns), *frame.astype(str).values.tolist()]]
    widths = [max(len(row[i]) for row in cells) for i in range(len(frame.columns))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |"
             for row in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def _table(name: str, title: str, stats: pd.DataFrame, keys: Sequence[str],
           shown_metrics: Sequence[tuple[str, str]], notes: list[str],
           thesis: dict | None = None) -> Table:
    """Shown and numeric frames for `stats` rows. A "Group" column (the rows' `context`) and a
    "Split" column appear only where they differ; `keys` lead; `thesis` adds paper numbers."""
    with_group, with_split = stats["context"].nunique() > 1, stats["split"].nunique() > 1
    shown, numbers = [], []
    for _, row in stats.iterrows():
        paper = (thesis or {}).get(row["model"]) if at_thesis_setting(row) else None
        cells = {"Group": row["context"]} if with_group else {}
        cells |= {key: text(row[key]) for key in keys}
        cells["Model"] = row["display"]
        cells |= {"Split": row["split"]} if with_split else {}
        for i, (header, metric) in enumerate(shown_metrics):
            cells[header] = _cell(row, metric)
            if thesis is not None and i < len(THESIS_HEADERS):
                cells[THESIS_HEADERS[i]] = f"{paper[i]:.2f}" if paper else ""
            if i == len(MAIN) - 1 and tuple(shown_metrics[: len(MAIN)]) == MAIN:
                for worst, m, end in WORST:  # after the headline columns, before the rest
                    value = row[f"{m}_{end}"]  # one seed: its worst is its mean, left blank
                    cells[worst] = "" if pd.isna(value) or row["n"] <= 1 else f"{100 * value:.2f}"
        shown.append({**cells, "n": int(row["n"])})
        number = {"label": row["label"], "model": row["model"], "split": row["split"],
                  **{key: row[key] for key in keys}, "n": int(row["n"])}
        number |= {f"{m}_{s}": row[f"{m}_{s}"] for m in METRICS for s in ("mean", "std", "n")}
        number |= {f"{m}_{end}": row[f"{m}_{end}"] for _, m, end in WORST}
        if thesis is not None:
            for i, (_, metric) in enumerate(MAIN):
                number[f"thesis_{metric}"] = paper[i] / 100 if paper else None
        numbers.append(number)
    return Table(name, title, without_empty_columns(pd.DataFrame(shown)), pd.DataFrame(numbers),
                 notes)


def build_tables(df: pd.DataFrame, problems: Sequence[Problem] = ()) -> dict[str, Table]:
    """Table name -> Table for each experiment of `df` (hjvin/reporting/specs.py): table_4_1,
    table_4_2, sweep_<key> and ablation where its spec has them, safety where rows carry a
    filter's or a margin's metrics, plan_sizes, slip. With several experiments each name is
    "<experiment>/<table>", titled with its experiment, and the notes that belong to none of
    them make a page of their own (NOTES).

    Only ok runs are averaged, never across experiments; every table lists the failed runs, the
    `problems` (unreadable or rejected records, dropped rows, missing multirun jobs) and ignored
    duplicates of its experiment, and the seeds each of its groups lacks (expected = seeds of
    the experiment's ok + failed runs). One experiment's tables list every note.
    """
    ok, duplicates = _drop_duplicate_seeds(df[df["status"] == "ok"])
    experiments = sorted(set(ok["experiment"]), key=_natural)
    notes = _run_notes(df, problems) + duplicates
    several = len(experiments) > 1
    tables: dict[str, Table] = {}
    for experiment in experiments:
        own = [n for e, n in notes if e == experiment or not several]
        made = experiment_tables(df[df["experiment"] == experiment],
                                 ok[ok["experiment"] == experiment], own)
        for name, table in made.items():
            if several:
                table.title = f"{table.title}, experiment {experiment}"
            tables[f"{_folder(experiment)}/{name}" if several else name] = table
    elsewhere = [n for e, n in notes if e not in experiments]
    if several and elsewhere:
        tables[NOTES] = Table(NOTES, "Notes on runs outside every experiment's tables",
                              pd.DataFrame(), pd.DataFrame(), elsewhere, grid=False)
    return tables


def _natural(name: str) -> list:
    """Sort key that puts seeds8 before seeds16."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(name))]


def _folder(experiment: str) -> str:
    """An experiment's name as a folder name."""
    return re.sub(r"[^\w.-]+", "_", str(experiment)).strip("._") or "experiment"


def experiment_tables(runs: pd.DataFrame, ok: pd.DataFrame, run_notes: list[str]) -> dict[str, Table]:
    """One experiment's tables from its `runs` (ok ones in `ok`, duplicates dropped), each
    listing `run_notes` and its groups' missing seeds."""
    config_keys = [c for c in ok.columns if c not in (*RUN_COLUMNS, *RESULT_COLUMNS)]
    configs = ok.drop_duplicates("run_dir")
    varying = varying_keys(configs[config_keys].to_dict("records"))
    experiment = str(configs["experiment"].iloc[0])
    spec = spec_for(experiment, configs["preset"], configs, varying)
    every = aggregate(ok, [*varying, *SETTING_KEYS.values(), *THESIS_SETTING, RECIPE])
    own = every[every["own_slip"]]  # rows under their run's own eval.slip
    stats = own[own["native"]]  # ... at their run's own grid size and K
    expected = {int(s) for s in runs["seed"].dropna()}

    def notes(rows: pd.DataFrame) -> list[str]:
        return run_notes + _missing_seed_notes(rows, expected)

    def context(rows: pd.DataFrame, drop: Sequence[str]) -> pd.DataFrame:
        """The group label without the keys a table already shows as columns."""
        labels = [label(r, [k for k in r["label_keys"].split("|") if k and k not in drop],
                        r["group"]) for _, r in rows.iterrows()]
        return rows.assign(context=labels)

    tables = {}
    for name, split, title in (("table_4_1", "test", "Table 4.1: general case (test split), "
                                "% (mean ± std over seeds)"),
                               ("table_4_2", "detour", "Table 4.2: detour case (detour split), "
                                "% (mean ± std over seeds)")):
        rows = stats[stats["split"] == split].assign(context=lambda s: s["label"])
        tables[name] = _table(name, title, rows, [], MAIN + EXTRA,
                              training_gains(rows) + notes(rows), THESIS[name])
    for key, follow in table_sweeps(spec, stats, varying):  # a grid sweep: a row group per size
        rows = context(stats, [key, *follow])
        rows = rows.assign(_v=pd.to_numeric(rows[key], errors="coerce"))
        rows = rows.sort_values(["context", "_v"], kind="stable")
        name = "sweep_" + key.split(".")[-1]
        title = f"Sweep over {key}" + (f" ({', '.join(follow)} following it)" if follow else "") \
            + ", % (mean ± std over seeds)"
        tables[name] = _table(name, title, rows, [key, *follow], MAIN, notes(rows))
    if shown := variants(spec, varying):
        rows = context(stats[~stats["model"].isin(list(REFERENCES))], shown)
        rows = rows.sort_values(["_split", "context", "_model", *shown], kind="stable",
                                key=lambda column: column.astype(str))
        tables["ablation"] = _table(
            "ablation", "Ablation: which HJ-VIN ingredient buys safety (VIN rows for reference)",
            rows, shown, MAIN, notes(rows))
    planned = own[own["group"].isin(own.loc[~own["native"], "group"])]
    if not planned.empty:
        rows = planned[~planned["model"].isin(list(REFERENCES))].assign(context=lambda s: s["label"])
        tables["plan_sizes"] = plan_table(rows, notes(rows))
    if any(stats[f"{m}_n"].fillna(0).gt(0).any() for m in SAFETY_METRICS):
        rows = stats.assign(context=lambda s: s["label"])
        tables["safety"] = safety_table(rows, notes(rows))
    seeded = ok[ok["native"] & ok["own_slip"]]
    if seeded.groupby("label")["seed"].nunique().gt(1).any():
        tables["per_seed"] = per_seed_table(seeded, notes(stats))
    slipped, twice = slip_stats(ok, [*varying, *SETTING_KEYS.values()])
    if not slipped.empty:
        tables["slip"] = slip_table(slipped, notes(slipped) + twice)
    return tables


def training_gains(rows: pd.DataFrame) -> list[str]:
    """One line per row group: what training added to each planner over its untrained row
    (``<planner>@init``, eval.untrained), in points of success and of violations (means)."""
    lines = []
    for group, part in rows.groupby("label", sort=False):
        by_model = {r["model"]: r for _, r in part.iterrows()}
        gains = []
        for model, row in by_model.items():
            start = by_model.get(model.replace(SHIELD_SUFFIX, "") + UNTRAINED_SUFFIX
                                 + (SHIELD_SUFFIX if model.endswith(SHIELD_SUFFIX) else ""))
            if UNTRAINED_SUFFIX in model or start is None:
                continue
            s0, s1 = 100 * start["success_rate_mean"], 100 * row["success_rate_mean"]
            v0, v1 = 100 * start["violation_rate_mean"], 100 * row["violation_rate_mean"]
            gains.append(f"{row['display']} success {s1 - s0:+.2f} points ({s0:.2f} to "
                         f"{s1:.2f}), violations {v1 - v0:+.2f} ({v0:.2f} to {v1:.2f})")
        if gains:
            where = f" ({group})" if rows["label"].nunique() > 1 and group else ""
            lines.append(f"gained by training{where}: " + "; ".join(gains))
    return lines


def _without_name(label: str) -> str:
    """A group label without its ``name=...`` part (the experiment's name when nothing is left)."""
    parts = [p for p in str(label).split(", ") if not p.startswith("name=")]
    return ", ".join(parts) or "all"


def per_seed_table(rows: pd.DataFrame, notes: list[str]) -> Table:
    """Every seed of each group of several seeds (hjvin/reporting/per_seed.py): success /
    violations per planner and split, the mean and the worst seed, the stage-2 transfer, and
    the seeds where HJ-VIN's success is below its VIN's."""
    shown, numbers, below = [], [], []
    # runs merged from folders of other names (tables --merge) are one group if nothing else
    # differs: a name labels a run, it does not change what was trained
    rows = rows.assign(label=rows["label"].map(_without_name))
    labels = [lab for lab, g in rows.groupby("label", sort=True) if g["seed"].nunique() > 1]
    for lab in labels:
        cells, plain, own_notes = per_seed(rows[rows["label"] == lab])
        if len(labels) > 1:
            cells.insert(0, "Group", lab)
            own_notes = [f"{lab}: {note}" for note in own_notes]
        shown.append(cells)
        numbers.append(plain.assign(label=lab))
        below += own_notes
    title = ("Per seed: success / violations in %, the mean and the worst seed (lowest success, "
             "highest violations); HJ-VIN's validation accuracy after stage 2's first epoch and "
             "at its lowest, minus its VIN's best")
    return Table("per_seed", title, pd.concat(shown, ignore_index=True).fillna(""),
                 pd.concat(numbers, ignore_index=True), below + notes)


def _whole(value) -> int | None:
    """A grid size or K from a table cell (numpy, pandas or plain), None if there is none."""
    try:
        return None if pd.isna(value) else int(value)
    except (TypeError, ValueError):
        return None


def _size(value) -> str:
    size = _whole(value)
    return "" if size is None else f"{size}x{size}"


def plan_table(stats: pd.DataFrame, notes: list[str]) -> Table:
    """Planning at other grid sizes and K (``eval.plan_sizes``): one row per group, split, grid
    size and K; per planner its success and violation rates. A row's n is its planners' largest;
    a cell averaged over fewer seeds says its own n."""
    keys = ["group", "split", "grid_size", "k"]
    ordered = stats.sort_values(["_label", "_split", "grid_size", "k", "_model"], kind="stable")
    planners = list(dict.fromkeys(ordered.sort_values("_model", kind="stable")["display"]))
    with_group = ordered["context"].nunique() > 1
    shown, numbers = [], []
    for _, rows in ordered.groupby(keys, sort=False, dropna=False):
        first, n = rows.iloc[0], int(rows["n"].max())
        trained, own_k = first.get(SETTING_KEYS["grid_size"]), first.get(SETTING_KEYS["k"])
        cells = {"Group": first["context"]} if with_group else {}
        cells |= {"Trained at": f"{_size(trained)}, K={text(own_k)}", "Split": first["split"],
                  "Grid": _size(first["grid_size"]), "K": text(_whole(first["k"]))}
        by_display = {r["display"]: r for _, r in rows.iterrows()}
        for planner in planners:
            for header, metric in PLAN:
                row = by_display.get(planner)
                cells[f"{planner} {header}"] = "" if row is None else _cell(row, metric, n)
        shown.append({**cells, "n": n})
        for _, row in rows.iterrows():
            number = {"label": row["label"], "model": row["model"], "split": row["split"],
                      "grid_size": row["grid_size"], "k": row["k"],
                      "trained_grid_size": trained, "trained_k": own_k, "n": int(row["n"])}
            number |= {f"{m}_{s}": row[f"{m}_{s}"] for m in METRICS for s in ("mean", "std", "n")}
            numbers.append(number)
    title = ("Planning at other grid sizes and K (eval.plan_sizes): success and violation "
             "rates, mean ± std over seeds")
    return Table("plan_sizes", title, pd.DataFrame(shown), pd.DataFrame(numbers), notes)


# The safety table: per planner the mean and the worst seed, the filter's work and the margin's
# classification errors (header, metric, the worst end or None for the mean ± std alone)
SAFETY = (("Success", "success_rate", None), ("Worst success", "success_rate", "min"),
          ("Violations", "violation_rate", None), ("Worst violation", "violation_rate", "max"),
          ("Interventions", "intervention_rate", None), ("Fallbacks", "fallback_rate", None),
          ("Margin false-safe", "margin_false_safe", None),
          ("Worst false-safe", "margin_false_safe", "max"),
          ("False-safe by the goal", "margin_false_safe_goal", None),
          ("Worst false-safe by the goal", "margin_false_safe_goal", "max"),
          ("Margin false-unsafe", "margin_false_unsafe", None))
SAFETY_METRICS = ("intervention_rate", "margin_false_safe")  # a table when a row has one


def _rate(value, digits: int = 2) -> str:
    return "" if pd.isna(value) else f"{100 * value:.{digits}f}"


def safety_table(stats: pd.DataFrame, notes: list[str]) -> Table:
    """Safety on every seed (docs/results/safety.md): one row per group, planner and split, the
    filtered planners (``eval.shield``) beside their own rows, with the worst seed beside each
    mean, the filter's intervention and fallback rates and the margin's false-safe rates (three
    decimals: one obstacle cell in a thousand maps shows)."""
    rows = stats[~stats["model"].isin(list(REFERENCES))]
    rows = rows.sort_values(["_label", "_split", "_model"], kind="stable")
    with_group = rows["context"].nunique() > 1
    shown, numbers = [], []
    for _, row in rows.iterrows():
        cells = {"Group": row["context"]} if with_group else {}
        cells |= {"Model": row["display"], "Split": row["split"]}
        for header, metric, end in SAFETY:
            digits = 3 if metric.startswith("margin_") else 2
            if end is None:
                mean, std = row[f"{metric}_mean"], row[f"{metric}_std"]
                cells[header] = ("" if pd.isna(mean) else _rate(mean, digits) if pd.isna(std)
                                 else f"{_rate(mean, digits)} ± {_rate(std, digits)}")
            else:
                cells[header] = _rate(row[f"{metric}_{end}"], digits)
        shown.append({**cells, "n": int(row["n"])})
        number = {"label": row["label"], "model": row["model"], "split": row["split"],
                  "n": int(row["n"])}
        number |= {f"{m}_{s}": row[f"{m}_{s}"] for _, m, _ in SAFETY
                   for s in ("mean", "std", "min", "max", "n")}
        numbers.append(number)
    title = ("Safety on every seed: rates in %, mean ± std over seeds beside the worst seed; "
             "'+ filter': the planner under an HJ-VIN's safety filter (eval.shield)")
    return Table("safety", title, pd.DataFrame(shown), pd.DataFrame(numbers), notes)


def _slip_cell(row: pd.Series, n: int) -> str:
    """success / violations in %, mean ± std; in parentheses the filter's intervention rate
    (a ``+ filter`` row) or the share of starts inside the robust safe set (the oracle's)."""
    cell = f"{_cell(row, 'success_rate', n)} / {_cell(row, 'violation_rate', n)}"
    for metric in ("intervention_rate", "robust_start_fraction"):
        if row[f"{metric}_n"] > 0:
            cell += f" ({_cell(row, metric, n)})"
    return cell


def slip_table(stats: pd.DataFrame, notes: list[str]) -> Table:
    """The slip sweep (``eval.slips``; hjvin/reporting/under_slip.py): one row per family,
    split and planner, one column per slip p. The planners are rows, not columns: with the
    references, three planners trained on each of two experts' labels and each under the filter
    they are 15, and 30 columns of success and violations would not read. A cell is success /
    violations (interventions), :func:`_slip_cell`; one averaged over fewer seeds than its row's
    n says its own n."""
    ordered = stats.sort_values(["_label", "_split", "_row", "slip"], kind="stable")
    slips = sorted(set(ordered["slip"].dropna()))
    with_group = ordered["context"].nunique() > 1
    shown, numbers = [], []
    for _, rows in ordered.groupby(["group", "_split", "labels", "model"], sort=False,
                                   dropna=False):
        first, n = rows.iloc[0], int(rows["n"].max())
        cells = {"Group": first["context"]} if with_group else {}
        cells |= {"Split": first["split"], "Planner": first["display"]}
        at = {float(r["slip"]): r for _, r in rows.iterrows()}
        for p in slips:
            cells[f"p = {p:g}"] = _slip_cell(at[p], n) if p in at else ""
        shown.append({**cells, "n": n})
        for _, row in rows.iterrows():
            number = {"label": row["context"] or row["label"], "model": row["model"],
                      "display": row["display"],
                      "labels": row["labels"] if isinstance(row["labels"], str) else "",
                      "split": row["split"], "slip": row["slip"], "n": int(row["n"])}
            number |= {f"{m}_{s}": row[f"{m}_{s}"] for m in METRICS
                       for s in ("mean", "std", "min", "max", "n")}
            numbers.append(number)
    title = ("Slip sweep (eval.slips): success / violation probability in %, mean ± std over "
             "seeds; in parentheses a filtered row's interventions (the share of decisions the "
             "filter changed) and the robust oracle's robust starts (the share of starts inside "
             "the robust safe set)")
    return Table("slip", title, pd.DataFrame(shown), pd.DataFrame(numbers), notes)


def write_tables(tables: dict[str, Table], out_dir: str | Path) -> list[Path]:
    """<name>.md, <name>.csv and <name>.tex for every table; returns the paths written."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    written = []
    for name, table in tables.items():
        bodies = [(".md", table.markdown())]
        if table.grid:
            bodies += [(".csv", table.numbers.to_csv(index=False)), (".tex", table.latex())]
        for suffix, body in bodies:
            written.append(Path(out_dir) / f"{name}{suffix}")
            written[-1].parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(written[-1], body)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hjvin.tables",
                                     description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("roots", nargs="*", default=["outputs"], metavar="ROOT",
                        help="folders searched recursively for metrics.json (default: outputs)")
    parser.add_argument("--out", help="output folder (default: <first ROOT>/tables)")
    parser.add_argument("--merge", action="store_true",
                        help="tabulate the runs of every experiment together, as one (groups "
                        "labelled by name), e.g. a run and its stage-2 rerun under another name")
    args = parser.parse_args(argv)
    if not find_metrics(args.roots):
        print(f"No metrics.json found under {', '.join(args.roots)}. {HINT}")
        return 1
    df, problems = load_runs(args.roots, merge=args.merge)
    if not (df["status"] == "ok").any():
        print(f"No successful run under {', '.join(args.roots)}. {HINT}")
        for _, note in _run_notes(df, problems):
            print(f"- {note}")
        return 1
    tables = build_tables(df, problems)
    out = Path(args.out) if args.out else Path(args.roots[0]) / "tables"
    try:
        write_tables(tables, out)
    except OSError as err:  # a read-only OUT, a file in its place, a full disk: one line
        print(f"error: {out}: cannot write the tables there ({unwritable(err)}); name another "
              "folder with --out", file=sys.stderr)
        return 2
    print(printed(tables))
    count = sum(t.grid for t in tables.values())
    print(f"Wrote {count} tables (.md, .csv, .tex) to {out}")
    return 0


def unwritable(err: OSError) -> str:
    """Why a folder could not be written, in a few words (and the file, where it is another)."""
    why = "a file is in the way" if isinstance(err, FileExistsError | NotADirectoryError) \
        else err.strerror or type(err).__name__
    return f"{why}: {err.filename}" if err.filename else why


def printed(tables: dict[str, Table]) -> str:
    """The tables as Markdown, under a heading per experiment where there are several."""
    parts, heading = [], None
    for name, table in tables.items():
        experiment = name.rpartition("/")[0]
        if experiment and experiment != heading:
            parts.append(f"## Experiment {experiment}\n")
            heading = experiment
        parts.append(table.markdown())
    return "\n".join(parts)


if __name__ == "__main__":
    sys.exit(main())
