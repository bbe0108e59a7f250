"""Tables 4.1 and 4.2, the sweep tables and the ablation table, from every metrics.json below ROOT.

Reads result files only and never imports training code, so it runs wherever pandas does.
Usage: python -m hjvin.tables [ROOT ...] [--out DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from omegaconf import OmegaConf

from hjvin.atomic import write_text_atomic

# Config keys that describe where or how a job ran, not what was trained: runs differing only
# in these (and the seed) are repeats of one experiment. Prefixes match whole dot-components.
IGNORED_PREFIXES = (
    "seed", "data.seed", "data.dir", "hydra", "paths", "launcher", "trainer.devices",
    "trainer.accelerator", "trainer.strategy", "trainer.num_threads", "resume", "eval.splits",
    "stage2.vin_checkpoint",
)
MODELS = {"vin": "VIN", "hjvin": "HJ-VIN", "expert": "Expert"}  # also the row order
SPLITS = ("test", "detour")
METRICS = ("accuracy", "optimal_accuracy", "success_rate", "violation_rate", "timeout_rate",
           "path_ratio")
SWEEP_KEYS = ("model.k", "model.lam", "data.grid_size")
VARIANT_KEYS = ("model.margin", "model.zero_level", "model.backup", "model.failure_padding",
                "model.lam_schedule", "model.reward_init")
# The thesis' published numbers in percent: (accuracy, success rate, violation rate).
THESIS = {
    "table_4_1": {"vin": (97.65, 96.99, 3.00), "hjvin": (95.42, 91.00, 0.00)},
    "table_4_2": {"vin": (97.65, 69.31, 23.54), "hjvin": (94.42, 64.23, 0.23)},
}
THESIS_HEADERS = ("Thesis accuracy", "Thesis success", "Thesis violation")  # beside MAIN's
MAIN = (("Testing accuracy", "accuracy"), ("Success rate", "success_rate"),
        ("Safety violation rate", "violation_rate"))
EXTRA = (("Optimal-action accuracy", "optimal_accuracy"), ("Timeout rate", "timeout_rate"))
RUN_COLUMNS = ("run_dir", "status", "error", "experiment", "seed", "finished", "group", "label",
               "label_keys")
RESULT_COLUMNS = ("model", "split", *METRICS, "n_trajectories")
HINT = ("Produce results with `python -m hjvin.train +experiment=case1` (one run) "
        "or `make reproduce` (the paper sweep).")


@dataclass
class Problem:
    """A metrics.json that could not be used, and why."""

    path: str
    reason: str


@dataclass
class Table:
    """One table: `shown` holds the formatted cells, `numbers` plain numeric columns for CSV."""

    name: str
    title: str
    shown: pd.DataFrame
    numbers: pd.DataFrame
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", markdown_grid(self.shown)]
        if self.notes:
            lines += ["", *(f"- {note}" for note in self.notes)]
        return "\n".join(lines) + "\n"

    def latex(self) -> str:
        body = self.shown.to_latex(index=False, escape=True)
        # Escaping first keeps "_" and "%" safe; the plus-minus sign is then typeset as maths.
        comments = "".join(f"% {note}\n" for note in self.notes)
        return f"% {self.title}\n{comments}" + body.replace("±", r"$\pm$")


def flatten(config: dict, prefix: str = "") -> dict:
    """Nested dict -> {dot.key: value}; lists (and empty dicts) become their JSON text."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(flatten(value, name + "."))
        elif isinstance(value, (list, tuple, dict)):
            flat[name] = json.dumps(value, sort_keys=True, default=str)
        else:
            flat[name] = value
    return flat


def is_ignored(key: str) -> bool:
    """True for keys that say where or how a job ran (IGNORED_PREFIXES), not what it trained."""
    return any(key == p or key.startswith(p + ".") for p in IGNORED_PREFIXES)


def varying_keys(configs: Sequence[dict]) -> list[str]:
    """Non-ignored keys whose value differs across `configs` ("name" first, then sorted)."""
    keys = {k for c in configs for k in c if not is_ignored(k)}
    varying = [k for k in keys if len({_text(c.get(k)) for c in configs}) > 1]
    return sorted(varying, key=lambda k: (k != "name", k))


def _text(value) -> str:
    """A config value as label/comparison text (numpy scalars from a DataFrame included)."""
    value = value.item() if hasattr(value, "item") else value
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "null"
    return value if isinstance(value, str) else json.dumps(value, default=str)


def _read_config(run_dir: Path, metrics: dict) -> dict | None:
    """The job's resolved config: from metrics.json, else the .hydra/config.yaml beside it."""
    if isinstance(metrics.get("config"), dict):
        return metrics["config"]
    saved = run_dir / ".hydra" / "config.yaml"
    if not saved.is_file():
        return None
    try:
        conf = OmegaConf.load(saved)
    except Exception as err:  # a YAML error must not stop the other runs' tables
        raise ValueError(f"{saved} is not readable YAML ({err})") from err
    try:
        return OmegaConf.to_container(conf, resolve=True)
    except Exception:  # ${hydra:...} interpolations only resolve inside a Hydra job
        return OmegaConf.to_container(conf, resolve=False)


def _read_run(path: Path) -> dict:
    """One metrics.json -> {run fields..., "flat": flattened config, "results": [...]}."""
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"not valid JSON ({err})") from err
    if not isinstance(metrics, dict):
        raise ValueError("not a JSON object")
    config = _read_config(path.parent, metrics)
    if config is None:
        raise ValueError("no 'config' in metrics.json and no .hydra/config.yaml beside it")
    flat = flatten(config)
    kept = {k: _text(v) for k, v in flat.items() if not is_ignored(k)}
    results = metrics.get("results") or []
    if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
        raise ValueError("'results' is not a list of objects")
    return {
        "run_dir": str(path.parent), "status": metrics.get("status", "failed"),
        "error": metrics.get("error"), "seed": metrics.get("seed", config.get("seed")),
        "experiment": metrics.get("experiment", config.get("name")),
        "finished": metrics.get("finished"), "flat": flat, "results": results,
        "group": hashlib.sha1(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:12],
    }


def find_metrics(roots: Iterable[str | Path]) -> list[Path]:
    """Every metrics.json below the roots (each file once, even where roots overlap)."""
    found = {p.resolve(): p for root in roots for p in Path(root).rglob("metrics.json")}
    return sorted(found.values())


def load_runs(roots: Iterable[str | Path]) -> tuple[pd.DataFrame, list[Problem]]:
    """All results below `roots`: one row per result row (a run without results gets one row
    with empty model/split, so failed seeds still count), plus the files that could not be read.

    Columns: the flattened config keys, RUN_COLUMNS and RESULT_COLUMNS. `group` identifies a
    configuration up to IGNORED_PREFIXES; `label` names it by the keys that vary among the ok
    runs of its experiment name (plus ``name=`` when several names are read), and
    `label_keys` lists those keys, joined by "|".
    """
    runs, problems = [], []
    for path in find_metrics(roots):
        try:
            runs.append(_read_run(path))
        except ValueError as err:
            problems.append(Problem(str(path), " ".join(str(err).split())))  # one line
    def name_of(run: dict) -> str:
        return _text(run["flat"].get("name"))

    ok_runs = [r for r in runs if r["status"] == "ok"]
    names = sorted({name_of(r) for r in ok_runs})
    within = {n: varying_keys([r["flat"] for r in ok_runs if name_of(r) == n]) for n in names}
    rows = []
    for run in runs:
        keys = (["name"] if len(names) > 1 else []) + [
            k for k in within.get(name_of(run), []) if k != "name"]
        label = ", ".join(f"{k}={_text(run['flat'].get(k))}" for k in keys)
        base = {**run["flat"], **{k: run.get(k) for k in RUN_COLUMNS}}
        base["label"] = label or str(run["experiment"])
        base["label_keys"] = "|".join(keys)
        for result in run["results"] or [{}]:
            rows.append({**base, **{k: result.get(k) for k in RESULT_COLUMNS}})
    df = pd.DataFrame(rows)
    for column in (*RUN_COLUMNS, *RESULT_COLUMNS):
        if column not in df:
            df[column] = None
    for column in METRICS:
        df[column] = pd.to_numeric(df[column], errors="coerce")
    return df, problems


def aggregate(ok: pd.DataFrame, config_keys: Sequence[str]) -> pd.DataFrame:
    """Per (group, model, split): {metric}_mean, {metric}_std (sample std, ddof=1; NaN, shown
    blank, when n = 1), n (runs = seeds) and seeds, plus label and the group's `config_keys`."""
    rows = ok.dropna(subset=["model", "split"])
    grouped = rows.groupby(["group", "model", "split"], sort=False)
    stats = grouped[list(METRICS)].agg(["mean", "std"])
    stats.columns = [f"{metric}_{stat}" for metric, stat in stats.columns]
    stats["n"] = grouped["run_dir"].nunique()
    stats["seeds"] = grouped["seed"].agg(lambda s: tuple(sorted({int(x) for x in s.dropna()})))
    per_group = ok.groupby("group")[["label", "label_keys", *config_keys]].first()
    stats = stats.reset_index().merge(per_group, left_on="group", right_index=True)
    # Ranks in the paper's order (unknown names last) for the tables to sort by.
    stats["_model"] = stats["model"].map({m: i for i, m in enumerate(MODELS)}).fillna(9)
    stats["_split"] = stats["split"].map({s: i for i, s in enumerate(SPLITS)}).fillna(9)
    return stats.sort_values(["label", "_model", "_split"])


def _drop_duplicate_seeds(ok: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Reruns of one config and seed would count twice: keep the newest, say so."""
    runs = ok.drop_duplicates("run_dir").sort_values("finished", na_position="first")
    newest = runs.drop_duplicates(["group", "seed"], keep="last")
    notes = [f"duplicate: {r['run_dir']} (seed {r['seed']}) ignored, a newer run of the same "
             "config and seed exists" for _, r in runs[~runs.index.isin(newest.index)].iterrows()]
    return ok[ok["run_dir"].isin(newest["run_dir"])], notes


def _run_notes(df: pd.DataFrame, problems: Sequence[Problem]) -> list[str]:
    """Failed runs (folder, seed, first line of the error) and unreadable files."""
    failed = df[df["status"] != "ok"].drop_duplicates("run_dir")
    notes = []
    for _, run in failed.iterrows():
        lines = [] if pd.isna(run["error"]) else str(run["error"]).strip().splitlines()
        error = lines[0] if lines else "no error message"
        notes.append(f"failed: {run['run_dir']} (seed {run['seed']}): {error}")
    return notes + [f"unreadable: {p.path}: {p.reason}" for p in problems]


def _missing_seed_notes(stats: pd.DataFrame, expected: set[int]) -> list[str]:
    """One line per group and set of missing seeds, naming the rows unless it is all of them."""
    lines: dict[tuple[str, tuple], list[str]] = {}
    for _, row in stats.iterrows():
        missing = tuple(sorted(expected - set(row["seeds"])))
        if missing:
            where = f"{MODELS.get(row['model'], row['model'])} {row['split']}"
            lines.setdefault((row["label"], missing), []).append(where)
    sizes = stats["label"].value_counts()
    return [f"missing seeds {', '.join(map(str, seeds))} in {label}"
            + ("" if len(rows) == sizes[label] else f" ({', '.join(rows)})")
            for (label, seeds), rows in lines.items()]


def _pct(mean: float, std: float) -> str:
    if pd.isna(mean):
        return ""
    return f"{100 * mean:.2f}" if pd.isna(std) else f"{100 * mean:.2f} ± {100 * std:.2f}"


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
        paper = (thesis or {}).get(row["model"])
        cells = {"Group": row["context"]} if with_group else {}
        cells |= {key: _text(row[key]) for key in keys}
        cells["Model"] = MODELS.get(row["model"], row["model"])
        cells |= {"Split": row["split"]} if with_split else {}
        for i, (header, metric) in enumerate(shown_metrics):
            cells[header] = _pct(row[f"{metric}_mean"], row[f"{metric}_std"])
            if thesis is not None and i < len(THESIS_HEADERS):
                cells[THESIS_HEADERS[i]] = f"{paper[i]:.2f}" if paper else ""
        shown.append({**cells, "n": int(row["n"])})
        number = {"label": row["label"], "model": row["model"], "split": row["split"],
                  **{key: row[key] for key in keys}, "n": int(row["n"])}
        number |= {f"{m}_{s}": row[f"{m}_{s}"] for m in METRICS for s in ("mean", "std")}
        if thesis is not None:
            for i, (_, metric) in enumerate(MAIN):
                number[f"thesis_{metric}"] = paper[i] / 100 if paper else None
        numbers.append(number)
    return Table(name, title, pd.DataFrame(shown), pd.DataFrame(numbers), notes)


def build_tables(df: pd.DataFrame, problems: Sequence[Problem] = ()) -> dict[str, Table]:
    """Table name -> Table: table_4_1, table_4_2, and sweep_<key> / ablation where those vary.

    Only ok runs are averaged; every table lists failed runs, unreadable `problems`, ignored
    duplicates and the seeds each of its groups lacks (expected = seeds of ok + failed runs).
    """
    config_keys = [c for c in df.columns if c not in (*RUN_COLUMNS, *RESULT_COLUMNS)]
    ok, duplicates = _drop_duplicate_seeds(df[df["status"] == "ok"])
    varying = varying_keys(ok.drop_duplicates("run_dir")[config_keys].to_dict("records"))
    stats = aggregate(ok, varying)
    expected = {int(s) for s in df["seed"].dropna()}
    run_notes = _run_notes(df, problems) + duplicates

    def notes(rows: pd.DataFrame) -> list[str]:
        return run_notes + _missing_seed_notes(rows, expected)

    def context(rows: pd.DataFrame, drop: Sequence[str]) -> pd.DataFrame:
        """The group label without the keys a table already shows as columns."""
        text = [", ".join(f"{k}={_text(r[k])}" for k in r["label_keys"].split("|")
                          if k and k not in drop) for _, r in rows.iterrows()]
        return rows.assign(context=text)

    tables = {}
    for name, split, title in (("table_4_1", "test", "Table 4.1: general case (test split)"),
                               ("table_4_2", "detour", "Table 4.2: detour case (detour split)")):
        rows = stats[stats["split"] == split].assign(context=lambda s: s["label"])
        tables[name] = _table(name, title, rows, [], MAIN + EXTRA, notes(rows), THESIS[name])
    for key in (k for k in SWEEP_KEYS if k in varying):
        rows = context(stats, [key])
        rows = rows.assign(_v=pd.to_numeric(rows[key], errors="coerce"))
        rows = rows.sort_values(["context", "_v"], kind="stable")
        name = "sweep_" + key.split(".")[-1]
        tables[name] = _table(name, f"Sweep over {key}", rows, [key], MAIN, notes(rows))
    variants = [k for k in VARIANT_KEYS if k in varying]
    if variants:
        rows = context(stats[stats["model"].isin(["vin", "hjvin"])], variants)
        rows = rows.sort_values(["_split", "context", "_model", *variants], kind="stable",
                                key=lambda column: column.astype(str))
        tables["ablation"] = _table(
            "ablation", "Ablation: which HJ-VIN ingredient buys safety (VIN rows for reference)",
            rows, variants, MAIN, notes(rows))
    return tables


def write_tables(tables: dict[str, Table], out_dir: str | Path) -> list[Path]:
    """<name>.md, <name>.csv and <name>.tex for every table; returns the paths written."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    written = []
    for name, table in tables.items():
        for suffix, text in ((".md", table.markdown()), (".csv", table.numbers.to_csv(index=False)),
                             (".tex", table.latex())):
            written.append(Path(out_dir) / f"{name}{suffix}")
            write_text_atomic(written[-1], text)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hjvin.tables",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="*", default=["outputs"], metavar="ROOT",
                        help="folders searched recursively for metrics.json (default: outputs)")
    parser.add_argument("--out", help="output folder (default: <first ROOT>/tables)")
    args = parser.parse_args(argv)
    if not find_metrics(args.roots):
        print(f"No metrics.json found under {', '.join(args.roots)}. {HINT}")
        return 1
    df, problems = load_runs(args.roots)
    if not (df["status"] == "ok").any():
        print(f"No successful run under {', '.join(args.roots)}. {HINT}")
        for note in _run_notes(df, problems):
            print(f"- {note}")
        return 1
    tables = build_tables(df, problems)
    out = Path(args.out) if args.out else Path(args.roots[0]) / "tables"
    write_tables(tables, out)
    print("\n".join(table.markdown() for table in tables.values()))
    print(f"Wrote {len(tables)} tables (.md, .csv, .tex) to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
