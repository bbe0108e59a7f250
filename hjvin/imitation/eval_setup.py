"""What an evaluation of a trained run runs under (``python -m hjvin.evaluate``): the training
run and checkpoints it belongs to, its run's own config with the command line's evaluation keys
(:func:`evaluation_config`), the K asked for, the config it records for the checkpoints that ran
(:func:`ran_config`), the data it reads, and what in that data differs from the run's."""

from __future__ import annotations

import copy
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.data.cache import load_splits
from hjvin.planners.contracts import planning_k
from hjvin.reporting.collect import has_prefix
from hjvin.reporting.provenance import NOT_DATA
from hjvin.reporting.run_folder import TrainedRun, checkpoint_run, run_checkpoints, trained_run
from hjvin.reporting.run_record import RunRecord, overrides

log = logging.getLogger("hjvin.evaluate")  # said as the command's own lines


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
            "trainer.vi_threads", "trainer.vi_segment")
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
    started = started_in(Path(trained.folder))  # where training ran (hydra.run.dir elsewhere)
    for above in [*([started] if started else []), *Path(trained.folder).resolve().parents]:
        if (above / path).is_dir():
            return str(above / path)
    return str(data_dir)


def started_in(folder: Path) -> Path | None:
    """The working directory a run was started in, as Hydra recorded it
    (``.hydra/hydra.yaml``: ``hydra.runtime.cwd``; read as data), or None."""
    import yaml

    try:
        recorded = yaml.safe_load((folder / ".hydra" / "hydra.yaml").read_text())
        cwd = recorded["hydra"]["runtime"]["cwd"]
    except (OSError, yaml.YAMLError, KeyError, TypeError, RecursionError):
        return None
    return Path(cwd) if isinstance(cwd, str) and Path(cwd).is_absolute() else None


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


def refuse_planner(words: list[str]) -> None:
    """``planner=...`` on an evaluation's command line: one line, for the planners it evaluates
    are the run's (its checkpoints), never the command line's."""
    for word in words:
        if word.lstrip("+~").partition("=")[0].partition("@")[0] == "planner":
            raise C.ConfigError(f"{word}: an evaluation evaluates its run's planners, from their "
                                "checkpoints; evaluate one of them with "
                                "eval.checkpoint=RUN/<planner>/checkpoints/best.ckpt")
