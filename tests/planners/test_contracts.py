"""The planner contracts (hjvin/planners/contracts.py): every registered net is a PlannerNet
with what the trainer and the evaluation call, HJ-VIN alone declares a safety value, and a class
that lacks a planner method is refused at registration, naming it."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from hjvin.core.errors import ConfigError
from hjvin.planners.contracts import (
    NO_FILTER,
    Diagnosed,
    PlannerNet,
    SafetyValued,
    Scheduled,
    at_k,
    own_filter,
    planning_k,
)
from hjvin.planners.gppn import GPPN
from hjvin.planners.networks import HJVIN, VIN
from hjvin.planners.registry import register_net, registered_nets


def instances() -> dict[str, nn.Module]:
    return {"VIN": VIN(k=3, l_h=4), "HJVIN": HJVIN(k=3, l_h=4), "GPPN": GPPN(k=3, l_h=4)}


def test_every_registered_net_is_a_planner_and_plans():
    nets = instances()
    assert {type(n) for n in nets.values()} <= set(registered_nets().values())
    images = torch.zeros(2, 2, 6, 6)
    images[:, 1, 2, 2] = 1.0
    for name, net in nets.items():
        assert isinstance(net, PlannerNet), name
        assert planning_k(net) == 3
        plan = net.plan(images)
        assert net.logits_everywhere(plan).shape == (2, 8, 6, 6), name
        assert net.policy_logits(images).shape == (2, 8, 6, 6), name
        at = net.logits_at(plan, torch.tensor([0, 1]), torch.tensor([0, 5]), torch.tensor([1, 4]))
        assert at.shape == (2, 8), name


def test_capabilities_are_declared_not_probed():
    nets = instances()
    assert [n for n, net in nets.items() if isinstance(net, SafetyValued)] == ["HJVIN"]
    assert isinstance(nets["HJVIN"], Scheduled) and isinstance(nets["HJVIN"], Diagnosed)
    assert not isinstance(nets["VIN"], Scheduled) and not isinstance(nets["GPPN"], Diagnosed)
    assert {n: own_filter(net) for n, net in nets.items()} == dict.fromkeys(nets, NO_FILTER)
    assert own_filter(HJVIN(k=3, l_h=4, shield="margin")) == "margin"
    assert planning_k(object()) is None  # a policy table that does not plan


def test_a_class_without_a_planner_method_is_refused_at_registration():
    class NotAPlanner(nn.Module):
        def plan(self, images):
            return {}

    with pytest.raises(TypeError, match="NotAPlanner is not a planner: it has no logits_at, "
                                        "logits_everywhere, policy_logits, forward"):
        register_net(NotAPlanner)


def test_distinct_moves_counts_the_moves_a_planner_has_learned():
    """The prior's VIN (shift kernels, the identity head) has 8 moves of its own; a head that
    reads one channel for two moves has 7, and kernels that read one neighbour for two have 7."""
    net = VIN(k=3, l_h=4)  # the prior: w_init=shift, fc_init=identity
    assert net.distinct_moves() == (8, 8)
    assert {k: float(v) for k, v in net.diagnostics().items()} == {"moves/channels": 8.0,
                                                                  "moves/neighbours": 8.0}
    with torch.no_grad():
        net.fc.weight[1] = net.fc.weight[0]
    assert net.distinct_moves() == (7, 7)
    net = VIN(k=3, l_h=4)
    with torch.no_grad():
        net.vi.w[1] = net.vi.w[0]  # move 1's channel weighs move 0's neighbour
    assert net.distinct_moves() == (8, 7)
    assert "moves/channels" in HJVIN(k=3, l_h=4).diagnostics()


def test_a_planner_at_another_k_shares_its_weights_and_leaves_it_as_it_was():
    """at_k: the same weights planning K steps; the net itself keeps its K, and K steps of the
    copy equal a net built at that K with those weights (an independent computation)."""
    images = torch.zeros(1, 2, 7, 7)
    images[0, 1, 3, 3] = 1.0
    images[0, 0, 1, 2:5] = 1.0
    for name, net in instances().items():
        torch.manual_seed(0)
        for p in net.parameters():
            nn.init.normal_(p, std=0.3)
        five = at_k(net, 5, name)
        assert net.k == 3 and five.k == 5 and at_k(net, None) is net
        assert all(a is b for a, b in zip(five.parameters(), net.parameters(), strict=True))
        built = type(net)(k=5, l_h=4)
        built.load_state_dict(net.state_dict())
        assert torch.equal(five.policy_logits(images), built.policy_logits(images)), name
        if name != "HJVIN":  # (its safety value can settle within 3 steps on a 7x7 map)
            assert not torch.equal(net.policy_logits(images), five.policy_logits(images)), name
    with pytest.raises(ConfigError, match="k=5: planner 'table' has no K"):
        at_k(nn.Linear(2, 2), 5, "table")
