"""K per map by the planner's own convergence (``ValueIteration.until_stable``, the zero-shot
benchmark's ``--converge``): against the same planner at a fixed K far past convergence, and
against the maps' path lengths (the longer a map's paths, the later it stops)."""

import numpy as np
import pytest
import torch

from hjvin.planners import vi_loop
from hjvin.planners.contracts import at_k
from hjvin.planners.networks import HJVIN, VIN
from hjvin.worlds.gridworld import network_input

pytestmark = pytest.mark.skipif(vi_loop.numba is None, reason="numba is not installed")


def corridor_maps() -> tuple[np.ndarray, np.ndarray]:
    """Two 12x12 maps: an open one and a serpentine whose path is far longer."""
    n = 12
    open_map = np.zeros((n, n), bool)
    snake = np.zeros((n, n), bool)
    for r in range(1, n - 1, 2):  # walls across every other row, a gap at alternate ends
        snake[r, :] = True
        snake[r, n - 1 if (r // 2) % 2 == 0 else 0] = False
    obstacles = np.stack([open_map, snake])
    goals = np.array([[0, 0], [0, 0]], np.int16)
    return obstacles, goals


@pytest.mark.parametrize("cls", [VIN, HJVIN])
def test_the_converged_policy_is_the_policy_at_a_large_k(cls):
    torch.manual_seed(0)
    net = cls(k=400, l_q=8).eval()  # the prior's start: exact value iteration on the map
    obstacles, goals = corridor_maps()
    x = torch.from_numpy(network_input(obstacles, goals))
    with torch.no_grad():
        fixed = net.policy_logits(x).argmax(1)
        planned = at_k(net, 400, "planner")
        planned.converge = 10
        converged = planned.policy_logits(x).argmax(1)
    ks = planned.planned_k
    assert torch.equal(converged, fixed)
    assert (ks % 10 == 0).all() and (ks < 400).all()  # each map stopped before the cap
    assert ks[1] > ks[0]  # the serpentine's longer paths take longer to settle
    assert net.converge == 0  # at_k's copy was told, the net itself was not


def test_a_map_that_never_settles_stops_at_the_cap():
    torch.manual_seed(0)
    net = VIN(k=12, l_q=8).eval()
    obstacles, goals = corridor_maps()
    planned = at_k(net, 12, "planner")
    planned.converge = 4  # checks at 4 and 8, then the cap: the serpentine is still changing
    with torch.no_grad():
        capped = planned.policy_logits(torch.from_numpy(network_input(obstacles, goals)))
        plain = net.policy_logits(torch.from_numpy(network_input(obstacles, goals)))
    assert int(planned.planned_k[1]) == 12
    torch.testing.assert_close(capped[1], plain[1])  # at the cap: the fixed-K plan


def test_an_odd_check_interval_is_refused():
    net = at_k(VIN(k=12, l_q=8).eval(), 12, "planner")
    net.converge = 5
    obstacles, goals = corridor_maps()
    with pytest.raises(ValueError, match="converge=5: must be an even"), torch.no_grad():
        net.plan(torch.from_numpy(network_input(obstacles, goals)))
