"""The stage-1 cache: a planner that a run trains from scratch as the source of a stage-2
planner (VIN, under HJ-VIN) is trained once per stage-1 config. Its key is a hash of what
trains it (:func:`stage1_key`); ``stage2.vin_cache/<key>.json`` names the run that trained it,
its best checkpoint and that file's SHA-256, so a sweep over stage-2 settings only
(``model.lam=0.9,0.99``) trains stage 1 once, and a checkpoint replaced since is not reused.
Training is deterministic given the config, so a reused VIN is the one the run would train."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from hjvin.config import check_bool
from hjvin.core.atomic import atomic_path, write_json_atomic
from hjvin.core.digest import file_sha256, source_sha256
from hjvin.core.errors import ConfigError
from hjvin.planners.registry import PlannerSpec
from hjvin.reporting.collect import has_prefix
from hjvin.reporting.run_record import DONE, done_record, git_commit, training_config

log = logging.getLogger(__name__)

# what trains a scratch planner beside the training keys: which checkpoint is its best
# (callbacks) and the validation that picks it (its rollout horizon)
STAGE1_EXTRA = ("callbacks", "eval.horizon_factor")


def stage1_key(cfg: DictConfig, spec: PlannerSpec) -> str:
    """16 hex digits of SHA-256 over what trains scratch planner ``spec``: the training keys
    (data, seed, optim, trainer, ...) less the other planners' nodes, stage 2's and the
    ``model.*`` keys (the planner's own node holds those it reads), with STAGE1_EXTRA, the
    code's commit and the SHA-256 of its source."""
    keys = {k: v for k, v in training_config(cfg).items()
            if not has_prefix(k, ("model", "stage2", "planner")) or has_prefix(k, [f"planner.{spec.name}"])}
    for key in STAGE1_EXTRA:
        keys[key] = json.dumps(OmegaConf.to_container(OmegaConf.create(
            {"v": OmegaConf.select(cfg, key)}), resolve=True)["v"], sort_keys=True, default=str)
    keys["code"] = git_commit()
    keys["source"] = source_sha256()  # an uncommitted change to the code is another key
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]


def stage1_source(spec: PlannerSpec, specs: list[PlannerSpec]) -> bool:
    """True for a scratch planner that a planner of this run transfers from (VIN, for HJ-VIN)."""
    return spec.role == "scratch" and any(s.role == "transfer" and s.source == spec.name
                                          for s in specs)


def reusable(cfg: DictConfig, out: Path, spec: PlannerSpec, specs: list[PlannerSpec]) -> bool:
    """True where ``spec`` may come from the cache: reuse is on (``stage2.reuse_vin``), it is a
    stage-1 source, and this run folder has not started training it (a resume continues its
    own)."""
    own = out / spec.name
    return (check_bool(cfg, "stage2.reuse_vin") and stage1_source(spec, specs)
            and not (own / DONE).exists() and not (own / "checkpoints" / "last.ckpt").exists())


def cached_stage1(cfg: DictConfig, spec: PlannerSpec) -> dict | None:
    """The cache's entry for ``spec`` under this config ({"run", "checkpoint", "sha256",
    "key"}), or None where there is none, or its checkpoint is gone or no longer that file."""
    key = stage1_key(cfg, spec)
    where = Path(cfg.stage2.vin_cache) / f"{key}.json"
    try:
        entry = json.loads(where.read_text())
        checkpoint = Path(entry["checkpoint"])
        if not (checkpoint.is_file() and file_sha256(checkpoint) == entry["sha256"]):
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    why = not_ours(checkpoint, spec)
    if why is not None:  # a crafted or foreign file: trained afresh, and the entry replaced then
        log.warning("stage2.vin_cache: %s names %s, which is %s; %s is trained afresh",
                    where, checkpoint, why, spec.display)
        return None
    return {**entry, "key": key}


def not_ours(checkpoint: Path, spec: PlannerSpec) -> str | None:
    """Why ``checkpoint`` is not a checkpoint of a registered planner net that loads (the
    weights only, nothing a file names is built), or None where it is one."""
    from hjvin.imitation.loader import load_net

    try:
        load_net(checkpoint, f"{spec.name} checkpoint")
    except ConfigError as err:
        return str(err).partition(": ")[2] or str(err)  # "not a hjvin checkpoint (...)"
    return None


def remember_stage1(cfg: DictConfig, spec: PlannerSpec, out: Path, best: Path) -> None:
    """Enter a freshly trained scratch planner's best checkpoint into the cache (where reuse is
    on); a cache that cannot be written is a warning, not a failed run."""
    if not check_bool(cfg, "stage2.reuse_vin"):
        return
    why = not_ours(Path(best), spec)
    if why is not None:  # e.g. a rerun of a folder whose finished checkpoint was replaced
        log.warning("stage2.vin_cache: %s is %s; it is not entered for other runs", best, why)
        return
    key = stage1_key(cfg, spec)
    entry = {"run": str(out.resolve()), "planner": spec.name,
             "checkpoint": str(Path(best).resolve()), "sha256": file_sha256(best)}
    try:
        write_json_atomic(Path(cfg.stage2.vin_cache) / f"{key}.json", entry)
    except OSError as err:
        log.warning("stage2.vin_cache=%s: cannot enter %s there (%s)", cfg.stage2.vin_cache,
                    spec.name, err.strerror or err)


def adopt_stage1(entry: dict, out: Path, name: str) -> Path:
    """Put a reused checkpoint into this run as its own: ``out/<name>/checkpoints/best.ckpt``,
    a copy (not a hard link: a rewrite of the source in place would change a link too), then
    its ``done.json`` (the SHA-256 checked again, the source named). Moving, deleting or
    rewriting the cache's run then changes nothing here: evaluation and figures read the folder
    alone."""
    source = Path(entry["checkpoint"])
    best = out / name / "checkpoints" / "best.ckpt"
    best.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(best) as tmp:
        shutil.copyfile(source, tmp)
    if file_sha256(best) != entry["sha256"]:  # replaced between the lookup and the link
        best.unlink()
        raise ConfigError(f"stage2.vin_cache: {source} changed while it was reused; run again")
    done = done_record(out, best, None) | {"reused_from": entry["run"], "sha256": entry["sha256"]}
    write_json_atomic(out / name / DONE, done)
    return best
