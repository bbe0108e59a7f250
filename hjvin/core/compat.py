"""What older runs ran at, declared once: every config key added since runs were first recorded,
with the value each run from before it ran at.

Four readers meet older runs, and each asks this module, never a table of its own:

- the migration of a run record (:func:`hjvin.reporting.collect.migrate`) fills the keys a
  record's config lacks (:func:`fill_added`, and :func:`fill_v1` for a record with no schema);
- a run folder's lock (:func:`hjvin.reporting.run_record.check_run_folder`) reads a key its
  ``run_config.json`` lacks as :func:`locked_before` says;
- a split's cache key (:meth:`hjvin.data.splits.DataParams.cache_key`) and a result row's data
  hash (:func:`hjvin.reporting.provenance.data_hash`) leave out a key at its old value
  (:func:`at_old_value`), so that a run that sets it and one from before it hash alike;
- a config composed before a key existed (``hjvin.config``, ``hjvin.stage2_probe``) reads it
  as :func:`before`.

Plain data and dicts: no Hydra, no torch.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping

# Keys added after version-1 records (a metrics.json without a "schema"), with the value such
# runs ran at; a record of version 2 or later has them
V1_CONFIG_KEYS = {"data.tie_break": "first", "eval.slip": 0.0, "eval.slip_samples": 32,
                  "model.margin_reward": "full", "model.backup_slip": 0.1, "model.shield": "none",
                  "model.fc_init": "random", "trainer._target_": "lightning.pytorch.Trainer",
                  "trainer.enable_model_summary": False, "trainer.num_sanity_val_steps": 0}
# the same for the arguments of a version-1 record's planner nets (where that net is recorded),
# and those a net took from the run's data.* keys
V1_NET_KEYS = {"vin": {"fc_init": "random"},
               "hjvin": {"margin_reward": "full", "backup_slip": 0.1, "shield": "none"},
               "rhjvin": {"backup_slip": 0.1, "shield": "none"}, "ehjvin": {"shield": "none"}}
V1_NET_FROM_DATA = {name: {"corner_cutting": "data.corner_cutting"}
                    for name in ("hjvin", "rhjvin", "ehjvin")}

# Keys added since version 2, with the value every run before them ran at: the Dijkstra expert
# on every split, path labels, the 8 moves (data.*); the public VIN's 3x3 h (model.* and the
# nets of the VIN family, hjvin.planners.networks)
DATA_KEYS_ADDED = {"data.expert": "dijkstra", "data.expert_slip": 0.0, "data.train_labels": "paths",
                   "data.moves": "moore"}
MODEL_KEYS_ADDED = {"model.h_kernel": 3}
# stage 1's further starts (optim.restart), which no run before it had; one at most before
# optim.restarts
OPTIM_KEYS_ADDED = {"optim.restart": 0, "optim.restart_below": 0.99, "optim.restarts": 1}
NET_KEYS_ADDED = {"h_kernel": 3}
VIN_FAMILY = "hjvin.planners.networks."

ADDED = {**V1_CONFIG_KEYS, **DATA_KEYS_ADDED, **MODEL_KEYS_ADDED, **OPTIM_KEYS_ADDED}

# data keys a split's cache key and a row's data hash leave out at their old value (the keys
# that were added after splits were cached, or rows hashed), and the keys that only count beside
# one of them (the expert's slip only with a slip-aware expert)
SPLIT_KEY_ADDED = ("data.tie_break", "data.moves", "data.expert")
HASH_ADDED = ("data.expert", "data.moves")
ONLY_WITH = {"data.expert_slip": "data.expert"}


def before(key: str):
    """The value a run from before dot-key ``key`` existed ran at."""
    return ADDED[key]


def at_old_value(data: Mapping, keys: Iterable[str]) -> dict:
    """A ``data`` node (its own keys, without the ``data.`` prefix) less each of ``keys`` that
    is absent or at the value runs from before it ran at, and less the keys that only count
    beside such a key (ONLY_WITH)."""
    kept = dict(data)
    for key in keys:
        leaf = key.removeprefix("data.")
        if kept.get(leaf, ADDED[key]) == ADDED[key]:
            kept.pop(leaf, None)
            for other, along in ONLY_WITH.items():
                if along == key:
                    kept.pop(other.removeprefix("data."), None)
    return kept


def locked_before(keys: Iterable[str]) -> dict[str, str]:
    """For the training keys of a run (dot keys), the JSON text of the value a run folder locked
    before the key existed ran at: its ``run_config.json`` reads as holding it. A net's argument
    (``planner.<name>.net.<arg>``) counts where the VIN family or a version-1 net had it."""
    locked = {}
    for key in keys:
        parts = key.split(".")
        if key in ADDED:
            locked[key] = json.dumps(ADDED[key])
        elif len(parts) == 4 and parts[0] == "planner" and parts[2] == "net":
            old = {**V1_NET_KEYS.get(parts[1], {}), **NET_KEYS_ADDED}
            if parts[3] in old:
                locked[key] = json.dumps(old[parts[3]])
    return locked


def set_absent(config: dict, key: str, value) -> None:
    """Set dot-key ``key`` of a nested config to ``value`` where it has none."""
    *parents, leaf = key.split(".")
    for part in parents:
        config = config.setdefault(part, {})
        if not isinstance(config, dict):
            return
    config.setdefault(leaf, value)


def fill_added(config: dict) -> None:
    """Add, in place, the keys added since version 2 that a run's config (of any version) lacks:
    DATA_KEYS_ADDED where it has a data node, MODEL_KEYS_ADDED where a model node,
    OPTIM_KEYS_ADDED where an optim node, and
    NET_KEYS_ADDED to each net of the VIN family."""
    if isinstance(config.get("data"), dict):
        for key, value in DATA_KEYS_ADDED.items():
            set_absent(config, key, value)
    if isinstance(config.get("model"), dict):
        for key, value in MODEL_KEYS_ADDED.items():
            set_absent(config, key, value)
    if isinstance(config.get("optim"), dict):
        for key, value in OPTIM_KEYS_ADDED.items():
            set_absent(config, key, value)
    for spec in (config.get("planner") or {}).values():
        net = spec.get("net") if isinstance(spec, dict) else None
        if isinstance(net, dict) and str(net.get("_target_", "")).startswith(VIN_FAMILY):
            for arg, value in NET_KEYS_ADDED.items():
                net.setdefault(arg, value)


def node(config: Mapping, key: str):
    """``config``'s value at dot-key ``key``, None where a part is missing."""
    value = config
    for part in key.split("."):
        if not isinstance(value, Mapping):
            return None
        value = value.get(part)
    return value


def fill_v1(config: dict) -> None:
    """Add, in place, the keys of V1_CONFIG_KEYS and V1_NET_KEYS that a version-1 config lacks
    (a recorded net's data-given arguments, V1_NET_FROM_DATA, from its data node)."""
    for key, value in V1_CONFIG_KEYS.items():
        set_absent(config, key, value)
    for name, args in V1_NET_KEYS.items():
        net = node(config, f"planner.{name}.net")
        if isinstance(net, dict) and net:
            for arg, value in args.items():
                net.setdefault(arg, value)
            for arg, key in V1_NET_FROM_DATA.get(name, {}).items():
                given = node(config, key)
                net.setdefault(arg, given if given is not None else True)
