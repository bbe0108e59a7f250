"""The K-step value-iteration loop of VIN and HJ-VIN, fused into one autograd node on the CPU.

Autograd through the plain loop (``ValueIteration.loop``) runs about ten small tensor ops per
iteration, forward and backward, and saves every 9-tap neighbourhood and max index; on small
maps the per-op overhead dominates, on large ones the memory traffic. Here the whole loop is one
compiled function (numba) that keeps, per iteration, only the value V, its pre-backup maximum m
and the first maximal channel, and the backward is another that walks the K iterations in
reverse, recomputing each neighbourhood from the saved V. Per map and iteration:

    Q_i[c, s] = rq[c, s] + sum_t w[c, t] V_{i-1}[s + t]     (off the grid: the pad value)
    m_i[s] = max_c Q_i[c, s],   V_i[s] = backup(m_i[s])      (Q_0 = rq: V_{-1} = 0)

The gradients are the subgradients autograd takes through the plain loop: the max sends its
gradient to the first maximal channel (as ``torch.max(dim)``), ``minimum`` and ``maximum``
half to each side of a tie. tests/planners/test_vi_loop.py checks forward and gradients against the
plain loop, with ties, for every backup, and the plain loop is checked against tabular value
iteration and the tabular HJ backups in tests/planners/test_networks.py.

Backups are coded by number: 0 VIN (V = m), 1 HJ safety (eq. 3.7), 2 HJ reach-avoid (eq. 3.8).
A module whose backup is not one of these runs the plain loop.

Maps are independent, so with :func:`threads` > 1 (``trainer.vi_threads``; by default torch's own
thread count) the batch is cut into that many contiguous chunks and the compiled functions
(which release the GIL) run on them in parallel Python threads (:func:`_over_chunks`). Each
chunk writes its own slice of the outputs; the weight gradients, summed over maps, are summed
per chunk into private arrays and added after, so with several threads they differ from one
thread's only in summation order. With one thread every function is called once on the whole
batch, as before the threads existed.
tests/planners/test_vi_threads.py checks 1 against 2 threads.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np
import torch

try:
    import numba
except ImportError:  # no compiled loop: every module runs the plain autograd loop
    numba = None

BACKUPS = {"vin": 0, "safety": 1, "reach_avoid": 2}


def taps(v: torch.Tensor, pad: torch.Tensor | None = None) -> torch.Tensor:
    """The 3x3 neighbourhood of every cell of ``v`` (``B x 1 x H x W``) as ``B x 9 x (H * W)``,
    tap t = 3 * (dr + 1) + (dc + 1) reading cell (r + dr, c + dc); off the grid it reads ``pad``
    (``B x 1 x 1``, one value per map; None: 0).

    The same numbers as ``F.unfold(v, 3, padding=1)`` (with a pad: ``unfold(v - pad) + pad``),
    from strided views of the padded map: about 10x faster than unfold on the CPU."""
    b, _, h, w = v.shape
    if pad is None:
        padded = torch.nn.functional.pad(v, (1, 1, 1, 1))
    else:
        p = pad.view(-1, 1, 1, 1)
        padded = torch.nn.functional.pad(v - p, (1, 1, 1, 1)) + p
    windows = padded[:, 0].unfold(1, 3, 1).unfold(2, 3, 1)  # B x H x W x 3 x 3 (a view)
    return windows.permute(0, 3, 4, 1, 2).reshape(b, 9, h * w)


def available(tensor: torch.Tensor) -> bool:
    """Whether the compiled loop can run on ``tensor``'s device and dtype."""
    return numba is not None and tensor.device.type == "cpu" and tensor.dtype in (
        torch.float32, torch.float64)


@contextmanager
def flush_subnormals():
    """Subnormal floats flushed to zero while the compiled loop runs, then PyTorch's default
    back. Gradients that decay through K iterations reach the subnormal range (below 1e-38 in
    float32), where x86 arithmetic is about 100x slower: without this a 64x64 step takes 4x
    longer, for differences below 1e-38."""
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


_THREADS = [0]  # set_threads's count; 0: torch.get_num_threads()


def set_threads(n: int) -> None:
    """Run the compiled loop on ``n`` threads (0: as many as torch's intra-op threads).

    Its own count, apart from torch's: torch's idle OpenMP threads spin-wait for the next op,
    and on a 2-core machine those spinning threads take the core that a chunk of the loop
    needs. With torch on 1 thread and the loop on 2, a 64x64 training step ran 1.5-1.8x
    faster than on 1 thread; with both on 2, 1.2-1.5x (docs/benchmarks.md)."""
    if n < 0:
        raise ValueError(f"trainer.vi_threads={n!r}: must be an integer >= 0")
    _THREADS[0] = int(n)


_SEGMENT = [0]  # set_segment's length; 0: no checkpointing


def set_segment(n: int) -> None:
    """Train through the compiled loop with gradient checkpointing in segments of ``n``
    iterations (``trainer.vi_segment``; 0: none): :func:`fused_loop`'s ``segment``."""
    if n < 0:
        raise ValueError(f"trainer.vi_segment={n!r}: must be an integer >= 0")
    _SEGMENT[0] = int(n)


def segment() -> int:
    """The checkpointing segment :func:`set_segment` set (0: none)."""
    return _SEGMENT[0]


def threads() -> int:
    """The number of threads the compiled loop splits a batch over."""
    return _THREADS[0] or torch.get_num_threads()


def chunks(n_maps: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of ``min(threads(), n_maps)`` contiguous chunks of the batch, sizes
    differing by at most one (one chunk for an empty batch)."""
    n = max(1, min(threads(), n_maps))
    bounds = [n_maps * i // n for i in range(n + 1)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


_POOL: list = [None, 0]  # the process-wide pool and its number of threads
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """One process-wide pool of at least ``workers`` threads (grown, never shrunk), its threads
    all started at once (:func:`_started`)."""
    with _POOL_LOCK:
        if _POOL[1] < workers:
            old = _POOL[0]
            _POOL[:] = _started(ThreadPoolExecutor(workers, thread_name_prefix="hjvin-vi"), workers), workers
            if old is not None:
                old.shutdown(wait=False)  # its running chunks still finish
        return _POOL[0]


def _started(pool: ThreadPoolExecutor, workers: int) -> ThreadPoolExecutor:
    """``pool`` with its ``workers`` threads running. The executor starts a thread inside
    ``submit``; a Ctrl-C or SIGTERM raised there, between the thread's start and its entry in
    the executor's exit registry, left a worker that Python's exit waited on for ever (a
    SIGTERM 1.1 s into an evaluation hung it). Started here once, ``submit`` starts none later."""
    gate = threading.Barrier(workers + 1)
    waits = [pool.submit(gate.wait) for _ in range(workers)]  # each holds a thread till all run
    gate.wait()
    for done in waits:
        done.result()
    return pool


def _over_chunks(fn, spans: list[tuple[int, int]], flush: bool = True) -> list:
    """``fn(start, stop)`` for every span, the first in this thread and the others in the pool,
    each with subnormals flushed if ``flush`` (the flag is per thread: each sets its own); their
    results in span order. One span: just ``fn`` here."""

    def flushed(span):
        if not flush:
            return fn(*span)
        with flush_subnormals():
            return fn(*span)

    if len(spans) == 1:
        return [flushed(spans[0])]
    futures = [_pool(len(spans) - 1).submit(flushed, span) for span in spans[1:]]
    try:
        first = flushed(spans[0])
    finally:
        rest = [f.result() for f in futures]  # wait for every chunk, even if this one failed
    return [first, *rest]


def _numpy(*tensors: torch.Tensor) -> list[np.ndarray]:
    """The tensors as contiguous numpy arrays (no copy where they already are), outside autograd."""
    return [t.detach().contiguous().numpy() for t in tensors]


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn


@_jit
def _backup(m, l, g, lam, kind):
    if kind == 0:
        return m
    if kind == 1:
        return (1 - lam) * l + lam * min(l, m)
    return (1 - lam) * min(l, g) + lam * min(max(g, m), l)


@_jit
def _min_grad(a, b, grad):
    """d minimum(a, b) as autograd takes it: to the smaller, half each at a tie."""
    if a < b:
        return grad, 0.0 * grad
    if b < a:
        return 0.0 * grad, grad
    return 0.5 * grad, 0.5 * grad


@_jit
def _backup_grad(m, l, g, lam, kind, dv):
    """d V -> (d m, d l, d g) of :func:`_backup`."""
    zero = 0.0 * dv
    if kind == 0:
        return dv, zero, zero
    if kind == 1:
        d_l, d_m = _min_grad(l, m, lam * dv)
        return d_m, d_l + (1 - lam) * dv, zero
    d_l1, d_g1 = _min_grad(l, g, (1 - lam) * dv)
    reach = max(g, m)
    d_reach, d_l2 = _min_grad(reach, l, lam * dv)
    # maximum(g, m): to the larger, half at a tie; _min_grad(m, g) hands g what m < g gives
    d_g2, d_m = _min_grad(m, g, d_reach)
    return d_m, d_l1 + d_l2, d_g1 + d_g2


@_jit
def _fill_padded(padded, v, pad_value, h, w):
    padded[:] = pad_value
    for r in range(h):
        for c in range(w):
            padded[r + 1, c + 1] = v[r * w + c]


@_jit
def _conv(q, kern, padded, h, w):
    """q[c, s] += sum_t kern[c, t] padded[s + t]: a 3x3 cross-correlation of one padded map."""
    for ch in range(kern.shape[0]):
        for r in range(h):
            for c in range(w):
                acc = q[ch, r * w + c]
                for dr in range(3):
                    for dc in range(3):
                        acc += kern[ch, 3 * dr + dc] * padded[r + dr, c + dc]
                q[ch, r * w + c] = acc


@_jit
def _forward(reward, qw, kern, l, g, pad, v0, from_v0, lam, kind, h, w, k, ms, vs, firsts, q_out,
             v_out, save):
    """conv(R, q), the K iterations and the last Q, map by map (shapes in
    :class:`FusedValueIteration`).

    Row by row: a row's Q (all channels, a few KB) is built, maxed and backed up while it sits
    in the L1 cache, instead of the whole map's Q being written and read back each iteration;
    the channel max is a select over the whole row, not a branch per cell, so it vectorises.
    The taps are added in :func:`_conv`'s order, so the floats are the same. The loops stay in
    this one function: the scratch rows are its own arrays, so the compiler knows they alias
    nothing and vectorises them (the same loops as helper functions ran 1.3x slower).
    ``from_v0``: the loop continues from ``v0`` (V_{-1} = v0, a segment of a longer loop)
    instead of starting at V_{-1} = 0."""
    n_maps, hw = reward.shape
    n_ch = kern.shape[0]
    padded = np.empty((h + 2, w + 2), reward.dtype)
    rq = np.empty((n_ch, hw), reward.dtype)
    row = np.empty((n_ch, w), reward.dtype)  # Q_i of one row, every channel
    best = np.empty(w, reward.dtype)
    first = np.empty(w, reward.dtype)  # a channel number, as a float: the select vectorises
    v = np.empty(hw, reward.dtype)
    for b in range(n_maps):
        rq[:, :] = 0.0
        _fill_padded(padded, reward[b], 0.0, h, w)
        _conv(rq, qw, padded, h, w)
        if from_v0:
            v[:] = v0[b]
        for i in range(k + 1):
            if i or from_v0:  # V_{i-1} is read through the padded copy: v is overwritten below
                _fill_padded(padded, v, pad[b], h, w)
            for r in range(h):
                base = r * w
                for ch in range(n_ch):  # Q_i[c, s] = rq[c, s] + sum_t w[c, t] V_{i-1}[s + t]
                    if i == 0 and not from_v0:  # Q_0 = rq (V_{-1} = 0)
                        for c in range(w):
                            row[ch, c] = rq[ch, base + c]
                        continue
                    k0, k1, k2 = kern[ch, 0], kern[ch, 1], kern[ch, 2]
                    k3, k4, k5 = kern[ch, 3], kern[ch, 4], kern[ch, 5]
                    k6, k7, k8 = kern[ch, 6], kern[ch, 7], kern[ch, 8]
                    for c in range(w):
                        acc = rq[ch, base + c]
                        acc += k0 * padded[r, c]
                        acc += k1 * padded[r, c + 1]
                        acc += k2 * padded[r, c + 2]
                        acc += k3 * padded[r + 1, c]
                        acc += k4 * padded[r + 1, c + 1]
                        acc += k5 * padded[r + 1, c + 2]
                        acc += k6 * padded[r + 2, c]
                        acc += k7 * padded[r + 2, c + 1]
                        acc += k8 * padded[r + 2, c + 2]
                        row[ch, c] = acc
                if i == k:
                    for ch in range(n_ch):
                        for c in range(w):
                            q_out[b, ch, base + c] = row[ch, c]
                    continue
                for c in range(w):  # m_i = max_c Q_i, and its first maximal channel
                    best[c] = row[0, c]
                    first[c] = 0.0
                for ch in range(1, n_ch):
                    for c in range(w):
                        x = row[ch, c]
                        above = x > best[c]  # strictly: a tie keeps the earlier channel
                        best[c] = x if above else best[c]
                        first[c] = ch if above else first[c]
                for c in range(w):
                    s = base + c
                    v[s] = _backup(best[c], l[b, s], g[b, s], lam, kind)
                if save:
                    for c in range(w):
                        s = base + c
                        ms[i, b, s], vs[i, b, s] = best[c], v[s]
                        firsts[i, b, s] = np.uint8(first[c])
        v_out[b] = v


@_jit
def _forward_cells(reward, qw, kern, l, g, pad, v0, from_v0, lam, kind, h, w, k, ms, vs, firsts,
                   q_out, v_out, save):
    """:func:`_forward` cell by cell: the whole map's Q is built, then maxed. Faster on maps
    narrower than :data:`ROW_WIDTH`, whose rows are too short for the row loops to vectorise."""
    n_maps, hw = reward.shape
    n_ch = kern.shape[0]
    padded = np.empty((h + 2, w + 2), reward.dtype)
    rq = np.empty((n_ch, hw), reward.dtype)
    q = np.empty((n_ch, hw), reward.dtype)
    v = np.empty(hw, reward.dtype)
    for b in range(n_maps):
        rq[:, :] = 0.0
        _fill_padded(padded, reward[b], 0.0, h, w)
        _conv(rq, qw, padded, h, w)
        if from_v0:
            v[:] = v0[b]
        for i in range(k + 1):
            q[:, :] = rq
            if i or from_v0:
                _fill_padded(padded, v, pad[b], h, w)
                _conv(q, kern, padded, h, w)
            if i == k:
                q_out[b] = q
                break
            for s in range(hw):
                best, first = q[0, s], 0
                for ch in range(1, n_ch):
                    if q[ch, s] > best:
                        best, first = q[ch, s], ch
                v[s] = _backup(best, l[b, s], g[b, s], lam, kind)
                if save:
                    ms[i, b, s], vs[i, b, s], firsts[i, b, s] = best, v[s], first
        v_out[b] = v


@_jit
def _through_taps(d_padded, d_kern, padded, kern, d_q, h, w):
    """Backward of :func:`_conv` for a dense d Q: accumulate d kern, and set ``d_padded`` to the
    gradient on the padded map."""
    d_padded[:, :] = 0.0
    for ch in range(kern.shape[0]):
        for r in range(h):
            for c in range(w):
                d = d_q[ch, r * w + c]
                for dr in range(3):
                    for dc in range(3):
                        d_kern[ch, 3 * dr + dc] += d * padded[r + dr, c + dc]
                        d_padded[r + dr, c + dc] += kern[ch, 3 * dr + dc] * d


@_jit
def _through_max_taps(d_padded, d_kern, padded, kern, first, d_m, h, w):
    """The same for Q_i where only the first maximal channel ``first[s]`` carries d m[s]."""
    d_padded[:, :] = 0.0
    for r in range(h):
        for c in range(w):
            s = r * w + c
            d, ch = d_m[s], first[s]
            if d == 0.0:
                continue
            for dr in range(3):
                for dc in range(3):
                    d_kern[ch, 3 * dr + dc] += d * padded[r + dr, c + dc]
                    d_padded[r + dr, c + dc] += kern[ch, 3 * dr + dc] * d


@_jit
def _unpad(d_padded, dv, h, w, pad_grad):
    """Split a gradient on the padded map: its interior into ``dv`` (flat), and the sum of its
    off-grid taps (what the pad value receives) returned; 0 without ``pad_grad``, whose sum, a
    chain of additions that does not vectorise, is then skipped."""
    if not pad_grad:
        for r in range(h):
            for c in range(w):
                dv[r * w + c] = d_padded[r + 1, c + 1]
        return 0.0
    total = 0.0
    for r in range(h + 2):
        for c in range(w + 2):
            total += d_padded[r, c]
    for r in range(h):
        for c in range(w):
            s = r * w + c
            dv[s] = d_padded[r + 1, c + 1]
            total -= dv[s]
    return total


@_jit
def _backward(d_q, d_v, reward, qw, kern, l, g, pad, v0, from_v0, lam, kind, h, w, ms, vs, firsts,
              d_reward, d_qw, d_kern, d_l, d_g, d_pad, d_v0, pad_grad=True):
    """The K iterations in reverse, map by map. ``pad_grad`` False: d pad is not wanted (VIN's
    zero padding and HJ-VIN's failure padding are constants to autograd) and its sum, a chain
    of additions that does not vectorise, is skipped (about 15 % of a 64x64 backward); every
    other gradient is the same either way. ``from_v0``: the loop began at V_{-1} = v0, whose
    gradient goes to ``d_v0``."""
    k, n_maps, hw = ms.shape
    padded = np.empty((h + 2, w + 2), d_q.dtype)
    d_padded = np.empty((h + 2, w + 2), d_q.dtype)
    d_rq = np.empty((kern.shape[0], hw), d_q.dtype)
    dv = np.empty(hw, d_q.dtype)
    dm = np.empty(hw, d_q.dtype)
    for b in range(n_maps):
        d_rq[:, :] = d_q[b]
        _fill_padded(padded, vs[k - 1, b], pad[b], h, w)
        _through_taps(d_padded, d_kern, padded, kern, d_q[b], h, w)
        for i in range(k - 1, -1, -1):
            d_pad[b] += _unpad(d_padded, dv, h, w, pad_grad)
            if i == k - 1:
                for s in range(hw):
                    dv[s] += d_v[b, s]
            for s in range(hw):
                d_m, dl, dg = _backup_grad(ms[i, b, s], l[b, s], g[b, s], lam, kind, dv[s])
                d_l[b, s] += dl
                d_g[b, s] += dg
                dm[s] = d_m
                d_rq[firsts[i, b, s], s] += d_m
            if i:
                _fill_padded(padded, vs[i - 1, b], pad[b], h, w)
                _through_max_taps(d_padded, d_kern, padded, kern, firsts[i, b], dm, h, w)
            elif from_v0:  # Q_0 read V_{-1} = v0 through the taps
                _fill_padded(padded, v0[b], pad[b], h, w)
                _through_max_taps(d_padded, d_kern, padded, kern, firsts[i, b], dm, h, w)
                d_pad[b] += _unpad(d_padded, d_v0[b], h, w, pad_grad)
        _fill_padded(padded, reward[b], 0.0, h, w)  # conv(R, q), zero padding
        _through_taps(d_padded, d_qw, padded, qw, d_rq, h, w)
        for r in range(h):
            for c in range(w):
                d_reward[b, r * w + c] = d_padded[r + 1, c + 1]


class FusedValueIteration(torch.autograd.Function):
    """``(R, q, w, l, g, pad, v0) -> (Q_K, V_{K-1})`` of ``ValueIteration`` (conv(R, q) and
    ``loop``), one node.

    R ``B x HW`` (the reward), q and w ``C x 9`` (the two 3x3 kernels), l and g ``B x HW``
    (margins; zeros for VIN), pad ``B`` (the off-grid value; zeros: zero padding), v0 ``B x HW``
    or None (the V the loop continues from; None: V_{-1} = 0, the loop's start), lam a float,
    kind a backup code. Q is ``B x C x HW``, V ``B x 1 x HW``."""

    @staticmethod
    def forward(ctx, reward, qw, kernel, l, g, pad, v0, lam: float, kind: int,
                shape: tuple[int, int], k: int):
        arrays = _numpy(reward, qw, kernel, l, g, pad, reward if v0 is None else v0)
        save = any(ctx.needs_input_grad[:7])
        q, v, saved = _run(arrays, v0 is not None, lam, kind, shape, k, save)
        ctx.arrays, ctx.saved, ctx.from_v0 = arrays, saved, v0 is not None
        ctx.lam, ctx.kind, ctx.shape = lam, kind, shape
        return q, v

    @staticmethod
    def backward(ctx, d_q, d_v):
        b, hw = ctx.arrays[0].shape
        (d_q,) = _numpy(d_q)
        d_v = np.zeros((b, hw), d_q.dtype) if d_v is None else _numpy(d_v.reshape(b, hw))[0]
        grads = [np.zeros_like(x) for x in ctx.arrays]
        reward, qw, kern, l, g, pad, v0 = ctx.arrays
        d_reward, d_qw, d_kern, d_l, d_g, d_pad, d_v0 = grads
        saved = dict(ctx.saved)  # the forward's chunks -> their (m, V, first)
        first_span = ctx.saved[0][0]

        def chunk(a, z):
            # the first chunk sums its d q, d w into the gradients, the others into their own
            dw = (d_qw, d_kern) if (a, z) == first_span else (np.zeros_like(qw),
                                                               np.zeros_like(kern))
            _backward(d_q[a:z], d_v[a:z], reward[a:z], qw, kern, l[a:z], g[a:z], pad[a:z],
                      v0[a:z], ctx.from_v0, ctx.lam, ctx.kind, *ctx.shape, *saved[a, z],
                      d_reward[a:z], *dw, d_l[a:z], d_g[a:z], d_pad[a:z], d_v0[a:z],
                      ctx.needs_input_grad[5])
            return dw

        for dw in _over_chunks(chunk, list(saved))[1:]:
            d_qw += dw[0]
            d_kern += dw[1]
        out = [torch.from_numpy(x) for x in grads]
        if not ctx.from_v0:
            out[6] = None
        return (*out, None, None, None, None)


ROW_WIDTH = 20  # maps at least this wide run _forward, narrower ones _forward_cells (measured:
                # 8 maps of 16x16 0.7 vs 0.9 ms, 20x20 1.8 vs 1.8, 28x28 4.4 vs 3.6, 64x64 44 vs 28)


def _run(arrays, from_v0, lam, kind, shape, k, save):
    """Q, V and, per chunk of maps, ``((start, stop), (m, V, first))`` saved for the backward."""
    reward, qw, kern, l, g, pad, v0 = arrays
    (b, hw), c = reward.shape, qw.shape[0]
    n = k if save else 0
    q = np.empty((b, c, hw), reward.dtype)
    v = np.empty((b, hw), reward.dtype)

    def chunk(a, z):
        saved = (np.empty((n, z - a, hw), reward.dtype), np.empty((n, z - a, hw), reward.dtype),
                 np.empty((n, z - a, hw), np.uint8))  # m, V and the first maximal channel
        forward = _forward if shape[1] >= ROW_WIDTH else _forward_cells
        forward(reward[a:z], qw, kern, l[a:z], g[a:z], pad[a:z], v0[a:z], from_v0, lam, kind,
                *shape, k, *saved, q[a:z], v[a:z], save)
        return (a, z), saved

    saved = _over_chunks(chunk, chunks(b))
    return torch.from_numpy(q), torch.from_numpy(v).view(b, 1, hw), saved


def fused_loop(reward, qw, kernel, l, g, pad, lam: float, kind: int, shape: tuple[int, int],
               k: int, v0: torch.Tensor | None = None, segment: int | None = None):
    """:class:`FusedValueIteration`; without autograd (evaluation) nothing is saved.

    ``segment`` > 0 (``trainer.vi_segment``, training at large K; None: :func:`segment`'s):
    gradient checkpointing. The K
    iterations run as segments of ``segment`` iterations, each continuing from the last one's
    V; the forward keeps only the V between segments, and the backward runs each segment's
    forward again, keeping its per-iteration values for that segment alone. Peak memory is then
    about (K / segment + segment) value maps instead of K; the time, about one more forward.
    The numbers are those of the unsegmented loop (tests/planners/test_vi_checkpoint.py)."""
    if not torch.is_grad_enabled():
        arrays = _numpy(reward, qw, kernel, l, g, pad, reward if v0 is None else v0)
        return _run(arrays, v0 is not None, lam, kind, shape, k, False)[:2]
    segment = _SEGMENT[0] if segment is None else segment
    if segment <= 0 or segment >= k:
        return FusedValueIteration.apply(reward, qw, kernel, l, g, pad, v0, lam, kind, shape, k)
    from torch.utils.checkpoint import checkpoint

    def part(steps):
        def run(reward, qw, kernel, l, g, pad, *v):  # without autograd on the way forward
            return fused_loop(reward, qw, kernel, l, g, pad, lam, kind, shape, steps,
                              v[0] if v else None, segment=0)[1].view(reward.shape)
        return run

    v, done = v0, 0
    while k - done > segment:  # each segment's V_{n-1} is the next one's V_{-1}
        v = checkpoint(part(segment), reward, qw, kernel, l, g, pad, *([] if v is None else [v]),
                       use_reentrant=True, preserve_rng_state=False)
        done += segment
    return FusedValueIteration.apply(reward, qw, kernel, l, g, pad, v, lam, kind, shape, k - done)


@_jit
def _reward_forward(images, kern, bias, h, w, out):
    padded = np.zeros((h + 2, w + 2), images.dtype)
    for b in range(images.shape[0]):
        out[b, :] = bias
        for ch in range(images.shape[1]):
            _fill_padded(padded, images[b, ch], 0.0, h, w)
            _conv(out[b : b + 1], kern[ch : ch + 1], padded, h, w)


@_jit
def _reward_backward(images, kern, d_out, h, w, d_kern):
    padded = np.zeros((h + 2, w + 2), images.dtype)
    d_padded = np.empty((h + 2, w + 2), images.dtype)  # not needed: the images get no gradient
    for b in range(images.shape[0]):
        for ch in range(images.shape[1]):
            _fill_padded(padded, images[b, ch], 0.0, h, w)
            _through_taps(d_padded, d_kern[ch : ch + 1], padded, kern[ch : ch + 1],
                          d_out[b : b + 1], h, w)


class RewardConv(torch.autograd.Function):
    """R = conv2d(X, kernel, bias, padding=1) for a one-channel output and an input that needs
    no gradient (the map images): mkldnn's backward of this tiny convolution costs as much as a
    16x16 map's whole value-iteration loop. images ``B x C x HW``, kernel ``C x 9``, bias ``1``."""

    @staticmethod
    def forward(ctx, images, kernel, bias, shape: tuple[int, int]):
        x, kern = _numpy(images, kernel)
        out = np.empty((x.shape[0], x.shape[2]), x.dtype)
        bias = float(bias)
        _over_chunks(lambda a, z: _reward_forward(x[a:z], kern, bias, *shape, out[a:z]),
                     chunks(x.shape[0]), flush=False)
        ctx.x, ctx.kern, ctx.shape = x, kern, shape
        return torch.from_numpy(out)

    @staticmethod
    def backward(ctx, d_out):
        (d,) = _numpy(d_out)

        def chunk(a, z):  # each chunk sums d kernel over its own maps
            d_kern = np.zeros_like(ctx.kern)
            _reward_backward(ctx.x[a:z], ctx.kern, d[a:z], *ctx.shape, d_kern)
            return d_kern

        d_kern, *rest = _over_chunks(chunk, chunks(ctx.x.shape[0]))
        for part in rest:
            d_kern += part
        return None, torch.from_numpy(d_kern), d_out.sum().reshape(1), None


def reward_conv(images: torch.Tensor, kernel: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``conv2d(images, kernel, bias, padding=1)`` (``B x C x H x W`` -> ``B x 1 x H x W``) for a
    one-channel kernel ``1 x C x 3 x 3``, compiled on the CPU (images get no gradient)."""
    b, c, h, w = images.shape
    if not (available(images) and kernel.shape[0] == 1 and not images.requires_grad):
        return torch.nn.functional.conv2d(images, kernel, bias, padding=1)
    out = RewardConv.apply(images.reshape(b, c, h * w), kernel.reshape(c, 9), bias, (h, w))
    return out.view(b, 1, h, w)
