"""Where an evaluation's record goes, decided before Hydra starts: beside the run it evaluates
(``RUN/eval/<time>``), for one job or each job of a sweep, and a shipped run's name read as its
folder in the package (its record under ``outputs/pretrained/NAME/eval/<time>``)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from omegaconf import OmegaConf

from hjvin import config as C
from hjvin.reporting.run_folder import checkpoint_run


def names_run_dir(argv: list[str]) -> bool:
    """True where the command line names the job's folder (``hydra.run.dir=...``)."""
    return any(w.lstrip("+~").partition("=")[0] == "hydra.run.dir" for w in argv)


def shipped_run(argv: list[str]) -> list[str]:
    """``eval.run=NAME`` for a shipped run (``python -m hjvin.pretrained``): its folder in the
    package, and, unless the line names one, the evaluation's folder under
    ``outputs/pretrained/NAME/eval/<time>`` (the package's folder is not for writing)."""
    from hjvin.core.shipped import SHIPPED, names

    name = C.argv_value(argv, "eval.run")
    if name not in names():
        return argv
    words = [w for w in argv if w.lstrip("+~").partition("=")[0] != "eval.run"]
    words.append(f"eval.run={C.hydra_quoted(str(SHIPPED / name))}")
    if not names_run_dir(argv):
        out = C.argv_value(argv, "paths.output_dir") or "outputs"
        folder = Path(out) / "pretrained" / name / "eval" / stamp()
        words.append(f"hydra.run.dir={C.hydra_quoted(str(folder))}")
    return words


def evaluation_folder(argv: list[str]) -> str | None:
    """``hydra.run.dir=RUN/eval/<timestamp>`` for a command line that evaluates a run (or one
    of its checkpoints) and names no folder of its own, else None: an evaluation's record lives
    beside its run, each in a folder of its own."""
    if names_run_dir(argv):
        return None
    run, checkpoint = C.argv_value(argv, "eval.run"), C.argv_value(argv, "eval.checkpoint")
    folder = Path(run) if run else checkpoint_run(checkpoint) if checkpoint else None
    if folder is None or not folder.is_dir():
        return None  # main says what is wrong with it
    return f"hydra.run.dir={C.hydra_quoted(str(folder / 'eval' / stamp()))}"


def stamp() -> str:
    """An evaluation folder's name: when it started, to the microsecond."""
    return datetime.now().strftime("%Y-%m-%d_%H-%M-%S_%f")


def sweep_job_folder(run, checkpoint, num) -> str:
    """Resolver ``eval_folder``: a sweep's job folder (``hydra.sweep.subdir``), ``RUN/eval/<time>``
    (absolute: not below the sweep's folder) for the run that ``eval.run`` or ``eval.checkpoint``
    names; the job's number where it names none (the job then says what is wrong)."""
    folder = Path(str(run)) if run else checkpoint_run(checkpoint) if checkpoint else None
    if folder is None or not folder.is_dir():
        return str(num)
    return str((folder / "eval" / stamp()).absolute())


if not OmegaConf.has_resolver("eval_folder"):  # cached: one folder a job, however often read
    OmegaConf.register_new_resolver("eval_folder", sweep_job_folder, use_cache=True)
SWEEP_SUBDIR = "hydra.sweep.subdir='${eval_folder:${eval.run},${eval.checkpoint},${hydra.job.num}}'"


def sweep_folders(argv: list[str]) -> str | None:
    """For a sweep (``-m``) that names no job folder of its own: the override that puts each
    job's evaluation beside its run (:func:`sweep_job_folder`), not in the sweep's folder."""
    if not {"-m", "--multirun"} & set(argv):
        return None
    if any(w.lstrip("+~").partition("=")[0] == "hydra.sweep.subdir" for w in argv):
        return None
    return SWEEP_SUBDIR
