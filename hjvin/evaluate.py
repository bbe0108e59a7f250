"""``python -m hjvin.evaluate eval.checkpoint=PATH``: evaluate a saved planner checkpoint on the
configured splits (``eval.splits``) or on a VIN-format ``.npz`` (``eval.npz=FILE``), and write
the same ``metrics.json`` result rows as training (plus the expert's sanity row).
``eval.run=RUN_DIR`` evaluates every planner of a training run together instead (its
``<planner>/checkpoints/best.ckpt``), recorded under the run's seed unless ``seed=`` is given:
one record per run, like the run's own, for the other worlds of ``+experiment=shift``.

Train small, plan big: the maps are those the data config asks for, at any grid size
(``data.grid_size=28``, with ``max_obstacles`` following it), and the planner plans with the
command line's ``model.k=36`` if given, else with its checkpoint's K. Every row records both."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf, open_dict

from hjvin import config as C
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import load_module
from hjvin.imitation.scoring import eval_options, evaluate_into
from hjvin.metrics.protocol import headline, planning_k
from hjvin.metrics.schema import EXPERT
from hjvin.reporting.run_record import RunRecord, best_checkpoint, overrides, run_dir

log = logging.getLogger(__name__)


def datasets(cfg: DictConfig) -> dict:
    """The evaluation data: the configured splits, or the chosen half of a VIN-format file."""
    if cfg.eval.npz is not None:
        from hjvin.data.vin_format import import_vin

        part = C.check_choice(cfg, "eval.npz_part", ("test", "train"))
        return {"test": import_vin(cfg.eval.npz, C.data_params(cfg).world(), part)}
    dm = GridDataModule(cfg, splits=C.eval_splits(cfg))
    dm.setup()
    return dm.data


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
               checkpoints: list[str] | None = None) -> DictConfig:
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
        model |= own
        planners[name] = {"display": module.display, "role": "checkpoint", "net": net,
                          "checkpoint": path, "trained_k": trained_k}
    cfg.model = model  # only what the networks that ran have, as they ran
    cfg.planner = planners
    return cfg


def run_checkpoints(run: str) -> tuple[list[str], int | None]:
    """The planner checkpoints of a training run folder, in the run's planner order, and its
    seed (None if its metrics.json does not say); a folder without any is a ConfigError.

    A stage-2-only run (``stage2.vin_checkpoint=...``) evaluated its source VIN beside its own
    planners: that source is one of its planners here too, read from where the run read it."""
    folder = Path(run)
    if not folder.is_dir():
        raise C.ConfigError(f"eval.run={run!r}: no such run folder")
    try:
        record = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        record = {}
    record = record if isinstance(record, dict) else {}
    found = {d.name: best for d in sorted(folder.iterdir()) if d.is_dir()
             and (best := best_checkpoint(folder, d.name)) is not None}  # as done.json says
    source = ((record.get("config") or {}).get("stage2") or {}).get("vin_checkpoint")
    external = [n for n in (record.get("planners") or {}) if n not in found and n != EXPERT]
    if found and source and len(external) == 1:
        if not Path(source).is_file():
            raise C.ConfigError(f"eval.run={run!r}: its stage2.vin_checkpoint={source!r} "
                                f"is gone; evaluate its planners one by one with eval.checkpoint")
        found = {external[0]: Path(source), **found}
    order = [n for n in (record.get("planners") or {}) if n in found] + sorted(found)
    paths = [str(found[n]) for n in dict.fromkeys(order)]
    if not paths:
        raise C.ConfigError(f"eval.run={run!r}: no finished planner in that folder "
                            "(<planner>/done.json naming its best checkpoint)")
    seed = record.get("seed")
    return paths, seed if isinstance(seed, int) and not isinstance(seed, bool) else None


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@C.one_line_errors
def main(cfg: DictConfig) -> None:
    run = OmegaConf.select(cfg, "eval.run")
    if (cfg.eval.checkpoint is None) == (run is None):
        raise C.ConfigError("set one of eval.checkpoint=PATH/best.ckpt (one planner) or "
                            "eval.run=RUN_DIR (every planner of a training run)")
    checkpoints, seed = ([str(cfg.eval.checkpoint)], None) if run is None else run_checkpoints(str(run))
    if seed is not None and "seed" not in typed_overrides():
        with open_dict(cfg):
            cfg.seed = seed  # the run's seed: the evaluations of a sweep's runs group as repeats
    modules = [load_module(path) for path in checkpoints]
    k = asked_k(cfg, modules)
    record = RunRecord(ran_config(cfg, modules, k, checkpoints), run_dir() / "metrics.json")
    try:
        nets = {m.hparams.name: m.net for m in modules}
        record.planners = {m.hparams.name: m.display for m in modules}
        options = eval_options(cfg, list(nets))
        data = datasets(cfg)
        if cfg.eval.npz is not None:  # the file's maps, whatever data.grid_size says
            record.payload["config"]["data"]["grid_size"] = int(data["test"].obstacles.shape[-1])
        evaluate_into(record, options, nets, data, k)
        print(headline(record.display_rows()))
        record.finish()
        print(f"wrote {record.path}")
    except BaseException as err:
        record.finish(err)
        raise


if __name__ == "__main__":
    C.check_argv(sys.argv[1:])
    main()
