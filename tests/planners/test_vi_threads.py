"""The compiled value-iteration loop on several threads (hjvin/planners/vi_loop.py, its module
docstring): the batch cut into contiguous chunks of maps. Forward outputs must be bitwise those
of one thread (each map is computed alone either way); gradients, whose weight parts are summed
per chunk and then added, must match the plain autograd loop (tests/planners/test_vi_loop.py's reference,
itself checked against tabular value iteration in tests/planners/test_networks.py) as closely as one
thread does."""

import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from test_vi_loop import images, loop_inputs, net_of, run

from hjvin.planners import vi_loop
from hjvin.planners.networks import HJVIN, VIN

pytestmark = pytest.mark.skipif(vi_loop.numba is None, reason="numba is not installed")

BACKUPS = {  # one network per backup code of vi_loop.BACKUPS
    "vin": (VIN, {}),
    "safety": (HJVIN, {}),
    "reach_avoid": (HJVIN, {"backup": "reach_avoid"}),
}


@contextmanager
def threads(n: int):
    """``n`` torch threads inside, the previous count back after (even on failure)."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("n_maps,n_threads", [(5, 2), (5, 3), (7, 4), (1, 2), (0, 2), (3, 1)])
def test_chunks_cover_the_batch_in_order(n_maps, n_threads):
    with threads(n_threads):
        spans = vi_loop.chunks(n_maps)
    assert len(spans) == max(1, min(n_maps, n_threads))
    assert spans[0][0] == 0 and spans[-1][1] == n_maps
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))  # no gap, no overlap
    sizes = [z - a for a, z in spans]
    assert max(sizes) - min(sizes) <= 1


@pytest.mark.parametrize("backup", sorted(BACKUPS))
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_two_threads_equal_one_thread_and_the_plain_loop(backup, dtype):
    cls, kw = BACKUPS[backup]
    net = net_of(cls, kw, k=9, perturb=0.05).to(dtype)
    x = images(5, 7, 10).to(dtype)  # 5 maps on 2 threads: chunks of 2 and 3
    q_ref, v_ref, g_ref = run(net, x, fused=False)  # the plain loop, one thread
    q1, v1, g1 = run(net, x, fused=True)
    with threads(2):
        assert len(vi_loop.chunks(5)) == 2
        q2, v2, g2 = run(net, x, fused=True)
    assert torch.equal(q2, q1) and torch.equal(v2, v1)  # bitwise
    assert sorted(g2) == sorted(g_ref) == sorted(g1)
    if dtype == torch.float64:
        torch.testing.assert_close(q2, q_ref, rtol=1e-12, atol=1e-12)
        for name in g_ref:
            torch.testing.assert_close(g2[name], g_ref[name], rtol=1e-6, atol=1e-9, msg=name)
            torch.testing.assert_close(g2[name], g1[name], rtol=1e-6, atol=1e-9, msg=name)
        return
    # float32: sums of gradients in the hundreds or thousands cancel, so entries near zero
    # carry rounding of the largest; the bounds are relative to the largest entry. One thread
    # is within 3e-4 of the plain loop here, and two threads within 3e-6 of one thread.
    for name in g_ref:
        scale = g_ref[name].abs().max()
        assert (g2[name] - g_ref[name]).abs().max() <= 1e-3 * scale, name
        assert (g2[name] - g1[name]).abs().max() <= 1e-5 * scale, name


@pytest.mark.parametrize("backup", sorted(BACKUPS))
def test_one_map_on_two_threads(backup):
    cls, kw = BACKUPS[backup]
    net = net_of(cls, kw, k=6, perturb=0.05)
    x = images(1, 6, 8)
    q_ref, v_ref, g_ref = run(net, x, fused=False)
    with threads(2):
        q2, v2, g2 = run(net, x, fused=True)
        with torch.no_grad():  # evaluation: nothing saved
            net.vi.fused = True
            q_eval = net.plan(x)["q"]
    torch.testing.assert_close(q2, q_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(v2, v_ref, rtol=1e-12, atol=1e-12)
    assert torch.equal(q_eval, q2)
    for name in g_ref:
        torch.testing.assert_close(g2[name], g_ref[name], rtol=1e-6, atol=1e-9, msg=name)


def test_gradcheck_on_three_uneven_chunks():
    """The hand-written backward against finite differences with 3 threads on 4 maps (chunks of
    1, 1 and 2), so that two chunks sum their weight gradients into private arrays."""
    b, c, h, w, k = 4, 3, 3, 4, 4
    r, qw, kernel, l, g, pad = loop_inputs(3, b, c, h, w, [-2.0, -3.0, 0.5, -1.0])
    code = vi_loop.BACKUPS["reach_avoid"]

    def f(r, qw, kernel, l, g, pad):
        return vi_loop.FusedValueIteration.apply(r, qw, kernel, l, g, pad, None, 0.9, code, (h, w), k)

    with threads(3):
        assert [z - a for a, z in vi_loop.chunks(b)] == [1, 1, 2]
        assert torch.autograd.gradcheck(f, (r, qw, kernel, l, g, pad), eps=1e-6, atol=1e-6)


def test_reward_conv_on_two_threads_equals_conv2d():
    torch.manual_seed(2)
    x = images(5, 6, 9)
    kernel = torch.randn(1, 2, 3, 3, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(1, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(5, 1, 6, 9, dtype=torch.float64)
    reference = F.conv2d(x, kernel, bias, padding=1)
    d_reference = torch.autograd.grad((reference * weights).sum(), (kernel, bias))
    with threads(2):
        out = vi_loop.reward_conv(x, kernel, bias)
        d_out = torch.autograd.grad((out * weights).sum(), (kernel, bias))
    torch.testing.assert_close(out, reference)
    for ours, ref in zip(d_out, d_reference, strict=True):
        torch.testing.assert_close(ours, ref, rtol=1e-6, atol=1e-12)


def test_chunks_run_at_the_same_time_on_different_threads():
    """The compiled functions release the GIL (``nogil``): two chunks' calls overlap in time.
    A call holding it would run to its end before the other thread could start (Python's forced
    switch of the GIL is put off for the test, so that it cannot interleave the two). Timed under
    load, so the bound is loose: a pool thread may wake some milliseconds late."""
    b, c, h, w, k = 2, 10, 48, 48, 600  # ~20 ms of arithmetic a map (the row forward: ~4 ms at K 80)
    gen = np.random.default_rng(0)
    reward, l, g = (gen.standard_normal((b, h * w)) for _ in range(3))
    qw, kern = 0.5 * gen.standard_normal((c, 9)), 0.3 * gen.standard_normal((c, 9))
    pad = np.zeros(b)

    def chunk(a, z):
        saved = (np.empty((k, z - a, h * w)), np.empty((k, z - a, h * w)),
                 np.empty((k, z - a, h * w), np.uint8))
        out = np.empty((z - a, c, h * w)), np.empty((z - a, h * w))
        start = time.perf_counter()
        vi_loop._forward(reward[a:z], qw, kern, l[a:z], g[a:z], pad[a:z], l[a:z], False, 0.9, 1, h, w, k,
                         *saved, *out, True)
        return start, time.perf_counter(), threading.get_ident()

    interval = sys.getswitchinterval()
    try:
        sys.setswitchinterval(30.0)
        with threads(2):
            vi_loop._over_chunks(chunk, vi_loop.chunks(b))  # warm-up (the pool starts a thread)
            (s0, e0, t0), (s1, e1, t1) = vi_loop._over_chunks(chunk, vi_loop.chunks(b))
    finally:
        sys.setswitchinterval(interval)
    assert t0 == threading.get_ident() != t1
    overlap = min(e0, e1) - max(s0, s1)
    assert overlap > 0.25 * min(e0 - s0, e1 - s1), (s0, e0, s1, e1)


def test_every_chunk_flushes_subnormals_in_its_own_thread():
    """The flush flag is per thread: a pool thread that did not set it would run the backward's
    decaying gradients ~100x slower (and round them differently from the calling thread)."""
    tiny = torch.tensor([1e-39])  # subnormal in float32
    with threads(3):
        flushed = vi_loop._over_chunks(lambda a, z: (tiny * 1.0).item(), vi_loop.chunks(3))
    assert flushed == [0.0, 0.0, 0.0]
    assert (tiny * 1.0).item() != 0.0  # and the default is back in this thread


def test_the_loop_has_its_own_thread_count():
    """``trainer.vi_threads`` (``vi_loop.set_threads``) splits the batch whatever torch's own
    count is; 0 follows torch's."""
    try:
        with threads(1):
            vi_loop.set_threads(3)
            assert vi_loop.threads() == 3 and len(vi_loop.chunks(7)) == 3
            vi_loop.set_threads(0)
            assert vi_loop.threads() == 1 and vi_loop.chunks(7) == [(0, 7)]
        with threads(2):
            assert vi_loop.threads() == 2
        with pytest.raises(ValueError, match="trainer.vi_threads=-1"):
            vi_loop.set_threads(-1)
    finally:
        vi_loop.set_threads(0)
