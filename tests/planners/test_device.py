"""Device-clean networks: every planner's training step (forward, loss, backward) and its
whole-map policy run with all tensors on a device that is not the CPU. The meta device stands
in for a GPU on machines without one: a tensor that some code pins to the CPU, combined with one
on the device, is an error there as on CUDA."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from hjvin.imitation.batches import MapBatch
from hjvin.planners.gppn import GPPN
from hjvin.planners.networks import HJVIN, VIN

DEVICE = torch.device("meta")
NETS = {
    "vin": lambda: VIN(k=4, l_h=8),
    "hjvin": lambda: HJVIN(k=4, l_h=8),
    "hjvin-robust": lambda: HJVIN(k=4, l_h=8, backup="robust"),
    "hjvin-expected": lambda: HJVIN(k=4, l_h=8, backup="expected"),
    "hjvin-reach-avoid": lambda: HJVIN(k=4, l_h=8, backup="reach_avoid"),
    "hjvin-filter": lambda: HJVIN(k=4, l_h=8, shield="margin"),
    "gppn": lambda: GPPN(k=4, l_h=8),
}


def batch_on(device) -> MapBatch:
    s = 5
    index = torch.zeros(s, dtype=torch.long)
    return MapBatch(torch.zeros(2, 2, 8, 8), index, index + 1, index + 2, index,
                    torch.ones(s, 8, dtype=torch.bool), torch.arange(2)).to(device)


@pytest.mark.parametrize("name", list(NETS))
def test_a_training_step_and_a_policy_stay_on_the_device(name):
    net = NETS[name]().to(DEVICE)
    batch = batch_on(DEVICE)
    args = (batch.images, batch.map_index, batch.rows, batch.cols)
    if getattr(net, "shield", "none") != "none":
        args = (*args, batch.actions)  # the filter keeps the expert's move in training
    logits = net(*args)
    F.cross_entropy(logits, batch.actions).backward()
    assert logits.device == DEVICE
    assert all(p.grad is None or p.grad.device == DEVICE for p in net.parameters())
    assert net.policy_logits(batch.images).device == DEVICE


def test_the_compiled_loop_steps_aside_off_the_cpu():
    """The numba loop is CPU-only: on another device VIN runs the plain loop (same function)."""
    from hjvin.planners.vi_loop import available

    assert not available(torch.zeros(1, device=DEVICE))
