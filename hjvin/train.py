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
from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.core.digest import file_sha256
from hjvin.core.errors import FolderRefused
from hjvin.core.logfile import to_log_file
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.checks import validate
from hjvin.imitation.fitting import logger_folder, writes_tensorboard
from hjvin.imitation.lit import load_module
from hjvin.imitation.reuse import adopt_stage1, cached_stage1, remember_stage1, reusable, stage1_source
from hjvin.imitation.scoring import eval_options, evaluate_into, other_sizes
from hjvin.imitation.stages import Interrupted, Progress, fit_planner
from hjvin.imitation.untrained import untrained_nets
from hjvin.metrics.protocol import headline, training_gains
from hjvin.metrics.schema import HEADLINE, UNTRAINED_SUFFIX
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


def tensorboard_command(logs: Path) -> str:
    """The command that serves a run's logs, quoted for a shell (a name may hold $(...)): the
    ``tensorboard`` beside this Python (the project's .venv, or wherever hjvin is installed),
    else the one on the PATH."""
    beside = Path(sys.executable).parent / "tensorboard"
    return shlex.join([str(beside) if beside.is_file() else "tensorboard", "--logdir", str(logs)])


def log_hparams(cfg: DictConfig, folder: Path, record: RunRecord) -> None:
    """Hyperparameters with final metrics, for TensorBoard's HParams tab: one session a run, in
    one event file (``folder``/hparams), with every evaluated split's metrics (hp/<planner>/
    <split>/<metric>). The planners' own loggers write none (conf/logger/tensorboard.yaml:
    ``default_hp_metric: false``, else each would add an ``hp_metric = -1`` session)."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    flat = {}
    for key in ("seed", "name", "data.grid_size", "data.n_train", "data.batch_size", "model.k",
                "model.lam", "model.margin", "model.backup", "model.failure_padding",
                "model.lam_schedule", "optim.lr", "trainer.max_epochs"):
        flat[key] = OmegaConf.select(cfg, key)
    own = (cfg.data.grid_size, cfg.model.k)
    metrics = {f"hp/{r['model']}/{r['split']}{setting_tag(r, own)}/{m}": r[m]
               for r in record.payload["results"] for m in HEADLINE
               if r.get(m) is not None}  # the max-reach limit has no accuracy
    with SummaryWriter(str(folder / "hparams")) as writer:  # add_hparams would open a second
        for summary in hparams(flat, metrics):
            writer.file_writer.add_summary(summary)
        for tag, value in metrics.items():
            writer.add_scalar(tag, value)


def setting_tag(row: dict, own: tuple) -> str:
    """A row's tag suffix: none at the run's own grid size and K, else "/<size>x<size>_k<K>"
    (an eval.plan_sizes row)."""
    size, k = row.get("grid_size"), row.get("k")
    return "" if size in (own[0], None) and k in (own[1], None) else f"/{size}x{size}_k{k}"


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
        extra = dict.fromkeys((*cfg.eval.splits, *C.monitor_splits(cfg)))  # ordered, no repeats
        dm = GridDataModule(cfg, splits=("train", "val", *extra))
        dm.setup()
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
        progress.planner = progress.epoch = None
        displays = {s.name: s.display for s in specs}
        order = [*(n for n in checkpoints if n not in displays), *displays]  # external source first
        modules = {n: load_module(checkpoints[n]) for n in order}
        nets = {n: m.net for n, m in modules.items()}
        record.planners = {n: displays.get(n, m.display) for n, m in modules.items()}  # a source
        evaluate_into(record, eval_options(cfg, list(nets)), nets,
                      {s: dm.data[s] for s in cfg.eval.splits},
                      other_sizes=other_sizes(cfg, dm.data, dm.params))
        if cfg.eval.get("untrained", False):  # what the init (and transfer) alone achieve
            external = {n: nets[n] for n in nets if n not in displays}
            start = untrained_nets(cfg, specs, dm.data["train"], external)
            record.planners |= {n + UNTRAINED_SUFFIX: f"{d} (untrained)" for n, d in displays.items()}
            evaluate_into(record, eval_options(cfg, list(start)), start,
                          {s: dm.data[s] for s in cfg.eval.splits}, references=False)
        record.finish()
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
            print(f"error: {err}", file=sys.stderr)  # fault, not the code's; said in one line
            sys.exit(1)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        if release is not None:
            release()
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
