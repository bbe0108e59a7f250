"""``python -m hjvin.bench.zero_shot RUN --size 100``: a trained run's planners on larger maps
than they trained on, zero-shot (docs/results/scale.md).

The run's own map kind and moves (``world=gppn_maze``: the GPPN authors' mazes) are drawn at
``--size`` (``--maps`` test maps, the run's seed; cached under the run's ``data.dir`` as any
split), and every planner of the run plans on them with

- a fixed K: ``--k`` (``auto``: twice the longest shortest path among the drawn maps' cells), and
- with ``--converge B``, a K per map by its own convergence: the loop runs B iterations at a
  time and stops where the greedy move is the same at every cell as B iterations before
  (``ValueIteration.until_stable``), at most ``--k`` iterations.

Rows are the evaluation's own (:func:`hjvin.metrics.protocol.evaluate_planners`: success,
violations, %Opt and %Suc over every free cell), beside success and violations over every free
cell binned by shortest-path length (the figure DT-VIN and Highway VIN draw), the K each map
stopped at, and the seconds a map. Written atomically to ``--out`` (JSON), printed as a table.
Inference keeps no autograd graph: its memory does not grow with K.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

BINS = (0, 50, 100, 200, 400, 800, 1600, 3200, 10**9)  # shortest-path moves, [lo, hi)


def bins(outcome: np.ndarray, steps: np.ndarray) -> list[dict]:
    """Success and violation rates of every-cell starts by their shortest-path length."""
    from hjvin.metrics.rollout import SUCCESS, VIOLATION

    out = []
    for lo, hi in zip(BINS, BINS[1:], strict=False):
        at = (steps >= lo) & (steps < hi)
        if at.any():
            out.append({"from": lo, "to": hi, "starts": int(at.sum()),
                        "success": float((outcome[at] == SUCCESS).mean()),
                        "violations": float((outcome[at] == VIOLATION).mean())})
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hjvin.bench.zero_shot",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a training run folder (its metrics.json)")
    p.add_argument("--size", type=int, default=100)
    p.add_argument("--maps", type=int, default=50)
    p.add_argument("--world", default=None,
                   help="another map kind than the run's (e.g. maze: perfect mazes, no wall removed)")
    p.add_argument("--k", default="auto", help="K, or auto: 2 x the longest shortest path")
    p.add_argument("--converge", type=int, default=0,
                   help="also K per map by convergence, checked every this many iterations")
    p.add_argument("--out", type=Path, default=None, help="JSON file for the rows")
    p.add_argument("--batch", type=int, default=1, help="maps planned at a time")
    p.add_argument("--figure", type=Path, default=None,
                   help="PNG: every-cell success against shortest-path length, one line a row")
    args = p.parse_args(argv)
    if args.converge and (args.converge < 2 or args.converge % 2):
        p.error(f"--converge={args.converge}: must be an even number >= 2 (0: off)")
    if not (args.run / "metrics.json").is_file():
        p.error(f"{args.run}: not a training run (no metrics.json)")

    from omegaconf import OmegaConf

    import hjvin.config as C
    from hjvin.core.atomic import write_json_atomic
    from hjvin.data.cache import load_splits
    from hjvin.imitation.lit import load_module
    from hjvin.metrics.protocol import evaluate_planners, every_cell
    from hjvin.metrics.rollout import greedy_outcomes
    from hjvin.planners.contracts import at_k
    from hjvin.planners.networks import Planner
    from hjvin.reporting.run_folder import planner_checkpoints, planner_names

    metrics = json.loads((args.run / "metrics.json").read_text())
    cfg = OmegaConf.create(metrics["config"])
    params = dataclasses.replace(C.data_params(cfg), grid_size=args.size, n_train=1, n_val=1,
                                 n_test=args.maps, **({"world_kind": args.world} if args.world else {}))
    start = time.perf_counter()
    data = load_splits(params, ("test",), cfg.data.dir)["test"]
    cells = every_cell(data)
    longest = int(cells.traj_steps.max())
    k = 2 * longest if args.k == "auto" else int(args.k)
    print(f"{data.n_maps} maps of {args.size}x{args.size} ({params.world_kind}), "
          f"{len(cells.traj_map)} free cells, longest shortest path {longest}, K = {k} "
          f"({time.perf_counter() - start:.0f} s to draw)", flush=True)
    names = planner_names(metrics)
    paths = planner_checkpoints(args.run, metrics)
    nets = {n: load_module(paths[n], "checkpoint").net.eval() for n in names}
    horizon = float(cfg.eval.horizon_factor)
    rows = []
    for mode in ("fixed", *(["converge"] if args.converge else [])):
        for name, net in nets.items():
            planned = at_k(net, k, name)
            if mode == "converge":
                if not isinstance(planned, Planner):
                    continue  # GPPN has no value loop to converge
                planned.converge = args.converge
            began = time.perf_counter()
            policy, ks = plan_maps(planned, data, args.batch)
            seconds = time.perf_counter() - began
            row, = [r for r in evaluate_planners({name: planned}, {"test": data}, horizon)
                    if r["model"] == name]
            outcome = greedy_outcomes(policy, cells, horizon)
            row |= {"mode": mode, "converge": args.converge if mode == "converge" else 0,
                    "seconds_a_map": seconds / data.n_maps, "bins": bins(outcome, cells.traj_steps),
                    "longest_path": longest}
            if mode == "converge":
                row |= {"k_per_map_mean": float(ks.mean()), "k_per_map_max": int(ks.max()),
                        "k_capped": int((ks >= k).sum())}
            rows.append(row)
            print(f"{mode:8s} {row.get('display', name):8s} K {k:5d}  success "
                  f"{100 * row['success_rate']:6.2f}  violations {100 * row['violation_rate']:5.2f}"
                  f"  %Opt {100 * row['gppn_optimal']:6.2f}  %Suc {100 * row['gppn_success']:6.2f}"
                  + (f"  K per map {row['k_per_map_mean']:.0f} (max {row['k_per_map_max']})"
                     if mode == "converge" else "")
                  + f"  {seconds / data.n_maps:.2f} s a map", flush=True)
    if args.figure:
        draw_bins(rows, args.figure, f"{data.n_maps} maps of {args.size}x{args.size} "
                  f"({params.world_kind}), K = {k}")
    if args.out:
        write_json_atomic(args.out, {"run": str(args.run), "size": args.size, "maps": data.n_maps,
                                     "k": k, "rows": rows})
    return 0


def draw_bins(rows: list[dict], path: Path, title: str) -> None:
    """Success against shortest-path length (the bins' lower edges), one line per row."""
    from hjvin.core.atomic import atomic_path
    from hjvin.reporting.pictures import plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for row in rows:
        edges = [b["from"] for b in row["bins"]]
        ax.plot(range(len(edges)), [100 * b["success"] for b in row["bins"]], marker="o",
                linestyle="-" if row["mode"] == "fixed" else ":",
                label=f"{row.get('display', row['model'])} ({row['mode']} K)")
    ax.set_xticks(range(len(edges)), [f">= {e}" for e in edges])
    ax.set(xlabel="shortest path (moves)", ylabel="success over every free cell (%)", title=title,
           ylim=(-2, 102))
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def plan_maps(net, data, batch: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The greedy move at every cell of every map (``N x H x W``), ``batch`` maps at a time, and
    the K each map stopped at (``net.planned_k`` where it converges, else its K)."""
    import torch

    from hjvin.planners.networks import Planner
    from hjvin.worlds.gridworld import network_input

    moves, ks = [], []
    with torch.no_grad():
        for i in range(0, data.n_maps, batch):
            x = torch.from_numpy(network_input(data.obstacles[i:i + batch], data.goals[i:i + batch]))
            moves.append(net.policy_logits(x).argmax(1).numpy())
            ks += (net.planned_k.tolist() if isinstance(net, Planner) and net.converge
                   else [net.k] * len(x))
    return np.concatenate(moves), np.array(ks)


if __name__ == "__main__":
    sys.exit(main())
