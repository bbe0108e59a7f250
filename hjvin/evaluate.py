"""``python -m hjvin.evaluate eval.run=RUN_DIR``: evaluate every planner of a training run
(``eval.checkpoint=PATH``: one of them) and write the same ``metrics.json`` result rows as
training did (plus the expert's sanity row) into ``RUN_DIR/eval/<timestamp>/``.

An evaluation belongs to its run: it runs under the run's own config (its data, its training
config, its ``eval.*`` settings and seed), so that with nothing else on the command line it
reproduces the run's table. The command line may change the evaluation settings (``eval.*``),
the data to evaluate on (``data.*``, a ``+shift=...`` world: said in the record, as the keys
that differ from the run's), and the K to plan with (``model.k``; train small, plan big). An
unfinished run (interrupted, failed, or without a record) is refused unless
``eval.allow_unfinished=true``. ``eval.npz=FILE`` evaluates on a VIN-format file instead."""

from __future__ import annotations

import logging
import signal
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from hjvin import config as C
from hjvin.core.errors import FolderRefused
from hjvin.core.finished import (
    EXIT_CODES,
    clear_signalled,
    give_back,
    on_sigterm,
    reopen,
    results_complete,
    signal_name,
    signalled,
)
from hjvin.core.logfile import to_log_file
from hjvin.imitation.eval_folder import evaluation_folder, shipped_run, sweep_folders
from hjvin.imitation.eval_setup import (
    asked_k,
    datasets,
    evaluated_run,
    evaluation_config,
    note_npz_size,
    provenance,
    ran_config,
    refuse_planner,
    training_only,
)
from hjvin.imitation.lit import load_module
from hjvin.imitation.scoring import eval_options, evaluate_into, other_sizes
from hjvin.metrics.protocol import headline
from hjvin.reporting.run_folder import (
    EVALUATION,
    claim,
    hold,
    keep_hydra_files,
)
from hjvin.reporting.run_record import (
    RunRecord,
    mark_refused,
    overrides,
    run_dir,
)

log = logging.getLogger(__name__)


@hydra.main(config_path=str(C.CONF), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """One evaluation. Alone: a bad value or folder ends it in one line (exit 2), Ctrl-C too
    (exit 130, the record says "interrupted") and SIGTERM (exit 143). A sweep's job logs its
    error and the sweep goes on, to exit non-zero at its end
    (:class:`hjvin.reporting.run_record.SweepStatus`)."""
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    clear_signalled()
    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        release = hold(run_dir(), EVALUATION)  # its own folder: no record is ever overwritten
        try:
            evaluate_run(cfg)
        finally:
            release()
    except (KeyboardInterrupt, Exception) as err:
        name = signal_name(err) if isinstance(err, KeyboardInterrupt) else signalled()
        if name is None:  # not a signal's doing
            return failed(cfg, err, multirun)
        written = run_dir() / "metrics.json"
        said = f" (recorded in {written})" if written.is_file() else ""
        print(f"error: interrupted by {name}{said}", file=sys.stderr)
        sys.exit(EXIT_CODES[name])
    finally:
        give_back(signal.SIGTERM, previous, on_sigterm)
        if multirun:  # the next job is interruptible again
            reopen()


def failed(cfg: DictConfig, err: Exception, multirun: bool) -> None:
    """An evaluation that failed: a bad value or file, a disk error, in one line (exit 2 or 1)
    alone, logged in a sweep (whose other jobs go on); anything else raised as it is."""
    if not isinstance(err, C.ConfigError | OSError):
        raise err
    if not multirun:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2 if isinstance(err, C.ConfigError | FileNotFoundError) else 1)
    if isinstance(err, FolderRefused):  # another's folder: nothing is written into it
        mark_refused(run_dir(), err)
    elif not (run_dir() / "metrics.json").exists():  # refused before it began: say why
        RunRecord(cfg, run_dir() / "metrics.json", kind=EVALUATION).finish(err)
    log.error("job failed: %s", err)


def evaluate_run(cfg: DictConfig) -> None:
    """The evaluation of one training run (or checkpoint) into the job's folder."""
    refuse_planner(overrides())
    trained, checkpoints = evaluated_run(cfg)
    keep_hydra_files(run_dir())
    cfg = evaluation_config(cfg, trained)
    modules = [load_module(path) for path in checkpoints]
    k = asked_k(cfg, modules)
    run_model = training_only(getattr(trained, "config", None) or {})
    record = RunRecord(ran_config(cfg, modules, k, checkpoints, run_model),
                       run_dir() / "metrics.json", kind=EVALUATION)
    record.payload["evaluated"] = provenance(trained, cfg, checkpoints)
    if not trained.finished:
        log.warning("evaluating an unfinished run (status %s): eval.allow_unfinished=true",
                    trained.status)
    try:
        nets = {m.hparams.name: m.net for m in modules}
        record.planners = {m.hparams.name: m.display for m in modules}
        options = eval_options(cfg, list(nets))
        data = datasets(cfg, trained)
        sizes = ()  # eval.plan_sizes: the same planners on maps of other sizes, as training does
        if cfg.eval.npz is not None:  # the file's maps, whatever data.grid_size says
            note_npz_size(record, trained, int(data["test"].obstacles.shape[-1]), cfg.eval.npz)
        else:
            sizes = other_sizes(cfg, data, C.data_params(cfg))
        evaluate_into(record, options, nets, data, k, other_sizes=sizes)
        summary = headline(record.display_rows())
        print(summary)
        record.finish()
    except KeyboardInterrupt as err:  # Ctrl-C: not a failure of the run or of its evaluation
        record.finish(err, status="interrupted")
        raise
    except BaseException as err:  # failed, or a signal's doing (hjvin.core.finished.signalled)
        record.finish(err, **({"status": "interrupted"} if signalled() else {}))
        raise
    results_complete(record.path)  # a Ctrl-C from here on leaves the record as it is, and says so
    print(f"wrote {record.path}")
    to_log_file(f"results ({record.path}):\n{summary}")


def before_hydra(argv: list[str]):
    """The checks made before Hydra makes or writes the evaluation's folder, so that a refusal
    changes nothing: the run evaluated (:func:`evaluated_run`), and the folder (``hydra.run.dir``,
    given or :func:`evaluation_folder`'s), whose writer's lock is held from here to the end."""

    def check(cfg: DictConfig) -> None:
        refuse_planner(argv)
        evaluated_run(cfg)
        folder = C.argv_value(argv, "hydra.run.dir")
        if folder is not None:
            claim(folder, EVALUATION)

    return check


HELP = """usage: python -m hjvin.evaluate eval.run=RUN | eval.checkpoint=CKPT [KEY=VALUE ...]
       (hjvin-evaluate)

Evaluate a training run's planners (or one checkpoint) again, under the run's own config, on
its splits or on others (data.*, eval.*), and write the record into RUN/eval/<time>/.

examples:
  python -m hjvin.evaluate eval.run=outputs/case1/<run> eval.shield=margin   # filtered rows too
  python -m hjvin.evaluate eval.run=outputs/case1/<run> eval.slips=[0.1,0.2]   # under slip
  python -m hjvin.evaluate eval.run=thesis-16x16-seed0   # a shipped run (python -m hjvin.pretrained)"""


def cli() -> None:
    """The command line (``python -m hjvin.evaluate``, ``hjvin-evaluate``): its folder and config checked
    before Hydra starts."""
    C.answer_help(sys.argv[1:], HELP)
    sys.argv[1:] = shipped_run(sys.argv[1:])
    with C.interruptible():
        for extra in (evaluation_folder(sys.argv[1:]), sweep_folders(sys.argv[1:])):
            if extra is not None:
                sys.argv.append(extra)
        C.check_argv(sys.argv[1:], then=before_hydra(sys.argv[1:]))
        main()


if __name__ == "__main__":
    cli()
