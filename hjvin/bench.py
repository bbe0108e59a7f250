"""`python -m hjvin.bench data|all`: benchmarks that print numbers against their targets.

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

from hjvin.datasets import DataParams, generate_split

BENCHES: dict[str, Callable[[argparse.Namespace], None]] = {}

# the targets for the training split at the default parameters (5000 16x16 domains)
DATA_TARGETS = {"train": (3.0, 300.0)}  # split: (seconds, MB)


def bench(name: str):
    def register(fn):
        BENCHES[name] = fn
        return fn

    return register


def max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def measure_split(split: str, repeats: int) -> dict:
    """Time ``repeats`` generations of one split (no cache), then one more under tracemalloc.
    Run in a fresh process, so the RSS growth of the first run is this split's alone."""
    params = DataParams()
    before = max_rss_mb()
    times, rss = [], 0.0
    for i in range(repeats):
        start = time.perf_counter()
        data = generate_split(params, split)
        times.append(time.perf_counter() - start)
        if i == 0:
            rss = max_rss_mb() - before
        del data
    tracemalloc.start()  # numpy reports its buffers to tracemalloc
    data = generate_split(params, split)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return {
        "split": split, "domains": data.n_maps, "pairs": len(data.pair_map),
        "draws": data.draws, "times": times, "median": statistics.median(times),
        "numpy_peak_mb": peak, "rss_growth_mb": rss,
    }


def verdict(value: float, target: float | None) -> str:
    if target is None:
        return "-"
    return f"<= {target:g} {'ok' if value <= target else 'OVER'}"


@bench("data")
def bench_data(args: argparse.Namespace) -> None:
    """Generation of the default train split (5000 maps x 7 paths) and the detour split."""
    p = DataParams()
    print(f"data generation, no cache: {p.grid_size}x{p.grid_size}, "
          f"max_obstacles={p.max_obstacles}, {p.paths_per_domain} paths per domain, "
          f"median of {args.repeats} runs, each split in a fresh process")
    rows = []
    for split in ("train", "detour"):
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            rows.append(pool.submit(measure_split, split, args.repeats).result())
    head = (f"{'split':<7}{'domains':>8}{'pairs':>8}{'draws':>7}{'median s':>10}  {'target':<10}"
            f"{'numpy peak MB':>14}{'RSS growth MB':>14}  {'target':<10}  runs s")
    print(head)
    for r in rows:
        seconds, megabytes = DATA_TARGETS.get(r["split"], (None, None))
        memory = max(r["numpy_peak_mb"], r["rss_growth_mb"])
        print(f"{r['split']:<7}{r['domains']:>8}{r['pairs']:>8}{r['draws']:>7}"
              f"{r['median']:>10.2f}  {verdict(r['median'], seconds):<10}"
              f"{r['numpy_peak_mb']:>14.1f}{r['rss_growth_mb']:>14.1f}  "
              f"{verdict(memory, megabytes):<10}  "
              + " ".join(f"{t:.2f}" for t in r["times"]))
    train, detour = rows
    print(f"detour / train time per kept domain: "
          f"{(detour['median'] / detour['domains']) / (train['median'] / train['domains']):.1f}x")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hjvin.bench", description=__doc__)
    parser.add_argument("--repeats", type=int, default=3, help="timed runs (median reported)")
    sub = parser.add_subparsers(dest="which", required=True)
    for name, fn in BENCHES.items():
        sub.add_parser(name, help=(fn.__doc__ or "").splitlines()[0])
    sub.add_parser("all", help="every benchmark above, in turn")
    args = parser.parse_args(argv)
    for name in BENCHES if args.which == "all" else [args.which]:
        BENCHES[name](args)


if __name__ == "__main__":
    main()
