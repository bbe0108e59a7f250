"""The run record ``metrics.json`` (docs/configuration.md, "metrics.json"), written atomically in
the run dir, and the planners' ``done.json``, which name their best checkpoints."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from hjvin.core.atomic import write_json_atomic
from hjvin.core.compat import locked_before
from hjvin.core.digest import file_sha256, source_sha256
from hjvin.core.errors import FolderRefused
from hjvin.core.lock import alive, process_start
from hjvin.metrics.schema import EXPERT, RECORD_SCHEMA, ROW_KEY, json_row
from hjvin.reporting.collect import flatten, has_prefix
from hjvin.reporting.provenance import describe, display_of, marks
from hjvin.reporting.sweep_summary import SweepJob, summary


def git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or "unknown"
    except Exception:
        return "unknown"


def git_dirty() -> bool | None:
    """True where the package's tracked files (hjvin/, conf/) differ from the commit, so that
    ``git_commit`` alone does not name the code that ran; None where git cannot say."""
    try:
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                              "hjvin", "conf"], cwd=root, capture_output=True, text=True, timeout=5)
        return bool(out.stdout.strip()) if out.returncode == 0 else None
    except Exception:
        return None


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


DONE = "done.json"  # <run>/<planner>/done.json: the planner finished; its best checkpoint


def done_record(run: Path, best: Path, score: float | None) -> dict:
    """A planner's done.json: its best checkpoint relative to the run folder, so that a copied or
    moved folder reads its own files."""
    return {"best": Path(best).resolve().relative_to(Path(run).resolve()).as_posix(),
            "best_val_acc": score}


def best_checkpoint(run: str | Path, planner: str) -> Path | None:
    """A finished planner's best checkpoint in a run folder, as its done.json names it, or None.

    The name is relative to the run folder; records written before named it absolute, and then
    the file of that name in the planner's own ``checkpoints/`` is read, not the path, which
    may be another folder's after a copy. Without done.json: ``checkpoints/best.ckpt``."""
    folder = Path(run) / planner
    try:
        best = json.loads((folder / DONE).read_text()).get("best")
    except (OSError, ValueError, AttributeError):
        best = None
    if isinstance(best, str) and best:
        path = Path(best)
        where = folder / "checkpoints" / path.name if path.is_absolute() else Path(run) / path
    else:
        where = folder / "checkpoints" / "best.ckpt"
    return where if where.is_file() else None


def run_dir() -> Path:
    """The Hydra run (or multirun job) folder; never the working directory."""
    return Path(HydraConfig.get().runtime.output_dir)


def overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except Exception:
        return list(sys.argv[1:])


# Keys that do not change what a run trains: where and how it ran, and what it evaluates (the
# evaluation is redone on every rerun). Every other key must match for a run folder to resume.
NOT_TRAINING_KEYS = ("hydra", "paths", "launcher", "name", "eval", "export", "data.dir",
                     "data.n_test", "data.n_detour", "data.detour", "trainer.num_threads",
                     "trainer.vi_threads", "trainer.vi_segment",
                     "trainer.enable_progress_bar", "trainer.log_every_n_steps", "logger",
                     "callbacks", "stage2.reuse_vin", "stage2.vin_cache")
RUN_CONFIG = "run_config.json"
# the content of the checkpoint a stage-2-only run starts from (stage2.vin_checkpoint), locked
# beside the config: the path alone would let another file under that name through
SOURCE_SHA256 = "stage2.vin_checkpoint_sha256"


def training_config(cfg: DictConfig) -> dict[str, str]:
    """The resolved config as {dot.key: JSON text}, without NOT_TRAINING_KEYS."""
    flat = flatten(OmegaConf.to_container(cfg, resolve=True))
    return {k: json.dumps(v, default=str) for k, v in flat.items()
            if not has_prefix(k, NOT_TRAINING_KEYS)}


def source_lock(cfg: DictConfig) -> dict[str, str]:
    """{SOURCE_SHA256: the SHA-256 of ``stage2.vin_checkpoint``'s file, as JSON text}, or {}
    where the run trains its own stage 1."""
    path = OmegaConf.select(cfg, "stage2.vin_checkpoint")
    if path is None or not Path(str(path)).is_file():
        return {}
    return {SOURCE_SHA256: json.dumps(file_sha256(str(path)))}


def check_run_folder(cfg: DictConfig, out: Path, write: bool = True) -> bool:
    """A run folder holds one training config. The first start writes it (``run_config.json``;
    not with ``write=False``, the check made before Hydra touches the folder); a rerun (a
    resume, or a finished run evaluated again) must match it on every training key, else a
    one-line FolderRefused names the keys that differ. A stage-2-only run locks its source
    checkpoint's content too (:func:`source_lock`): the same path holding another file is
    refused. Returns True for a rerun."""
    lock, now_cfg = out / RUN_CONFIG, training_config(cfg) | source_lock(cfg)
    fresh = "start fresh in a new folder (leave out hydra.run.dir) or delete this one"
    if not lock.exists():
        if any(out.glob("*/done.json")) or any(out.glob("*/checkpoints/*.ckpt")):
            raise FolderRefused(f"hydra.run.dir={str(out)!r}: holds checkpoints but no "
                                f"{RUN_CONFIG} to say which config made them; {fresh}")
        if write:
            write_json_atomic(lock, now_cfg)
        return False
    try:
        before = json.loads(lock.read_text())
        assert isinstance(before, dict)
    except (OSError, ValueError, AssertionError):
        raise FolderRefused(f"{lock}: unreadable; {fresh}") from None
    old = locked_before(now_cfg)  # what a lock from before a key this run has ran at
    before = {**old, **{k: v for k, v in before.items() if not has_prefix(k, NOT_TRAINING_KEYS)}}
    if SOURCE_SHA256 not in before:  # locked before the source's content was: unknown
        now_cfg.pop(SOURCE_SHA256, None)
    differ = sorted((k for k in before.keys() | now_cfg.keys() if before.get(k) != now_cfg.get(k)),
                    key=lambda k: (k.startswith("planner."), k))  # what the user typed first
    if differ == [SOURCE_SHA256]:
        then, now_sha = (json.loads(v) if v else "none" for v in
                         (before[SOURCE_SHA256], now_cfg.get(SOURCE_SHA256)))
        raise FolderRefused(
            f"stage2.vin_checkpoint={str(cfg.stage2.vin_checkpoint)!r}: not the file "
            f"hydra.run.dir={str(out)!r} started from (SHA-256 {then[:12]} then, {now_sha[:12]} "
            f"now); put that checkpoint back, or {fresh}")
    if len(differ) > 1:  # another source path: its other content goes without saying
        differ = [k for k in differ if k != SOURCE_SHA256]
    if differ:
        shown = ", ".join(f"{k}={before.get(k, 'unset')} (now {now_cfg.get(k, 'unset')})"
                          for k in differ[:5]) + (f" and {len(differ) - 5} more" if len(differ) > 5 else "")
        raise FolderRefused(f"hydra.run.dir={str(out)!r} was made with another config: {shown}; "
                            f"{fresh}")
    return True


class RunRecord:
    """Collects a run's result rows; :meth:`finish` writes ``metrics.json`` once, atomically,
    with status "ok", "failed" or "interrupted", so a reader never sees a half-written run.
    In a resumed folder the first start is kept (``started``) and each restart is listed
    (``resumes``)."""

    def __init__(self, cfg: DictConfig, path: Path, kind: str = "training"):
        self.path = path
        seed = cfg.get("seed")
        self.payload = {
            "schema": RECORD_SCHEMA,
            "kind": kind,  # a folder holds one kind of run: "training" or "evaluation"
            "status": "failed",
            "error": None,
            "experiment": str(cfg.get("name", "default")),
            "seed": seed if isinstance(seed, int) and not isinstance(seed, bool) else str(seed),
            "overrides": overrides(),
            "git_commit": git_commit(),
            # the commit alone does not say what ran where the tree has uncommitted changes
            "git_dirty": git_dirty(),
            "source_sha256": source_sha256(),
            "started": now(),
            "resumes": [],
            "finished": None,
            "config": None,
            "planners": {},
            "results": [],
        }
        for resolve in (False, True):  # the resolved config, when it resolves (a bad value may not)
            try:
                self.payload["config"] = OmegaConf.to_container(cfg, resolve=resolve)
            except Exception:
                pass

    def resumed(self) -> None:
        """This start continues the folder's earlier run: keep its ``started``, add to ``resumes``."""
        earlier = self._earlier()
        if earlier.get("started"):
            self.payload["started"] = earlier["started"]
            self.payload["resumes"] = [*(earlier.get("resumes") or []), now()]

    def _earlier(self) -> dict:
        try:
            earlier = json.loads(self.path.read_text())
            return earlier if isinstance(earlier, dict) else {}
        except (OSError, ValueError):
            return {}

    @property
    def planners(self) -> dict[str, str]:
        """{planner name: display name} of the result rows, in the run's order."""
        return self.payload["planners"]

    @planners.setter
    def planners(self, names: dict[str, str]) -> None:
        self.payload["planners"] = {**names, EXPERT: "Expert"}

    def add(self, row: dict) -> None:
        """One result row of :func:`hjvin.metrics.protocol.evaluate_planners`, with what produced
        it (the planner's display name as :attr:`planners` has it, the world, the data hash and
        the experiment, from the config) and what it ran under (MARKS: at the run's own setting,
        under its own slip, the filter), replacing an older one of the same model, split, grid
        size, K and slip."""
        config = self.payload["config"] or {}
        row = json_row({**row, **describe(row, config, self.planners, self.payload["experiment"]),
                        **marks(row, config)})
        key = tuple(row.get(k) for k in ROW_KEY)
        self.payload["results"] = [
            r for r in self.payload["results"] if tuple(r.get(k) for k in ROW_KEY) != key
        ] + [row]

    def display_rows(self) -> list[dict]:
        """The result rows with each planner's display name, for the end-of-run summary."""
        return [{**r, "display": r.get("display") or display_of(r["model"], self.planners)}
                for r in self.payload["results"]]

    def finish(self, error: BaseException | None = None, status: str | None = None,
               **extra) -> None:
        """Write the record: "ok" without an error, else ``status`` (default "failed") with the
        error's one-line text and ``extra`` fields (e.g. where an interrupted run stopped)."""
        self.payload["status"] = status or ("ok" if error is None else "failed")
        self.payload["error"] = (None if error is None else f"{type(error).__name__}: {error}"
                                 if str(error) else type(error).__name__)  # Ctrl-C says nothing
        self.payload["finished"] = now()
        self.payload.update(extra)
        path = self.path
        if self.payload["status"] != "ok" and self._earlier().get("status") == "ok":
            # a rerun that failed must not overwrite the results the folder already holds
            path = self.path.with_name(f"{self.path.stem}.{self.payload['status']}.json")
        try:
            write_json_atomic(path, self.payload)
        except OSError as err:  # a full disk: the line that says so names the file
            raise OSError(err.errno, err.strerror or str(err), str(path)) from None
        self.written = path


REFUSED = ".refused"  # <sweep>/.refused/<sweep id>/<job>.json: a sweep's jobs that refused their folder
JOBS = ".jobs"  # <sweep>/.jobs/<sweep id>/<num>.json: a sweep's jobs, their folders (an
# evaluation's is beside its run) and overrides
SWEEP_ID = "HJVIN_SWEEP_ID"  # the sweep a job belongs to: two sweeps at once into one folder
# keep their lists apart (set by SweepStatus.on_multirun_start, inherited by the jobs)
BEFORE = "multirun.before.yaml"  # <sweep>/.jobs/<sweep id>/: the multirun.yaml the sweep found


def this_sweep(sweep: Path, kind: str) -> Path:
    """This sweep's folder of ``kind`` (REFUSED or JOBS) under the sweep folder ``sweep``."""
    return Path(sweep) / kind / os.environ.get(SWEEP_ID, "")


def mark_refused(job: Path, err: Exception) -> None:
    """Note in the sweep's folder that job folder ``job`` refused to run (its folder is another
    config's or another writer's, and keeps its own record): the sweep then exits non-zero."""
    sweep = Path(HydraConfig.get().sweep.dir)
    write_json_atomic(this_sweep(sweep, REFUSED) / f"{job.name}.json",
                      {"job": str(job), "error": str(err)})


def forget_ended_sweeps(sweep: Path) -> None:
    """Remove the job lists of the sweeps into ``sweep`` whose process has ended (a list of a
    sweep still running, beside this one, stays)."""
    for kind in (REFUSED, JOBS):
        folder = Path(sweep) / kind
        for entry in folder.glob("*"):
            pid, _, start = entry.name.partition("-")
            if entry.is_dir() and pid.isdigit() and alive({"pid": int(pid), "start": start or None}):
                continue
            shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(missing_ok=True)
        try:
            folder.rmdir()  # where nothing else is left
        except OSError:
            pass


def sweep_jobs(sweep: Path) -> list[tuple[str, Path, list[str]]]:
    """The jobs of the sweep in folder ``sweep`` (their numbers, folders and overrides), in
    job order: as :meth:`SweepStatus.on_job_end` listed them, else its sub-folders that Hydra
    wrote to."""
    listed = []
    for entry in this_sweep(sweep, JOBS).glob("*.json"):
        try:
            job = json.loads(entry.read_text())
            listed.append((int(entry.stem), Path(job["dir"]), [str(w) for w in job["overrides"]]))
        except (OSError, ValueError, KeyError, TypeError):
            continue
    if listed:
        return [(str(num), folder, words) for num, folder, words in sorted(listed, key=lambda j: j[0])]
    def order(folder: Path) -> tuple:  # job numbers as numbers: 2 before 10
        return (not folder.name.isdigit(), int(folder.name) if folder.name.isdigit() else 0,
                folder.name)

    found = []
    for folder in sorted((p for p in sweep.iterdir() if (p / ".hydra").is_dir()), key=order):
        try:
            words = [str(w) for w in OmegaConf.load(folder / ".hydra" / "overrides.yaml")]
        except Exception:
            words = []
        found.append((folder.name, folder, words))
    return found


class SweepStatus(Callback):
    """Hydra callback: at the end of a multirun of ``train`` or ``evaluate``, print the sweep's
    summary (:func:`hjvin.reporting.sweep_summary.summary`), and exit non-zero if any job has no
    ok record or refused its folder (:func:`mark_refused`); the other jobs' results are already
    written and stay."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        """Name this sweep (:data:`SWEEP_ID`), forget the lists of earlier sweeps into its folder,
        and keep the ``multirun.yaml`` it finds (Hydra rewrites it next), to be put back if
        every job refuses."""
        sweep = Path(config.hydra.sweep.dir)
        forget_ended_sweeps(sweep)
        os.environ[SWEEP_ID] = f"{os.getpid()}-{process_start(os.getpid()) or ''}"
        if (sweep / "multirun.yaml").is_file():
            this_sweep(sweep, JOBS).mkdir(parents=True, exist_ok=True)
            shutil.copy2(sweep / "multirun.yaml", this_sweep(sweep, JOBS) / BEFORE)

    def on_job_end(self, config: DictConfig, job_return=None, **kwargs) -> None:
        """A sweep's job: list it, its folder and its overrides, in the sweep's folder."""
        if config.hydra.mode != RunMode.MULTIRUN or config.hydra.job.name not in ("train", "evaluate"):
            return
        job = {"dir": str(config.hydra.runtime.output_dir),
               "overrides": list(config.hydra.overrides.task)}
        try:
            write_json_atomic(this_sweep(Path(config.hydra.sweep.dir), JOBS)
                              / f"{config.hydra.job.num}.json", job)
        except OSError:
            pass  # the end of the sweep then finds its jobs in its folder

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        if config.hydra.job.name not in ("train", "evaluate"):
            return
        sweep = Path(config.hydra.sweep.dir)
        refused = {p.stem for p in this_sweep(sweep, REFUSED).glob("*.json")}
        jobs, bad = [], []
        for name, folder, words in sweep_jobs(sweep):
            try:
                record = json.loads((folder / "metrics.json").read_text())
                record = record if isinstance(record, dict) else {}
                status = str(record.get("status"))
            except (OSError, ValueError):
                record, status = {}, "no metrics.json"
            if folder.name in refused:  # its record, if any, is an earlier run's
                record, status = {}, "refused"
            jobs.append(SweepJob(name, folder, words, status, record))
            if status != "ok":  # an evaluation's folder is beside its run, not in the sweep's
                bad.append(f"{folder.name if folder.parent == sweep else folder} ({status})")
        print(summary(sweep, jobs))
        before = this_sweep(sweep, JOBS) / BEFORE
        if jobs and all(job.status == "refused" for job in jobs) and before.is_file():
            os.replace(before, sweep / "multirun.yaml")  # nothing ran: the sweep file is the earlier one's
            print(f"note: every job refused; {sweep / 'multirun.yaml'} is left as it was",
                  file=sys.stderr)
        if bad:
            print(f"error: {len(bad)} of {len(jobs)} jobs of {sweep} did not finish ok: "
                  f"{', '.join(bad)}", file=sys.stderr)
            sys.exit(1)

