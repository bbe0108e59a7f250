"""``python -m hjvin.bench.plan_time``: planning (inference) on one large map at a large K, our
loop against a plain conv2d value iteration, and the peak memory at two K.

For each setting (grid size, K; default 100x100 at K = 2000, the scale DT-VIN plans at), one
random obstacle map, a VIN and an HJ-VIN of the thesis recipe's random init (timing does not
depend on the weights): ``policy_logits`` under ``torch.no_grad``, median of ``--repeats`` runs,
beside ``conv2d``: ``conv2d(cat[R, V], [q; w])`` and a max, K times, the public way, with the
same weights. Peak resident memory is measured in a fresh process per K (``--memory``), so that
one K's buffers do not hide another's: without an autograd graph, memory should not grow with K.
Each row also gives the loop's GFLOP/s (:func:`vi_flops`) beside a float32 matmul's on the same
threads, this CPU's dense peak.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F


def nets(size: int, k: int):
    from hjvin.planners.networks import HJVIN, VIN

    torch.manual_seed(0)
    common = {"k": k, "l_h": 150, "l_q": 10, "w_init": "zeros", "reward_init": "default",
              "fc_init": "random"}
    return {"VIN": VIN(**common), "HJ-VIN": HJVIN(**common)}


def one_map(size: int) -> torch.Tensor:
    from hjvin.worlds.gridworld import generate_maps, network_input

    rng = np.random.default_rng(0)
    obstacles, goals = generate_maps(1, size, max(1, size * size // 5), 2, rng)
    return torch.as_tensor(network_input(obstacles, goals))


@torch.no_grad()
def conv2d_plan(net, x: torch.Tensor, k: int) -> torch.Tensor:
    """Value iteration the public way: per step, conv2d of [R; V] with [q; w], max over channels."""
    reward = net.reward(x)
    weight = torch.cat([net.vi.q.weight, net.vi.kernel()], 1)  # l_q x 2 x 3 x 3
    v = torch.zeros_like(reward)
    for _ in range(k):
        q = F.conv2d(torch.cat([reward, v], 1), weight, padding=1)
        v = q.max(1, keepdim=True).values
    return F.conv2d(torch.cat([reward, v], 1), weight, padding=1)


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def vi_flops(net, size: int, k: int) -> float:
    """The multiply-adds of K value-iteration steps, counted as 2 FLOPs each: per step and
    cell, every Q channel reads 9 taps of V (the conv(R, q) term is computed once), then a max
    over the channels (not counted)."""
    return 2.0 * net.vi.q.out_channels * 9 * size * size * k


def matmul_gflops(n: int = 1024, repeats: int = 5) -> float:
    """This CPU's float32 matmul rate on the current torch threads (GFLOP/s, median): the
    peak a dense kernel can reach here, to read the VI loop's rate against."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    return 2.0 * n ** 3 / timed(lambda: torch.mm(a, b), repeats) / 1e9


def peak_mb(size: int, k: int) -> float:
    """Peak resident memory (MB) of a fresh process that plans once with each net (one thread)."""
    done = subprocess.run([sys.executable, "-m", "hjvin.bench.plan_time", "--size", str(size),
                           "--k", str(k), "--peak"], capture_output=True, text=True, check=True)
    return float(done.stdout.split()[-1])


def plan_once(size: int, k: int) -> float:
    torch.set_num_threads(1)
    x = one_map(size)
    with torch.no_grad():
        for net in nets(size, k).values():
            net.policy_logits(x)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m hjvin.bench.plan_time", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=100)
    p.add_argument("--k", type=int, default=2000)
    p.add_argument("--threads", default="1,2", help="torch threads to time, comma-separated")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--memory", default="500,2000", help="the K at which to measure peak memory")
    p.add_argument("--peak", action="store_true", help=argparse.SUPPRESS)  # the child of peak_mb
    args = p.parse_args(argv)
    if args.peak:
        print(plan_once(args.size, args.k))
        return
    from hjvin.planners.vi_loop import set_threads

    x = one_map(args.size)
    results = []
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        set_threads(threads)
        for name, net in nets(args.size, args.k).items():
            with torch.no_grad():
                net.policy_logits(x)  # compile and warm up
                ours = timed(lambda net=net: net.policy_logits(x), args.repeats)
            row = {"net": name, "threads": threads, "size": args.size, "k": args.k,
                   "ours_s": ours, "gflops": vi_flops(net, args.size, args.k) / ours / 1e9}
            if name == "VIN":
                row["conv2d_s"] = timed(lambda net=net: conv2d_plan(net, x, args.k), args.repeats)
                row["ratio"] = row["conv2d_s"] / ours
            results.append(row)
            print(json.dumps(row))
        print(json.dumps({"threads": threads, "matmul_gflops": matmul_gflops()}))
    for k in (int(v) for v in args.memory.split(",")):
        print(json.dumps({"peak_mb": round(peak_mb(args.size, k)), "size": args.size, "k": k}))
    print(f"(this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB peak)")


if __name__ == "__main__":
    main()
