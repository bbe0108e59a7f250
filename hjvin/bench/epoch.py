"""`python -m hjvin.bench.epoch RUN`: where a training epoch's time goes, on a run's own data and
its trained VIN (the stage-1 checkpoint under RUN/vin/checkpoints/).

A fresh VIN (what ``bench.step_vi`` times) has the shift init's exact ties, so its channel max
branches one way almost everywhere; a trained one's does not, and its gradients are dense. The
two time differently, so this times the network the protocol actually trains, on its batches:

- the training step (forward, cross-entropy, backward, optimizer) with each compiled forward
  (``rows``, ``cells``: ``vi_loop.ROW_WIDTH``) and each thread split (VI-loop threads / torch
  threads: 1/1, 2/1, 2/2), interleaved over the rounds so that machine noise hits all alike;
- what one epoch's validation costs besides: a forward over the validation maps (the
  validation steps') and the greedy policy planned once more on the same maps (which the
  validation now keeps from the steps instead), and the rollouts.

Prints the median ms of each, the step's ratio to ``cells``/1/1 (the loop as it was), and an
epoch estimated from them (steps per epoch x step + validation). Not a test: nothing fails.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from omegaconf import OmegaConf

from hjvin.imitation.batches import GridDataModule
from hjvin.imitation.lit import load_module
from hjvin.metrics.protocol import evaluate_policy
from hjvin.metrics.rollout import greedy_policy
from hjvin.planners import vi_loop

MODES = {  # name: (vi_loop.ROW_WIDTH, VI-loop threads, torch threads)
    "cells 1/1": (10**9, 1, 1),
    "rows 1/1": (vi_loop.ROW_WIDTH, 1, 1),
    "rows 2/1": (vi_loop.ROW_WIDTH, 2, 1),
    "rows 2/2": (vi_loop.ROW_WIDTH, 2, 2),
}


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench.epoch", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a training run's folder (its .hydra/config.yaml "
                                                "and vin/checkpoints/best.ckpt)")
    parser.add_argument("--rounds", type=int, default=6, help="timed rounds (after a warm-up)")
    parser.add_argument("--batches", type=int, default=6, help="training batches a round")
    args = parser.parse_args(argv)
    config, checkpoint = args.run / ".hydra" / "config.yaml", args.run / "vin/checkpoints/best.ckpt"
    for path in (config, checkpoint):
        if not path.is_file():
            parser.error(f"{path}: not found (RUN must be a training run's folder with a VIN)")
    cfg = OmegaConf.load(config)
    module = load_module(checkpoint)
    net = module.net.train()
    dm = GridDataModule(cfg)
    dm.setup()
    batches = [b for _, b in zip(range(args.batches), dm.train_dataloader(), strict=False)]
    opt = torch.optim.Adam(net.parameters(), lr=1e-12)  # the step's cost, not its progress

    def step(batch):
        loss = F.cross_entropy(net(batch.images, batch.map_index, batch.rows, batch.cols),
                               batch.actions)
        opt.zero_grad()
        loss.backward()
        opt.step()

    before = torch.get_num_threads(), vi_loop.ROW_WIDTH
    times: dict[str, list[float]] = {m: [] for m in MODES}
    try:
        for rnd in range(args.rounds + 1):  # round 0: warm-up (and numba's compilation)
            for name, (width, vi, threads) in MODES.items():
                vi_loop.ROW_WIDTH = width
                vi_loop.set_threads(vi)
                torch.set_num_threads(threads)
                for batch in batches:
                    t = timed(lambda b=batch: step(b))
                    if rnd:
                        times[name].append(t * 1000)
        vi_loop.ROW_WIDTH = before[1]
        vi_loop.set_threads(2)
        torch.set_num_threads(1)
        val = dm.data["val"]
        with torch.no_grad():
            net.eval()
            forward = timed(lambda: [net(b.images, b.map_index, b.rows, b.cols)
                                     for b in dm.val_dataloader()])
        policy = greedy_policy(net, val)
        again = timed(lambda: greedy_policy(net, val))
        rollouts = timed(lambda: evaluate_policy(policy, val, cfg.eval.horizon_factor))
    finally:
        torch.set_num_threads(before[0])
        vi_loop.ROW_WIDTH = before[1]
        vi_loop.set_threads(0)
    size, steps = val.obstacles.shape[1], len(dm.train_dataloader())
    print(f"{size}x{size}, K = {net.k}, {len(batches[0].maps)} maps a batch, {steps} steps an "
          f"epoch; median ms a training step (compiled forward, VI-loop threads / torch threads):")
    base = statistics.median(times["cells 1/1"])
    for name, t in times.items():
        ms = statistics.median(t)
        print(f"  {name:<10} {ms:8.1f} ms  {base / ms:5.2f}x  an epoch's steps {ms * steps / 1000:6.1f} s")
    print(f"validation on {val.n_maps} maps (rows, 2/1): the steps' forward {forward:.2f} s, the "
          f"greedy policy planned again {again:.2f} s (no longer run), rollouts {rollouts:.2f} s")


if __name__ == "__main__":
    main()
