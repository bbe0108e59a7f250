"""Validation plans each map once: the greedy policy its rollouts use is kept from the validation
steps' own plans. Checked against the policy planned afresh (``greedy_policy``, as evaluation
plans it), and the steps' logits against the planner's forward, for every kind of planner."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers the config tree uses)
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import PlannerModule
from hjvin.metrics.rollout import greedy_policy

CONF = Path(__file__).resolve().parents[2] / "conf"
TINY = ["+experiment=smoke", "data.n_val=12", "data.n_test=4", "data.n_detour=2", "model.k=4",
        "model.l_h=4", "eval.image_maps=0", "planner=[vin,hjvin,gppn]"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("val_policy")
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, f"data.dir={tmp / 'data'}"])
    dm = GridDataModule(cfg)
    dm.setup()
    return cfg, dm


def module_of(cfg, name: str) -> PlannerModule:
    c = OmegaConf.to_container(cfg, resolve=True)
    torch.manual_seed(1)
    return PlannerModule(name, c["planner"][name]["net"], c["optim"], c["eval"], name)


def validate(module: PlannerModule, dm: GridDataModule, batches=None) -> list[torch.Tensor]:
    """What the validation loop does: each batch through ``validation``'s logits, no grad."""
    module.eval()
    module.on_validation_epoch_start()
    logits = []
    with torch.no_grad():
        for i, batch in enumerate(dm.val_dataloader()):
            if batches is not None and i >= batches:
                break
            logits.append((batch, module.logits(batch, "val")))
    return logits


@pytest.mark.parametrize("name", ["vin", "hjvin", "gppn"])
def test_kept_policy_is_the_planned_one(setup, name):
    cfg, dm = setup
    module = module_of(cfg, name)
    steps = validate(module, dm)
    fresh = greedy_policy(module.net, dm.data["val"])
    kept = module.greedy(dm.data, "val")
    assert kept.shape == fresh.shape == dm.data["val"].obstacles.shape
    np.testing.assert_array_equal(kept, fresh)
    with torch.no_grad():  # the loss and accuracy are the forward's
        for batch, logits in steps:
            forward = module.net(batch.images, batch.map_index, batch.rows, batch.cols)
            torch.testing.assert_close(logits, forward)


def test_a_partial_validation_plans_afresh(setup):
    """Under limit_val_batches (or one DDP rank's share) not every map was planned: the rollouts
    plan the split themselves instead of using a policy with holes."""
    cfg, dm = setup
    module = module_of(cfg, "vin")
    validate(module, dm, batches=1)
    assert 0 < len(module.val_policy) < dm.data["val"].n_maps
    np.testing.assert_array_equal(module.greedy(dm.data, "val"),
                                  greedy_policy(module.net, dm.data["val"]))


def test_a_new_validation_forgets_the_last(setup):
    cfg, dm = setup
    module = module_of(cfg, "vin")
    validate(module, dm)
    module.on_validation_epoch_start()
    assert module.val_policy == {}
