"""``python -m hjvin.bench.step_memory``: the memory and time of one training step (forward and
backward) at a large K, our fused loop against a plain conv2d value iteration under autograd.

One step: a VIN and an HJ-VIN of the thesis recipe's random init (10 Q channels) on ``--batch``
random obstacle maps of ``--size`` (default 35x35, DT-VIN's middle size), the loss a cross
entropy on every cell's logits, then backward. The plain loop keeps autograd's graph of all K
iterations; the fused loop (hjvin/planners/vi_loop.py) keeps each iteration's values and argmax
only; with ``--segment S`` the fused loop also runs checkpointed (``trainer.vi_segment=S``: the
values between segments of S iterations kept, each segment's forward run again in the backward).
Each (loop, K) runs in a fresh process, so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F


def batch(size: int, n: int) -> torch.Tensor:
    from hjvin.worlds.gridworld import generate_maps, network_input

    rng = np.random.default_rng(0)
    obstacles, goals = generate_maps(n, size, max(1, size * size // 5), 2, rng)
    return torch.as_tensor(network_input(obstacles, goals))


def plain_logits(net, x: torch.Tensor, k: int) -> torch.Tensor:
    """VIN the public way, with autograd: conv2d of [R; V] with [q; w], a max, K times."""
    reward = net.reward(x)
    weight = torch.cat([net.vi.q.weight, net.vi.kernel()], 1)
    v = torch.zeros_like(reward)
    for _ in range(k):
        v = F.conv2d(torch.cat([reward, v], 1), weight, padding=1).max(1, keepdim=True).values
    q = F.conv2d(torch.cat([reward, v], 1), weight, padding=1)
    return torch.einsum("bchw,ac->bahw", q, net.fc.weight)


def one(loop: str, planner: str, size: int, n: int, k: int, segment: int = 0,
        warmup: bool = False) -> dict:
    """One step in this process: seconds and peak resident MB (``warmup``: the second step's
    seconds, after the first has loaded the compiled functions)."""
    from hjvin.planners import vi_loop
    from hjvin.planners.networks import HJVIN, VIN

    vi_loop.set_segment(segment if loop == "ckpt" else 0)
    torch.manual_seed(0)
    common = {"k": k, "l_h": 150, "l_q": 10, "w_init": "zeros", "reward_init": "default",
              "fc_init": "random"}
    net = (VIN if planner == "VIN" else HJVIN)(**common)
    x = batch(size, n)
    labels = torch.randint(0, 8, (n, size, size))
    for _ in range(2 if warmup else 1):
        start = time.perf_counter()
        logits = plain_logits(net, x, k) if loop == "plain" else net.policy_logits(x)
        F.cross_entropy(logits, labels).backward()
        seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KB on Linux
    return {"loop": loop, "planner": planner, "k": k, "seconds": seconds, "peak_mb": peak}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hjvin.bench.step_memory",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=35)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--ks", type=int, nargs="+", default=[100, 300, 1000])
    p.add_argument("--plain-max-k", type=int, default=1000,
                   help="the plain loop only up to this K (its graph grows with K)")
    p.add_argument("--segment", type=int, default=0,
                   help="also the fused loop checkpointed in segments of this many iterations")
    p.add_argument("--warmup", action="store_true",
                   help="time a second step, after a first has loaded the compiled functions")
    p.add_argument("--one", nargs=3, metavar=("LOOP", "PLANNER", "K"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        loop, planner, k = args.one
        print(json.dumps(one(loop, planner, args.size, args.batch, int(k), args.segment,
                             args.warmup)))
        return 0
    print(f"one training step, {args.batch} maps of {args.size}x{args.size}, one thread")
    for k in args.ks:
        for loop in ("fused", *(["ckpt"] if args.segment else []), "plain"):
            if loop == "plain" and k > args.plain_max_k:
                continue
            for planner in ("VIN", "HJ-VIN") if loop != "plain" else ("VIN",):
                done = subprocess.run([sys.executable, "-m", "hjvin.bench.step_memory",
                                       "--size", str(args.size), "--batch", str(args.batch),
                                       "--segment", str(args.segment),
                                       *(["--warmup"] if args.warmup else []),
                                       "--one", loop, planner, str(k)],
                                      capture_output=True, text=True, check=True)
                r = json.loads(done.stdout.strip().splitlines()[-1])
                print(f"K = {k:5d}  {loop:5s} {planner:6s}  {r['seconds']:7.2f} s  "
                      f"{r['peak_mb']:8.0f} MB peak", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
