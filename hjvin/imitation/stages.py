"""One planner's stage of a training run: fit it (stage 1 from scratch, stage 2 from its
source's checkpoint, thesis 3.3) in the run folder, resuming from its ``last.ckpt``, and the
signals that stop it (:class:`Interrupted`, :class:`Progress`). ``hjvin.train`` runs the stages
in order."""

from __future__ import annotations

import logging
import shutil
import signal
import sys
from pathlib import Path

import lightning as L
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.core.digest import file_sha256
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.fitting import (
    PendingInterrupt,
    StopWhenAsked,
    cycle_folder,
    stage_trainer,
    trainer_error,
)
from hjvin.imitation.lit import PlannerModule, load_module
from hjvin.imitation.reuse import adopt_stage1, cached_stage1, remember_stage1, reusable, stage1_source
from hjvin.planners.registry import PlannerSpec, build_transfer
from hjvin.reporting.run_folder import RESTART
from hjvin.reporting.run_record import DONE, RunRecord, best_checkpoint, done_record, write_json_atomic

log = logging.getLogger(__name__)

STOP_FILE = "stop"  # in a planner's folder: asks spawned workers to stop (StopWhenAsked)


class Interrupted(Exception):
    """Training stopped by a signal before the run ended: Ctrl-C (SIGINT) or SIGTERM (what
    SLURM sends before a time limit). The run folder can be resumed."""

    EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}

    def __init__(self, signal_name: str):
        super().__init__(f"interrupted by {signal_name}")
        self.signal_name = signal_name


class Progress:
    """Where a run is, for the record of an interrupted one, and the SIGTERM handler: outside
    Lightning's fit it raises; inside, Lightning's own handler stops at the next safe point. Under
    a spawning strategy (``trainer=ddp``: ddp_spawn) the epochs run in worker processes that a
    ``kill`` of this one does not reach. Both handlers then write ``stop_file``, which the
    workers read at the end of each epoch (:class:`hjvin.imitation.fitting.StopWhenAsked`), and
    the run is recorded as stopped by that signal."""

    def __init__(self):
        self.planner: str | None = None
        self.epoch: int | None = None
        self.in_fit = False
        self.sigint = False  # a Ctrl-C arrived in fit (PendingInterrupt raises it again if lost)
        self.sigterm = False  # a SIGTERM arrived in fit
        self.stop_file: Path | None = None  # where fit runs in spawned workers (ddp_spawn)

    def on_sigterm(self, signum, frame) -> None:
        if not self.in_fit:
            raise Interrupted("SIGTERM")
        self.sigterm = True
        if self.stop_file is not None:
            self.stop_file.touch()

    def on_sigint(self, signum, frame) -> None:
        self.sigint = True
        if self.stop_file is not None:  # spawned workers a Ctrl-C of this process alone misses
            self.stop_file.touch()
        raise KeyboardInterrupt

    def where(self) -> dict:
        return {"planner": self.planner, "epoch": self.epoch}


def stop_workers(trainer, stop_file: Path) -> None:
    """Ask spawned ddp workers to stop after the epoch they are in (``stop_file``), and wait for
    them, so that the run's record names the epoch they reached. Lightning leaves them running
    after a Ctrl-C of the launcher alone, and Python would wait for them at exit anyway."""
    stop_file.touch()
    workers = [p for p in getattr(trainer.strategy.launcher, "procs", []) if p.is_alive()]
    if workers:
        log.warning("waiting for %d training workers to finish their epoch", len(workers))
    for proc in workers:
        proc.join()


def readable_checkpoint(path: Path, planner: str) -> None:
    """A ``last.ckpt`` to resume from that cannot be read (a run killed while writing it) is a
    one-line error naming the file and the ways out, not an OSError deep inside torch."""
    try:
        # weights only: a run folder's file must never run code (a pickle placed as last.ckpt)
        torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:
        raise C.ConfigError(
            f"{path}: cannot resume {planner} from it ({type(err).__name__}: "
            f"{' '.join(str(err).split())[:120]}); delete it to train {planner} again from epoch "
            "1 in this folder, or delete the run folder to start fresh") from None


def epoch_after(last: Path) -> int:
    """The 1-based epoch after the one ``last.ckpt`` saved (1 without a readable one): where a
    run stopped in it was, when its epochs ran in other processes."""
    try:
        saved = torch.load(last, map_location="cpu", weights_only=True, mmap=True)["epoch"]
    except Exception:
        return 1
    return int(saved) + 2  # "epoch" is the 0-based epoch the checkpoint ended


def fit_planner(cfg: DictConfig, dm: GridDataModule, out: Path, spec: PlannerSpec,
                checkpoints: dict[str, Path], progress: Progress) -> Path:
    """Train one planner (resuming from ``last.ckpt`` if present); return its best checkpoint.
    Scratch planners train for ``trainer.max_epochs`` at ``optim.lr``; transfer planners (stage
    2) for ``stage2.max_epochs`` at ``stage2.lr``, from their source's checkpoint. A scratch
    planner whose best validation accuracy stays under ``optim.restart_below`` gets a second
    start: ``optim.restart`` epochs from a fresh init under another seed (:func:`restart_epochs`)."""
    done = out / spec.name / DONE
    progress.planner, progress.epoch = spec.name, None
    if done.exists():  # finished before an interruption: keep it
        best = best_checkpoint(out, spec.name)
        if best is not None:
            return best
    optim = OmegaConf.to_container(cfg.optim, resolve=True) | spec.optim
    callbacks, max_epochs = [], cfg.trainer.max_epochs
    if spec.role == "transfer":
        optim["lr"] = spec.optim.get("lr", cfg.stage2.lr)
        optim["curriculum"] = spec.optim.get("curriculum", cfg.stage2.get("curriculum", 0))
        max_epochs = cfg.stage2.max_epochs
        source = checkpoints[spec.source]
        load_module(source, "stage2.vin_checkpoint")  # a bad checkpoint fails here, before training
        callbacks.append(build_transfer(spec.transfer, f"planner.{spec.name}.transfer",
                                        source_checkpoint=str(source)))
    best, score = fit_cycle(cfg, dm, out, spec, optim, max_epochs, callbacks, progress)
    restart, starts = restart_epochs(spec, optim, score), 1
    while restart and starts <= max_restarts(optim) and score < float(optim["restart_below"]):
        seed = cfg.seed + RESTART_SEED * starts
        log.info("%s: best val/acc %.4f is under optim.restart_below=%s: trained again, %d epochs "
                 "from a fresh init (seed %d)", spec.display, score, optim["restart_below"],
                 restart, seed)
        again, again_score = fit_cycle(cfg, dm, out, spec, optim, restart, [], progress,
                                       cycle=restart_cycle(starts), seed=seed)
        starts += 1
        if again_score is not None and again_score > score:
            best, score = again, again_score
    if callbacks:
        write_json_atomic(out / spec.name / "transfer.json", getattr(callbacks[0], "report", {}))
    more = {"restart": restart} | ({"starts": starts} if starts > 2 else {}) if restart else {}
    write_json_atomic(done, done_record(out, best, score) | more)
    return best


RESTART_SEED = 1000  # the n-th further start's seed: the run's plus n times this


def max_restarts(optim: dict) -> int:
    """How many further starts a stalled planner gets at most (``optim.restarts``, 1 in runs from
    before the key): each from a fresh init, until one ends over the bar."""
    return int(optim.get("restarts", 1))


def restart_cycle(n: int) -> str:
    """The n-th further start's folder name (and TensorBoard run): ``restart``, ``restart2``, ..."""
    return RESTART if n == 1 else f"{RESTART}{n}"


def restart_epochs(spec: PlannerSpec, optim: dict, score: float | None) -> int:
    """The epochs of a scratch planner's second start: ``optim.restart`` where its best
    validation accuracy ``score`` is under ``optim.restart_below``, else 0. The second start is
    a fresh init under another seed (the run's + :data:`RESTART_SEED`), the same schedule and
    curriculum, and the better start's best checkpoint is kept: a random restart decided on
    the validation maps alone. 28x28 VINs of the thesis recipe on seeds 3 and 6 ended on a
    plateau at 96 % validation accuracy, and a warm restart from their best weights stayed on
    it (seed 3) or blew up (seed 6; docs/results/learning.md). Transfer planners (stage 2)
    have none."""
    epochs = int(optim.get("restart", 0) or 0)
    if spec.role != "scratch" or not epochs or score is None:
        return 0
    return epochs if score < float(optim.get("restart_below", 1.0)) else 0


def fit_cycle(cfg: DictConfig, dm: GridDataModule, out: Path, spec: PlannerSpec, optim: dict,
              max_epochs: int, callbacks: list, progress: Progress, cycle: str = "",
              seed: int | None = None) -> tuple[Path, float | None]:
    """One ``trainer.fit`` of ``spec`` from its init under ``seed`` (default: the run's), or
    resumed from the cycle's ``last.ckpt``: its best checkpoint and that checkpoint's
    validation accuracy. Signals end it as :class:`Interrupted`."""
    L.seed_everything(cfg.seed if seed is None else seed, workers=True, verbose=False)
    module = PlannerModule(spec.name, spec.net, optim, OmegaConf.to_container(cfg.eval, resolve=True),
                           spec.display)
    module.lr_key = lr_key(spec)  # what a blow-up blames
    if cycle:
        module.display = f"{spec.display} {cycle}"  # the epoch lines' name, not a hyperparameter
    stop_file = out / spec.name / STOP_FILE
    stop_file.unlink(missing_ok=True)  # an earlier start's
    trainer, best_ckpt = stage_trainer(cfg, out, spec.name, max_epochs,
                                       [*callbacks, PendingInterrupt(progress),
                                        StopWhenAsked(stop_file)], cycle=cycle)
    folder = cycle_folder(out, spec.name, cycle)
    last = folder / "last.ckpt"
    if last.exists():
        readable_checkpoint(last, spec.name)
    else:  # a planner that starts over: no best of an earlier start may stand for this one
        for stale in folder.glob("best*.ckpt"):
            stale.unlink()
        if not cycle:  # nor the further starts that followed it
            for again in folder.glob(f"{RESTART}*"):
                shutil.rmtree(again, ignore_errors=True)
    progress.in_fit, progress.sigint, progress.sigterm = True, False, False
    spawned = trainer.strategy.launcher is not None and trainer.world_size > 1
    progress.stop_file = stop_file if spawned else None
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.SIG_IGN:  # a job started with SIGINT ignored keeps ignoring it
        signal.signal(signal.SIGINT, progress.on_sigint)
    shown = sys.unraisablehook

    def unraisable(info) -> None:
        """A Ctrl-C Python could not raise (it arrived in a weakref callback) is noted for
        PendingInterrupt, without the traceback Python would print; the rest as before."""
        if isinstance(info.exc_value, KeyboardInterrupt):
            progress.sigint = True
        else:
            shown(info)

    sys.unraisablehook = unraisable
    try:
        trainer.fit(module, datamodule=dm, ckpt_path=str(last) if last.exists() else None,
                    weights_only=True)
    except SIGTERMException:  # Lightning stops at a safe point and raises it (a SystemExit)
        raise Interrupted("SIGTERM") from None
    except MisconfigurationException as err:  # e.g. limit_train_batches=0.001 of 2: no batch
        raise trainer_error(cfg, err) from None
    except SystemExit:  # Lightning turns Ctrl-C into sys.exit(1), and then ignores SIGINT
        if spawned:  # its workers, which a Ctrl-C of this process alone misses, read stop_file
            stop_workers(trainer, stop_file)
        raise Interrupted("SIGTERM" if progress.sigterm else "SIGINT") from None
    finally:
        sys.unraisablehook = shown
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)
        progress.in_fit, progress.stop_file = False, None
        stop_file.unlink(missing_ok=True)
        progress.epoch = trainer.current_epoch + 1  # 1-based: the epoch it was in
        if trainer.world_size > 1:  # ddp's spawned workers trained, not this process's trainer
            progress.epoch = max(progress.epoch, epoch_after(last))
    if progress.sigterm:  # the spawned workers stopped at a safe point, and fit returned
        raise Interrupted("SIGTERM")
    if trainer.interrupted or progress.sigint:
        raise Interrupted("SIGINT")
    best = Path(best_ckpt.best_model_path or last) if best_ckpt is not None else last
    if not best.is_file():  # e.g. no training batch ran: nothing to resume or evaluate
        raise C.ConfigError(f"{spec.name}: training wrote no checkpoint ({best})")
    score = getattr(best_ckpt, "best_model_score", None)
    return best, float(score) if score is not None else None


def lr_key(spec: PlannerSpec) -> str:
    """The key of the learning rate ``spec`` trains at: its own node's, else stage 2's for a
    transfer planner, else ``optim.lr``."""
    if "lr" in spec.optim:
        return f"planner.{spec.name}.optim.lr"
    return "stage2.lr" if spec.role == "transfer" else "optim.lr"


def train_planners(cfg: DictConfig, dm: GridDataModule, out: Path, specs: list[PlannerSpec],
                   record: RunRecord, progress: Progress) -> dict[str, Path]:
    """Each planner's best checkpoint, in pipeline order: a transfer's source given as
    ``stage2.vin_checkpoint`` (recorded by path and content), a stage-1 planner the cache holds
    for this very config (adopted into the run, :mod:`hjvin.imitation.reuse`), or one trained
    here (:func:`fit_planner`, resumed where it stopped, then entered into the cache)."""
    checkpoints: dict[str, Path] = {}
    if cfg.stage2.vin_checkpoint is not None:  # the transfers' source, trained elsewhere
        source = Path(cfg.stage2.vin_checkpoint)
        checkpoints |= {s.source: source for s in specs if s.role == "transfer"}
        # by content too (run_config.json locks it): an evaluation checks it is still that file
        record.payload["sources"] = {s.source: {"checkpoint": str(source),
                                                "sha256": file_sha256(source)}
                                     for s in specs if s.role == "transfer"}
    for spec in specs:
        if spec.name in checkpoints:
            continue
        reused = cached_stage1(cfg, spec) if reusable(cfg, out, spec, specs) else None
        if reused is not None:  # trained before under this very stage-1 config
            checkpoints[spec.name] = adopt_stage1(reused, out, spec.name)
            record.payload.setdefault("reused", {})[spec.name] = reused
            log.info("%s: reused, not trained: the same stage-1 config trained it in %s",
                     spec.display, reused["run"])
            continue
        checkpoints[spec.name] = fit_planner(cfg, dm, out, spec, checkpoints, progress)
        if stage1_source(spec, specs):
            remember_stage1(cfg, spec, out, checkpoints[spec.name])
    return checkpoints
