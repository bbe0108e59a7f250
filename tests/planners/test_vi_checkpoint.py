"""Gradient checkpointing of the compiled VI loop (``trainer.vi_segment``,
hjvin/planners/vi_loop.py ``fused_loop``): the K iterations as segments that continue from the
last one's V. Checked against the unsegmented compiled loop (the same floats forward) and
against plain autograd through the unrolled loop (``ValueIteration.loop``, the reference that
tests/planners/test_networks.py checks against tabular value iteration), ties included."""

import pytest
import torch
from test_vi_loop import CASES, assert_same_plan, images, loop_inputs, net_of, run

from hjvin.planners import vi_loop

pytestmark = pytest.mark.skipif(vi_loop.numba is None, reason="numba is not installed")


@pytest.mark.parametrize("kind", ["vin", "safety", "reach_avoid"])
@pytest.mark.parametrize("segment", [1, 3, 4, 9])
def test_segments_give_the_unsegmented_loop(kind, segment):
    b, c, h, w, k = 2, 4, 5, 6, 10
    inputs = loop_inputs(3, b, c, h, w, [-2.0, -0.5])
    code = vi_loop.BACKUPS[kind]
    out = {}
    for seg in (0, segment):
        for x in inputs:
            x.grad = None
        q, v = vi_loop.fused_loop(*inputs, 0.9, code, (h, w), k, segment=seg)
        weights = torch.linspace(-1, 1, q.numel(), dtype=q.dtype).view_as(q)
        ((q * weights).sum() + 0.3 * v.sum()).backward()
        out[seg] = (q.detach(), v.detach(), [x.grad.clone() for x in inputs])
    (q0, v0, g0), (q1, v1, g1) = out[0], out[segment]
    assert torch.equal(q0, q1) and torch.equal(v0, v1)  # forward: the same floats
    for name, a, z in zip(("reward", "q", "w", "l", "g", "pad"), g0, g1, strict=True):
        torch.testing.assert_close(z, a, rtol=1e-10, atol=1e-12, msg=name)


@pytest.mark.parametrize("kind", ["safety", "reach_avoid"])
def test_a_segment_from_a_given_value_against_finite_differences(kind):
    """The gradient into V_{-1} (a segment's start), the pad included."""
    b, c, h, w, k = 2, 3, 4, 4, 4
    r, qw, kernel, l, g, pad = loop_inputs(5, b, c, h, w, [-1.5, -2.5])
    v0 = torch.randn(b, h * w, dtype=torch.float64, requires_grad=True)
    code = vi_loop.BACKUPS[kind]

    def f(r, qw, kernel, l, g, pad, v0):
        return vi_loop.FusedValueIteration.apply(r, qw, kernel, l, g, pad, v0, 0.9, code,
                                                 (h, w), k)

    assert torch.autograd.gradcheck(f, (r, qw, kernel, l, g, pad, v0), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("cls,kw", CASES)
@pytest.mark.parametrize("perturb", [0.0, 0.05])  # 0.0: the shift init, full of exact ties
def test_checkpointed_loop_equals_plain_autograd(cls, kw, perturb, monkeypatch):
    net = net_of(cls, kw, k=11, perturb=perturb)
    x = images(3, 7, 10)
    reference = run(net, x, fused=False)
    monkeypatch.setattr(vi_loop, "_SEGMENT", [3])
    assert_same_plan(run(net, x, fused=True), reference)


def test_a_bad_segment_is_refused():
    with pytest.raises(ValueError, match="trainer.vi_segment=-1"):
        vi_loop.set_segment(-1)
