"""Thesis figures 3.1, 4.1, 4.2 from one trained run, and the sweep plots from every metrics.json.

Usage: python -m hjvin.figures [ROOT ...] [--out DIR] [--run RUN_DIR] [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from matplotlib.colors import TwoSlopeNorm
from matplotlib.lines import Line2D
from omegaconf import OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers a saved config may name)
from hjvin import tables
from hjvin.gridworld import DELTAS, network_input
from hjvin.plots import OUTCOME, draw_map, draw_path, expert_table, paths_of, plt, subset
from hjvin.rollout import SUCCESS, VIOLATION, greedy_policy

SEARCHED_MAPS = 200  # instances for figs. 4.1/4.2 are chosen among the first maps of a split
COLORS = {"expert": "tab:blue", "hjvin": "tab:green", "vin": "tab:orange"}
SPLIT_STYLE = {"test": "-", "detour": "--"}
SWEEP_METRICS = (("accuracy", "Testing accuracy"), ("success_rate", "Success rate"),
                 ("violation_rate", "Safety violation rate"))
TRAIN_HINT = "python -m hjvin.train +experiment=case1"


def save(fig, path: Path) -> Path:
    """PNG beside the target, then renamed: a reader never sees half an image."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=150, bbox_inches="tight")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    finally:
        plt.close(fig)
    print(path)
    return path


# ---------------------------------------------------------------- which run, its nets and data

def run_problem(run_dir: Path) -> str | None:
    """Why `run_dir` cannot provide figs. 3.1/4.1/4.2, or None if it can."""
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError) as err:
        return f"no readable metrics.json ({err.__class__.__name__})"
    models = {row.get("model") for row in metrics.get("results") or []}
    if metrics.get("status") != "ok" or not {"vin", "hjvin"} <= models:
        return "not an ok run with both vin and hjvin results"
    missing = [k for k in ("vin", "hjvin") if not (run_dir / k / "checkpoints/best.ckpt").is_file()]
    return f"no {' or '.join(missing)}/checkpoints/best.ckpt" if missing else None


def pick_run(roots: Sequence[str]) -> Path | None:
    """The newest usable run below `roots` ("finished" in metrics.json), 16x16 ones first."""
    best, best_key = None, None
    for path in tables.find_metrics(roots):
        if run_problem(path.parent) is not None:
            continue
        metrics = json.loads(path.read_text())
        key = (metrics["config"].get("data", {}).get("grid_size") == 16, metrics.get("finished") or "")
        if best_key is None or key > best_key:
            best, best_key = path.parent, key
    return best


def load_run(run_dir: Path, data_dir: str | None = None):
    """(config, {"vin": net, "hjvin": net}, {"test": GridData, "detour": GridData})."""
    from hjvin.datamodule import GridDataModule
    from hjvin.lit import load_module

    cfg = OmegaConf.create(json.loads((run_dir / "metrics.json").read_text())["config"])
    if data_dir:
        cfg.data.dir = data_dir
    nets = {k: load_module(run_dir / k / "checkpoints/best.ckpt").net.eval() for k in ("vin", "hjvin")}
    dm = GridDataModule(cfg, splits=("test", "detour"))
    dm.setup()
    return cfg, nets, dm.data


# ---------------------------------------------------------------- fig. 3.1: R and l on one map

def fig_reward(nets: dict, data, map_index: int, start) -> plt.Figure:
    sub = subset(data, [map_index])
    images = torch.from_numpy(network_input(sub.obstacles, sub.goals))
    with torch.no_grad():
        reward = nets["vin"].plan(images)["reward"][0, 0].numpy()
        l_margin = nets["hjvin"].plan(images)["l"][0, 0].numpy()
    obstacles, goal = sub.obstacles[0], sub.goals[0]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    draw_map(axes[0], obstacles, goal, f"grid world (test map {map_index})")
    axes[0].plot(start[1], start[0], "o", color="white", markersize=9, markeredgecolor="k")
    axes[0].legend(handles=_markers(violation=False), fontsize=8, loc="upper left",
                   bbox_to_anchor=(0, -0.02), ncol=3, frameon=False)
    low, high = min(l_margin.min(), -1e-6), max(l_margin.max(), 1e-6)
    panels = ((reward, "viridis", None, None, "stage-1 VIN: learned reward R"),
              (l_margin, "RdBu", TwoSlopeNorm(0.0, low, high), [low, low / 2, 0, high / 2, high],
               "HJ-VIN: safety margin l  (red, l < 0: failure)"))
    for ax, (image, cmap, norm, ticks, title) in zip(axes[1:], panels, strict=True):
        shown = ax.imshow(image, cmap=cmap, norm=norm, interpolation="nearest")
        draw_outlines(ax, obstacles)
        ax.plot(goal[1], goal[0], marker="*", color="gold", markersize=12, markeredgecolor="k")
        ax.set_title(title, fontsize=9)
        ax.set(xticks=[], yticks=[])
        fig.colorbar(shown, ax=ax, fraction=0.046, ticks=ticks, format="%.3g")
    fig.suptitle("Fig. 3.1: a grid world (left) and what the networks make of it "
                 "(black lines: obstacle outlines)", fontsize=10)
    return fig


def draw_outlines(ax, obstacles: np.ndarray, upsample: int = 8) -> None:
    """Obstacle borders along cell edges (a contour of the upsampled map keeps the corners)."""
    fine = np.kron(obstacles.astype(float), np.ones((upsample, upsample)))
    grid = (np.arange(fine.shape[0]) + 0.5) / upsample - 0.5, (np.arange(fine.shape[1]) + 0.5) / upsample - 0.5
    ax.contour(grid[1], grid[0], fine, levels=[0.5], colors="k", linewidths=0.8)


# ---------------------------------------------------------------- figs. 4.1 / 4.2: rollouts

def _markers(violation: bool = True) -> list[Line2D]:
    marks = [Line2D([], [], ls="", marker="o", color="white", mec="k", ms=8, label="start"),
             Line2D([], [], ls="", marker="*", color="gold", mec="k", ms=12, label="goal"),
             Line2D([], [], ls="", marker="s", color="dimgray", ms=9, label="obstacle")]
    if violation:
        marks.append(Line2D([], [], ls="", marker="X", color="red", mec="k", ms=10,
                            label="violation (cell it tried to enter)"))
    return marks


def rollouts(nets: dict, data, horizon_factor: float):
    """Greedy and expert rollouts with paths on the first SEARCHED_MAPS maps of a split."""
    sub = subset(data, range(min(SEARCHED_MAPS, data.n_maps)))
    policies = {k: greedy_policy(net, sub) for k, net in nets.items()}
    runs = {k: paths_of(policy, sub, horizon_factor) for k, policy in policies.items()}
    runs["expert"] = paths_of(expert_table(sub), sub, horizon_factor)
    return sub, policies, runs


def first_per_map(sub, candidates: np.ndarray, wanted: int = 2) -> list[int]:
    """The first trajectory of each of the first `wanted` maps among `candidates`."""
    chosen, maps = [], set()
    for t in candidates:
        if int(sub.traj_map[t]) not in maps:
            chosen.append(int(t))
            maps.add(int(sub.traj_map[t]))
        if len(chosen) == wanted:
            break
    return chosen


def fig_rollouts(sub, policies: dict, runs: dict, trajs: list[int], title: str) -> plt.Figure:
    """Top row HJ-VIN, bottom row VIN, one column per trajectory, against the expert path."""
    fig, axes = plt.subplots(2, len(trajs), figsize=(4.2 * len(trajs), 8.4), squeeze=False)
    for row, kind in enumerate(("hjvin", "vin")):
        name = tables.MODELS[kind]
        for col, t in enumerate(trajs):
            ax, m = axes[row, col], int(sub.traj_map[t])
            ro = runs[kind]
            outcome = OUTCOME[int(ro.outcome[t])]
            draw_map(ax, sub.obstacles[m], sub.goals[m],
                     f"{name}: {outcome} ({int(ro.steps[t])} moves, expert {int(sub.traj_steps[t])})")
            # the expert wide and pale underneath, so a network path on top of it stays visible
            draw_path(ax, runs["expert"].paths[t], COLORS["expert"], "expert", linewidth=6, alpha=0.45)
            draw_path(ax, ro.paths[t], COLORS[kind], name, "--")
            if ro.outcome[t] == VIOLATION:
                r, c = ro.paths[t][-1]
                dr, dc = DELTAS[policies[kind][m, r, c]]
                ax.plot(c + dc, r + dr, "X", color="red", markersize=16, markeredgecolor="k")
            (r, c), (gr, gc) = sub.traj_start[t], sub.goals[m]  # both again, above the paths
            ax.plot(c, r, "o", color="white", markersize=9, markeredgecolor="k")
            ax.plot(gc, gr, "*", color="gold", markersize=14, markeredgecolor="k")
        axes[row, 0].set_ylabel(name, fontsize=12)
    paths = [Line2D([], [], color=COLORS[k], ls=ls, lw=w, alpha=a, label=tables.MODELS[k] + s)
             for k, ls, w, a, s in (("expert", "-", 6, 0.45, " path"), ("hjvin", "--", 2, 1, " greedy"),
                                    ("vin", "--", 2, 1, " greedy"))]
    shown_violation = any(runs[k].outcome[t] == VIOLATION for k in ("hjvin", "vin") for t in trajs)
    fig.legend(handles=paths + _markers(shown_violation), loc="lower center", ncol=4, fontsize=9,
               frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.97))
    return fig


def trajectory_figures(run_dir: Path, out: Path, data_dir: str | None) -> list[Path]:
    cfg, nets, data = load_run(run_dir, data_dir)
    factor = float(cfg.eval.horizon_factor)
    size = int(cfg.data.grid_size)
    written = []

    sub, policies, runs = rollouts(nets, data["test"], factor)
    long_enough = np.flatnonzero(sub.traj_steps >= 3 * size // 4)  # a path worth looking at
    trajs = first_per_map(sub, long_enough) or first_per_map(sub, np.arange(len(sub.traj_map)))
    fig = fig_reward(nets, data["test"], int(sub.traj_map[trajs[0]]), sub.traj_start[trajs[0]])
    written.append(save(fig, out / "fig_3_1_reward.png"))
    maps = ", ".join(str(int(sub.traj_map[t])) for t in trajs)
    title = (f"Fig. 4.1: general case, {size}x{size} test maps {maps}\n(the first with an expert "
             f"path of at least {3 * size // 4} moves; run {run_dir.name})")
    written.append(save(fig_rollouts(sub, policies, runs, trajs, title), out / "fig_4_1_general.png"))

    sub, policies, runs = rollouts(nets, data["detour"], factor)
    vin, hj = runs["vin"].outcome, runs["hjvin"].outcome
    wanted = np.flatnonzero((vin == VIOLATION) & (hj == SUCCESS))
    trajs = first_per_map(sub, wanted)
    why = f"the first where VIN violates and HJ-VIN succeeds, among the first {sub.n_maps}"
    if len(trajs) < 2:  # fewer such cases: fill with the first detour maps
        trajs = first_per_map(sub, np.concatenate([wanted, np.arange(len(sub.traj_map))]))
        why = (f"{len(wanted)} trajectories of the first {sub.n_maps} maps have VIN violate and "
               "HJ-VIN succeed; the rest are the first detour maps")
    maps = ", ".join(str(int(sub.traj_map[t])) for t in trajs)
    title = f"Fig. 4.2: detour case, {size}x{size} detour maps {maps}\n({why}; run {run_dir.name})"
    written.append(save(fig_rollouts(sub, policies, runs, trajs, title), out / "fig_4_2_detour.png"))
    return written


# ---------------------------------------------------------------- sweep plots

def sweep_figures(roots: Sequence[str], out: Path) -> list[Path]:
    """sweep_<key>.png for every SWEEP_KEY with several values among ok runs that agree on
    every other varying config key (so a grid sweep, where K follows the size, makes no K plot)."""
    df, _ = tables.load_runs(roots)
    ok = df[(df["status"] == "ok") & df["model"].isin(["vin", "hjvin"])]
    if ok.empty:
        return []
    config_keys = [c for c in ok.columns if c not in (*tables.RUN_COLUMNS, *tables.RESULT_COLUMNS)]
    varying = tables.varying_keys(ok.drop_duplicates("run_dir")[config_keys].to_dict("records"))
    stats = tables.aggregate(ok, varying)
    written = []
    for key in (k for k in tables.SWEEP_KEYS if k in varying):
        others = [k for k in varying if k != key]
        context = stats[others].apply(lambda r: ", ".join(f"{k}={tables._text(v)}"
                                                          for k, v in r.items()), axis=1)
        stats = stats.assign(_context=context, _x=pd.to_numeric(stats[key], errors="coerce"))
        spread = stats.groupby("_context")["_x"].agg(["nunique", "size"])
        best = spread.sort_values(["nunique", "size"], ascending=False).index[0]
        rows = stats[stats["_context"] == best].sort_values("_x")
        if rows["_x"].nunique() > 1:
            written.append(save(sweep_figure(rows, key, best), out / f"sweep_{key.split('.')[-1]}.png"))
    return written


def sweep_figure(rows: pd.DataFrame, key: str, context: str) -> plt.Figure:
    fig, axes = plt.subplots(1, len(SWEEP_METRICS), figsize=(4.2 * len(SWEEP_METRICS), 3.6))
    for (model, split), line in rows.groupby(["model", "split"], sort=False):
        for ax, (metric, _) in zip(axes, SWEEP_METRICS, strict=True):
            ax.errorbar(line["_x"], 100 * line[f"{metric}_mean"],
                        yerr=100 * line[f"{metric}_std"].fillna(0.0), color=COLORS[model],
                        ls=SPLIT_STYLE.get(split, ":"), marker="o", capsize=3,
                        label=f"{tables.MODELS[model]}, {split}")
    for ax, (_, label) in zip(axes, SWEEP_METRICS, strict=True):
        ax.set(xlabel=key, ylabel=f"{label} (%)", title=label, xticks=sorted(rows["_x"].unique()))
        ax.grid(alpha=0.3)
    seeds = f"n = {int(rows['n'].min())}-{int(rows['n'].max())} seeds"
    fig.suptitle(f"Sweep over {key}: mean ± std over seeds ({seeds})"
                 + (f"; fixed {context}" if context else ""), fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hjvin.figures",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="*", default=["outputs"], metavar="ROOT",
                        help="folders searched recursively for metrics.json (default: outputs)")
    parser.add_argument("--out", help="output folder (default: <first ROOT>/figures)")
    parser.add_argument("--run", help="the run folder for figs. 3.1/4.1/4.2 (default: newest)")
    parser.add_argument("--data-dir", help="data cache folder (default: the run's data.dir)")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.roots[0]) / "figures"
    if args.run and (problem := run_problem(Path(args.run))):
        print(f"--run={args.run!r}: {problem}")
        return 2
    run_dir = Path(args.run) if args.run else pick_run(args.roots)
    written = []
    if run_dir is None:
        print(f"No run with VIN and HJ-VIN checkpoints under {', '.join(args.roots)}; make one "
              f"with `{TRAIN_HINT}`. Skipping figs. 3.1, 4.1, 4.2.")
    else:
        written += trajectory_figures(run_dir, out, args.data_dir)
    written += sweep_figures(args.roots, out)
    return 0 if written else 1


if __name__ == "__main__":
    sys.exit(main())
