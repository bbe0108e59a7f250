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

import copy
import logging
import signal
import sys
from datetime import datetime
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.core.errors import FolderRefused
from hjvin.core.logfile import to_log_file
from hjvin.data.cache import load_splits
from hjvin.imitation.lit import load_module
from hjvin.imitation.scoring import eval_options, evaluate_into, other_sizes
from hjvin.metrics.protocol import headline
from hjvin.planners.contracts import planning_k
from hjvin.reporting.collect import has_prefix
from hjvin.reporting.provenance import NOT_DATA
from hjvin.reporting.run_folder import (
    EVALUATION,
    TrainedRun,
    checkpoint_run,
    claim,
    hold,
    keep_hydra_files,
    run_checkpoints,
    trained_run,
)
from hjvin.reporting.run_record import (
    RunRecord,
    mark_refused,
    overrides,
    run_dir,
)

log = logging.getLogger(__name__)


def datasets(cfg: DictConfig, trained: TrainedRun) -> dict:
    """The evaluation data: the configured splits, or the chosen half of a VIN-format file. The
    test and detour maps are drawn apart from the run's own train and val maps, read from the
    cache where it has them (:func:`hjvin.data.cache.load_splits`)."""
    if cfg.eval.npz is not None:
        from hjvin.data.vin_format import import_vin

        part = C.check_choice(cfg, "eval.npz_part", ("test", "train"))
        return {"test": import_vin(cfg.eval.npz, C.data_params(cfg).world(), part)}
    try:
        trained_on = C.data_params(OmegaConf.create(trained.config))
    except C.ConfigError:  # a run of a data config this version cannot read: its own maps then
        trained_on = None
    return load_splits(C.data_params(cfg), C.eval_splits(cfg), cfg.data.dir, trained_on)


def typed_overrides() -> dict[str, str]:
    """{key: value} of the command line's overrides (``+``/``~`` prefixes dropped)."""
    return {o.split("=", 1)[0].lstrip("+~"): o.split("=", 1)[1] for o in overrides() if "=" in o}


def asked_k(cfg: DictConfig, modules) -> int | None:
    """The K to plan with: ``model.k`` (or ``planner.<name>.net.k``) when the command line
    gives it, else None, each checkpoint's own. K is how long the planner plans, not part of its
    weights, so a model trained at one grid size can plan on larger maps with a larger K."""
    modules = modules if isinstance(modules, list | tuple) else [modules]
    names = {f"planner.{m.hparams.name}.net.k" for m in modules}
    keys = [k for k in typed_overrides() if k == "model.k" or k in names]
    if not keys or any(planning_k(m.net) is None for m in modules):
        return None  # a planner without a K: said by ran_config, like any other model.* key
    return C.check_int(cfg, keys[-1], 1, 1000)


def ran_config(cfg: DictConfig, modules, k: int | None = None,
               checkpoints: list[str] | None = None, run_model: dict | None = None) -> DictConfig:
    """The config to record: the evaluation data's, with the planners and the ``model.*`` keys
    of the checkpoints that ran, not the command line's, and ``k`` (when given) as the K they
    planned with. A ``model.*`` or planner override that a checkpoint contradicts is said in
    one line (it cannot apply: the network is fixed)."""
    modules = modules if isinstance(modules, list | tuple) else [modules]
    checkpoints = checkpoints or [str(cfg.eval.checkpoint)] * len(modules)
    typed = typed_overrides()
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    model, planners = {}, {}
    for module, path in zip(modules, checkpoints, strict=True):
        name, net = module.hparams.name, dict(module.hparams.net)
        trained_k = net.get("k")
        if k is not None:
            net["k"] = k
        own = {arg: v for arg, v in net.items() if not arg.startswith("_") and arg in cfg.model}
        for key in (t for t in typed if t.startswith(("model.", f"planner.{name}.net."))):
            arg = key.rsplit(".", 1)[1]
            if arg not in own:
                if len(modules) == 1 or key.startswith("planner."):
                    log.warning("%s=%s ignored: %s has no %s; not recorded", key, typed[key],
                                module.display, arg)
            elif OmegaConf.select(cfg, key) != own[arg]:
                log.warning("%s=%s ignored: the checkpoint's network has %s=%r; recorded as that",
                            key, typed[key], arg, own[arg])
        # the first planner with a key records it, as the run's own model node has it (a
        # robust HJ-VIN after HJ-VIN says its backup in planner.rhjvin.net, not model.backup)
        model |= {arg: v for arg, v in own.items() if arg not in model}
        planners[name] = {"display": module.display, "role": "checkpoint", "net": net,
                          "checkpoint": path, "trained_k": trained_k}
    # what the networks that ran have, as they ran; with a training run's ``run_model``
    # (:func:`training_only`) its keys that no network takes too, so that an evaluation's
    # record groups with its run's in the tables
    kept = {key: v for key, v in (run_model or {}).items() if key not in model}
    cfg.model = kept | model
    cfg.planner = planners
    return cfg


def training_only(config: dict) -> dict:
    """The ``model.*`` keys of a training run's ``config`` that no planner's network takes
    (model.calibration, model.transfer_vi: how stage 2 began, not what any network is)."""
    nets = [set((p or {}).get("net") or {}) for p in (config.get("planner") or {}).values()]
    return {k: v for k, v in (config.get("model") or {}).items()
            if not any(k in net for net in nets)}


def evaluated_run(cfg: DictConfig) -> tuple[TrainedRun, list[str]]:
    """The training run this evaluation belongs to, and the checkpoints it evaluates: every
    planner of ``eval.run``, or the one ``eval.checkpoint``. A run that did not finish ok is
    refused unless ``eval.allow_unfinished=true``."""
    run, checkpoint = OmegaConf.select(cfg, "eval.run"), cfg.eval.checkpoint
    if (checkpoint is None) == (run is None):
        raise C.ConfigError("set one of eval.checkpoint=PATH/best.ckpt (one planner) or "
                            "eval.run=RUN_DIR (every planner of a training run)")
    if run is not None:
        key, folder = "eval.run", Path(str(run))
    else:
        key, folder = "eval.checkpoint", checkpoint_run(checkpoint)
        if not Path(str(checkpoint)).is_file():
            raise C.ConfigError(f"eval.checkpoint={str(checkpoint)!r}: no such checkpoint file")
        if folder is None:
            raise C.ConfigError(f"eval.checkpoint={str(checkpoint)!r}: not in a training run "
                                "folder (RUN/<planner>/checkpoints/), whose config it runs under")
    trained = trained_run(folder, key)
    allowed = C.check_bool(cfg, "eval.allow_unfinished")
    if not trained.finished and not allowed:
        said = ("has no record (still training, or killed)" if trained.status == "unfinished"
                else f"did not finish ok (status {trained.status})")
        raise C.ConfigError(f"{key}={str(run or checkpoint)!r}: the run {said}; evaluate what "
                            "it has with eval.allow_unfinished=true")
    known = trained.record or {"config": trained.config,  # no record: its config's planners
                               "planners": dict.fromkeys(trained.config.get("planner") or {})}
    checkpoints = [str(checkpoint)] if run is None else run_checkpoints(folder, known)
    return trained, checkpoints


# Keys an evaluation takes from its command line rather than from its run: which run and file
# it evaluates, and where and how it runs. Beside these: the eval.* and data.* keys (and name)
# the command line asks for, and model.* / planner.*, which the checkpoints decide (ran_config).
OWN_KEYS = ("eval.run", "eval.checkpoint", "eval.npz", "eval.npz_part", "eval.allow_unfinished",
            "hydra", "paths", "launcher", "export", "model", "planner", "trainer.num_threads",
            "trainer.vi_threads")
ASKABLE = ("eval", "data", "name")  # what the command line may change about what is evaluated


def leaves(config: dict, prefix: str = "") -> dict:
    """Nested dict -> {dot.key: value} of its leaves (a list or an empty dict is a leaf)."""
    out = {}
    for key, value in config.items():
        if isinstance(value, dict) and value:
            out |= leaves(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def default_config() -> dict:
    """The config composed with no override, resolved: what tells the keys a command line
    changes (directly, or through a group such as ``+shift=maze``) from the defaults."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():  # inside the Hydra job
        return OmegaConf.to_container(compose("config"), resolve=True)
    with initialize_config_dir(str(C.CONF), version_base="1.3"):
        return OmegaConf.to_container(compose("config"), resolve=True)


def asked_keys(line: dict) -> set[str]:
    """The leaf keys of the command line's config ``line`` that the command line sets: typed
    (``data.n_test=3``, or a node above the leaf) or changed from the defaults by a group
    (``+shift=maze``, ``+experiment=...``)."""
    typed = set(typed_overrides())
    defaults = leaves(default_config())
    return {k for k, v in leaves(line).items()
            if k in defaults and defaults[k] != v or k not in defaults
            or any(k == t or k.startswith(t + ".") for t in typed)}


def evaluation_config(cfg: DictConfig, trained: TrainedRun) -> DictConfig:
    """The config an evaluation runs under: its run's own (data, training, ``eval.*``, seed,
    name), with the command line's OWN_KEYS and the ASKABLE keys it asks for. A training key it
    types that differs from the run's is ignored, in one warning line each."""
    line = OmegaConf.to_container(cfg, resolve=True)
    asked = {k for k in asked_keys(line) if has_prefix(k, ASKABLE)}
    merged = OmegaConf.create(copy.deepcopy(line))
    for key, value in leaves(trained.config).items():
        if key in asked or has_prefix(key, OWN_KEYS):
            continue
        OmegaConf.update(merged, key, value, merge=False, force_add=True)
    if "data.dir" not in asked:
        OmegaConf.update(merged, "data.dir", run_data_dir(trained, merged.data.dir), merge=False)
    for key, value in typed_overrides().items():
        if has_prefix(key, (*ASKABLE, *OWN_KEYS)) or key not in leaves(line):
            continue
        ran = OmegaConf.select(merged, key)
        if ran != leaves(line)[key]:
            hint = "; data.seed=N evaluates on other maps" if key == "seed" else ""
            log.warning("%s=%s ignored: an evaluation runs under its run's training config "
                        "(%s=%s)%s", key, value, key, ran, hint)
    return merged


def run_data_dir(trained: TrainedRun, data_dir: str) -> str:
    """The data cache a run trained from: its ``data.dir``, which a relative path names from the
    folder training ran in, found as the nearest folder above the run that holds it (an
    evaluation from another working directory reads the run's maps instead of drawing them
    again into its own ``outputs/data``); ``data_dir`` as it is where none does."""
    path = Path(str(data_dir))
    if path.is_absolute():
        return str(data_dir)
    for above in Path(trained.folder).resolve().parents:
        if (above / path).is_dir():
            return str(above / path)
    return str(data_dir)


def data_changes(trained: TrainedRun, cfg: DictConfig) -> dict:
    """{data key: {"trained": the run's value, "evaluated": this evaluation's}} for each data
    key that draws other maps than the run's (not where they are kept or how they are batched)."""
    ran = leaves({"data": OmegaConf.to_container(cfg.data, resolve=True)})
    trained_on = leaves({"data": trained.config.get("data") or {}})
    keys = sorted(k for k in ran.keys() | trained_on.keys()
                  if not has_prefix(k, [f"data.{n}" for n in NOT_DATA])
                  and ran.get(k) != trained_on.get(k))
    return {k: {"trained": trained_on.get(k), "evaluated": ran.get(k)} for k in keys}


def provenance(trained: TrainedRun, cfg: DictConfig, checkpoints: list[str]) -> dict:
    """The record's "evaluated" field: the run evaluated, how it stood, its checkpoints, and
    the data keys this evaluation changed."""
    changed = data_changes(trained, cfg)
    if changed:
        log.warning("evaluating on other data than the run trained on: %s", ", ".join(
            f"{k}={v['evaluated']} (trained {v['trained']})" for k, v in changed.items()))
    return {"run": str(trained.folder), "run_status": trained.status,
            "unfinished": not trained.finished, "checkpoints": checkpoints,
            "data_changed": changed}


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's stop, ``kill``), raised where the evaluation is, so that it ends
    as Ctrl-C does: a record that says "interrupted", its lock given back, one line."""


def on_sigterm(signum, frame) -> None:
    raise Terminated("SIGTERM")


@hydra.main(config_path=str(C.CONF), config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """One evaluation. Alone: a bad value or folder ends it in one line (exit 2), Ctrl-C too
    (exit 130, the record says "interrupted") and SIGTERM (exit 143). A sweep's job logs its
    error and the sweep goes on, to exit non-zero at its end
    (:class:`hjvin.reporting.run_record.SweepStatus`)."""
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        release = hold(run_dir(), EVALUATION)  # its own folder: no record is ever overwritten
        try:
            evaluate_run(cfg)
        finally:
            release()
    except KeyboardInterrupt as err:
        written = run_dir() / "metrics.json"
        name = "SIGTERM" if isinstance(err, Terminated) else "SIGINT"
        if getattr(err, "after_results", False):  # the record was complete: say so, keep it
            said = f" after the evaluation finished: its results are complete in {written}"
        else:
            said = f" (recorded in {written})" if written.is_file() else ""
        print(f"error: interrupted by {name}{said}", file=sys.stderr)
        sys.exit(143 if name == "SIGTERM" else 130)
    except (C.ConfigError, OSError) as err:  # a bad value or file; a disk error (exit 1)
        if not multirun:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2 if isinstance(err, C.ConfigError | FileNotFoundError) else 1)
        if isinstance(err, FolderRefused):  # another's folder: nothing is written into it
            mark_refused(run_dir(), err)
        elif not (run_dir() / "metrics.json").exists():  # refused before it began: say why
            RunRecord(cfg, run_dir() / "metrics.json", kind=EVALUATION).finish(err)
        log.error("job failed: %s", err)
    finally:
        signal.signal(signal.SIGTERM, previous)


def note_npz_size(record: RunRecord, trained: TrainedRun, size: int, npz: str) -> None:
    """The record of an evaluation on a VIN-format file says the file's grid size, and, where it
    is not the size the run trained at, says so in ``evaluated.data_changed`` (and one warning)."""
    record.payload["config"]["data"]["grid_size"] = size
    ran = (trained.config.get("data") or {}).get("grid_size")
    if ran is not None and ran != size:
        log.warning("eval.npz=%s holds %dx%d maps; the run trained at %sx%s", npz, size, size,
                    ran, ran)
        record.payload["evaluated"]["data_changed"]["data.grid_size"] = {
            "trained": ran, "evaluated": size}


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
    except BaseException as err:
        record.finish(err)
        raise
    try:  # the record is written: a Ctrl-C from here on leaves it as it is, and says so
        print(f"wrote {record.path}")
        to_log_file(f"results ({record.path}):\n{summary}")
    except KeyboardInterrupt as err:
        err.after_results = True
        raise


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


def refuse_planner(words: list[str]) -> None:
    """``planner=...`` on an evaluation's command line: one line, for the planners it evaluates
    are the run's (its checkpoints), never the command line's."""
    for word in words:
        if word.lstrip("+~").partition("=")[0].partition("@")[0] == "planner":
            raise C.ConfigError(f"{word}: an evaluation evaluates its run's planners, from their "
                                "checkpoints; evaluate one of them with "
                                "eval.checkpoint=RUN/<planner>/checkpoints/best.ckpt")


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
