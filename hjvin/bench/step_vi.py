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

Prints median milliseconds per step and the ratios to ``conv2d``; the target is ``fused`` at
least 3x faster than ``conv2d`` at every size (5x the stretch). Not a test: nothing fails.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F

from hjvin.data.splits import DataParams, generate_split
from hjvin.imitation.batches import MapCollate
from hjvin.planners.networks import VIN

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


def steps(size: int, k: int, maps: int, seed: int = 0) -> dict:
    """The three training steps on the same batch of ``maps`` generated maps."""
    params = DataParams(seed=seed, grid_size=size, n_train=maps,
                        max_obstacles=max(1, round(50 * (size / 16) ** 2)))
    batch = MapCollate(generate_split(params, "train"))(np.arange(maps))
    torch.manual_seed(seed)
    net = VIN(k)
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

    return {"conv2d": train(public), "autograd": train(ours(False)), "fused": train(ours(True))}


def measure(size: int, k: int, maps: int, repeats: int) -> dict[str, float]:
    """Median ms per step of each variant, interleaved over ``repeats`` rounds."""
    fns = steps(size, k, maps)
    for fn in fns.values():  # warm-up
        fn()
        fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) * 1000 for name, t in times.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench.step_vi", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--maps", type=int, default=8, help="maps per batch")
    parser.add_argument("--repeats", type=int, default=0,
                        help="timed rounds per size (0: 40 / 20 / 6 for 16 / 28 / 64)")
    parser.add_argument("--sizes", default=",".join(f"{s}:{k}" for s, k in SIZES),
                        help="size:K,... to measure")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    sizes = [tuple(int(x) for x in item.split(":")) for item in args.sizes.split(",")]
    print(f"VIN training step, {args.maps} maps per batch, {args.threads} torch thread(s), "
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


if __name__ == "__main__":
    main()
