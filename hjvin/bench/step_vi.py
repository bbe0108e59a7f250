"""`python -m hjvin.bench.step_vi`: the VIN training step against a plain conv2d value iteration.

One training step (forward, cross-entropy on every labelled state, backward, RMSprop) of
``hjvin.planners.networks.VIN`` (shift and obstacle init), 8 maps per batch, at 16x16 K=20, 28x28 K=36
and 64x64 K=80, three ways, interleaved in one run so that machine noise hits all alike:

- ``conv2d``: value iteration written the public way, per map: ``conv2d(cat[R, V], [q; w])``
  then a max over channels, K times, recorded by autograd (same network and parameters);
- ``autograd``: our loop (batched matmul on 9-tap neighbourhoods) recorded op by op;
- ``fused``: our loop as one autograd node with the hand-written backward (hjvin/planners/vi_loop.py),
  what training runs.

``autograd`` and ``fused`` share the compiled reward convolution (``vi_loop.reward_conv``).
``--device cuda`` times ``conv2d`` and ``autograd`` on the GPU (the compiled loop is CPU-only:
there the network runs the plain loop, which is ``autograd``).

Prints median milliseconds per step and the ratios to ``conv2d``; the target is ``fused`` at
least 3x faster than ``conv2d`` at every size (5x the stretch). Not a test: nothing fails.

``--threads 1,2`` (several counts) times instead, at each torch thread count in turn within
each round, the compiled VI loop alone (forward and backward of ``vi_loop.fused_loop`` with the
d Q of the training loss) and the whole ``fused`` step, and prints the median ms per count and
the speed-up over the first count: with more than one thread the compiled loop runs chunks of
the batch's maps in parallel threads (hjvin/planners/vi_loop.py), and torch's own ops use the
same count. With ``--torch-threads 1`` torch stays on one thread and the counts are the loop's
alone (``trainer.vi_threads``): how a job alone on the machine should run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F

from hjvin.bench import CPU, bench_device, device_name, sync
from hjvin.data.splits import DataParams, generate_split
from hjvin.imitation.batches import MapCollate
from hjvin.planners import vi_loop
from hjvin.planners.networks import VIN
from hjvin.planners.vi_loop import BACKUPS, fused_loop

SIZES = ((16, 20), (28, 36), (64, 80))  # (grid size, K) as the VIN literature pairs them
TARGET, STRETCH = 3.0, 5.0


def conv2d_q(net: VIN, images: torch.Tensor) -> torch.Tensor:
    """Q after K iterations of ``conv2d(cat[R, V], [q; w])`` and a channel max. The reward is
    ours, r(h(X)) folded into one 3x3 kernel, but through ``F.conv2d`` (the public VIN runs h
    and r as two convolutions, 150 channels between them: slower still)."""
    kernel = torch.einsum("oc,cikl->oikl", net.r.weight[:, :, 0, 0], net.h.weight)
    r = F.conv2d(images, kernel, net.r.weight[:, :, 0, 0] @ net.h.bias, padding=1)
    kernel = torch.cat([net.vi.q.weight, net.vi.w], 1)
    q = net.vi.q(r)
    v = q.max(1, keepdim=True).values
    for _ in range(net.k - 1):
        q = F.conv2d(torch.cat([r, v], 1), kernel, padding=1)
        v = q.max(1, keepdim=True).values
    return F.conv2d(torch.cat([r, v], 1), kernel, padding=1)


def batch_and_net(size: int, k: int, maps: int, seed: int = 0, device=CPU):
    """A batch of ``maps`` generated maps and a VIN of K iterations, on ``device``."""
    params = DataParams(seed=seed, grid_size=size, n_train=maps,
                        max_obstacles=max(1, round(50 * (size / 16) ** 2)))
    batch = MapCollate(generate_split(params, "train"))(np.arange(maps))
    torch.manual_seed(seed)
    return batch.to(device), VIN(k).to(device)


def steps(size: int, k: int, maps: int, seed: int = 0, device=CPU) -> dict:
    """The three training steps on the same batch of ``maps`` generated maps (on a device other
    than the CPU, ``conv2d`` and ``autograd``: ``fused`` would run the plain loop there too)."""
    batch, net = batch_and_net(size, k, maps, seed, device)
    opt = torch.optim.RMSprop(net.parameters(), lr=1e-3, eps=1e-6)

    def train(logits_of):
        def step():
            loss = F.cross_entropy(logits_of(), batch.actions)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return step

    def ours(fused: bool):
        def logits():
            net.vi.fused = fused
            return net(batch.images, batch.map_index, batch.rows, batch.cols)
        return logits

    def public():
        q = conv2d_q(net, batch.images)
        return net.fc(q[batch.map_index, :, batch.rows, batch.cols])

    variants = {"conv2d": train(public), "autograd": train(ours(False))}
    return variants | ({"fused": train(ours(True))} if device.type == "cpu" else {})


def measure(size: int, k: int, maps: int, repeats: int, device=CPU) -> dict[str, float]:
    """Median ms per step of each variant, interleaved over ``repeats`` rounds."""
    fns = steps(size, k, maps, device=device)
    for fn in fns.values():  # warm-up
        fn()
        fn()
    sync(device)
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            sync(device)
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) * 1000 for name, t in times.items()}


def loop_pass(size: int, k: int, maps: int, seed: int = 0):
    """The compiled VI loop alone, forward and backward (``vi_loop.fused_loop``), on the VIN's
    reward of a generated batch, with the d Q the training loss sends it (cross-entropy at the
    labelled states): the part the threads split, without torch's ops around it."""
    batch, net = batch_and_net(size, k, maps, seed)
    b, h, w = maps, size, size
    with torch.no_grad():
        reward = net.reward(batch.images).reshape(b, h * w)
    inputs = [reward.requires_grad_(), net.vi.q.weight.detach().view(-1, 9).requires_grad_(),
              net.vi.w.detach().view(-1, 9).requires_grad_()]
    zeros = (torch.zeros(b, h * w), torch.zeros(b, h * w), torch.zeros(b))
    code = BACKUPS["vin"]

    def forward():
        return fused_loop(*inputs, *zeros, 0.0, code, (h, w), k)[0]

    q = forward()
    logits = net.fc(q.view(b, -1, h, w)[batch.map_index, :, batch.rows, batch.cols])
    (d_q,) = torch.autograd.grad(F.cross_entropy(logits, batch.actions), q)

    def run():
        torch.autograd.grad(forward(), inputs, d_q)
    return run


def measure_threads(size: int, k: int, maps: int, repeats: int, counts: list[int],
                    torch_threads: int | None = None) -> dict[tuple[str, int], tuple[float, float]]:
    """(median ms, median cores used: process CPU time over wall time) of the loop alone and
    of the ``fused`` training step at each thread count, interleaved over ``repeats`` rounds;
    the thread counts are set back after. ``torch_threads``: torch's own count, fixed, while
    each count is the loop's (``vi_loop.set_threads``); None: each count is torch's and the
    loop follows it."""
    fns = {"loop": loop_pass(size, k, maps), "step": steps(size, k, maps)["fused"]}
    before = torch.get_num_threads()
    times: dict[tuple[str, int], list[tuple[float, float]]] = {
        (f, n): [] for f in fns for n in counts}
    try:
        for rnd in range(repeats + 1):  # round 0: warm-up
            for name, fn in fns.items():
                for n in counts:
                    torch.set_num_threads(n if torch_threads is None else torch_threads)
                    vi_loop.set_threads(0 if torch_threads is None else n)
                    start, cpu = time.perf_counter(), time.process_time()
                    fn()
                    if rnd:
                        wall = time.perf_counter() - start
                        times[name, n].append((wall, (time.process_time() - cpu) / wall))
    finally:
        torch.set_num_threads(before)
        vi_loop.set_threads(0)
    return {key: (statistics.median(w for w, _ in t) * 1000, statistics.median(c for _, c in t))
            for key, t in times.items()}


def main_threads(sizes, maps: int, repeats: int, counts: list[int],
                 torch_threads: int | None = None) -> None:
    what = ("torch thread count" if torch_threads is None else
            f"VI-loop thread count (torch on {torch_threads})")
    print(f"VIN, {maps} maps per batch, median ms at each {what} (interleaved rounds): the VI "
          "loop alone (forward + backward) and the whole fused training step; cores: CPU time "
          "over wall time (on busy cores, the share the scheduler gave)")
    head = "".join(f"{f'{n} thr':>10}" for n in counts)
    ratios = "".join(f"{f'{counts[0]}/{n}':>8}" for n in counts[1:])
    cores = "".join(f"{f'cores {n}':>9}" for n in counts)
    print(f"{'grid':>6}{'K':>5}{'':>6}{head}{ratios}{cores}")
    for size, k in sizes:
        ms = measure_threads(size, k, maps, repeats or 5, counts, torch_threads)
        for name in ("loop", "step"):
            print(f"{size:>6}{k:>5}{name:>6}"
                  + "".join(f"{ms[name, n][0]:>10.1f}" for n in counts)
                  + "".join(f"{ms[name, counts[0]][0] / ms[name, n][0]:>7.2f}x"
                            for n in counts[1:])
                  + "".join(f"{ms[name, n][1]:>9.2f}" for n in counts))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench.step_vi", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", default="1",
                        help="torch threads; several (1,2): the fused step at each, side by side")
    parser.add_argument("--torch-threads", type=int, default=None,
                        help="with --threads: keep torch on this many threads and give the "
                             "counts to the VI loop alone (trainer.vi_threads)")
    parser.add_argument("--maps", type=int, default=8, help="maps per batch")
    parser.add_argument("--repeats", type=int, default=0,
                        help="timed rounds per size (0: 40 / 20 / 6 for 16 / 28 / 64)")
    parser.add_argument("--sizes", default=",".join(f"{s}:{k}" for s, k in SIZES),
                        help="size:K,... to measure")
    parser.add_argument("--device", default="cpu",
                        help="cpu, or cuda: conv2d and the plain loop on the GPU")
    args = parser.parse_args(argv)
    device = bench_device(args.device)
    try:
        counts = [int(n) for n in args.threads.split(",")]
    except ValueError:
        parser.error(f"--threads={args.threads!r}: must be a count or counts like 1,2")
    if min(counts) < 1:
        parser.error(f"--threads={args.threads!r}: counts must be at least 1")
    sizes = [tuple(int(x) for x in item.split(":")) for item in args.sizes.split(",")]
    if len(counts) > 1:
        if device.type != "cpu":
            parser.error("--threads with several counts times the CPU loop: leave --device out")
        main_threads(sizes, args.maps, args.repeats, counts, args.torch_threads)
        return
    torch.set_num_threads(counts[0])
    if device.type != "cpu":
        main_device(sizes, args.maps, args.repeats, device)
        return
    print(f"VIN training step, {args.maps} maps per batch, {counts[0]} torch thread(s), "
          "median ms per step (interleaved rounds)")
    print(f"{'grid':>6}{'K':>5}{'conv2d':>10}{'autograd':>10}{'fused':>10}"
          f"{'conv2d/fused':>14}{'autograd/fused':>16}  target >= {TARGET:g}x")
    for size, k in sizes:
        repeats = args.repeats or (40 if size <= 16 else 20 if size <= 32 else 6)
        ms = measure(size, k, args.maps, repeats)
        ratio = ms["conv2d"] / ms["fused"]
        verdict = "stretch" if ratio >= STRETCH else "ok" if ratio >= TARGET else "UNDER"
        print(f"{size:>6}{k:>5}{ms['conv2d']:>10.1f}{ms['autograd']:>10.1f}{ms['fused']:>10.1f}"
              f"{ratio:>13.1f}x{ms['autograd'] / ms['fused']:>15.1f}x  {verdict}")


def main_device(sizes, maps: int, repeats: int, device: torch.device) -> None:
    print(f"VIN training step on {device_name(device)}, {maps} maps per batch, median ms per step "
          "(interleaved rounds; the compiled loop is CPU-only, so ours is the plain loop)")
    print(f"{'grid':>6}{'K':>5}{'conv2d':>10}{'autograd':>10}{'conv2d/autograd':>17}")
    for size, k in sizes:
        ms = measure(size, k, maps, repeats or 20, device)
        print(f"{size:>6}{k:>5}{ms['conv2d']:>10.2f}{ms['autograd']:>10.2f}"
              f"{ms['conv2d'] / ms['autograd']:>16.2f}x")


if __name__ == "__main__":
    main()
