"""Pictures of planners on maps (thesis figs. 3.1, 4.1, 4.2), shared by TensorBoard and figures."""

from __future__ import annotations

from collections.abc import Iterable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from hjvin.data.splits import GridData  # noqa: E402
from hjvin.metrics.protocol import expert_table  # noqa: E402
from hjvin.metrics.rollout import OUTCOME_NAMES, greedy_policy, rollout_split  # noqa: E402
from hjvin.worlds.gridworld import network_input  # noqa: E402

PANELS = (("reward", "reward R"), ("l", "safety margin l"), ("value", "value V"))  # if planned
# Published VIN success rates (%) by grid size, marked on the grid-size sweep plot
# (docs/method.md#vin-by-grid-size): the VIN paper (Tamar et al. 2016, Table 1; K = 10 / 20 / 36)
# and the README of the public PyTorch VIN (kentsommer/pytorch-value-iteration-networks).
GRID_ANCHORS = {
    "VIN paper (Tamar et al. 2016)": {8: 99.6, 16: 99.3, 28: 97.0},
    "public PyTorch VIN": {8: 99.69, 16: 96.99, 28: 91.07},
}


def subset(data: GridData, maps: Iterable[int]) -> GridData:
    """The maps ``maps`` of a split with their trajectories (pairs left empty)."""
    maps = np.asarray(list(maps), dtype=np.int64)
    remap = -np.ones(data.n_maps, dtype=np.int64)
    remap[maps] = np.arange(len(maps))
    keep = np.isin(data.traj_map, maps)
    empty = np.zeros(0, dtype=np.int32)
    return GridData(
        obstacles=data.obstacles[maps], goals=data.goals[maps],
        traj_map=remap[data.traj_map[keep]].astype(np.int32), traj_start=data.traj_start[keep],
        traj_steps=data.traj_steps[keep], traj_cost=data.traj_cost[keep],
        pair_map=empty, pair_pos=np.zeros((0, 2), np.int16), pair_action=empty.astype(np.int8),
        pair_opt=empty.astype(np.uint8), pair_traj=empty, world=data.world,
    )


def draw_map(ax, obstacles: np.ndarray, goal, title: str = "") -> None:
    ax.imshow(obstacles, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
    ax.plot(goal[1], goal[0], marker="*", color="gold", markersize=14, markeredgecolor="k")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def draw_path(ax, path: np.ndarray, color: str, label: str, style: str = "-", **line) -> None:
    """``line``: more Line2D settings (e.g. linewidth, alpha) for the path, not its start dot."""
    ax.plot(path[:, 1], path[:, 0], style, color=color, label=label, **{"linewidth": 2, **line})
    ax.plot(path[0, 1], path[0, 0], "o", color=color, markersize=7, markeredgecolor="k")


def paths_of(policy: np.ndarray, data: GridData, horizon_factor: float):
    """Rollouts with their visited cells, under the split's own rules."""
    return rollout_split(policy, data, horizon_factor, keep_paths=True)


def planner_figure(net: torch.nn.Module, data: GridData, maps: Iterable[int],
                   horizon_factor: float = 2.0, max_starts: int = 2):
    """One row per map: the input map, the images the planner plans with (those of PANELS it
    returns: VIN's R and V, HJ-VIN's l too, none for GPPN), greedy rollouts against the expert."""
    sub = subset(data, maps)
    with torch.no_grad():
        net.eval()
        out = net.plan(torch.from_numpy(network_input(sub.obstacles, sub.goals)))
        net.train()
    model = paths_of(greedy_policy(net, sub), sub, horizon_factor)
    expert = paths_of(expert_table(sub), sub, horizon_factor)
    panels = [(key, name) for key, name in PANELS if key in out]
    cols = len(panels) + 2
    fig, axes = plt.subplots(sub.n_maps, cols, figsize=(2.75 * cols, 2.8 * sub.n_maps), squeeze=False)
    for i in range(sub.n_maps):
        goal = sub.goals[i]
        draw_map(axes[i, 0], sub.obstacles[i], goal, "map (grey: obstacle, star: goal)")
        for j, (key, name) in enumerate(panels, 1):
            im = axes[i, j].imshow(out[key][i, 0].numpy(), cmap="viridis")
            axes[i, j].set_title(name, fontsize=9)
            axes[i, j].set_xticks([])
            axes[i, j].set_yticks([])
            fig.colorbar(im, ax=axes[i, j], fraction=0.046)
        ax = axes[i, cols - 1]
        draw_map(ax, sub.obstacles[i], goal)
        trajs = np.flatnonzero(sub.traj_map == i)[:max_starts]
        results = []
        for t in trajs:
            draw_path(ax, expert.paths[t], "tab:blue", "expert" if t == trajs[0] else None)
            draw_path(ax, model.paths[t], "tab:red", "network" if t == trajs[0] else None, "--")
            results.append(OUTCOME_NAMES[int(model.outcome[t])])
        ax.set_title("rollouts: " + ", ".join(results), fontsize=9)
        if len(trajs):
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return fig
