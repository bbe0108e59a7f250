"""``python -m hjvin.evaluate eval.checkpoint=PATH``: evaluate a saved VIN or HJ-VIN checkpoint on
the configured splits (``eval.splits``) or on a VIN-format ``.npz`` (``eval.npz=FILE``), and write
the same ``metrics.json`` result rows as training (plus the expert's sanity row)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from hjvin import config as C
from hjvin.datamodule import GridDataModule
from hjvin.lit import load_module
from hjvin.results import RunRecord, run_dir
from hjvin.rollout import evaluate_policy, expert_table, greedy_policy
from hjvin.train import EVAL_SPLITS


def datasets(cfg: DictConfig) -> dict:
    """The evaluation data: the configured splits, or the chosen half of a VIN-format file."""
    if cfg.eval.npz is not None:
        from hjvin.vin_format import import_vin

        part = C.check_choice(cfg, "eval.npz_part", ("test", "train"))
        return {"test": import_vin(cfg.eval.npz, part, cfg.data.corner_cutting)}
    splits = tuple(cfg.eval.splits)
    bad = [s for s in splits if s not in EVAL_SPLITS]
    if bad or not splits:
        raise C.ConfigError(f"eval.splits={list(splits)}: must be a non-empty list of test, detour")
    dm = GridDataModule(cfg, splits=splits)
    dm.setup()
    return dm.data


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@C.one_line_errors
def main(cfg: DictConfig) -> None:
    if cfg.eval.checkpoint is None:
        raise C.ConfigError("eval.checkpoint is not set: eval.checkpoint=PATH/best.ckpt")
    module = load_module(cfg.eval.checkpoint)
    record = RunRecord(cfg, run_dir() / "metrics.json")
    hf = C.check_float(cfg, "eval.horizon_factor", 0.0, 1e3, lo_open=True)
    corner = cfg.data.corner_cutting
    try:
        for split, data in datasets(cfg).items():
            record.add("expert", split, evaluate_policy(expert_table(data, corner), data, hf, corner))
            metrics = evaluate_policy(greedy_policy(module.net, data), data, hf, corner)
            record.add(module.hparams.kind, split, metrics)
            print(f"{module.hparams.kind} on {split}: "
                  + ", ".join(f"{k}={v:.4f}" for k, v in metrics.items()))
        record.finish()
    except BaseException as err:
        record.finish(err)
        raise


if __name__ == "__main__":
    main()
