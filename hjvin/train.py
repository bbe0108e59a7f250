"""``python -m hjvin.train +experiment=case1``: train the run's planners (``planner=[vin,hjvin]``:
stage 1 trains VIN from scratch, stage 2 builds HJ-VIN on top of it, thesis 3.3), evaluate them
with the expert as a sanity row, and write ``metrics.json`` into the Hydra run folder.
Restarted in the same folder, a run resumes where it stopped.
"""

from __future__ import annotations

import json
import logging
import shlex
import signal
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from hjvin import config as C
from hjvin.core.errors import FolderRefused
from hjvin.core.finished import give_back, reopen, results_complete
from hjvin.core.logfile import to_log_file
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.checks import validate
from hjvin.imitation.fitting import logger_folder, writes_tensorboard
from hjvin.imitation.hparams import log_hparams, tensorboard_command
from hjvin.imitation.scoring import evaluate_trained
from hjvin.imitation.stages import Interrupted, Progress, train_planners
from hjvin.metrics.protocol import headline, training_gains
from hjvin.planners import vi_loop
from hjvin.reporting.run_folder import TRAINING, claim, hold, keep_hydra_files, restore_hydra_files
from hjvin.reporting.run_record import (
    DONE,
    RunRecord,
    check_run_folder,
    mark_refused,
    overrides,
    run_dir,
)

log = logging.getLogger(__name__)


def finish_failed(record: RunRecord, err: Exception) -> None:
    """Record a failed run; where even the record cannot be written (a full disk), say so in
    the log, and the run's own error is still the one line it ends with."""
    try:
        record.finish(err)
    except OSError as failed:
        record.written = f"no record: {failed}"
        log.error("the failure could not be recorded in %s: %s", record.path, failed)


def resume_command(out: Path) -> str:
    """The command that continues this run (or sweep job) in its folder: quoted for Hydra (a
    folder with spaces, quotes or non-ASCII letters) and for the shell (no shell from a name)."""
    words = [*overrides(), f"hydra.run.dir={C.hydra_quoted(str(out))}"]
    return shlex.join(["python", "-m", "hjvin.train", *words])


def run(cfg: DictConfig) -> float:
    """One job: returns the best validation accuracy of the last planner (:func:`objective`)."""
    out = run_dir()
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    progress = Progress()
    previous = signal.signal(signal.SIGTERM, progress.on_sigterm)
    record = RunRecord(cfg, out / "metrics.json")
    release = None
    try:
        release = hold(out, TRAINING)  # one kind of run a folder, one writer at a time
        specs = validate(cfg)
        if check_run_folder(cfg, out):
            record.resumed()
        keep_hydra_files(out)  # what a refused rerun's Hydra overwrites is put back from here
        if cfg.trainer.num_threads:
            torch.set_num_threads(cfg.trainer.num_threads)
        vi_loop.set_threads(cfg.trainer.vi_threads)
        vi_loop.set_segment(cfg.trainer.get("vi_segment", 0))
        extra = dict.fromkeys((*cfg.eval.splits, *C.monitor_splits(cfg)))  # ordered, no repeats
        dm = GridDataModule(cfg, splits=("train", "val", *extra))
        dm.setup()
        checkpoints = train_planners(cfg, dm, out, specs, record, progress)
        progress.planner = progress.epoch = None
        evaluate_trained(cfg, record, specs, checkpoints, dm)
        record.finish()
        results_complete(record.path)  # a Ctrl-C from here on cannot rewrite it as interrupted
        logs = logger_folder(cfg, out)
        if writes_tensorboard(cfg):
            log_hparams(cfg, logs, record)
        if not multirun:  # a sweep's jobs log, the tables summarise
            rows = record.display_rows()
            gains = training_gains(rows)
            summary = f"\n{headline(rows)}" + (f"\n{gains}" if gains else "")
            print(summary + f"\n\nresults: {record.path}")
            to_log_file(f"results ({record.path}):{summary}")
            if logs is not None:
                print(f"TensorBoard: {tensorboard_command(logs)}" if writes_tensorboard(cfg)
                      else f"logs: {logs}")
    except (Interrupted, KeyboardInterrupt) as err:
        name = err.signal_name if isinstance(err, Interrupted) else "SIGINT"
        where = progress.where()
        resume = resume_command(out)
        record.finish(err, status="interrupted", interrupted=where, resume=resume)
        at = f" in {where['planner']} epoch {where['epoch']}" if where["epoch"] else ""
        log.error("interrupted by %s%s (recorded in %s); resume with: %s", name, at,
                  record.written, resume)
        if multirun:  # the other jobs go on; the sweep exits non-zero at its end
            return float("nan")
        sys.exit(Interrupted.EXIT_CODES[name])
    except Exception as err:
        refused = isinstance(err, FolderRefused)  # not this run's folder: leave it as it was
        if refused:
            restore_hydra_files(out)
        else:
            finish_failed(record, err)
        if multirun:  # one failed job must not end the sweep; the sweep exits non-zero
            if refused:
                mark_refused(out, err)
                log.error("job refused, nothing recorded: %s", err)
            else:
                log.error("job failed (recorded in %s): %s", record.written, err)
            return float("nan")
        if isinstance(err, C.ConfigError | FileNotFoundError):
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)
        if isinstance(err, FloatingPointError | OSError):  # a divergence, a full disk: the run's
            where = f" (writing into {out})" if isinstance(err, OSError) and not err.filename else ""
            sys.stderr.write(f"error: {err}{where}\n")  # fault, not the code's; one line
            sys.exit(1)
        raise
    finally:
        give_back(signal.SIGTERM, previous, progress.on_sigterm)
        if release is not None:
            release()
        if multirun:  # the next job is interruptible again
            reopen()
    return objective(out, specs[-1].name)


def objective(out: Path, planner: str) -> float:
    """What a sweeper (``+hparams_search=...``) maximises: the best validation accuracy of the
    run's last planner (its done.json), never a test or detour number; NaN where it has none."""
    try:
        score = json.loads((out / planner / DONE).read_text()).get("best_val_acc")
    except (OSError, ValueError, AttributeError):
        score = None
    return float(score) if isinstance(score, int | float) else float("nan")


@hydra.main(config_path=str(C.CONF), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    return run(cfg)


def before_hydra(argv: list[str]):
    """The checks made before Hydra makes or writes a run folder, so that a refusal changes
    nothing: every value (:func:`validate`), and for the folder a command line names
    (``hydra.run.dir``) the kind of run it holds, its writer's lock (held from here to the
    end), and the config it was made with."""

    def check(cfg: DictConfig) -> None:
        try:  # a bad value is refused before Hydra makes the run's folder
            validate(cfg)
        except C.ConfigError:
            raise
        except Exception:  # what needs Hydra's runtime (the run folder) is checked in main
            pass
        folder = C.argv_value(argv, "hydra.run.dir")
        if folder is None:
            return
        claim(folder, TRAINING)
        try:
            check_run_folder(cfg, Path(folder), write=False)
        except C.ConfigError:
            raise
        except Exception:  # a config that does not resolve: the run says so, in one line
            pass

    return check


HELP = """usage: python -m hjvin.train [KEY=VALUE ...]   (hjvin-train)

Train the run's planners by imitation of the Dijkstra expert (stage 1: the VIN; stage 2: the
HJ-VINs built on it), evaluate them on the test and detour splits, and write the run folder
(metrics.json, checkpoints, TensorBoard logs) under outputs/<name>/<time>/.

examples:
  python -m hjvin.train +experiment=case1 seed=1          # Table 4.1, one seed
  python -m hjvin.train -m +experiment=paper recipe=thesis seed=0,1,2   # a sweep"""


def cli() -> None:
    """The command line (``python -m hjvin.train``, ``hjvin-train``): its folder and config checked
    before Hydra starts."""
    C.answer_help(sys.argv[1:], HELP)
    with C.interruptible():
        C.check_argv(sys.argv[1:], then=before_hydra(sys.argv[1:]))
        main()


if __name__ == "__main__":
    cli()
