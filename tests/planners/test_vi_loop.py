"""The compiled value-iteration loop (hjvin/planners/vi_loop.py) against the plain autograd loop, which
tests/planners/test_networks.py checks against tabular value iteration and the tabular HJ backups. Every
test runs with each of the two compiled forwards (row by row and cell by cell)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hjvin.planners import vi_loop
from hjvin.planners.networks import HJVIN, VIN

pytestmark = pytest.mark.skipif(vi_loop.numba is None, reason="numba is not installed")

CASES = [
    (VIN, {}),
    (VIN, {"w_init": "zeros"}),
    (HJVIN, {}),
    (HJVIN, {"failure_padding": False}),
    (HJVIN, {"backup": "reach_avoid"}),
]


@pytest.fixture(autouse=True, params=["rows", "cells"])
def forward_kind(request, monkeypatch):
    """The row-by-row forward on every width, or the cell-by-cell one on every width."""
    monkeypatch.setattr(vi_loop, "ROW_WIDTH", 0 if request.param == "rows" else 10**9)
    return request.param


def images(n: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    x = torch.zeros(n, 2, h, w, dtype=torch.float64)
    x[:, 0] = (torch.rand(n, h, w, generator=gen) < 0.3).double()
    x[:, 1, h // 2, w // 3] = 10.0
    x[:, 0, h // 2, w // 3] = 0.0
    return x


def net_of(cls, kw, k: int, perturb: float, seed: int = 0):
    torch.manual_seed(seed)
    net = cls(k, **kw).double()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(perturb * torch.randn_like(p))
        if isinstance(net, HJVIN):
            net.l_floor.fill_(-3.0)  # exercise the floor's clamp too
            net.r_zero.fill_(-2.0)
    return net


def run(net, x, fused: bool):
    """Q, V and every parameter's gradient of a loss that reads both Q and V."""
    net.vi.fused = fused
    net.zero_grad()
    out = net.plan(x)
    weights = torch.linspace(-1, 1, out["q"].numel(), dtype=x.dtype).view_as(out["q"])
    ((out["q"] * weights).sum() + 0.3 * out["value"].sum()).backward()
    grads = {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}
    return out["q"].detach(), out["value"].detach(), grads


@pytest.mark.parametrize("cls,kw", CASES)
@pytest.mark.parametrize("perturb", [0.0, 0.05])  # 0.0: the shift init, full of exact ties
def test_compiled_loop_equals_plain_loop(cls, kw, perturb):
    net = net_of(cls, kw, k=9, perturb=perturb)
    x = images(3, 7, 10)
    reference = run(net, x, fused=False)
    assert_same_plan(run(net, x, fused=True), reference)


def assert_same_plan(ours, reference):
    """Q and V to 1e-12, every parameter's gradient to 1e-9 (float64): ``run``'s outputs."""
    (q1, v1, g1), (q0, v0, g0) = ours, reference
    torch.testing.assert_close(q1, q0, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(v1, v0, rtol=1e-12, atol=1e-12)
    assert sorted(g1) == sorted(g0)
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=1e-9, atol=1e-11, msg=name)


@pytest.mark.parametrize("cls,kw", CASES)
def test_compiled_loop_float32_and_no_grad(cls, kw):
    net = net_of(cls, kw, k=12, perturb=0.05).float()
    x = images(4, 9, 9).float()
    q0, v0, g0 = run(net, x, fused=False)
    q1, v1, g1 = run(net, x, fused=True)
    torch.testing.assert_close(q1, q0, rtol=1e-4, atol=1e-4)
    for name in g0:
        torch.testing.assert_close(g1[name], g0[name], rtol=1e-3, atol=1e-4, msg=name)
    with torch.no_grad():  # evaluation runs the compiled forward without saving anything
        net.vi.fused = True
        torch.testing.assert_close(net.plan(x)["q"], q1)


def loop_inputs(seed: int, b: int, c: int, h: int, w: int, pad: list[float]) -> tuple:
    """Random float64 inputs of the fused loop, each requiring grad: (r, qw, kernel, l, g, pad)."""
    torch.manual_seed(seed)
    r = torch.randn(b, h * w, dtype=torch.float64, requires_grad=True)
    qw = (0.5 * torch.randn(c, 9, dtype=torch.float64)).requires_grad_()
    kernel = (0.3 * torch.randn(c, 9, dtype=torch.float64)).requires_grad_()
    l = torch.randn(b, h * w, dtype=torch.float64, requires_grad=True)
    g = torch.randn(b, h * w, dtype=torch.float64, requires_grad=True)
    return r, qw, kernel, l, g, torch.tensor(pad, dtype=torch.float64, requires_grad=True)


@pytest.mark.parametrize("kind", ["safety", "reach_avoid"])
def test_compiled_loop_gradients_against_finite_differences(kind):
    b, c, h, w, k = 2, 4, 4, 5, 5
    r, qw, kernel, l, g, pad = loop_inputs(1, b, c, h, w, [-2.0, -3.0])
    code = vi_loop.BACKUPS[kind]

    def f(r, qw, kernel, l, g, pad):
        return vi_loop.FusedValueIteration.apply(r, qw, kernel, l, g, pad, None, 0.9, code, (h, w), k)

    assert torch.autograd.gradcheck(f, (r, qw, kernel, l, g, pad), eps=1e-6, atol=1e-6)


def test_taps_equal_unfold():
    v = torch.randn(3, 1, 5, 7)
    pad = torch.tensor([-1.0, 0.5, -7.0]).view(3, 1, 1)
    assert torch.equal(vi_loop.taps(v), F.unfold(v, 3, padding=1))
    expected = F.unfold(v - pad.view(-1, 1, 1, 1), 3, padding=1) + pad
    assert torch.equal(vi_loop.taps(v, pad), expected)


def test_subnormals_are_flushed_only_inside_the_loop():
    tiny = torch.tensor([1e-39])  # subnormal in float32
    with vi_loop.flush_subnormals():
        pass
    assert (tiny * 1.0).item() != 0.0


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_reward_conv_equals_conv2d(dtype):
    torch.manual_seed(2)
    x = images(3, 6, 9).to(dtype)
    kernel = torch.randn(1, 2, 3, 3, dtype=dtype, requires_grad=True)
    bias = torch.randn(1, dtype=dtype, requires_grad=True)
    weights = torch.randn(3, 1, 6, 9, dtype=dtype)
    grads = []
    for fn in (vi_loop.reward_conv, lambda x, k, b: F.conv2d(x, k, b, padding=1)):
        out = fn(x, kernel, bias)
        grads.append((out.detach(), *torch.autograd.grad((out * weights).sum(), (kernel, bias))))
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {}
    for ours, reference in zip(*grads, strict=True):
        torch.testing.assert_close(ours, reference, **tol)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_row_and_cell_forwards_agree_bitwise(dtype):
    """The two forwards add the same taps in the same order: the same floats, ties (the shift
    kernel's exact ties, and a coarse grid of values) broken towards the same channel."""
    b, c, h, w, k = 3, 6, 7, 23, 9
    rng = np.random.default_rng(0)
    reward = np.round(rng.normal(size=(b, h * w)), 1).astype(dtype)
    qw = np.round(rng.normal(size=(c, 9)), 1).astype(dtype)
    kern = np.zeros((c, 9), dtype)
    kern[np.arange(c), np.arange(c) % 9] = 1.0  # shifts: many exact ties in the channel max
    l, g = (rng.normal(size=(b, h * w)).astype(dtype) for _ in range(2))
    pad = np.array([0.0, -1.0, -2.5], dtype)
    for kind in vi_loop.BACKUPS.values():
        outs = []
        for forward in (vi_loop._forward, vi_loop._forward_cells):
            out = (np.zeros((k, b, h * w), dtype), np.zeros((k, b, h * w), dtype),
                   np.zeros((k, b, h * w), np.uint8), np.zeros((b, c, h * w), dtype),
                   np.zeros((b, h * w), dtype))
            forward(reward, qw, kern, l, g, pad, l, False, 0.7, kind, h, w, k, *out, True)
            outs.append(out)
        for x, y in zip(*outs, strict=True):
            np.testing.assert_array_equal(x, y)
        assert len(np.unique(outs[0][2])) > 1  # the max did pick different channels


def test_skipping_the_pad_gradient_changes_no_other_gradient():
    """Where the pad needs no gradient (VIN's zero padding) its sum is skipped; every other
    gradient is bit for bit the one computed with it."""
    b, c, h, w, k = 2, 5, 6, 7, 6
    r, qw, kernel, l, g, pad = (t.detach().numpy() for t in loop_inputs(2, b, c, h, w, [-1.0, 0.5]))
    code = vi_loop.BACKUPS["safety"]
    _, _, saved = vi_loop._run([r, qw, kernel, l, g, pad, r], False, 0.8, code, (h, w), k, True)
    (_, (ms, vs, firsts)), = saved
    d_q = np.random.default_rng(0).normal(size=(b, c, h * w))
    out = []
    for pad_grad in (True, False):
        grads = [np.zeros_like(x) for x in (r, qw, kernel, l, g, pad, r)]
        vi_loop._backward(d_q, np.zeros((b, h * w)), r, qw, kernel, l, g, pad, r, False, 0.8, code,
                          h, w, ms, vs, firsts, *grads, pad_grad)
        out.append(grads)
    for with_pad, without in zip(out[0][:5], out[1][:5], strict=True):
        np.testing.assert_array_equal(with_pad, without)
    assert np.abs(out[0][5]).max() > 0 and not out[1][5].any()
