"""Reading run records: every ``metrics.json`` below some folders, brought up to the current
schema (:func:`migrate`), as one DataFrame, and the mean and std over seeds per configuration.
Shared by the tables and the figures; reads result files only and never imports training code."""

from __future__ import annotations

import copy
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

from hjvin.core.compat import fill_added, fill_v1
from hjvin.metrics.schema import (
    EVAL_SPLITS,
    EXPERT,
    HEADLINE,
    MARKS,
    PROVENANCE,
    RECORD_SCHEMA,
    REFERENCES,
    SETTING,
)
from hjvin.metrics.schema import METRICS as SCHEMA
from hjvin.reporting.provenance import (
    DEFAULT_LABELS,
    describe,
    display_of,
    experiment_of,
    is_number,
    labels_of,
    marks,
    own_setting,
    preset_of,
    trained_display,
    world_of,
)

# Config keys that describe where or how a job ran, not what was trained: runs differing only
# in these (and the seed) are repeats of one experiment. Prefixes match whole dot-components.
IGNORED_PREFIXES = (
    "seed", "data.seed", "data.dir", "hydra", "paths", "launcher", "trainer.devices",
    "trainer.accelerator", "trainer.strategy", "trainer.num_threads", "trainer.vi_threads",
    "trainer.vi_segment",
    "resume", "eval.splits",
    "eval.plan_sizes", "eval.slips", "eval.checkpoint", "eval.run", "eval.allow_unfinished",
    "stage2.vin_checkpoint", "stage2.reuse_vin", "stage2.vin_cache",
    "eval.shield", "eval.shield_from",  # they add filtered rows beside the planners' own
    "logger",  # where a run logged
)  # callbacks count (early stopping changes what is trained), but for where they write: is_ignored
# averaged over seeds: the schema's metrics, and the oracle's fraction of robustly safe starts
METRICS = (*(m.name for m in SCHEMA if m.name != "n_trajectories"), "robust_start_fraction")
# The keys an experiment may sweep (hjvin/reporting/specs.py), in this order: a key whose values
# follow an earlier one's (model.k in a grid sweep, through its resolver) is shown beside it, not
# swept on its own.
SWEEP_KEYS = ("data.grid_size", "model.k", "model.lam")
FOLLOWS = {"data.grid_size": ("data.max_obstacles", "model.k")}  # conf/: ${..._for_grid:...}
# Where a run's own grid size and K live in its config (a row at another setting was evaluated
# elsewhere: eval.plan_sizes; a version-1 row without them is read as these).
RUN_COLUMNS = ("run_dir", "status", "error", "experiment", "preset", "seed", "finished", "group",
               "label", "label_keys", "labels", "family")
# `labels`: the expert whose labels the row's planner imitated (data.expert, "dijkstra" where a
# record has none; None on the reference rows, computed on the true map). `family`: the group
# up to FAMILY_FREE (:func:`families`), the slip table's rows.
# The keys a family's groups may differ in: a Dijkstra-trained sweep and a max_reach-trained
# one of the same setting (under different names, tabulated with --merge) are one family.
FAMILY_FREE = ("name", "data.expert", "data.expert_slip")
# The planners a run trained, as the override that picks them reads (``planner=[vin,hjvin]``):
# a flat key of its own, so that labels say which planners a run has where runs differ in them
PLANNERS_KEY = "planner"
# ... and provenance: an evaluation's record says which run and checkpoints it read, and holds
# each planner as it ran (its net; role=checkpoint), where its training run's holds how it was
# trained (role, source, transfer.*): the same networks either way, so only planner.*.net.*
# counts
PROVENANCE_FREE = ("paths", "eval.run", "eval.checkpoint", "eval.allow_unfinished")
# the row's MARKS (hjvin/metrics/schema.py): `native`, at its run's own data.grid_size and K;
# `own_slip`, under its run's own eval.slip; `filter`, the safety filter it ran under
RESULT_COLUMNS = ("model", "display", "rank", "split", *SETTING, "slip", *MARKS,
                  "world", "data_hash", *METRICS, "n_trajectories")
LABEL_WIDTH = 100  # a group label longer than this is cut, and ends with its group's id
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
    """True for keys that say where or how a job ran (IGNORED_PREFIXES, the checkpoint file an
    evaluation read, ``planner.<name>.checkpoint``, and the folder a callback writes into,
    ``callbacks.<name>.dirpath``), not what it trained."""
    parts = key.split(".")
    return has_prefix(key, IGNORED_PREFIXES) or (
        len(parts) == 3 and parts[0] == "planner" and parts[2] == "checkpoint") or (
        len(parts) == 3 and parts[0] == "callbacks" and parts[2] == "dirpath")


def mirrors_model(key: str, configs: Sequence[dict]) -> bool:
    """True for a planner argument that is a ``model.*`` key in every config (``planner.vin.net.k``
    is ``${model.k}``): it says nothing the model key does not."""
    parts = key.split(".")
    if len(parts) != 4 or parts[0] != "planner" or parts[2] != "net":
        return False
    return all(text(c.get(key)) == text(c.get(f"model.{parts[3]}")) for c in configs)


def planner_of(key: str) -> str | None:
    """The planner a ``planner.<name>.*`` key belongs to (None for other keys)."""
    parts = key.split(".")
    return parts[1] if len(parts) >= 3 and parts[0] == "planner" else None


def _planners_of(config: dict) -> set[str]:
    """The planners whose ``planner.<name>.*`` keys `config` holds (a DataFrame row's absent
    keys read as null)."""
    return {planner_of(k) for k, v in config.items() if planner_of(k) and text(v) != "null"}


def varying_keys(configs: Sequence[dict]) -> list[str]:
    """Non-ignored keys whose value differs across `configs` ("name" first, then sorted),
    without planner arguments that mirror a model key. A planner's own keys are compared
    among the configs that train it: that another run lacks the planner is what
    PLANNERS_KEY (``planner=[vin]``) says, not ``planner.gppn.display=null``."""
    keys = {k for c in configs for k in c if not is_ignored(k)}
    present = [_planners_of(c) for c in configs]

    def among(key: str) -> list[dict]:
        if planner_of(key) is None:
            return list(configs)
        return [c for c, has in zip(configs, present, strict=True) if planner_of(key) in has]

    varying = [k for k in keys if len({text(c.get(k)) for c in among(k)}) > 1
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


def _check_types(metrics: dict, seed) -> None:
    """Raise Rejected where a field the tables group, sort or average by has the wrong type."""
    def bad(what: str, value, want: str) -> Rejected:
        return Rejected(f"{what} {reprlib.repr(value)} is not {want}")

    schema = metrics.get("schema")
    if schema is not None and not (isinstance(schema, int) and not isinstance(schema, bool)
                                   and 1 <= schema <= RECORD_SCHEMA):
        raise bad("schema", schema, f"a version up to {RECORD_SCHEMA} (a newer hjvin wrote it?)")
    status = metrics.get("status", "failed")
    if status not in STATUSES:
        raise bad("status", status, " or ".join(STATUSES))
    if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool)):
        raise bad("seed", seed, "an integer")
    for key in ("error", "finished", "experiment"):
        if metrics.get(key) is not None and not isinstance(metrics[key], str):
            raise bad(f"'{key}'", metrics[key], "a string")
    if not isinstance(metrics.get("planners") or {}, dict):
        raise Rejected("'planners' is not an object")
    results = metrics.get("results") or []
    if not isinstance(results, list) or not all(isinstance(r, dict) for r in results):
        raise Rejected("'results' is not a list of objects")
    for i, row in enumerate(results):
        for key in ("model", "split"):
            if not isinstance(row.get(key), str):
                raise bad(f"results[{i}].{key}", row.get(key), "a string")
        for key in (*PROVENANCE, "filter"):
            if row.get(key) is not None and not isinstance(row[key], str):
                raise bad(f"results[{i}].{key}", row[key], "a string")
        for key in ("native", "own_slip"):
            if row.get(key) is not None and not isinstance(row[key], bool):
                raise bad(f"results[{i}].{key}", row[key], "true or false")
        for key in SETTING:
            value = row.get(key)
            if value is not None and not (isinstance(value, int) and not isinstance(value, bool)):
                raise bad(f"results[{i}].{key}", value, "an integer")
        if row.get("slip") is not None and not is_number(row["slip"]):
            raise bad(f"results[{i}].slip", row["slip"], "a number")
        for metric in SCHEMA:
            value = row.get(metric.name)
            if value is not None and not is_number(value):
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


# ---------------------------------------------------------------- older records

# display names of records from before metrics.json named its planners (and of a stage-2 run's
# source, recorded under its key before ac8dee7)
V1_DISPLAY = {"vin": "VIN", "hjvin": "HJ-VIN", **REFERENCES}


def _v1_row(row: dict, config: dict, planners: dict, experiment: str) -> dict:
    """A version-1 result row with its setting (where the row has none, its run's own) and
    what produced it."""
    row = dict(row)
    for field, own in own_setting(config, row["model"]).items():
        if row.get(field) is None:
            row[field] = own
    shown = {**V1_DISPLAY, **planners}
    made = describe(row, config, planners, experiment) | {"display": display_of(row["model"], shown)}
    return {**row, **{k: v for k, v in made.items() if row.get(k) is None}}


def migrate(record: dict, config: dict) -> dict:
    """A parsed, type-checked metrics.json as the current schema (RECORD_SCHEMA) has it, with
    ``config`` (its run's, from the record or its .hydra/config.yaml) as its "config": the one
    place that knows older records.

    The config keys a record's config lacks come from :mod:`hjvin.core.compat`, with the value
    its run ran at: a record without a "schema" (version 1) gains those added since
    (:func:`~hjvin.core.compat.fill_v1`); display names for its planners (V1_DISPLAY:
    none recorded, or a source recorded under its key); and in every row the grid size, K and
    slip of its run where the row has none, and what produced it (PROVENANCE, as the writer
    fills it). A record of any version gains the keys added since version 2
    (:func:`~hjvin.core.compat.fill_added`); the rows of a record before version 3 gain the
    MARKS the writer now records (:func:`hjvin.reporting.provenance.marks`, from the config as
    the writer reads it). A current record is otherwise returned as it is."""
    record = {**record, "config": copy.deepcopy(config)}
    fill_added(record["config"])
    version = record.get("schema", 1)
    if version >= RECORD_SCHEMA:
        return record
    config = record["config"]
    if version < 2:
        fill_v1(config)
        planners = {name: shown if shown and shown != name else V1_DISPLAY.get(name, name)
                    for name, shown in (record.get("planners") or {}).items()}
        planners = planners or {"vin": "VIN", "hjvin": "HJ-VIN", EXPERT: "Expert"}
        experiment = experiment_of(config, record.get("experiment"))
        results = [_v1_row(r, config, planners, experiment) for r in record.get("results") or []]
        record = {**record, "experiment": experiment, "planners": planners, "results": results}
    results = [{**r, **marks(r, config)} for r in record.get("results") or []]
    return {**record, "schema": RECORD_SCHEMA, "results": results}


def _read_run(path: Path) -> dict:
    """One metrics.json, migrated -> {run fields..., "flat": flattened config, "results": [...],
    "dropped": why each dropped result row was dropped}. Raises Rejected for fields of the wrong
    type."""
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"not valid JSON ({err})") from err
    except RecursionError:  # e.g. 100 000 nested lists: no record nests so deep
        raise ValueError("not a run record (nested too deep to read)") from None
    if not isinstance(metrics, dict):
        raise ValueError("not a JSON object")
    config = read_config(path.parent, metrics)
    if config is None:
        raise ValueError("no 'config' in metrics.json and no .hydra/config.yaml beside it")
    seed = metrics.get("seed", config.get("seed"))
    _check_types(metrics, seed)
    record = migrate(metrics, config)
    config = record["config"]
    # data.world absent means the default world, in every version: compared as that; so is
    # data.expert absent (the Dijkstra expert), whose labels do not depend on data.expert_slip
    labels = labels_of(config)
    flat = {**flatten(config), "data.world": world_of(config), "data.expert": labels}
    if isinstance(config.get("planner"), dict):
        flat[PLANNERS_KEY] = f"[{','.join(config['planner'])}]"
    if labels == DEFAULT_LABELS:
        flat.pop("data.expert_slip", None)
    kept = {k: text(v) for k, v in flat.items() if not is_ignored(k)}
    results, dropped = _check_rows(record.get("results") or [])
    planners = record.get("planners") or {}
    return {
        "planners": {str(k): str(v) for k, v in planners.items()},
        "run_dir": str(path.parent), "status": record.get("status", "failed"),
        "error": record.get("error"), "seed": seed,
        "experiment": experiment_of(config, record.get("experiment")),
        "preset": preset_of(record.get("overrides")),
        "finished": record.get("finished"), "flat": flat, "results": results, "dropped": dropped,
        "group": hashlib.sha1(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:12],
        "labels": labels, "kept": kept,
    }


def same_family(a: dict, b: dict) -> bool:
    """True if two runs' kept config keys agree on every key but FAMILY_FREE ones and those of
    a planner only one of them has (a sweep of VIN and HJ-VIN beside one that adds the robust
    HJ-VIN); a key one lacks reads as null."""
    both = _planners_of(a) & _planners_of(b)
    for key in set(a) | set(b):
        if has_prefix(key, FAMILY_FREE) or key == PLANNERS_KEY:
            continue
        if planner_of(key) is not None and planner_of(key) not in both:
            continue
        if planner_of(key) is not None and ".net." not in key or has_prefix(key, PROVENANCE_FREE):
            continue  # how a planner came to the run (trained here or a checkpoint evaluated)
        if a.get(key, "null") != b.get(key, "null"):
            return False
    return True


def families(runs: Sequence[dict]) -> dict[str, str]:
    """Group -> family for the ok runs of one experiment: each group joins the first family
    (in group order) all of whose groups are :func:`same_family` with it, else starts its own,
    named by its group. The slip table shows a family's planners side by side, so that the
    same planner trained on other labels (data.expert) is a row beside its Dijkstra-trained
    one, not a table of its own."""
    kept = {}
    for run in runs:
        kept.setdefault(run["group"], run["kept"])
    found: dict[str, list[str]] = {}
    family = {}
    for group in sorted(kept, key=lambda g: (kept[g].get("data.expert") != DEFAULT_LABELS, g)):
        home = next((f for f, members in found.items()
                     if all(same_family(kept[group], kept[m]) for m in members)), group)
        found.setdefault(home, []).append(group)
        family[group] = home
    return family


def find_metrics(roots: Iterable[str | Path]) -> list[Path]:
    """Every metrics.json below the roots (each file once, even where roots overlap), but the
    evaluations kept inside their training runs below a root (:func:`inside_its_run`)."""
    found = {p.resolve(): p for root in roots for p in Path(root).rglob("metrics.json")
             if not inside_its_run(p.parent, Path(root))}
    return sorted(found.values())


def inside_its_run(folder: Path, root: Path) -> bool:
    """True for a folder below ``root`` that lies in a run's ``eval/`` folder (where
    ``python -m hjvin.evaluate eval.run=RUN`` writes): the tables of a sweep show its runs'
    own records, and a run's evaluations only when a root is its ``eval/`` folder or below."""
    parts = folder.relative_to(root).parts
    return any(part == "eval" and ((root.joinpath(*parts[:i]) / "run_config.json").exists()
                                   or (root.joinpath(*parts[:i]) / "metrics.json").exists())
               for i, part in enumerate(parts))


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
            if inside_its_run(job, sweep):  # an evaluation of a job, not a job
                continue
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
        for num, job in enumerate(jobs):
            if frozenset(job) in launched:
                continue
            held = sweep / str(num)  # hydra.sweep.subdir's default: the job's number
            why = (f"its job folder {held} holds another config's run (the job was refused "
                   "there)" if (held / ".hydra").is_dir() else "no job folder (not launched)")
            problems.append(Problem(str(sweep), why, "missing", " ".join(job)))
    return problems


def determined(key: str, by: Sequence[str], configs: Sequence[dict]) -> bool:
    """True if ``key``'s value is a function of the values of ``by`` across ``configs``."""
    seen: dict[tuple, str] = {}
    for c in configs:
        values = tuple(text(c.get(k)) for k in by)
        if seen.setdefault(values, text(c.get(key))) != text(c.get(key)):
            return False
    return True


def label_keys(configs: Sequence[dict]) -> list[str]:
    """The keys that name the configurations among ``configs`` (one experiment's ok runs): the
    keys that vary (:func:`varying_keys`). Where a label would be longer than LABEL_WIDTH, the
    keys whose value the others fix are left out, the sweep keys last (model.k beside the
    data.grid_size it follows, a planner's trained K), until it fits or none is left to leave
    out."""
    keys = varying_keys(configs)
    keep_first = sorted(keys, key=lambda k: (
        k != "name", k not in SWEEP_KEYS, SWEEP_KEYS.index(k) if k in SWEEP_KEYS else 0, k))

    def longest(keys: Sequence[str]) -> int:
        return max((len(", ".join(f"{k}={text(c.get(k))}" for k in keys)) for c in configs),
                   default=0)

    while longest(keys) > LABEL_WIDTH:
        fixed = [k for k in reversed(keep_first) if k in keys
                 and determined(k, [o for o in keys if o != k], configs)]
        if not fixed:
            break
        keys.remove(fixed[0])
    return keys


def label(values: dict, keys: Sequence[str], group: str, empty: str = "") -> str:
    """A group's label: ``key=value`` for each of ``keys``, cut to about LABEL_WIDTH characters
    (then ending with the group's id, so that two cut labels never read the same). The keys of
    a planner the group does not train are left out: its ``planner=[...]`` says so."""
    has = _planners_of(values)
    pairs = [f"{k}={text(values.get(k))}" for k in keys if planner_of(k) in (None, *has)]
    whole = ", ".join(pairs)
    if len(whole) <= LABEL_WIDTH:
        return whole or empty
    shown, more = [], len(pairs)
    for pair in pairs:
        if len(", ".join([*shown, pair])) > LABEL_WIDTH - 30:
            break
        shown.append(pair)
        more -= 1
    return ", ".join([*shown, f"... {more} more (group {group})"])


def load_runs(roots: Iterable[str | Path], merge: bool = False) -> tuple[pd.DataFrame, list[Problem]]:
    """All results below `roots`: one row per result row (a run without results gets one row
    with empty model/split, so failed seeds still count), plus the Problems: files that could
    not be read or were rejected, dropped result rows and missing jobs of multiruns. Every
    record is read as the current schema (:func:`migrate`).

    Columns: the flattened config keys, RUN_COLUMNS and RESULT_COLUMNS. `experiment` is the
    run's (its config's ``name``; ``merge``: one experiment of every run, named by all their
    names). `group` identifies a configuration up to IGNORED_PREFIXES; `label` names it by the
    keys that vary among the ok runs of its experiment (:func:`label_keys`, :func:`label`; the
    experiment's name where none does), and `label_keys` lists those keys, joined by "|".
    `labels` is the expert a row's planner was trained on (data.expert; the display of a
    planner trained on other labels than the Dijkstra expert's says which: :func:`trained_display`)
    and `family` the row's group up to those labels and the name (:func:`families`).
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
    if merge and runs:
        everyone = ", ".join(sorted({r["experiment"] for r in runs}))
        runs = [{**r, "experiment": everyone} for r in runs]

    ok_runs = [r for r in runs if r["status"] == "ok"]
    within = {e: label_keys([r["flat"] for r in ok_runs if r["experiment"] == e])
              for e in {r["experiment"] for r in ok_runs}}
    family = {g: f for e in within for g, f in
              families([r for r in ok_runs if r["experiment"] == e]).items()}
    rows = []
    for run in runs:
        keys = within.get(run["experiment"], [])
        base = {**run["flat"], **{k: run.get(k) for k in RUN_COLUMNS}}
        base["label"] = label(run["flat"], keys, run["group"], str(run["experiment"]))
        base["label_keys"] = "|".join(keys)
        base["family"] = family.get(run["group"], run["group"])
        order = [m for m in run["planners"] if m not in REFERENCES] + list(REFERENCES)
        for result in run["results"] or [{}]:
            model = result.get("model")
            row = {**base, **{k: result.get(k) for k in RESULT_COLUMNS}}
            row["labels"] = None if model in REFERENCES else run["labels"]
            row["display"] = trained_display(
                result.get("display") or display_of(model, run["planners"]), row["labels"])
            row["rank"] = order.index(model) if model in order else len(order) - 0.5
            rows.append(row)
    df = pd.DataFrame(rows)
    for column in (*RUN_COLUMNS, *RESULT_COLUMNS):
        if column not in df:
            df[column] = None
    for column in {k for run in runs for k in run["flat"]} - {*RUN_COLUMNS, *RESULT_COLUMNS}:
        # as recorded: a key that only some experiments' runs have stays an int, not a float
        df[column] = pd.Series([row.get(column) for row in rows], index=df.index, dtype=object)
    for column in METRICS:
        df[column] = pd.to_numeric(df[column], errors="coerce")
    for column in SETTING:
        df[column] = pd.to_numeric(df[column], errors="coerce").astype("Int64")
    df["slip"] = pd.to_numeric(df["slip"], errors="coerce")
    df["native"] = df["native"].fillna(True).astype(bool)
    df["own_slip"] = df["own_slip"].fillna(True).astype(bool)
    return df, problems


def aggregate(ok: pd.DataFrame, config_keys: Sequence[str]) -> pd.DataFrame:
    """Per (group, labels, model, split, grid_size, k, slip): {metric}_mean, {metric}_std (sample std,
    ddof=1; NaN, shown blank, when only one value), {metric}_min and _max (the two ends over
    seeds) and {metric}_n (the values averaged: runs with that metric), n (the headline metrics'
    count), seeds, native, own_slip, label and the group's `config_keys`."""
    rows = ok.dropna(subset=["model", "split"])
    grouped = rows.groupby(["group", "labels", "model", "split", *SETTING, "slip"], sort=False,
                           dropna=False)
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
