"""What produced a result row, read from its run's config: the planner's display name, the
world, the data-parameter hash and the experiment (``PROVENANCE`` of the metric schema).

The record's writer (run_record.py) fills a new row with :func:`describe`; the migration of an
older record (collect.py) fills its rows with the same function, so that an old record and a
new one of the same run carry the same fields. Plain dicts only: no Hydra, no torch."""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Mapping

from hjvin.core.compat import HASH_ADDED, at_old_value, node
from hjvin.metrics.schema import REFERENCES, SETTING, SHIELD_SUFFIX, UNTRAINED_SUFFIX

SETTING_KEYS = {"grid_size": "data.grid_size", "k": "model.k"}  # a run's own setting
DEFAULT_WORLD = "obstacles"  # conf/world/obstacles.yaml sets no key: data.world absent is this
# keys of the ``data`` node that change where the maps are kept or how they are batched, not
# which maps are drawn
NOT_DATA = ("dir", "batch_size", "max_draws_factor")


def world_of(config: Mapping) -> str:
    """The world a run's maps come from: ``data.world``, the default world where it is absent."""
    world = node(config, "data.world")
    return world if isinstance(world, str) else DEFAULT_WORLD


def experiment_of(config: Mapping, recorded: str | None = None) -> str:
    """The experiment a run belongs to: its config's ``name`` (each preset of conf/experiment/
    sets one), else the record's ``experiment``, else Hydra's default name."""
    name = node(config, "name")
    if isinstance(name, str) and name:
        return name
    return recorded if isinstance(recorded, str) and recorded else "default"


# The expert whose labels a run's planners imitated (``data.expert``; absent in records from
# before the key existed, which were all trained on the Dijkstra expert), and how a planner
# trained on another expert's labels is named: "VIN (max-reach labels)".
DEFAULT_LABELS = "dijkstra"
LABEL_NAMES = {"dijkstra": "Dijkstra labels", "robust": "robust labels",
               "max_reach": "max-reach labels"}


def labels_of(config: Mapping) -> str:
    """The expert whose labels a run's planners were trained on: ``data.expert``, the Dijkstra
    expert where it is absent (docs/configuration.md, Runs, sweeps and results)."""
    expert = node(config, "data.expert")
    return expert if isinstance(expert, str) and expert else DEFAULT_LABELS


def trained_display(display: str, labels: str | None) -> str:
    """A planner's display name with the labels it was trained on where they are not the
    Dijkstra expert's ("VIN" -> "VIN (max-reach labels)"); a reference row (``labels`` None),
    a Dijkstra-trained planner and a name that says so already are returned as they are."""
    if labels is None or labels == DEFAULT_LABELS:
        return display
    suffix = f" ({LABEL_NAMES.get(labels, f'{labels} labels')})"
    return display if display.endswith(suffix) else display + suffix


PRESET = re.compile(r"^\+{0,2}experiment=(\w+)$")  # +experiment=NAME on the command line


def preset_of(overrides: Iterable[str] | None) -> str | None:
    """The conf/experiment preset a run's command line picked (``+experiment=NAME``), or None."""
    found = [m.group(1) for o in overrides or () if (m := PRESET.match(str(o)))]
    return found[-1] if found else None


def plan_entry(config: Mapping, grid_size) -> dict | None:
    """The ``eval.plan_sizes`` entry whose maps a row at ``grid_size`` was evaluated on, None for
    the run's own maps (an entry at the run's own size plans on them with another K)."""
    if grid_size is None or grid_size == node(config, "data.grid_size"):
        return None
    entries = node(config, "eval.plan_sizes")
    entries = entries if isinstance(entries, list) else []
    found = [e for e in entries if isinstance(e, Mapping) and e.get("grid_size") == grid_size]
    return dict(found[0]) if found else {"grid_size": grid_size}


def data_hash(config: Mapping, grid_size=None) -> str | None:
    """12 hex digits of SHA-256 over what the maps of a row at ``grid_size`` were drawn from:
    the run's ``data`` node without NOT_DATA, its world, the ``eval.plan_sizes`` entry of a
    row at another size (which caps its maps) and the ``eval.npz`` file evaluated instead of a
    split. Equal data parameters give equal hashes; None without a ``data`` node."""
    data = node(config, "data")
    if not isinstance(data, Mapping):
        return None
    # a key added after rows were hashed, at the value runs from before it ran at, is left out
    keyed = at_old_value({k: v for k, v in data.items() if k not in NOT_DATA}, HASH_ADDED)
    keyed["world"] = world_of(config)
    if (entry := plan_entry(config, grid_size)) is not None:
        keyed["plan_size"] = entry
    if isinstance(npz := node(config, "eval.npz"), str):
        keyed["npz"] = {"file": npz, "part": node(config, "eval.npz_part")}
    text = json.dumps(keyed, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def display_of(model: str, planners: Mapping[str, str]) -> str:
    """A row's display name: the run's name for its planner (``planners``), the reference rows'
    own (expert, oracle, limit), else the planner's key."""
    return planners.get(model) or REFERENCES.get(model, model)


def describe(row: Mapping, config: Mapping, planners: Mapping[str, str],
             experiment: str | None = None) -> dict:
    """The PROVENANCE fields of one result row of a run with this ``config`` and ``planners``
    (its display names)."""
    return {"display": display_of(row["model"], planners), "world": world_of(config),
            "data_hash": data_hash(config, row.get("grid_size")),
            "experiment": experiment_of(config, experiment)}


# ---------------------------------------------------------------- what a row ran under (MARKS)

def is_number(value) -> bool:
    """True for JSON numbers (bool is an int to Python, not to the schema)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _whole(value) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def own_setting(config: Mapping, model: str | None) -> dict:
    """The grid size, K and slip a run evaluates at by its config: ``data.grid_size``, the K of
    the row's planner (``planner.<model>.net.k``, else ``model.k``: gppn.net.k=30 beside
    model.k=90) and ``eval.slip`` (0 where it has none)."""
    k = node(config, f"planner.{model}.net.k") if model else None
    slip = node(config, "eval.slip")
    return {"grid_size": _whole(node(config, SETTING_KEYS["grid_size"])),
            "k": _whole(k if k is not None else node(config, SETTING_KEYS["k"])),
            "slip": float(slip) if is_number(slip) else 0.0}


def row_filter(row: Mapping, config: Mapping) -> str | None:
    """The safety filter ``row``'s moves ran under: ``eval.shield`` for a ``<planner>+shield``
    row, else its planner's own (``planner.<name>.net.shield``); None for none."""
    model = row["model"]
    if model.endswith(SHIELD_SUFFIX):
        kind = node(config, "eval.shield")
    else:
        kind = node(config, f"planner.{model.removesuffix(UNTRAINED_SUFFIX)}.net.shield")
    return kind if isinstance(kind, str) and kind != "none" else None


def marks(row: Mapping, config: Mapping) -> dict:
    """The MARKS of one result row of a run with this ``config``, and its ``slip`` (its run's
    own where it has none): ``native``, whether it ran at its run's own grid size and K (a row
    without a K, the reference rows beside planners of different K, at any); ``own_slip``,
    whether under its run's own slip (not one of eval.slips); ``filter`` (:func:`row_filter`)."""
    own = own_setting(config, row["model"])
    if row["model"] in REFERENCES:  # their K is the run's planners' one (None if they differ)
        ks = {own_setting(config, name)["k"] for name in node(config, "planner") or {}}
        own["k"] = ks.pop() if len(ks) == 1 else None
    native = all(row.get(f) is None or own[f] is None or row[f] == own[f] for f in SETTING)
    slip = own["slip"] if row.get("slip") is None else float(row["slip"])
    return {"slip": slip, "native": native, "own_slip": slip == own["slip"],
            "filter": row_filter(row, config)}
