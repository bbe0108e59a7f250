"""What a run folder holds: one kind of run (a training run, or one evaluation), and, for a
training run, the config it ran under as an evaluation reads it back (docs/configuration.md,
"Evaluating a run")."""

from __future__ import annotations

import atexit
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from hjvin.core.digest import file_sha256
from hjvin.core.errors import ConfigError, FolderRefused
from hjvin.core.lock import FolderLock
from hjvin.metrics.schema import EXPERT, RECORD_SCHEMA, SHIELD_SUFFIX, UNTRAINED_SUFFIX
from hjvin.reporting.collect import migrate, read_config
from hjvin.reporting.run_record import RUN_CONFIG, best_checkpoint, training_config

TRAINING, EVALUATION = "training", "evaluation"  # the record's "kind"
KINDS = (TRAINING, EVALUATION)
A_RUN_OF = {TRAINING: "a training run", EVALUATION: "an evaluation"}  # as the refusals say it
RECORD = "metrics.json"


def read_json_object(path: Path) -> dict:
    """The JSON object in ``path``; {} where there is none, or it is not an object."""
    try:
        value = json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError):  # RecursionError: nested too deep to read
        return {}
    return value if isinstance(value, dict) else {}


def holds_training(folder: Path) -> bool:
    """True where a training run has left its marks: its locked config or a planner's files."""
    return ((folder / RUN_CONFIG).exists() or any(folder.glob("*/done.json"))
            or any(folder.glob("*/checkpoints/*.ckpt")))


def folder_kind(folder: str | Path) -> str | None:
    """The kind of run a folder holds: "training", "evaluation", or None for a folder that
    holds no run yet. The record says it ("kind"); records from before it did are told apart by
    what an evaluation's config names (``eval.run`` or ``eval.checkpoint``) and a training run's
    files."""
    folder = Path(folder)
    record = read_json_object(folder / RECORD)
    if record.get("kind") in KINDS:
        return record["kind"]
    if holds_training(folder):
        return TRAINING
    if record:
        evaluated = ((record.get("config") or {}).get("eval") or {})
        return EVALUATION if evaluated.get("run") or evaluated.get("checkpoint") else TRAINING
    return None


SOURCE_DIRS = ("conf", "tests", "docs", ".ci", ".git")  # a checkout's folders beside the package


def is_source_folder(folder: Path) -> bool:
    """True for the package's folder, a folder inside it, a checkout that holds it (where
    ``hydra.run.dir=.`` would put checkpoints beside the code), or a folder in that checkout's
    configs, tests, docs or git folder (:data:`SOURCE_DIRS`)."""
    package = Path(__file__).resolve().parents[1]
    folder = folder.resolve()
    if folder == package or package in folder.parents:
        return True
    if (folder / "pyproject.toml").is_file() and (folder / package.name).is_dir():
        return True
    checkout = package.parent
    if (checkout / "pyproject.toml").is_file() and checkout in folder.parents:
        return folder.relative_to(checkout).parts[0] in SOURCE_DIRS
    return False


def check_kind(folder: str | Path, kind: str) -> None:
    """Refuse, in one line (FolderRefused), to write a run of ``kind`` into ``folder`` where it
    holds the other kind, or, for an evaluation, a record already: no record is ever
    overwritten, and a repeated evaluation gets a folder of its own."""
    folder = Path(folder)
    held = folder_kind(folder)
    where = f"hydra.run.dir={str(folder)!r}"
    if is_source_folder(folder):
        raise FolderRefused(f"{where}: is hjvin's own source folder; runs write into a folder "
                            "of their own (leave out hydra.run.dir, or name one under outputs/)")
    if held is not None and held != kind:
        raise FolderRefused(f"{where}: holds {A_RUN_OF[held]}, and a folder holds one kind of "
                            f"run; write {A_RUN_OF[kind]} into a folder of its own (leave out "
                            "hydra.run.dir)")
    if kind == EVALUATION and (folder / RECORD).exists():
        raise FolderRefused(f"{where}: holds an evaluation's record already; a repeated "
                            "evaluation gets a folder of its own (leave out hydra.run.dir)")


def hold(folder: str | Path, kind: str) -> Callable[[], None]:
    """Check ``folder`` for a run of ``kind`` (:func:`check_kind`) and take its writer's lock;
    returns what gives the lock back (nothing to give back where this process took it before
    Hydra started, :func:`claim`). A refusal puts back the ``.hydra/`` files the folder's own
    run left (:func:`restore_hydra_files`): Hydra rewrote them before this job could refuse."""
    try:
        check_kind(folder, kind)
        lock = FolderLock(folder, A_RUN_OF[kind], RECORD)
        took = lock.acquire()
    except FolderRefused:
        restore_hydra_files(folder)
        raise
    return lock.release if took else (lambda: None)


def claim(folder: str | Path, kind: str) -> None:
    """:func:`hold` before Hydra writes into ``folder``, for this process's lifetime. A folder
    this makes is removed at exit if nothing but Hydra's own files landed in it (a Ctrl-C or an
    error before the run wrote its record): no empty run folder is left behind."""
    created = not Path(folder).exists()
    check_kind(folder, kind)
    lock = FolderLock(folder, A_RUN_OF[kind], RECORD)
    if lock.mine():
        return  # claimed already by this process
    # registered before the lock is taken, so that a signal between the two leaves no lock
    # behind (release gives back only this process's); the folder's removal first, so that it
    # runs last, after the lock is given back
    if created:
        atexit.register(remove_if_unused, Path(folder))
    atexit.register(lock.release)
    lock.acquire()


def remove_if_unused(folder: Path) -> None:
    """Remove ``folder`` if it holds nothing a run wrote: only ``.hydra/`` files and empty logs
    (a lock left by another process keeps it), and then a run's ``eval/`` folder above it that
    it leaves empty."""
    try:
        files = [p for p in folder.rglob("*") if p.is_file() or p.is_symlink()]
        if any(p.relative_to(folder).parts[0] != ".hydra" and p.stat().st_size > 0 for p in files):
            return
        shutil.rmtree(folder)
        if folder.parent.name == "eval":
            folder.parent.rmdir()  # only if empty: another evaluation's folder keeps it
    except OSError:  # gone already, not empty, or not ours to remove: leave it
        pass


ACCEPTED = Path(".hydra") / "accepted"  # the .hydra/ files of the last start a folder accepted


def keep_hydra_files(folder: str | Path) -> None:
    """Keep a copy of the ``.hydra/`` files Hydra wrote for a start the folder accepted."""
    files, kept = sorted((Path(folder) / ".hydra").glob("*.yaml")), Path(folder) / ACCEPTED
    if files:
        kept.mkdir(parents=True, exist_ok=True)
    for file in files:
        shutil.copy2(file, kept / file.name)


def restore_hydra_files(folder: str | Path) -> None:
    """Put back the ``.hydra/`` files of the folder's last accepted start, where it kept them
    (as far as the folder can be written: a refusal must still end in its own one line)."""
    kept = Path(folder) / ACCEPTED
    for file in kept.glob("*.yaml") if kept.is_dir() else ():
        try:
            shutil.copy2(file, Path(folder) / ".hydra" / file.name)
        except OSError:
            return


@dataclass(frozen=True)
class TrainedRun:
    """A training run folder as an evaluation reads it: ``config``, its resolved config at the
    current schema (what it trained on, how, and how it evaluated), and ``status``, its record's
    ("ok", "failed", "interrupted") or "unfinished" where it has none (killed, or still going)."""

    folder: Path
    config: dict
    status: str
    record: dict

    @property
    def finished(self) -> bool:
        return self.status == "ok"


def trained_run(folder: str | Path, key: str) -> TrainedRun:
    """Read the training run in ``folder`` (named by config key ``key``, for the one-line
    errors). Its config is its record's, the one its results were produced under; without a
    record, its ``.hydra/config.yaml``, which must then agree with the training keys the folder
    locked (``run_config.json``): a rerun Hydra started may have rewritten it."""
    folder = Path(folder)
    where = f"{key}={str(folder)!r}"
    if not folder.is_dir():
        raise ConfigError(f"{where}: no such run folder")
    if folder_kind(folder) == EVALUATION:
        raise ConfigError(f"{where}: holds an evaluation, not a training run")
    record = read_json_object(folder / RECORD)
    try:
        config = read_config(folder, record)
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from None
    if not isinstance(config, dict) or not config:
        raise ConfigError(f"{where}: not a training run folder (no {RECORD} or .hydra/config.yaml "
                          "to say what it trained)")
    if not isinstance(record.get("config"), dict):
        check_locked(folder, config, where)
    config = migrate(record or {"schema": RECORD_SCHEMA}, config)["config"]  # older records
    return TrainedRun(folder, config, str(record.get("status") or "unfinished"), record)


def check_locked(folder: Path, config: dict, where: str) -> None:
    """A run's ``.hydra/config.yaml`` read in place of its record must give the training keys
    its ``run_config.json`` locked; a ConfigError names the first that differ."""
    locked = read_json_object(folder / RUN_CONFIG)
    if not locked:
        return
    try:
        now = training_config(OmegaConf.create(config))
    except Exception:  # an interpolation that does not resolve outside a Hydra job
        raise ConfigError(f"{where}: its .hydra/config.yaml does not resolve") from None
    differ = sorted(k for k in locked.keys() & now.keys() if locked[k] != now[k])
    if differ:
        raise ConfigError(f"{where}: its .hydra/config.yaml disagrees with its {RUN_CONFIG} on "
                          f"{', '.join(differ[:3])}; the run's own config is unknown")


def run_checkpoints(run: str | Path, record: dict | None = None) -> list[str]:
    """The planner checkpoints of a training run folder, in the run's planner order (its
    ``record``, its metrics.json by default); a folder without any is a ConfigError.

    A stage-2-only run (``stage2.vin_checkpoint=...``) evaluated its source VIN beside its own
    planners: that source is one of its planners here too, read from where the run read it."""
    folder = Path(run)
    if not folder.is_dir():
        raise ConfigError(f"eval.run={str(run)!r}: no such run folder")
    record = read_json_object(folder / "metrics.json") if record is None else record
    found = {d.name: best for d in sorted(folder.iterdir()) if d.is_dir()
             and (best := best_checkpoint(folder, d.name)) is not None}  # as done.json says
    for name, entry in (record.get("reused") or {}).items():  # a stage-1 planner it reused
        if name not in found and isinstance(entry, dict) and Path(entry.get("checkpoint", "")).is_file():
            found[name] = same_file(run, "its reused " + name, entry["checkpoint"], entry)
    source = ((record.get("config") or {}).get("stage2") or {}).get("vin_checkpoint")
    external = [n for n in (record.get("planners") or {}) if n not in found and n != EXPERT]
    if found and source and len(external) == 1:
        if not Path(source).is_file():
            raise ConfigError(f"eval.run={str(run)!r}: its stage2.vin_checkpoint={source!r} "
                                f"is gone; evaluate its planners one by one with eval.checkpoint")
        said = (record.get("sources") or {}).get(external[0])
        found = {external[0]: same_file(run, "its stage2.vin_checkpoint", source, said), **found}
    order = [n for n in (record.get("planners") or {}) if n in found] + sorted(found)
    paths = [str(found[n]) for n in dict.fromkeys(order)]
    if not paths:
        raise ConfigError(f"eval.run={str(run)!r}: no finished planner in that folder "
                            "(<planner>/done.json naming its best checkpoint)")
    return paths


def same_file(run, what: str, path: str, said) -> Path:
    """``path``, a checkpoint a run read from outside its folder, where it is still the file
    the run's record names by its SHA-256 (``said``: {"sha256": ...}; none in records from
    before it was recorded), else a one-line ConfigError."""
    sha = said.get("sha256") if isinstance(said, dict) else None
    if sha and file_sha256(path) != sha:
        raise ConfigError(f"eval.run={str(run)!r}: {what}={str(path)!r} is no longer the file "
                            f"the run read (SHA-256 {sha[:12]} then); put that checkpoint back")
    return Path(path)


# a further start's folder under <planner>/checkpoints/ (optim.restart): restart, restart2, ...
RESTART = "restart"


def checkpoint_run(checkpoint: str | Path) -> Path | None:
    """The training run a checkpoint belongs to: the folder above ``<planner>/checkpoints/``
    (or ``<planner>/checkpoints/restart*/``, a further start's, ``optim.restart``)."""
    folder = Path(checkpoint).parent
    further = folder.name.removeprefix(RESTART)
    if folder.name.startswith(RESTART) and (not further or further.isdigit()) \
            and folder.parent.name == "checkpoints":
        folder = folder.parent
    return folder.parent.parent if folder.name == "checkpoints" else None


def planner_names(metrics: dict) -> list[str]:
    """The trained planners with result rows in a run record, in its order: the expert, the
    filtered rows (``+shield``) and the untrained ones (``@init``) left out, which have no
    checkpoint of their own; none where its results are not a list of rows (null, a dict: a
    record gone wrong)."""
    rows = metrics.get("results")
    rows = [r for r in rows if isinstance(r, dict)] if isinstance(rows, list) else []
    return [m for m in dict.fromkeys(r.get("model") for r in rows)
            if isinstance(m, str) and m != EXPERT and SHIELD_SUFFIX not in m
            and UNTRAINED_SUFFIX not in m]


def planner_checkpoints(run_dir: Path, metrics: dict) -> dict[str, Path]:
    """Each planner's checkpoint, as an evaluation of the run reads them
    (:func:`hjvin.reporting.run_folder.run_checkpoints`): its own best ones, a reused stage-1 VIN, and the
    source VIN of a stage-2-only run (``stage2.vin_checkpoint``), still the file it read."""
    paths = [Path(p) for p in run_checkpoints(run_dir, metrics)]
    found = {p.parent.parent.name: p for p in paths if run_dir in p.parents}
    for name, entry in (metrics.get("reused") or {}).items():  # reused from another run
        if isinstance(entry, dict) and Path(entry.get("checkpoint", "")) in paths:
            found.setdefault(name, Path(entry["checkpoint"]))
    outside = [p for p in paths if p not in found.values()]
    external = [n for n in (metrics.get("planners") or {}) if n not in found and n != EXPERT]
    if len(outside) == 1 and len(external) == 1:  # a stage-2-only run's source VIN
        found[external[0]] = outside[0]
    return found
