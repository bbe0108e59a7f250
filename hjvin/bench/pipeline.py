"""`python -m hjvin.bench data|train|eval|all`: benchmarks that print numbers against their targets.

Each subcommand is a function registered in ``BENCHES`` (``train`` and ``eval`` can join the
same way); ``all`` runs every registered one. Not tests: nothing here fails a build.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time
import tracemalloc
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch
import torch.nn.functional as F

from hjvin.data.cache import load_splits
from hjvin.data.splits import DataParams, generate_split
from hjvin.imitation.batches import MapCollate
from hjvin.metrics.protocol import evaluate_policy
from hjvin.metrics.rollout import greedy_policy
from hjvin.planners.networks import VIN

BENCHES: dict[str, Callable[[argparse.Namespace], None]] = {}

# the issues' targets for the training split (5000 domains): at the default parameters (16x16;
# MB: numpy peak or RSS growth) and at 64x64 (MB: RSS growth, the peak RSS that
# `python -m hjvin.draw` adds to its 40 MB of imports; this process's torch adds ~400 MB more)
DATA_TARGETS = {("train", 16): (3.0, 300.0), ("train", 64): (60.0, 1000.0)}  # (seconds, MB)


def bench(name: str):
    def register(fn):
        BENCHES[name] = fn
        return fn

    return register


def max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def measure_split(split: str, repeats: int, grid_size: int = 16, traced: bool = True) -> dict:
    """Time ``repeats`` generations of one split (no cache), then one more under tracemalloc
    (if ``traced``). Run in a fresh process, so the RSS growth of the first run is this split's
    alone. A ``grid_size`` other than 16: the default parameters at that size, with obstacles
    as conf/data scales them (the same density)."""
    from hjvin.config import obstacles_for_grid

    params = DataParams()
    if grid_size != params.grid_size:
        params = DataParams(grid_size=grid_size, max_obstacles=obstacles_for_grid(grid_size))
    before = max_rss_mb()
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        data = generate_split(params, split)
        times.append(time.perf_counter() - start)
        if i == 0:
            first = {"domains": data.n_maps, "pairs": len(data.pair_map), "draws": data.draws,
                     "rss_growth_mb": max_rss_mb() - before, "peak_rss_mb": max_rss_mb()}
        del data
    peak = None
    if traced:
        tracemalloc.start()  # numpy reports its buffers to tracemalloc
        generate_split(params, split)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return {"split": split, "grid": grid_size, **first, "times": times,
            "median": statistics.median(times), "numpy_peak_mb": peak}


def verdict(value: float, target: float | None) -> str:
    if target is None:
        return "-"
    return f"<= {target:g} {'ok' if value <= target else 'OVER'}"


@bench("data")
def bench_data(args: argparse.Namespace) -> None:
    """Generation of the default train split (5000 maps x 7 paths), the detour split, and the
    train split at a larger grid (``--grid``, 64 by default; 0: not)."""
    p = DataParams()
    print(f"data generation, no cache: {p.grid_size}x{p.grid_size}, "
          f"max_obstacles={p.max_obstacles}, {p.paths_per_domain} paths per domain, "
          f"median of {args.repeats} runs, each split in a fresh process")
    jobs = [("train", args.repeats, 16, True), ("detour", args.repeats, 16, True)]
    if args.grid and args.grid != 16:  # the same density of obstacles
        print(f"{args.grid}x{args.grid}: the same parameters, obstacles at the same density, "
              f"median of {args.grid_repeats} run(s), no tracemalloc run")
        jobs.append(("train", args.grid_repeats, args.grid, False))
    rows = []
    for job in jobs:
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            rows.append(pool.submit(measure_split, *job).result())
    head = (f"{'split':<7}{'grid':>6}{'domains':>8}{'pairs':>9}{'draws':>7}{'median s':>10}  "
            f"{'target':<10}{'numpy peak MB':>14}{'RSS growth MB':>14}{'peak RSS MB':>12}  "
            f"{'target':<10}  runs s")
    print(head)
    for r in rows:
        seconds, megabytes = DATA_TARGETS.get((r["split"], r["grid"]), (None, None))
        memory = r["rss_growth_mb"] if r["numpy_peak_mb"] is None else max(
            r["numpy_peak_mb"], r["rss_growth_mb"])
        numpy_peak = "-" if r["numpy_peak_mb"] is None else f"{r['numpy_peak_mb']:.1f}"
        print(f"{r['split']:<7}{r['grid']:>6}{r['domains']:>8}{r['pairs']:>9}{r['draws']:>7}"
              f"{r['median']:>10.2f}  {verdict(r['median'], seconds):<10}"
              f"{numpy_peak:>14}{r['rss_growth_mb']:>14.1f}{r['peak_rss_mb']:>12.1f}  "
              f"{verdict(memory, megabytes):<10}  "
              + " ".join(f"{t:.2f}" for t in r["times"]))
    train, detour = rows[:2]
    print(f"detour / train time per kept domain: "
          f"{(detour['median'] / detour['domains']) / (train['median'] / train['domains']):.1f}x")


class PerSampleVIN(torch.nn.Module):
    """The public PyTorch VIN's formulation, as the baseline: every (state, action) sample
    carries its own image copy and runs its own value iteration, and each iteration convolves
    cat([R, V]) with cat([q, w]). Same architecture and parameter count as ``modules.VIN``."""

    def __init__(self, net: VIN):
        super().__init__()
        self.net = net

    def forward(self, images, rows, cols):
        n, vi = self.net, self.net.vi
        r = n.r(n.h(images))
        q = vi.q(r)
        v = q.max(1, keepdim=True).values
        kernel = torch.cat([vi.q.weight, vi.w], 1)
        for _ in range(n.k - 1):
            q = F.conv2d(torch.cat([r, v], 1), kernel, padding=1)
            v = q.max(1, keepdim=True).values
        q = F.conv2d(torch.cat([r, v], 1), kernel, padding=1)
        return n.fc(q[torch.arange(len(rows)), :, rows, cols])


def time_steps(step: Callable[[int], int], steps: int, repeats: int) -> float:
    """Median over ``repeats`` of samples/s of ``steps`` optimizer steps (after 3 warm-up)."""
    for i in range(3):
        step(i)
    rates = []
    for _ in range(repeats):
        start, n = time.perf_counter(), 0
        for i in range(steps):
            n += step(i)
        rates.append(n / (time.perf_counter() - start))
    return statistics.median(rates)


@bench("train")
def bench_train(args: argparse.Namespace) -> None:
    """Training-step throughput: batching by map against the public per-sample VIN step."""
    torch.set_num_threads(args.threads)
    data = load_splits(DataParams(), ("train",), args.data_dir)["train"]
    collate = MapCollate(data)
    print(f"VIN training step, 16x16, K=20, l_h=150, RMSprop; {args.threads} torch thread(s); "
          f"median of {args.repeats} runs; {len(data.pair_map)} training pairs in {data.n_maps} maps")
    rng = np.random.default_rng(0)
    rows = []

    def ours(maps_per_batch: int):
        net = VIN(20)
        opt = torch.optim.RMSprop(net.parameters(), lr=0.002, eps=1e-6)
        batches = [collate(rng.choice(data.n_maps, maps_per_batch, replace=False))
                   for _ in range(8)]

        def step(i: int) -> int:
            b = batches[i % len(batches)]
            loss = F.cross_entropy(net(b.images, b.map_index, b.rows, b.cols), b.actions)
            opt.zero_grad()
            loss.backward()
            opt.step()
            return len(b)
        return step

    def per_sample(batch: int = 128):
        model = PerSampleVIN(VIN(20))
        opt = torch.optim.RMSprop(model.parameters(), lr=0.002, eps=1e-6)
        picks = [rng.choice(len(data.pair_map), batch, replace=False) for _ in range(8)]
        images = collate.images  # one copy per sample, as the public VIN's dataset holds them
        samples = [(images[data.pair_map[p]].clone(),
                    torch.from_numpy(data.pair_pos[p, 0].astype(np.int64)),
                    torch.from_numpy(data.pair_pos[p, 1].astype(np.int64)),
                    torch.from_numpy(data.pair_action[p].astype(np.int64))) for p in picks]

        def step(i: int) -> int:
            x, r, c, y = samples[i % len(samples)]
            loss = F.cross_entropy(model(x, r, c), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            return len(y)
        return step

    baseline = time_steps(per_sample(), args.steps, args.repeats)
    rows.append(("per-sample (public VIN), batch 128 samples", baseline))
    for maps in (4, 8, 16, 32):
        rows.append((f"ours, {maps} maps per batch", time_steps(ours(maps), args.steps, args.repeats)))
    print(f"{'variant':<46}{'samples/s':>12}{'vs per-sample':>15}")
    for name, rate in rows:
        print(f"{name:<46}{rate:>12,.0f}{rate / baseline:>14.1f}x")
    print("target: >= 50x the per-sample step")


@bench("eval")
def bench_eval(args: argparse.Namespace) -> None:
    """Rollout evaluation of 1000 16x16 test maps x 7 starts, after one forward pass per map."""
    torch.set_num_threads(args.threads)
    data = load_splits(DataParams(), ("test",), args.data_dir)["test"]
    net = VIN(20)
    start = time.perf_counter()
    policy = greedy_policy(net, data)
    forward = time.perf_counter() - start
    times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        metrics = evaluate_policy(policy, data, 2.0)
        times.append(time.perf_counter() - start)
    print(f"evaluation of {data.n_maps} maps x {len(data.traj_map) // data.n_maps} starts "
          f"({metrics['n_trajectories']} rollouts, {len(data.pair_map)} labelled pairs)")
    print(f"forward pass (Q at every cell of every map): {forward:.2f} s")
    print(f"rollouts + metrics after it: median {statistics.median(times) * 1000:.1f} ms "
          f"(target <= 1000 ms {'ok' if statistics.median(times) <= 1 else 'OVER'})")


@bench("slip")
def bench_slip(args: argparse.Namespace) -> None:
    """Slipping rollouts (``eval.slip``): 1000 16x16 test maps x 7 starts x 32 samples, after
    one forward pass per map."""
    from hjvin.metrics.protocol import expert_table, slip_rng

    torch.set_num_threads(args.threads)
    data = load_splits(DataParams(), ("test",), args.data_dir)["test"]
    start = time.perf_counter()
    policies = {"VIN, untrained": greedy_policy(VIN(20), data)}
    forward = time.perf_counter() - start
    policies["expert (rollouts run to the goal)"] = expert_table(data)
    samples = 32
    print(f"slip evaluation of {data.n_maps} maps x {len(data.traj_map) // data.n_maps} starts x "
          f"{samples} samples ({len(data.traj_map) * samples} rollouts); forward pass "
          f"{forward:.2f} s; median of {args.repeats} runs, rollouts + metrics after it")
    print(f"{'policy':<36}{'slip':>6}{'median ms':>11}{'success':>9}{'violation':>10}  target")
    for slip in (0.1, 0.3):
        for name, policy in policies.items():
            times = []
            for _ in range(args.repeats):
                begin = time.perf_counter()
                m = evaluate_policy(policy, data, 2.0, slip, samples, slip_rng(0, "test"))
                times.append(time.perf_counter() - begin)
            median = statistics.median(times)
            print(f"{name:<36}{slip:>6g}{median * 1000:>11.0f}{m['success_rate']:>9.3f}"
                  f"{m['violation_rate']:>10.3f}  <= 2000 ms {'ok' if median <= 2 else 'OVER'}")
    # the max-reach limit (exact) and the robust filter, each on top of the evaluation above
    from hjvin.metrics.limit import max_reach_row
    from hjvin.metrics.rollout import shielded_policy
    from hjvin.planners.networks import HJVIN

    guard = HJVIN(20)
    for slip in (0.1, 0.3):
        times = []
        for _ in range(args.repeats):
            begin = time.perf_counter()
            m = max_reach_row(data, 2.0, slip)
            times.append(time.perf_counter() - begin)
        median = statistics.median(times)
        print(f"{'max-reach limit (exact)':<36}{slip:>6g}{median * 1000:>11.0f}"
              f"{m['success_rate']:>9.3f}{m['violation_rate']:>10.3f}  <= 10000 ms "
              f"{'ok' if median <= 10 else 'OVER'}")
    for kind, slip in (("robust", None), ("risk", 0.1)):  # risk: its moves read the world's slip
        times = []
        for _ in range(args.repeats):
            begin = time.perf_counter()
            shielded_policy(VIN(20), data, guard, kind, world_slip=slip)
            times.append(time.perf_counter() - begin - forward)
        median = statistics.median(times)
        name = f"{kind} filter (less one forward pass)"
        print(f"{name:<36}{'' if slip is None else slip:>6}{median * 1000:>11.0f}"
              f"{'':>9}{'':>10}  <= 10000 ms {'ok' if median <= 10 else 'OVER'}")


def recipe_run(maps: int, lr: float, opt_name: str, epochs: int, budget_s: float,
               data_dir: str, seed: int = 0, clip: float | None = None,
               w_init: str | None = None, reward_init: str | None = None) -> dict:
    """Train a VIN with the real LightningModule; test accuracy and wall time after each epoch."""
    import lightning as L
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import hjvin.config  # noqa: F401  (resolvers)
    from hjvin.imitation.batches import GridDataModule
    from hjvin.imitation.lit import PlannerModule

    torch.set_num_threads(1)
    conf = str(hjvin.config.CONF)
    overrides = [f"data.batch_size={maps}", f"data.dir={data_dir}"]
    overrides += [f"model.{k}={v}" for k, v in (("w_init", w_init), ("reward_init", reward_init)) if v]
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("config", overrides=overrides)  # unset: the defaults of conf/
    dm = GridDataModule(cfg, ("train", "val", "test"))
    dm.setup()
    test = dm.data["test"]
    log = []
    start = time.perf_counter()

    class Clock(L.Callback):
        def on_train_epoch_end(self, trainer, module):
            acc = evaluate_policy(greedy_policy(module.net, test), test, 2.0)["accuracy"]
            log.append((time.perf_counter() - start, acc))
            if log[-1][0] > budget_s:
                trainer.should_stop = True

    L.seed_everything(seed, verbose=False)
    optim = {"name": opt_name, "lr": lr, "eps": 1e-6, "scheduler": "cosine"}
    net = OmegaConf.to_container(cfg.planner.vin.net, resolve=True)
    module = PlannerModule("vin", net, optim, {"horizon_factor": 2.0, "image_maps": 0}, "VIN")
    trainer = L.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False,
                        limit_val_batches=0, callbacks=[Clock()], accelerator="cpu",
                        gradient_clip_val=clip)
    trainer.fit(module, datamodule=dm)
    hit = next((t for t, a in log if a >= 0.95), None)
    return {"maps": maps, "lr": lr, "optim": opt_name, "seed": seed, "clip": clip, "w_init": w_init,
            "reward_init": reward_init,
            "epochs": len(log), "log": log, "final_acc": log[-1][1],
            "best_acc": max(a for _, a in log), "time_to_95": hit, "seconds": log[-1][0],
            "s_per_epoch": log[-1][0] / len(log)}


def parse_setting(item: str) -> tuple:
    """``maps:lr:optimizer[:seed[:clip[:w_init[:reward_init]]]]``, e.g.
    ``8:0.005:adam:1:none:shift:obstacle``."""
    parts = item.split(":")
    maps, lr, name = int(parts[0]), float(parts[1]), parts[2]
    seed = int(parts[3]) if len(parts) > 3 else 0
    clip = float(parts[4]) if len(parts) > 4 and parts[4] not in ("", "none") else None
    w_init = parts[5] if len(parts) > 5 and parts[5] else None  # None: conf/model default
    reward_init = parts[6] if len(parts) > 6 and parts[6] else None
    return maps, lr, name, seed, clip, w_init, reward_init


@bench("recipe")
def bench_recipe(args: argparse.Namespace) -> None:
    """Training recipe: maps per batch x lr against time to 95 % test accuracy (16x16 VIN)."""
    settings = [parse_setting(item) for item in args.settings.split(",")]
    print(f"VIN stage-1 recipes, 16x16, {args.epochs} epochs cosine-decayed, 1 torch thread per "
          f"run, {args.jobs} runs in parallel, test accuracy after every epoch")
    with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
        runs = [pool.submit(recipe_run, m, lr, name, args.epochs, args.budget, args.data_dir, *rest)
                for m, lr, name, *rest in settings]
        rows = [r.result() for r in runs]
    print(f"{'maps/batch':>10}{'optim':>8}{'lr':>8}{'seed':>5}{'clip':>6}{'w_init':>8}{'r_init':>9}"
          f"{'epochs':>8}"
          f"{'s/epoch':>9}{'final acc':>11}{'best acc':>10}{'time to 95 %':>14}")
    for r in rows:
        hit = f"{r['time_to_95']:.0f} s" if r["time_to_95"] is not None else "not reached"
        print(f"{r['maps']:>10}{r['optim']:>8}{r['lr']:>8g}{r['seed']:>5}{str(r['clip']):>6}"
              f"{r['w_init']:>8}{r['reward_init']:>9}{r['epochs']:>8}{r['s_per_epoch']:>9.1f}"
              f"{r['final_acc']:>11.4f}{r['best_acc']:>10.4f}{hit:>14}")
        print("           accuracy by epoch: "
              + " ".join(f"{a:.3f}@{t:.0f}s" for t, a in r["log"]))
    print("target: 95 % test accuracy within 180 s")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench", description=__doc__)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (median reported)")
    parser.add_argument("--steps", type=int, default=20, help="optimizer steps per timed run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--data-dir", default="outputs/data", help="dataset cache folder")
    parser.add_argument("--grid", type=int, default=64,
                        help="data: also the train split at this grid size (0: not)")
    parser.add_argument("--grid-repeats", type=int, default=1,
                        help="data: timed runs at --grid (median reported)")
    parser.add_argument("--epochs", type=int, default=30, help="recipe: epochs per run")
    parser.add_argument("--budget", type=float, default=600, help="recipe: seconds per run")
    parser.add_argument("--jobs", type=int, default=2, help="recipe: runs in parallel")
    parser.add_argument("--settings", default="4:0.002:rmsprop,8:0.005:rmsprop,16:0.01:rmsprop,"
                        "32:0.01:rmsprop",
                        help="recipe: maps:lr:optimizer[:seed[:clip[:w_init[:reward_init]]]],...")
    sub = parser.add_subparsers(dest="which", required=True)
    for name, fn in BENCHES.items():
        sub.add_parser(name, help=(fn.__doc__ or "").splitlines()[0].replace("%", "%%"))
    sub.add_parser("all", help="every benchmark above but recipe, in turn")
    args = parser.parse_args(argv)
    quick = [name for name in BENCHES if name != "recipe"]  # recipe trains for minutes
    for name in quick if args.which == "all" else [args.which]:
        BENCHES[name](args)

