"""The world's rules travel with the data: with and without corner cutting, the per-epoch
validation, the final evaluation and the figures judge a policy that squeezes diagonally
between blocked cells exactly as an independent step-by-step reference does under that rule."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_rollout import ref_rollout  # the plain-Python stepper

import hjvin.config  # noqa: F401  (resolvers)
from hjvin import figures
from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import PlannerModule
from hjvin.metrics.protocol import evaluate_planners, expert_table
from hjvin.metrics.rollout import VIOLATION, horizon_of
from hjvin.worlds.gridworld import DELTAS, World

CONF = Path(__file__).resolve().parents[2] / "conf"


def corner_policy(data) -> np.ndarray:
    """The expert's table, except that every cell with a diagonal squeeze (a diagonal move to a
    free cell past a blocked side cell) takes it: legal with corner cutting, a violation without."""
    table = expert_table(data)
    obs = data.obstacles
    n, h, w = obs.shape
    for m in range(n):
        for r in range(1, h - 1):
            for c in range(1, w - 1):
                for a, (dr, dc) in enumerate(DELTAS):
                    if dr and dc and not obs[m, r, c] and not obs[m, r + dr, c + dc] and (
                            obs[m, r + dr, c] or obs[m, r, c + dc]):
                        table[m, r, c] = a
                        break
    return table


class TableNet(torch.nn.Module):
    """A planner stub whose greedy policy is a fixed table, looked up by map image."""

    def __init__(self, splits: dict):
        super().__init__()
        self.p = torch.nn.Parameter(torch.zeros(()))  # something for the optimizer
        self.tables = {}
        for data in splits.values():
            from hjvin.worlds.gridworld import network_input

            images = network_input(data.obstacles, data.goals)
            for image, table in zip(images, corner_policy(data), strict=True):
                self.tables[image.tobytes()] = table

    def policy_logits(self, images: torch.Tensor) -> torch.Tensor:
        tables = np.stack([self.tables[im.numpy().tobytes()] for im in images])
        onehot = torch.nn.functional.one_hot(torch.from_numpy(tables), 8).permute(0, 3, 1, 2)
        return onehot.float() + 0 * self.p

    def forward(self, images, map_index, rows, cols):
        return self.policy_logits(images)[map_index, :, rows, cols]


def reference_violations(data, table: np.ndarray, corner_cutting: bool) -> float:
    horizon = horizon_of(data, 2.0)
    outcomes = [ref_rollout(data.obstacles[m], tuple(data.goals[m].tolist()), table[m].tolist(),
                            tuple(data.traj_start[t].tolist()), int(horizon[t]), corner_cutting)[0]
                for t, m in enumerate(data.traj_map)]
    return float(np.mean(np.array(outcomes) == VIOLATION))


@pytest.mark.parametrize("corner_cutting", [True, False])
def test_validation_evaluation_and_figures_use_the_datas_rules(tmp_path, corner_cutting):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[
            "+experiment=smoke", f"data.corner_cutting={str(corner_cutting).lower()}",
            "data.n_train=8", "data.n_val=24", "data.n_test=24", "model.l_h=4",
            "eval.monitor_splits=[test]", "eval.image_maps=0", f"data.dir={tmp_path}"])
    dm = GridDataModule(cfg, ("train", "val", "test"))
    dm.setup()
    assert all(d.world == World(corner_cutting) for d in dm.data.values())
    net = TableNet(dm.data)
    c = OmegaConf.to_container(cfg, resolve=True)
    module = PlannerModule("vin", c["planner"]["vin"]["net"], c["optim"], c["eval"], "VIN")
    module.net = net
    trainer = L.Trainer(max_epochs=1, limit_train_batches=1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0)
    trainer.fit(module, datamodule=dm)
    logged = trainer.callback_metrics
    tables = {s: corner_policy(d) for s, d in dm.data.items()}
    want = {s: reference_violations(dm.data[s], tables[s], corner_cutting) for s in ("val", "test")}
    other = reference_violations(dm.data["val"], tables["val"], not corner_cutting)
    assert want["val"] != other  # the policy cuts corners: the rule decides the numbers
    # 1. the per-epoch validation and the monitored test split
    assert float(logged["val/violation_rate"]) == pytest.approx(want["val"], abs=1e-6)
    assert float(logged["monitor/test/violation_rate"]) == pytest.approx(want["test"], abs=1e-6)
    # 2. the final evaluation rows
    rows = evaluate_planners({"vin": net}, {"test": dm.data["test"]}, 2.0)
    row = next(r for r in rows if r["model"] == "vin")
    assert row["violation_rate"] == pytest.approx(want["test"])
    assert next(r for r in rows if r["model"] == "expert")["violation_rate"] == 0.0
    # 3. the figures' rollouts
    run = figures.RunPlanners({"vin": net}, {"vin": "VIN"}, {"vin": "scratch"})
    sub, _, runs = figures.rollouts(run, dm.data["test"], 2.0)
    assert float(np.mean(runs["vin"].outcome == VIOLATION)) == pytest.approx(want["test"])
    assert not (runs["expert"].outcome == VIOLATION).any()
