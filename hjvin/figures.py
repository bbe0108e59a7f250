"""Thesis figures 3.1, 4.1, 4.2 from one trained run, and the sweep plots (and the slip sweep's)
from every metrics.json.

Usage: python -m hjvin.figures [ROOT ...] [--out DIR] [--run RUN_DIR] [--data-dir DIR] [--merge]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from matplotlib.colors import TwoSlopeNorm
from matplotlib.lines import Line2D
from omegaconf import OmegaConf

import hjvin.config  # noqa: F401  (registers the resolvers a saved config may name)
from hjvin.core.atomic import atomic_path
from hjvin.core.errors import ConfigError
from hjvin.data.splits import GridData
from hjvin.metrics.protocol import expert_table
from hjvin.metrics.rollout import OUTCOME_NAMES, SUCCESS, VIOLATION, greedy_policy
from hjvin.metrics.schema import (
    EXPERT,
    HEADLINE,
    LIMIT,
    METRIC,
    ORACLE,
    REFERENCES,
    SHIELD_SUFFIX,
)
from hjvin.reporting import collect, under_slip
from hjvin.reporting.pictures import GRID_ANCHORS, draw_map, draw_path, paths_of, plt, subset
from hjvin.reporting.run_folder import planner_checkpoints, planner_names
from hjvin.reporting.specs import spec_for, table_sweeps
from hjvin.worlds.gridworld import DELTAS, network_input

SEARCHED_MAPS = 200  # figs. 4.1/4.2 choose their instances among the first maps of a split
EXPERT_COLOR = "tab:blue"
PALETTE = ("tab:orange", "tab:green", "tab:purple", "tab:red", "tab:brown", "tab:pink")
EXPERT_LINE = {"linewidth": 6, "alpha": 0.45}  # wide and pale: a network path on top stays visible
SPLIT_STYLE = {"test": "-", "detour": "--"}
SWEEP_METRICS = tuple((m, METRIC[m].display) for m in HEADLINE)
TICK_NAMES = {"model.k": "K", "data.max_obstacles": "obstacles"}  # keys that follow the swept one
AXIS_NAMES = {"model.k": "K (value-iteration steps)", "model.lam": "λ (HJ discount)",
              "data.grid_size": "grid size", "eval.slip": "slip probability p",
              "data.max_obstacles": "obstacles a map"}  # a swept key's axis label
TRAIN_HINT = "python -m hjvin.train +experiment=case1"


def two_sided_ticks(low: float, high: float) -> list[float]:
    """Round colorbar ticks for a scale from ``low`` < 0 to ``high`` > 0 around 0 (a margin's):
    a couple a side, at round numbers, with 0 itself."""
    from matplotlib.ticker import MaxNLocator

    below = [t for t in MaxNLocator(2).tick_values(low, 0.0) if low <= t < 0]
    above = [t for t in MaxNLocator(3).tick_values(0.0, high) if 0 < t <= high]
    return [*below, 0.0, *above]


def save(fig, path: Path, source: str | None = None) -> Path:
    """The figure as PNG (200 dpi) and as PDF beside it, each written beside its target and then
    renamed: a reader never sees half an image. ``source`` (the run or sweep drawn) goes into
    the PDF's metadata and the PNG's text chunk, not into any title."""
    meta = {"Creator": "hjvin", **({"Subject": source} if source else {})}
    try:
        for suffix, dpi in ((".png", 200), (".pdf", None)):
            target = path.with_suffix(suffix)
            info = meta if suffix == ".pdf" else {"Software": "hjvin",
                                                   **({"Source": source} if source else {})}
            with atomic_path(target) as tmp:
                fig.savefig(tmp, format=suffix[1:], dpi=dpi, bbox_inches="tight", metadata=info)
    finally:
        plt.close(fig)
    print(path)
    return path


# ---------------------------------------------------------------- the run behind figs. 3.1-4.2

def run_problem(run_dir: Path) -> str | None:
    """Why `run_dir` cannot provide figs. 3.1/4.1/4.2, or None if it can."""
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError, RecursionError) as err:  # RecursionError: nested too deep
        return f"no readable metrics.json ({type(err).__name__})"
    if not isinstance(metrics, dict):
        return "metrics.json is not a JSON object"
    models = planner_names(metrics)
    if metrics.get("status") != "ok" or not models:
        return "not an ok run with planner results"
    try:
        found = planner_checkpoints(run_dir, metrics)
    except ConfigError as err:  # a source VIN gone or changed: say so; else nothing is there
        why = str(err).partition(": ")[2]
        if "stage2.vin_checkpoint" in why or "no longer the file" in why:
            return why
        found = {}
    missing = [k for k in models if k not in found]
    return (f"no best checkpoint of {' or '.join(missing)} (<planner>/done.json)" if missing
            else None)


def checkpoint_problems(roots: Sequence[str]) -> list[str]:
    """``RUN: why`` for each finished run below ``roots`` whose planners' checkpoints are missing
    or changed (not the runs that are unfinished or unreadable: those are no run to draw)."""
    out = []
    for path in collect.find_metrics(roots):
        why = run_problem(path.parent)
        if why and not why.startswith(("no readable", "not an ok run", "metrics.json is not")):
            out.append(f"{path.parent}: {why}")
    return out


def pick_run(roots: Sequence[str]) -> Path | None:
    """The newest usable run below `roots` ("finished" in metrics.json), 16x16 ones first."""
    usable = [p.parent for p in collect.find_metrics(roots) if run_problem(p.parent) is None]

    def rank(run_dir: Path) -> tuple:
        metrics = json.loads((run_dir / "metrics.json").read_text())
        grid = (metrics.get("config") or {}).get("data", {}).get("grid_size")
        return grid == 16, metrics.get("finished") or ""

    return max(usable, key=rank, default=None)


@dataclass
class RunPlanners:
    """The trained planners of one run, in its order, with how figures name and colour them."""

    nets: dict  # name -> nn.Module (eval mode)
    display: dict  # name -> display name
    roles: dict  # name -> scratch | transfer

    def color(self, name: str) -> str:
        return EXPERT_COLOR if name == EXPERT else PALETTE[list(self.nets).index(name) % len(PALETTE)]


def load_run(run_dir: Path, data_dir: str | None = None):
    """(config, RunPlanners, {"test": GridData, "detour": GridData})."""
    from hjvin.imitation.batches import GridDataModule
    from hjvin.imitation.lit import load_module

    metrics = json.loads((run_dir / "metrics.json").read_text())
    cfg = OmegaConf.create(metrics["config"])
    if data_dir:
        cfg.data.dir = data_dir
    names = planner_names(metrics)
    paths = planner_checkpoints(run_dir, metrics)
    modules = {k: load_module(paths[k], "checkpoint") for k in names}
    nets = RunPlanners({k: m.net.eval() for k, m in modules.items()},
                       {k: m.display for k, m in modules.items()},
                       {k: OmegaConf.select(cfg, f"planner.{k}.role", default="scratch")
                        for k in names})
    dm = GridDataModule(cfg, splits=("test", "detour"))
    dm.setup()
    return cfg, nets, dm.data


# ---------------------------------------------------------------- fig. 3.1: R and l on one map

def fig_reward(nets: RunPlanners, data: GridData, map_index: int, start) -> plt.Figure | None:
    """The map, a reward planner's reward image R and a margin planner's safety margin l
    (sign-centred colours): stage-1 VIN and HJ-VIN. None if the run has no such pair."""
    sub = subset(data, [map_index])
    images = torch.from_numpy(network_input(sub.obstacles, sub.goals))
    with torch.no_grad():
        planned = {k: net.plan(images) for k, net in nets.nets.items()}
    with_l = [k for k, out in planned.items() if "l" in out]
    with_r = [k for k, out in planned.items() if "reward" in out and "l" not in out]
    if not with_l or not with_r:
        return None
    reward = planned[with_r[0]]["reward"][0, 0].numpy()
    l_margin = planned[with_l[0]]["l"][0, 0].numpy()
    obstacles, goal = sub.obstacles[0], sub.goals[0]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    draw_map(axes[0], obstacles, goal, f"grid world (test map {map_index})")
    axes[0].plot(start[1], start[0], "o", color="white", markersize=9, markeredgecolor="k")
    axes[0].legend(handles=markers(violation=False), fontsize=8, loc="upper left",
                   bbox_to_anchor=(0, -0.02), ncol=3, frameon=False)
    low, high = min(l_margin.min(), -1e-6), max(l_margin.max(), 1e-6)
    panels = ((reward, "viridis", None, None, f"{nets.display[with_r[0]]}: learned reward R"),
              (l_margin, "RdBu", TwoSlopeNorm(0.0, low, high), two_sided_ticks(low, high),
               f"{nets.display[with_l[0]]}: safety margin l  (red, l < 0: failure)"))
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
    rows, cols = ((np.arange(n) + 0.5) / upsample - 0.5 for n in fine.shape)
    ax.contour(cols, rows, fine, levels=[0.5], colors="k", linewidths=0.8)


# ---------------------------------------------------------------- figs. 4.1 / 4.2: rollouts

def markers(violation: bool = True) -> list[Line2D]:
    """Legend entries for the map symbols (and the violation cross)."""
    marks = [Line2D([], [], ls="", marker="o", color="white", mec="k", ms=8, label="start"),
             Line2D([], [], ls="", marker="*", color="gold", mec="k", ms=12, label="goal"),
             Line2D([], [], ls="", marker="s", color="dimgray", ms=9, label="obstacle")]
    if violation:
        marks.append(Line2D([], [], ls="", marker="X", color="red", mec="k", ms=10,
                            label="violation (cell it tried to enter)"))
    return marks


def violation_cell(policy: np.ndarray, path: np.ndarray) -> tuple[int, int]:
    """The cell a violating rollout tried to enter: the greedy move (policy ``H x W``) from
    where it stopped (a violating move is not made, so that is the path's last cell)."""
    (r, c), (dr, dc) = path[-1], DELTAS[policy[tuple(path[-1])]]
    return int(r + dr), int(c + dc)


def rollouts(nets: RunPlanners, data: GridData, horizon_factor: float):
    """Greedy and expert rollouts with paths on the first SEARCHED_MAPS maps of a split."""
    sub = subset(data, range(min(SEARCHED_MAPS, data.n_maps)))
    policies = {k: greedy_policy(net, sub) for k, net in nets.nets.items()}
    runs = {k: paths_of(policy, sub, horizon_factor) for k, policy in policies.items()}
    runs[EXPERT] = paths_of(expert_table(sub), sub, horizon_factor)
    return sub, policies, runs


def first_per_map(sub: GridData, candidates: np.ndarray, wanted: int = 2) -> list[int]:
    """In order, the first candidate trajectory of each map, until `wanted` maps are found."""
    chosen: dict[int, int] = {}
    for t in candidates:
        chosen.setdefault(int(sub.traj_map[t]), int(t))
        if len(chosen) == wanted:
            break
    return list(chosen.values())


def fig_rollouts(nets: RunPlanners, sub: GridData, policies: dict, runs: dict, trajs: list[int],
                 title: str):
    """One row per planner (transfer planners, the safe ones, on top), one column per
    trajectory, against the expert path."""
    kinds = sorted(nets.nets, key=lambda k: nets.roles[k] != "transfer")
    fig, axes = plt.subplots(len(kinds), len(trajs), figsize=(4.2 * len(trajs), 4.2 * len(kinds)),
                             squeeze=False)
    for row, kind in enumerate(kinds):
        name, ro = nets.display[kind], runs[kind]
        for ax, t in zip(axes[row], trajs, strict=True):
            m, moves = int(sub.traj_map[t]), int(ro.steps[t])
            draw_map(ax, sub.obstacles[m], sub.goals[m], f"{name}: "
                     f"{OUTCOME_NAMES[int(ro.outcome[t])]} "
                     f"({moves} move{'s' * (moves != 1)}, expert {int(sub.traj_steps[t])})")
            draw_path(ax, runs[EXPERT].paths[t], EXPERT_COLOR, "expert", **EXPERT_LINE)
            draw_path(ax, ro.paths[t], nets.color(kind), name, "--")
            if ro.outcome[t] == VIOLATION:
                r, c = violation_cell(policies[kind][m], ro.paths[t])
                ax.plot(c, r, "X", color="red", markersize=16, markeredgecolor="k")
            (r, c), (gr, gc) = sub.traj_start[t], sub.goals[m]  # both again, above the paths
            ax.plot(c, r, "o", color="white", markersize=9, markeredgecolor="k")
            ax.plot(gc, gr, "*", color="gold", markersize=14, markeredgecolor="k")
        axes[row, 0].set_ylabel(name, fontsize=12)
    lines = [Line2D([], [], color=EXPERT_COLOR, label="Expert path", **EXPERT_LINE)]
    lines += [Line2D([], [], color=nets.color(k), ls="--", lw=2, label=f"{nets.display[k]} greedy")
              for k in kinds]
    violated = any(runs[k].outcome[t] == VIOLATION for k in kinds for t in trajs)
    fig.legend(handles=lines + markers(violated), loc="lower center", ncol=4, fontsize=9,
               frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.97))
    return fig


def trajectory_figures(run_dir: Path, out: Path, data_dir: str | None = None) -> list[Path]:
    """Figs. 3.1, 4.1 and 4.2 from the run's checkpoints, on its test and detour splits."""
    cfg, nets, data = load_run(run_dir, data_dir)
    factor, size = float(cfg.eval.horizon_factor), int(cfg.data.grid_size)
    written = []
    sub, policies, runs = rollouts(nets, data["test"], factor)
    long_enough = np.flatnonzero(sub.traj_steps >= 3 * size // 4)  # a path worth looking at
    trajs = first_per_map(sub, np.concatenate([long_enough, np.arange(len(sub.traj_map))]))
    if trajs:
        fig = fig_reward(nets, data["test"], int(sub.traj_map[trajs[0]]), sub.traj_start[trajs[0]])
        if fig is not None:
            written.append(save(fig, out / "fig_3_1_reward.png", str(run_dir)))
        title = (f"Fig. 4.1: general case, {size}x{size} test maps {_maps(sub, trajs)}\n(the first "
                 f"with an expert path of at least {3 * size // 4} moves)")
        fig = fig_rollouts(nets, sub, policies, runs, trajs, title)
        written.append(save(fig, out / "fig_4_1_general.png", str(run_dir)))
    sub, policies, runs = rollouts(nets, data["detour"], factor)
    safe = [k for k in nets.nets if nets.roles[k] == "transfer"] or list(nets.nets)
    others = [k for k in nets.nets if k not in safe] or list(nets.nets)
    wanted = np.flatnonzero(np.any([runs[k].outcome == VIOLATION for k in others], axis=0)
                            & np.all([runs[k].outcome == SUCCESS for k in safe], axis=0))
    trajs = first_per_map(sub, np.concatenate([wanted, np.arange(len(sub.traj_map))]))
    n_wanted = len(set(sub.traj_map[wanted].tolist()))
    who = (f"{' or '.join(nets.display[k] for k in others)} violates and "
           f"{' and '.join(nets.display[k] for k in safe)} succeeds")
    why = f"the first where {who}, among the first {sub.n_maps}"
    if n_wanted < len(trajs):
        why = f"{who} on {n_wanted} of the first {sub.n_maps} maps; filled up with the first detour maps"
    if trajs:
        title = (f"Fig. 4.2: detour case, {size}x{size} detour maps {_maps(sub, trajs)}\n({why})")
        fig = fig_rollouts(nets, sub, policies, runs, trajs, title)
        written.append(save(fig, out / "fig_4_2_detour.png", str(run_dir)))
    for split, name in (("test", "3.1 and 4.1"), ("detour", "4.2")):
        if not len(data[split].traj_map):
            print(f"The {split} split of {run_dir} has no trajectories: no fig. {name}.")
    return written


def _maps(sub: GridData, trajs: list[int]) -> str:
    return ", ".join(str(int(sub.traj_map[t])) for t in trajs)


# ---------------------------------------------------------------- sweep plots

def sweep_figures(roots: Sequence[str], out: Path, merge: bool = False) -> list[Path]:
    """sweep_<key>.png for every key an experiment sweeps (hjvin/reporting/specs.py: declared,
    or clearly what its runs vary), from its ok runs alone: those that agree on every other
    varying key but those that follow it (in a grid sweep K and the obstacle count follow the
    size: they label its ticks, and make no K plot). Where several such sets of runs exist, the
    one with the most values of the key is drawn; where several experiments sweep one key,
    each plot is sweep_<key>_<experiment>.png. Only rows at their run's own grid size and K
    count (not those of eval.plan_sizes). ``merge``: the runs of every experiment as one, as
    ``python -m hjvin.tables --merge`` has them."""
    df, _ = collect.load_runs(roots, merge=merge)
    ok = df[(df["status"] == "ok") & df["model"].notna() & ~df["model"].isin(list(REFERENCES))
            & df["native"] & df["own_slip"]]
    config_keys = [c for c in ok.columns if c not in (*collect.RUN_COLUMNS, *collect.RESULT_COLUMNS)]
    plots = []
    for experiment, runs in ok.groupby("experiment", sort=True):
        configs = runs.drop_duplicates("run_dir")
        varying = collect.varying_keys(configs[config_keys].to_dict("records"))
        spec = spec_for(str(experiment), configs["preset"], configs, varying)
        stats = collect.aggregate(runs, varying)  # mean and std over seeds per config, model, split
        for key, follow in table_sweeps(spec, stats, varying):
            others = [k for k in varying if k != key and k not in follow]
            context = [", ".join(f"{k}={collect.text(row[k])}" for k in others)
                       for _, row in stats.iterrows()]
            swept = stats.assign(_context=context, _x=pd.to_numeric(stats[key], errors="coerce"))
            spread = swept.groupby("_context")["_x"].agg(["nunique", "size"])
            best = spread.sort_values(["nunique", "size"], ascending=False).index[0]
            rows = swept[swept["_context"] == best].sort_values("_x")
            if rows["_x"].nunique() > 1:
                plots.append((str(experiment), key, follow, rows, best))
    written = []
    for experiment, key, follow, rows, best in plots:
        name = f"sweep_{key.split('.')[-1]}"
        if sum(k == key for _, k, *_ in plots) > 1:
            name += "_" + re.sub(r"[^\w.-]+", "_", experiment)
        written.append(save(sweep_figure(rows, key, best, follow), out / f"{name}.png"))
    return written


def sweep_figure(rows: pd.DataFrame, key: str, context: str,
                 follow: Sequence[str] = ()) -> plt.Figure:
    """One panel per metric, one line per (model, split), error bars = std over seeds; the
    ticks name the keys that `follow` the swept one. Over the grid size, the success panel
    marks the published VIN success rates (GRID_ANCHORS)."""
    fig, axes = plt.subplots(1, len(SWEEP_METRICS), figsize=(4.2 * len(SWEEP_METRICS), 3.6))
    order = list(dict.fromkeys(rows.sort_values("_model")["model"]))
    for (model, split), line in rows.groupby(["model", "split"], sort=False):
        color = PALETTE[order.index(model) % len(PALETTE)]
        for ax, (metric, _) in zip(axes, SWEEP_METRICS, strict=True):
            ax.errorbar(line["_x"], 100 * line[f"{metric}_mean"],
                        yerr=100 * line[f"{metric}_std"].fillna(0.0), color=color,
                        ls=SPLIT_STYLE.get(split, ":"), marker="o", capsize=3,
                        label=f"{line['display'].iloc[0]}, {split}")
    if key == "data.grid_size":
        ax = axes[[m for m, _ in SWEEP_METRICS].index("success_rate")]
        for (source, success), marker in zip(GRID_ANCHORS.items(), ("*", "P"), strict=True):
            ax.plot(list(success), list(success.values()), ls="", marker=marker, ms=10,
                    color="k", mfc="none", label=f"{source}, success")
    ticks = sorted(rows["_x"].unique())
    first = rows.drop_duplicates("_x").set_index("_x")
    labels = ["\n".join([f"{x:g}", *(f"{TICK_NAMES.get(k, k.split('.')[-1])}="
                                      f"{collect.text(first.loc[x, k])}" for k in follow)])
              for x in ticks]
    for ax, (_, label) in zip(axes, SWEEP_METRICS, strict=True):
        ax.set(xlabel=AXIS_NAMES.get(key, key), ylabel="%", title=label)
        ax.set_xticks(ticks, labels, fontsize=7 if follow else None)
        ax.grid(alpha=0.3)
    low, high = int(rows["n"].min()), int(rows["n"].max())
    seeds = (f"n = {low} seed{'s' * (low > 1)}" if low == high
             else f"n = {low} to {high} seeds per point")
    fig.suptitle(f"Sweep over {AXIS_NAMES.get(key, key)}: mean ± std over seeds ({seeds})"
                 + (f"; fixed {context}" if context else ""), fontsize=10)
    entries = {}  # every panel's legend entries, once (the anchors are on one panel only)
    for ax in axes:
        entries |= dict(zip(*reversed(ax.get_legend_handles_labels()), strict=True))
    ncol = min(len(entries), 4)
    fig.legend(list(entries.values()), list(entries), loc="lower center", ncol=ncol, fontsize=9,
               frameon=False)
    rows_of_legend = -(-len(entries) // ncol)
    fig.tight_layout(rect=(0, 0.05 + 0.05 * rows_of_legend, 1, 0.95))
    return fig


# The slip figure's lines: the references by kind, the planners by colour (a tab20 pair per
# planner: dark, and light under the filter) and by the labels they were trained on (line and
# marker); the references on top, so that a planner on the expert's line leaves it visible
REFERENCE_STYLE = {LIMIT: {"color": "0.35", "ls": "--", "marker": "^", "zorder": 3},
                   ORACLE: {"color": "k", "ls": ":", "marker": "s", "zorder": 3},
                   EXPERT: {"color": "tab:blue", "ls": ":", "marker": ".", "zorder": 3}}
LABELS_STYLE = {"dijkstra": {"ls": "-", "marker": "o"}, "max_reach": {"ls": "-.", "marker": "D"},
                "robust": {"ls": (0, (3, 1, 1, 1, 1, 1)), "marker": "v"}}
SLIP_METRICS = (("violation_rate", "violation probability"), ("success_rate", "success probability"))


def slip_style(model: str, labels, bases: Sequence[str]) -> dict:
    """How slip.png draws a row (REFERENCE_STYLE, LABELS_STYLE); `bases` orders the planners
    without their filter suffix, which pick the colour pair."""
    if model in REFERENCE_STYLE:
        return dict(REFERENCE_STYLE[model])
    base = model.removesuffix(SHIELD_SUFFIX)
    pair = 2 * (1 + bases.index(base) % 9)  # tab20's pair 0 is the expert's blue
    filtered = base != model
    style = {"color": plt.get_cmap("tab20")(pair + filtered),
             **LABELS_STYLE.get(labels if isinstance(labels, str) else "dijkstra",
                                {"ls": (0, (1, 2)), "marker": "X"})}
    return style | ({"mfc": "none"} if filtered else {})


def slip_figures(roots: Sequence[str], out: Path, merge: bool = False) -> list[Path]:
    """slip.png: the slip sweep (``eval.slips``) of the family with the most slips (the
    configuration up to its name and the expert whose labels it trained on: a Dijkstra-trained
    and a max_reach-trained sweep, with ``merge`` when their names differ): violation and
    success probability against the slip p, one panel per split, one line per planner row
    (those trained on other labels and those under the filter included), the band the min-max
    over seeds (never below 0, as mean ± std would be), the max-reach limit dashed, the robust
    oracle and the expert dotted; ticks at the measured p only."""
    df, _ = collect.load_runs(roots, merge=merge)
    ok = df[df["status"] == "ok"]
    keys = sorted({k for keys in ok["label_keys"].dropna() for k in str(keys).split("|") if k})
    found = [under_slip.slip_stats(runs, keys)[0] for _, runs in ok.groupby("experiment")]
    found = [stats for stats in found if not stats.empty]
    if not found:
        return []
    every = pd.concat(found)
    spread = every.groupby("group")["slip"].agg(["nunique", "size"])
    family = spread.sort_values(["nunique", "size"], ascending=False).index[0]
    stats = every[every["group"] == family].sort_values(["_row", "slip"], kind="stable")
    splits = [s for s in ("test", "detour") if s in set(stats["split"])]
    fig, axes = plt.subplots(len(SLIP_METRICS), len(splits), figsize=(5.2 * len(splits), 8.0),
                             squeeze=False)
    bases = list(dict.fromkeys(stats.loc[~stats["model"].isin(list(REFERENCES)), "model"]
                               .str.removesuffix(SHIELD_SUFFIX)))
    slips = sorted(set(stats["slip"].dropna()))
    for (model, labels, split), line in stats.groupby(["model", "labels", "split"], sort=False,
                                                      dropna=False):
        style = slip_style(model, labels, bases)
        for i, (metric, _) in enumerate(SLIP_METRICS):
            ax = axes[i, splits.index(split)]
            ax.plot(line["slip"], 100 * line[f"{metric}_mean"], label=line["display"].iloc[0],
                    **style)
            # the spread over seeds as a min-max band: a probability band never dips below 0
            ax.fill_between(line["slip"], 100 * line[f"{metric}_min"],
                            100 * line[f"{metric}_max"], color=style["color"], alpha=0.12,
                            linewidth=0)
    for i, (_, label) in enumerate(SLIP_METRICS):
        for j, split in enumerate(splits):
            axes[i, j].set(xlabel="slip probability p", ylabel="%", title=f"{split}: {label}")
            axes[i, j].set_xticks(slips, [f"{p:g}" for p in slips])  # only where p was measured
            axes[i, j].set_ylim(0, 101)
            axes[i, j].grid(alpha=0.3)
    entries = {}  # every panel's entries once (a row measured on one split only included)
    for ax in axes.flat:
        entries |= dict(zip(*reversed(ax.get_legend_handles_labels()), strict=True))
    ncol = min(len(entries), 4)
    fig.legend(list(entries.values()), list(entries), loc="lower center", ncol=ncol, fontsize=8,
               frameon=False)
    n = int(stats["n"].max())
    context = stats["context"].iloc[0]
    fig.suptitle(f"Slip sweep: mean and min-max over {n} seed{'s' * (n > 1)}"
                 + (f" ({context})" if context else ""), fontsize=10)
    rows_of_legend = -(-len(entries) // ncol)
    fig.tight_layout(rect=(0, 0.02 + 0.025 * rows_of_legend, 1, 0.96))
    return [save(fig, out / "slip.png")]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hjvin.figures",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("roots", nargs="*", default=["outputs"], metavar="ROOT",
                        help="folders searched recursively for metrics.json (default: outputs)")
    parser.add_argument("--out", help="output folder (default: <first ROOT>/figures)")
    parser.add_argument("--run", help="the run folder for figs. 3.1/4.1/4.2 (default: the newest "
                        "usable one below the roots, 16x16 preferred)")
    parser.add_argument("--data-dir", help="data cache folder (default: the run's data.dir)")
    parser.add_argument("--merge", action="store_true",
                        help="plot the runs of every experiment together, as one (as "
                        "python -m hjvin.tables --merge), e.g. a Dijkstra-trained slip sweep "
                        "beside a max_reach-trained one")
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.roots[0]) / "figures"
    if args.run and (problem := run_problem(Path(args.run))):
        print(f"error: --run={args.run!r}: {problem}", file=sys.stderr)
        return 2
    run_dir = Path(args.run) if args.run else pick_run(args.roots)
    written = []
    try:
        if run_dir is None:
            print(f"No run with planner checkpoints under {', '.join(args.roots)}; make one "
                  f"with `{TRAIN_HINT}`. Skipping figs. 3.1, 4.1, 4.2.")
            for line in checkpoint_problems(args.roots)[:3]:  # ok runs that lack one: say which
                print(f"  {line}")
        else:
            written += trajectory_figures(run_dir, out, args.data_dir)
        written += sweep_figures(args.roots, out, args.merge)
        written += slip_figures(args.roots, out, args.merge)
    except OSError as err:  # a read-only OUT, a file in its place, a full disk: one line
        why = err.strerror or type(err).__name__
        print(f"error: {why}: {err.filename} (the figures go to {out}; another folder: --out)",
              file=sys.stderr)
        return 2
    except ConfigError as err:  # e.g. an unreadable checkpoint in the run
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0 if written else 1


if __name__ == "__main__":
    sys.exit(main())
