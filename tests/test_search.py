"""The hyperparameter search preset (conf/hparams_search/vin_optuna.yaml, Optuna through
hydra-optuna-sweeper): it composes with any experiment, searches the keys it names, and its
objective is a validation number, never a test or detour one."""

from __future__ import annotations

import json

from hydra import compose, initialize_config_dir

from hjvin.config import CONF, check_overrides
from hjvin.train import objective


def test_the_search_preset_composes_with_an_experiment():
    check_overrides(["-m", "+experiment=smoke", "+hparams_search=vin_optuna"])
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=smoke", "+hparams_search=vin_optuna"],
                      return_hydra_config=True)
    sweeper = cfg.hydra.sweeper
    assert "optuna" in sweeper._target_.lower() and sweeper.direction == "maximize"
    assert set(sweeper.params) == {"optim.lr", "model.k", "model.lam"}
    assert cfg.name == "vin_optuna"


def test_the_objective_is_the_last_planners_validation_accuracy(tmp_path):
    (tmp_path / "hjvin").mkdir()
    (tmp_path / "hjvin" / "done.json").write_text(json.dumps({"best": "x", "best_val_acc": 0.93}))
    assert objective(tmp_path, "hjvin") == 0.93
    assert objective(tmp_path, "gppn") != objective(tmp_path, "gppn")  # NaN: nothing to score
