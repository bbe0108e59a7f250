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
from hjvin.train import eval_splits, evaluate_all


def datasets(cfg: DictConfig) -> dict:
    """The evaluation data: the configured splits, or the chosen half of a VIN-format file."""
    if cfg.eval.npz is not None:
        from hjvin.vin_format import import_vin

        part = C.check_choice(cfg, "eval.npz_part", ("test", "train"))
        return {"test": import_vin(cfg.eval.npz, part, cfg.data.corner_cutting)}
    dm = GridDataModule(cfg, splits=eval_splits(cfg))
    dm.setup()
    return dm.data


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@C.one_line_errors
def main(cfg: DictConfig) -> None:
    if cfg.eval.checkpoint is None:
        raise C.ConfigError("eval.checkpoint is not set: eval.checkpoint=PATH/best.ckpt")
    module = load_module(cfg.eval.checkpoint)
    record = RunRecord(cfg, run_dir() / "metrics.json")
    try:
        evaluate_all(cfg, datasets(cfg), record, {module.hparams.kind: module.net})
        for row in record.payload["results"]:
            print(", ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in row.items()))
        record.finish()
    except BaseException as err:
        record.finish(err)
        raise


if __name__ == "__main__":
    main()
