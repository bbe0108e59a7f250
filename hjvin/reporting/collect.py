"""Reading run records: every ``metrics.json`` below some folders, as one DataFrame, and the
mean and std over seeds per configuration. Shared by the tables and the figures; reads result
files only and never imports training code."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import reprlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from omegaconf import OmegaConf

from hjvin.metrics.schema import EVAL_SPLITS, HEADLINE, REFERENCES, SETTING
from hjvin.metrics.schema import METRICS as SCHEMA

# Config keys that describe where or how a job ran, not what was trained: runs differing only
# in these (and the seed) are repeats of one experiment. Prefixes match whole dot-components.
IGNORED_PREFIXES = (
    "seed", "data.seed", "data.dir", "hydra", "paths", "launcher", "trainer.devices",
    "trainer.accelerator", "trainer.strategy", "trainer.num_threads", "resume", "eval.splits",
    "eval.plan_sizes", "eval.slips", "eval.checkpoint", "eval.run", "stage2.vin_checkpoint",
    "eval.shield", "eval.shield_from",  # they add filtered rows beside the planners' own
)
# Keys added to the config after records were written, with the value those records ran at:
# a record without one is read as having it, so old and new runs of one experiment group
# together (``planner.<name>.net.<arg>`` ones only where that planner's net is recorded).
ADDED_DEFAULTS = {"data.tie_break": "first", "data.world": "obstacles", "eval.slip": 0.0,
                  "eval.slip_samples": 32, "model.margin_reward": "full", "model.backup_slip": 0.1,
                  "model.shield": "none"}
ADDED_NET_DEFAULTS = {"hjvin": {"margin_reward": "full", "backup_slip": 0.1, "shield": "none"},
                      "rhjvin": {"backup_slip": 0.1, "shield": "none"}, "ehjvin": {"shield": "none"}}
NET_FROM_DATA = {"corner_cutting": "data.corner_cutting"}  # net arguments read from data.*
# Display names of records written before metrics.json named its planners.
LEGACY_DISPLAY = {"vin": "VIN", "hjvin": "HJ-VIN", **REFERENCES}
# averaged over seeds: the schema's metrics, and the oracle's fraction of robustly safe starts
METRICS = (*(m.name for m in SCHEMA if m.name != "n_trajectories"), "robust_start_fraction")
# The sweeps tabulated and plotted, in this order: a key whose values follow an earlier one's
# (model.k in a grid sweep, through its resolver) is shown beside it, not swept on its own.
SWEEP_KEYS = ("data.grid_size", "model.k", "model.lam")
FOLLOWS = {"data.grid_size": ("data.max_obstacles", "model.k")}  # conf/: ${..._for_grid:...}
# Where a result row's grid size and K live in the config (rows written before they carried
# their own are read as these; a row that differs was evaluated elsewhere: eval.plan_sizes).
SETTING_KEYS = {"grid_size": "data.grid_size", "k": "model.k"}
RUN_COLUMNS = ("run_dir", "status", "error", "experiment", "seed", "finished", "group", "label",
               "label_keys")
# `native`: the row ran at its run's own data.grid_size and model.k; `own_slip`: under its run's
# own eval.slip (not one of eval.slips)
RESULT_COLUMNS = ("model", "display", "rank", "split", *SETTING, "slip", "native", "own_slip",
                  *METRICS, "n_trajectories")
STATUSES = ("ok", "failed")  # what RunRecord.finish writes


@dataclass
class Problem:
    """Something the tables could not use, and why. `kind` leads its note: "unreadable" (not
    a readable record), "rejected" (a field of the wrong type), "dropped" (a result row outside
    the metric schema) or "missing" (a multirun job without an ok record, named by `overrides`)."""

    path: str
    reason: str
    kind: str = "unreadable"
    overrides: str = ""

    def note(self) -> str:
        """The one-line note the tables list."""
        where = f"{self.path} ({self.overrides})" if self.overrides else self.path
        return f"{self.kind}: {where}: {self.reason}"


class Rejected(ValueError):
    """A record that parses but whose fields have the wrong type."""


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


def has_prefix(key: str, prefixes: Sequence[str]) -> bool:
    """True if dot-key ``key`` is one of ``prefixes`` or lies below one (whole components)."""
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def is_ignored(key: str) -> bool:
    """True for keys that say where or how a job ran (IGNORED_PREFIXES, and the checkpoint file
    an evaluation read, ``planner.<name>.checkpoint``), not what it trained."""
    parts = key.split(".")
    return has_prefix(key, IGNORED_PREFIXES) or (
        len(parts) == 3 and parts[0] == "planner" and parts[2] == "checkpoint")


def mirrors_model(key: str, configs: Sequence[dict]) -> bool:
    """True for a planner argument that is a ``model.*`` key in every config (``planner.vin.net.k``
    is ``${model.k}``): it says nothing the model key does not."""
    parts = key.split(".")
    if len(parts) != 4 or parts[0] != "planner" or parts[2] != "net":
        return False
    return all(text(c.get(key)) == text(c.get(f"model.{parts[3]}")) for c in configs)


def varying_keys(configs: Sequence[dict]) -> list[str]:
    """Non-ignored keys whose value differs across `configs` ("name" first, then sorted),
    without planner arguments that mirror a model key."""
    keys = {k for c in configs for k in c if not is_ignored(k)}
    varying = [k for k in keys if len({text(c.get(k)) for c in configs}) > 1
               and not mirrors_model(k, configs)]
    return sorted(varying, key=lambda k: (k != "name", k))


def followers(rows: pd.DataFrame, key: str, keys: Sequence[str]) -> list[str]:
    """The keys of `keys` that follow `key` (FOLLOWS) and are a function of it across `rows`:
    in a grid sweep, model.k and data.max_obstacles follow data.grid_size through their
    resolvers. A table or plot over `key` shows them beside it, not as groups of their own."""
    keys = [k for k in keys if k in FOLLOWS.get(key, ()) and k in rows]
    cells = rows[[key, *keys]].map(text)
    return [k for k in keys if cells.groupby(key)[k].nunique().max() <= 1]


def sweeps(rows: pd.DataFrame, varying: Sequence[str]) -> list[tuple[str, list[str]]]:
    """(sweep key, its followers) for every SWEEP_KEY that varies, in order, without a key that
    follows an earlier sweep key (a grid sweep makes no sweep over the K that follows it)."""
    out: list[tuple[str, list[str]]] = []
    for key in (k for k in SWEEP_KEYS if k in varying):
        if not any(key in follow for _, follow in out):
            out.append((key, followers(rows, key, [k for k in varying if k != key])))
    return out


def text(value) -> str:
    """A config value as label/comparison text (numpy scalars from a DataFrame included)."""
    value = value.item() if hasattr(value, "item") else value
    if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
        return "null"
    return value if isinstance(value, str) else json.dumps(value, default=str)


def read_config(run_dir: Path, metrics: dict) -> dict | None:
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


def _is_number(value) -> bool:
    """True for JSON numbers (bool is an int to Python, not to the schema)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_types(metrics: dict, seed) -> None:
    """Raise Rejected where a field the tables group, sort or average by has the wrong type."""
    def bad(what: str, value, want: str) -> Rejected:
        return Rejected(f"{what} {reprlib.repr(value)} is not {want}")

    status = metrics.get("status", "failed")
    if status not in STATUSES:
        raise bad("status", status, " or ".join(STATUSES))
    if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool)):
        raise bad("seed", seed, "an integer")
    for key in ("error", "finished", "experiment"):
        if metrics.get(key) is not None and not isinstance(metrics[key], str):
            raise bad(f"'{key}'", metrics[key], "a string")
    results = metrics.get("results") or []
    if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
        raise Rejected("'results' is not a list of objects")
    for i, row in enumerate(results):
        for key in ("model", "split"):
            if not isinstance(row.get(key), str):
                raise bad(f"results[{i}].{key}", row.get(key), "a string")
        for key in SETTING:
            value = row.get(key)
            if value is not None and not (isinstance(value, int) and not isinstance(value, bool)):
                raise bad(f"results[{i}].{key}", value, "an integer")
        if row.get("slip") is not None and not _is_number(row["slip"]):
            raise bad(f"results[{i}].slip", row["slip"], "a number")
        for metric in SCHEMA:
            value = row.get(metric.name)
            if value is not None and not _is_number(value):
                raise bad(f"results[{i}].{metric.name}", value, "a number")


def _row_problem(row: dict) -> str | None:
    """Why a (type-checked) result row lies outside the metric schema, or None if it fits."""
    for metric in SCHEMA:
        value = row.get(metric.name)
        if value is None:  # not measured: left out of that metric's mean and count
            continue
        if metric.name == "n_trajectories":
            fits, want = isinstance(value, int) and value >= 0, "a non-negative integer"
        elif metric.rate:
            fits, want = 0 <= value <= 1, "a rate in [0, 1]"  # NaN fails too
        else:
            fits, want = math.isfinite(value), "a finite number"
        if not fits:
            return f"{row['model']}/{row['split']}: {metric.name}={value!r} is not {want}"
    return None


def _with_setting(row: dict, flat: dict) -> dict:
    """A (type-checked) result row with its grid size, K and slip (from the config where the row
    has none), `native`: whether the size and K are the run's own (the K of the row's planner,
    ``planner.<model>.net.k``, where the config has one, else ``model.k``), and `own_slip`:
    whether the slip is."""
    row, native = dict(row), True
    for field, key in SETTING_KEYS.items():
        own = flat.get(key)
        if field == "k":  # a planner's own K where its net sets one (gppn.net.k=30, model.k=90)
            own = flat.get(f"planner.{row.get('model')}.net.k", own)
        own = own if isinstance(own, int) and not isinstance(own, bool) else None
        if row.get(field) is None:
            row[field] = own
        native = native and (own is None or row[field] == own)
    own_slip = flat.get("eval.slip")
    own_slip = float(own_slip) if _is_number(own_slip) else 0.0
    row["slip"] = own_slip if row.get("slip") is None else float(row["slip"])
    return {**row, "native": native, "own_slip": row["slip"] == own_slip}


def _check_rows(results: list[dict]) -> tuple[list[dict], list[str]]:
    """The rows that fit the schema (one per model, split, grid size and K), and why each other
    was dropped."""
    kept, dropped, seen = [], [], set()
    for row in results:
        key = (row["model"], row["split"], *(row.get(s) for s in SETTING), row.get("slip"))
        size = row.get("grid_size")
        at = "" if row.get("native", True) else f" at {size}x{size}, K={row.get('k')}"
        at += "" if row.get("own_slip", True) else f" under slip {row.get('slip')}"
        twice = (f"{key[0]}/{key[1]}{at}: a second row for this model and split"
                 + (" at this setting" if at else ""))
        why = _row_problem(row) or (twice if key in seen else None)  # would count twice
        if why:
            dropped.append(why)
        else:
            kept.append(row)
            seen.add(key)
    return kept, dropped


def with_added_defaults(flat: dict) -> dict:
    """``flat`` with the keys of ADDED_DEFAULTS it lacks (older records)."""
    out = {**{k: v for k, v in ADDED_DEFAULTS.items() if k not in flat}, **flat}
    for name, args in ADDED_NET_DEFAULTS.items():
        if any(k.startswith(f"planner.{name}.net.") for k in flat):
            out.update({f"planner.{name}.net.{a}": v for a, v in args.items()
                        if f"planner.{name}.net.{a}" not in flat})
            out.update({f"planner.{name}.net.{a}": flat.get(key, True)
                        for a, key in NET_FROM_DATA.items()
                        if f"planner.{name}.net.{a}" not in flat})
    return out


def _read_run(path: Path) -> dict:
    """One metrics.json -> {run fields..., "flat": flattened config, "results": [...], "dropped":
    why each dropped result row was dropped}. Raises Rejected for fields of the wrong type."""
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"not valid JSON ({err})") from err
    if not isinstance(metrics, dict):
        raise ValueError("not a JSON object")
    config = read_config(path.parent, metrics)
    if config is None:
        raise ValueError("no 'config' in metrics.json and no .hydra/config.yaml beside it")
    seed = metrics.get("seed", config.get("seed"))
    _check_types(metrics, seed)
    flat = with_added_defaults(flatten(config))
    kept = {k: text(v) for k, v in flat.items() if not is_ignored(k)}
    results, dropped = _check_rows([_with_setting(r, flat) for r in metrics.get("results") or []])
    planners = metrics.get("planners") or {}
    if not isinstance(planners, dict):
        raise Rejected("'planners' is not an object")
    return {
        "planners": {str(k): str(v) for k, v in planners.items()},
        "run_dir": str(path.parent), "status": metrics.get("status", "failed"),
        "error": metrics.get("error"), "seed": seed,
        "experiment": metrics.get("experiment", config.get("name")),
        "finished": metrics.get("finished"), "flat": flat, "results": results, "dropped": dropped,
        "group": hashlib.sha1(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:12],
    }


def find_metrics(roots: Iterable[str | Path]) -> list[Path]:
    """Every metrics.json below the roots (each file once, even where roots overlap)."""
    found = {p.resolve(): p for root in roots for p in Path(root).rglob("metrics.json")}
    return sorted(found.values())


def _natural(path: Path) -> list:
    """Sort key that puts job folder 2 before 10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def sweep_jobs(multirun_yaml: Path) -> list[list[str]] | None:
    """Every job's overrides in a multirun.yaml, as Hydra's basic sweeper expands them (its
    params, then the command line's overrides, a later key replacing an earlier one; the
    cartesian product of the comma-separated values); None for another sweeper."""
    # Hydra's own parser, so that a list value such as planner=[vin,hjvin] is not split;
    # imported here as only multiruns need it.
    from hydra.core.override_parser.overrides_parser import OverridesParser

    conf = OmegaConf.to_container(OmegaConf.load(multirun_yaml), resolve=False).get("hydra") or {}
    sweeper = conf.get("sweeper") or {}
    if not str(sweeper.get("_target_", "BasicSweeper")).endswith("BasicSweeper"):
        return None
    params = [f"{k}={v}" for k, v in (sweeper.get("params") or {}).items()]
    task = [str(o) for o in (conf.get("overrides") or {}).get("task") or []]
    choices = {}
    for override in OverridesParser.create().parse_overrides(params + task):
        key = override.get_key_element()
        values = (override.sweep_string_iterator() if override.is_sweep_override()
                  else [override.get_value_element_as_str()])
        choices[key] = [f"{key}={v}" for v in values]
    return [list(job) for job in itertools.product(*choices.values())]


def sweep_problems(roots: Iterable[str | Path], state: dict[Path, str]) -> list[Problem]:
    """For every multirun below `roots`: each job folder whose `state` (by resolved folder:
    "ok", else why not) is not ok, and each job of the sweep that never got a folder."""
    sweeps = {p.parent.resolve(): p.parent
              for root in roots for p in Path(root).rglob("multirun.yaml")}
    problems = []
    for sweep in sorted(sweeps.values()):
        launched = set()
        for file in sorted(sweep.rglob(".hydra/overrides.yaml"), key=_natural):
            job = file.parent.parent
            try:
                overrides = [str(o) for o in OmegaConf.to_container(OmegaConf.load(file))]
            except Exception:  # a job's broken overrides.yaml must not stop the tables
                overrides = ["unreadable .hydra/overrides.yaml"]
            launched.add(frozenset(overrides))
            why = state.get(job.resolve(), "no metrics.json")
            if why != "ok":
                problems.append(Problem(str(job), why, "missing", " ".join(overrides)))
        try:
            jobs = sweep_jobs(sweep / "multirun.yaml") or []
        except Exception as err:  # unreadable YAML or a sweep this parser cannot expand
            reason = f"cannot list the sweep's jobs ({type(err).__name__}: {err})"
            problems.append(Problem(str(sweep / "multirun.yaml"), " ".join(reason.split())))
            continue
        problems += [Problem(str(sweep), "no job folder (not launched)",
                             "missing", " ".join(job)) for job in jobs
                     if frozenset(job) not in launched]
    return problems


def load_runs(roots: Iterable[str | Path]) -> tuple[pd.DataFrame, list[Problem]]:
    """All results below `roots`: one row per result row (a run without results gets one row
    with empty model/split, so failed seeds still count), plus the Problems: files that could
    not be read or were rejected, dropped result rows and missing jobs of multiruns.

    Columns: the flattened config keys, RUN_COLUMNS and RESULT_COLUMNS. `group` identifies a
    configuration up to IGNORED_PREFIXES; `label` names it by the keys that vary among the ok
    runs of its experiment name (plus ``name=`` when several names are read), and
    `label_keys` lists those keys, joined by "|".
    """
    runs, problems, state = [], [], {}
    for path in find_metrics(roots):
        try:
            runs.append(_read_run(path))
        except ValueError as err:
            kind = "rejected" if isinstance(err, Rejected) else "unreadable"
            problems.append(Problem(str(path), " ".join(str(err).split()), kind))  # one line
            state[path.parent.resolve()] = f"metrics.json {kind}"
            continue
        problems += [Problem(str(path), why, "dropped") for why in runs[-1]["dropped"]]
        state[path.parent.resolve()] = "ok" if runs[-1]["status"] == "ok" else "run failed"
    problems += sweep_problems(roots, state)

    def name_of(run: dict) -> str:
        return text(run["flat"].get("name"))

    ok_runs = [r for r in runs if r["status"] == "ok"]
    names = sorted({name_of(r) for r in ok_runs})
    within = {n: varying_keys([r["flat"] for r in ok_runs if name_of(r) == n]) for n in names}
    rows = []
    for run in runs:
        keys = (["name"] if len(names) > 1 else []) + [
            k for k in within.get(name_of(run), []) if k != "name"]
        label = ", ".join(f"{k}={text(run['flat'].get(k))}" for k in keys)
        base = {**run["flat"], **{k: run.get(k) for k in RUN_COLUMNS}}
        base["label"] = label or str(run["experiment"])
        base["label_keys"] = "|".join(keys)
        order = [m for m in run["planners"] or LEGACY_DISPLAY if m not in REFERENCES]
        order += list(REFERENCES)
        for result in run["results"] or [{}]:
            model = result.get("model")
            row = {**base, **{k: result.get(k) for k in RESULT_COLUMNS}}
            shown = run["planners"].get(model)
            if not shown or shown == model:  # before ac8dee7 a stage-2 run's source showed its key
                shown = LEGACY_DISPLAY.get(model, model)
            row["display"] = shown
            row["rank"] = order.index(model) if model in order else len(order) - 0.5
            rows.append(row)
    df = pd.DataFrame(rows)
    for column in (*RUN_COLUMNS, *RESULT_COLUMNS):
        if column not in df:
            df[column] = None
    for column in METRICS:
        df[column] = pd.to_numeric(df[column], errors="coerce")
    for column in SETTING:
        df[column] = pd.to_numeric(df[column], errors="coerce").astype("Int64")
    df["slip"] = pd.to_numeric(df["slip"], errors="coerce")
    df["native"] = df["native"].fillna(True).astype(bool)
    df["own_slip"] = df["own_slip"].fillna(True).astype(bool)
    return df, problems


def aggregate(ok: pd.DataFrame, config_keys: Sequence[str]) -> pd.DataFrame:
    """Per (group, model, split, grid_size, k, slip): {metric}_mean, {metric}_std (sample std,
    ddof=1; NaN, shown blank, when only one value), {metric}_min and _max (the two ends over
    seeds) and {metric}_n (the values averaged: runs with that metric), n (the headline metrics'
    count), seeds, native, own_slip, label and the group's `config_keys`."""
    rows = ok.dropna(subset=["model", "split"])
    grouped = rows.groupby(["group", "model", "split", *SETTING, "slip"], sort=False, dropna=False)
    stats = grouped[list(METRICS)].agg(["mean", "std", "count", "min", "max"])
    stats.columns = [f"{metric}_{'n' if stat == 'count' else stat}" for metric, stat in stats.columns]
    # Rows without a metric (null) do not count; where the headline metrics disagree, the
    # tables mark the cells whose count differs from n.
    stats["n"] = stats[[f"{m}_n" for m in HEADLINE]].max(axis=1)
    stats["seeds"] = grouped["seed"].agg(lambda s: tuple(sorted({int(x) for x in s.dropna()})))
    stats["display"] = grouped["display"].first()
    stats["native"] = grouped["native"].all()
    stats["own_slip"] = grouped["own_slip"].all()
    stats["_model"] = grouped["rank"].min()  # the run's planner order, expert last
    config_keys = [k for k in dict.fromkeys(config_keys) if k in ok]
    per_group = ok.groupby("group")[["label", "label_keys", *config_keys]].first()
    stats = stats.reset_index().merge(per_group, left_on="group", right_index=True)
    stats["_split"] = stats["split"].map({s: i for i, s in enumerate(EVAL_SPLITS)}).fillna(9)
    # labels in natural order (data.grid_size=8 before 16), then the run's planner order, splits
    padded = stats["label"].astype(str).str.replace(r"\d+", lambda m: m.group().zfill(12), regex=True)
    return stats.assign(_label=padded).sort_values(["_label", "_model", "_split"])
