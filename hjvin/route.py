"""Plan on a map of one's own: ``python -m hjvin.route MAP --start R,C --goal R,C --planner RUN``
(``hjvin-plan``), or from Python::

    from hjvin import load_planners, plan, read_map
    grid = read_map("docs/maps/detour.txt")            # '#' obstacle, '.' free, S start, G goal
    for planner in load_planners("thesis-16x16-seed0"):  # a run folder, a .ckpt or a shipped name
        result = plan(planner, grid.obstacles, grid.start, grid.goal)
        print(planner.display, result.outcome, result.steps, result.path[:3])

A map is an ASCII file (``#`` obstacle, ``.`` free, ``S`` and ``G`` mark the start and the goal),
a CSV or ``.npy`` of 0 (free) and 1 (obstacle), or a PNG whose dark pixels are obstacles;
``obstacle_value`` names the other convention (``--obstacle-value 0``: 0 is the obstacle, "1
means passable"), and a file that is neither is refused in one line. The planner plans with K
from the map's size (:func:`hjvin.config.k_for_grid`) unless told one: the VIN family's layers
are convolutions, so a planner trained at one size plans at any other. A rollout follows its
greedy moves by the world's rules (8 moves, corner cutting as the map's data default) for at
most ``horizon_factor`` x the expert's path length, as the evaluation does.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hjvin.config import ConfigError, k_for_grid
from hjvin.imitation.loader import LoadedPlanner, load_planners

OBSTACLE_CHARS, FREE_CHARS, MARKS = "#", ".", "SG"
OUTCOMES = {0: "success", 1: "violation", 2: "timeout"}  # hjvin.metrics.schema's codes


@dataclass
class GridMap:
    """A map read from a file: obstacles (``H x W`` bool) and, where the file marks them, the
    start and the goal (row, column)."""

    obstacles: np.ndarray
    start: tuple[int, int] | None = None
    goal: tuple[int, int] | None = None
    convention: str = ""  # what the file's values meant, as the CLI says it


@dataclass
class PlanResult:
    """One rollout: the cells visited (start first), the moves made, how it ended (success,
    violation: its next move would enter an obstacle or leave the grid, timeout), the moves
    the filter changed (None without one), and the expert's path for comparison."""

    path: list[tuple[int, int]]
    steps: int
    outcome: str
    interventions: int | None
    expert_path: list[tuple[int, int]]
    k: int
    margin: np.ndarray | None = None  # the planner's margin l (H x W), where it has one
    attempted: tuple[int, int] | None = None  # a violation: the cell its last move tried to enter


def read_map(path: str | Path, obstacle_value: float | None = None) -> GridMap:
    """A map file (ASCII, CSV, ``.npy``, PNG) as a :class:`GridMap`, or a one-line ConfigError
    saying what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such map file")
    suffix = path.suffix.lower()
    if suffix == ".png":
        return _png(path, obstacle_value)
    if suffix == ".npy":
        try:
            values = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise ConfigError(f"{path}: not a .npy array ({err})") from None
        return _values(path, np.asarray(values), obstacle_value)
    text = path.read_text(errors="replace")
    if suffix == ".csv" or (text.strip() and set(text.strip()) <= set("01,; \t\r\n")):
        try:
            values = np.loadtxt(path, delimiter="," if "," in text else None, ndmin=2)
        except ValueError as err:
            raise ConfigError(f"{path}: not a CSV of numbers ({str(err).splitlines()[0]})") from None
        return _values(path, values, obstacle_value)
    return _ascii(path, text)


def _ascii(path: Path, text: str) -> GridMap:
    rows = [line.rstrip("\r") for line in text.splitlines() if line.strip()]
    if not rows:
        raise ConfigError(f"{path}: an empty map")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise ConfigError(f"{path}: rows of {sorted(widths)} characters; every row of a map is "
                          "as long as the first")
    marks: dict[str, tuple[int, int]] = {}
    for r, row in enumerate(rows):
        for c, ch in enumerate(row):
            if ch in MARKS:
                if ch in marks:
                    raise ConfigError(f"{path}: two {ch!r} marks (line {marks[ch][0] + 1} and "
                                      f"{r + 1}); a map has one start S and one goal G")
                marks[ch] = (r, c)
            elif ch not in OBSTACLE_CHARS + FREE_CHARS:
                raise ConfigError(f"{path}: line {r + 1} has {ch!r}; a map is '#' (obstacle), "
                                  "'.' (free), 'S' (start) and 'G' (goal)")
    obstacles = np.array([[ch in OBSTACLE_CHARS for ch in row] for row in rows])
    return GridMap(obstacles, marks.get("S"), marks.get("G"), "'#' is an obstacle")


def _values(path: Path, values: np.ndarray, obstacle_value: float | None) -> GridMap:
    if values.ndim != 2 or min(values.shape) < 2:
        raise ConfigError(f"{path}: a {'x'.join(map(str, values.shape))} array; a map is 2-D, "
                          "at least 2x2")
    if values.dtype == bool:
        values = values.astype(np.int64)
    found = sorted({float(v) for v in np.unique(values)})
    wanted = 1.0 if obstacle_value is None else float(obstacle_value)
    if not set(found) <= {0.0, 1.0} or (obstacle_value is not None and wanted not in (0.0, 1.0)):
        raise ConfigError(f"{path}: holds the values {found[:6]}; a map is 0 and 1 (1 the "
                          "obstacle; --obstacle-value 0 where 0 is)")
    return GridMap(values == wanted, convention=f"{wanted:g} is an obstacle")


def _png(path: Path, obstacle_value: float | None) -> GridMap:
    import matplotlib.image as mpimg

    try:
        image = np.asarray(mpimg.imread(path), dtype=float)
    except Exception as err:  # noqa: BLE001  Pillow's errors: any is one line here
        raise ConfigError(f"{path}: not a PNG image ({err})") from None
    grey = image[..., :3].mean(-1) if image.ndim == 3 else image
    if grey.max() > 1.0:
        grey = grey / 255.0
    between = float(((grey > 0.2) & (grey < 0.8)).mean())
    if between > 0.01:
        raise ConfigError(f"{path}: {100 * between:.1f} % of its pixels are grey; a map image "
                          "is black and white (one pixel a cell)")
    dark_is_obstacle = obstacle_value in (None, 0, 0.0)
    obstacles = grey < 0.5 if dark_is_obstacle else grey >= 0.5
    return GridMap(obstacles, convention=f"{'dark' if dark_is_obstacle else 'light'} pixels "
                   "are obstacles")


def _cell(where: tuple[int, int] | None, what: str, obstacles: np.ndarray) -> np.ndarray:
    if where is None:
        raise ConfigError(f"no {what}: give --{what} R,C or mark it in the map")
    r, c = (int(v) for v in where)
    h, w = obstacles.shape
    if not (0 <= r < h and 0 <= c < w):
        raise ConfigError(f"--{what}={r},{c}: off the {h}x{w} map")
    if obstacles[r, c]:
        raise ConfigError(f"--{what}={r},{c}: an obstacle cell")
    return np.array([r, c], dtype=np.int64)


def plan(planner: LoadedPlanner, obstacles: np.ndarray, start, goal, k: int | None = None,
         filter: str | None = None, corner_cutting: bool = True,
         horizon_factor: float = 2.0) -> PlanResult:
    """Roll ``planner`` out on one map from ``start`` to ``goal`` (row, column), greedily, with
    ``k`` planning steps (default: the map size's rule), optionally under its own safety filter
    of kind ``filter`` (an HJ-VIN's: margin, safety, robust, risk)."""
    import torch

    from hjvin.metrics.rollout import filtered_argmax, rollout
    from hjvin.planners.contracts import SafetyValued, at_k
    from hjvin.worlds.experts import expert_policy, goal_distances, optimal_actions
    from hjvin.worlds.gridworld import DELTAS, World, network_input

    obstacles = np.asarray(obstacles, dtype=bool)
    s, g = _cell(start, "start", obstacles), _cell(goal, "goal", obstacles)
    world = World(corner_cutting=corner_cutting)
    maps, goals = obstacles[None], g[None]
    k = k_for_grid(max(obstacles.shape)) if k is None else int(k)
    if filter is not None and not isinstance(planner.net, SafetyValued):
        raise ConfigError(f"--filter={filter}: {planner.display} has no safety value to filter "
                          "with (an HJ-VIN has)")
    x = torch.as_tensor(network_input(maps, goals))
    net = at_k(planner.net, k, planner.name)
    with torch.no_grad():
        if filter is None:
            policy, marks = net.policy_logits(x).argmax(1).numpy(), None
        else:
            chosen, mark, _ = filtered_argmax(net, net, filter, x, corner_cutting)
            policy, marks = chosen.numpy(), mark.numpy().astype(np.uint8)
        margin = (net.margins(x, net.reward(x))["l"][0, 0].numpy()
                  if isinstance(net, SafetyValued) else None)
    dist, allowed = goal_distances(maps, goals, world)
    expert = expert_policy(optimal_actions(dist, allowed))
    if not np.isfinite(dist[0][tuple(s)]):
        raise ConfigError(f"--goal={g[0]},{g[1]}: cannot be reached from --start={s[0]},{s[1]}")
    zero = np.zeros(1, dtype=np.int64)
    long = np.array([maps.size], dtype=np.int64)
    shown = rollout(maps, goals, np.maximum(expert, 0), zero, s[None], long, world, keep_paths=True)
    horizon = np.ceil(horizon_factor * shown.steps.astype(float)).astype(np.int64)
    ran = rollout(maps, goals, policy, zero, s[None], horizon, world, keep_paths=True, marks=marks)
    last = ran.paths[0][-1]
    attempted = (tuple(int(v) for v in last + DELTAS[policy[0][tuple(last)]])
                 if ran.outcome[0] == 1 else None)
    return PlanResult(path=[tuple(map(int, c)) for c in ran.paths[0]], steps=int(ran.steps[0]),
                      attempted=attempted,
                      outcome=OUTCOMES[int(ran.outcome[0])],
                      interventions=None if ran.changed is None else int(ran.changed[0]),
                      expert_path=[tuple(map(int, c)) for c in shown.paths[0]], k=k,
                      margin=margin)


def draw(grid: np.ndarray, results: dict[str, PlanResult], start, goal, out: Path) -> Path:
    """The map (obstacles grey), the expert's path and each planner's, the margin's zero level
    where a planner has one; PNG or PDF by ``out``'s suffix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = grid.shape
    fig, ax = plt.subplots(figsize=(max(4, w / 4), max(4, h / 4)))
    ax.imshow(grid, cmap="Greys", vmin=0, vmax=1.6, origin="upper")
    first = next(iter(results.values()))
    ex = np.array(first.expert_path)
    ax.plot(ex[:, 1], ex[:, 0], "--", color="black", lw=1.5, label="expert (Dijkstra)")
    colours = plt.get_cmap("tab10").colors
    for i, (display, result) in enumerate(results.items()):
        shift = 0.12 * (i - (len(results) - 1) / 2)  # paths that coincide stay visible
        path = np.array(result.path) + shift
        colour = colours[i % 10]
        ax.plot(path[:, 1], path[:, 0], "-", color=colour, lw=2,
                label=f"{display}: {result.outcome}, {result.steps} moves")
        if result.attempted is not None:  # the move into the obstacle, and where it led
            to = np.array(result.attempted) + shift
            ax.plot([path[-1, 1], to[1]], [path[-1, 0], to[0]], "-", color=colour, lw=2)
            ax.plot(to[1], to[0], "x", color=colour, ms=12, mew=3)
        if result.margin is not None:
            ax.contour(result.margin, levels=[0.0], colors=[colours[i % 10]], linewidths=0.8,
                       linestyles=":")
    ax.plot(start[1], start[0], "o", color="white", mec="black", mew=2, ms=9, label="start")
    ax.plot(goal[1], goal[0], "*", color="tab:red", ms=13, label="goal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_title(f"{h}x{w} map, K = {first.k} (dotted: a margin's zero level)", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight", dpi=150)
    plt.close(fig)
    return out


def cell_arg(text: str) -> tuple[int, int]:
    try:
        r, c = (int(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a cell is ROW,COLUMN, e.g. 3,4") from None
    return r, c


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m hjvin.route", description=__doc__.split("\n\n")[0].split(": ", 1)[-1],
        epilog="examples:\n  python -m hjvin.route docs/maps/detour.txt --planner "
               "thesis-16x16-seed0\n  python -m hjvin.route map.csv --start 1,1 --goal 14,14 "
               "--planner outputs/case1/<run> --filter margin\nmaps and the Python API: docs/plan.md",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("map", type=Path, help="ASCII (#, ., S, G), CSV or .npy (0/1), or PNG map file")
    p.add_argument("--planner", action="append", required=True,
                   help="a run folder (all its planners), a .ckpt, or a shipped "
                        "run's name (python -m hjvin.pretrained); may be given again")
    p.add_argument("--name", help="of a run's planners, only this one (vin, hjvin, ...)")
    p.add_argument("--start", type=cell_arg, help="ROW,COLUMN (default: the map's S)")
    p.add_argument("--goal", type=cell_arg, help="ROW,COLUMN (default: the map's G)")
    p.add_argument("--k", type=int, help="planning steps (default: the map size's rule)")
    p.add_argument("--filter", choices=("margin", "safety", "robust", "risk"),
                   help="plan under an HJ-VIN's own safety filter of this kind")
    p.add_argument("--obstacle-value", type=float, help="which value is an obstacle in a CSV, "
                   ".npy (default 1) or PNG (0: dark, the default; 1: light)")
    p.add_argument("--no-corner-cutting", action="store_true",
                   help="a diagonal move between two blocked cells is a violation")
    p.add_argument("--out", type=Path, help="the figure (.png or .pdf; default MAP.plan.png)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        grid = read_map(args.map, args.obstacle_value)
        start, goal = args.start or grid.start, args.goal or grid.goal
        planners = [p for source in args.planner for p in load_planners(source, args.name)]
        several = len(args.planner) > 1
        h, w = grid.obstacles.shape
        print(f"{args.map}: {h}x{w} map ({grid.convention}), start {start}, goal {goal}")
        results, width = {}, 28 if not several else 44
        for planner in planners:
            result = plan(planner, grid.obstacles, start, goal, args.k, args.filter,
                          not args.no_corner_cutting)
            label = planner.display + (f" + {args.filter} filter" if args.filter else "") + \
                (f" ({planner.origin})" if several else "")
            results[label] = result
            said = f", the filter changed {result.interventions} moves" if args.filter else ""
            print(f"{label:<{width}} {result.outcome:<9} {result.steps:>4} moves (K = {result.k}){said}")
            into = ""
            if result.attempted is not None:  # where the violating move led
                r, c = result.attempted
                inside = 0 <= r < h and 0 <= c < w
                what = ("off the map" if not inside else "an obstacle" if grid.obstacles[r, c]
                        else "a cut corner")
                into = f" -> {r},{c} ({what})"
            print("  path: " + " ".join(f"{r},{c}" for r, c in result.path) + into)
        print(f"{'Expert (Dijkstra)':<{width}} {'success':<9} {len(result.expert_path) - 1:>4} moves")
        out = args.out or Path(args.map.name).with_suffix(".plan.png")
        print(f"figure: {draw(grid.obstacles, results, start, goal, out)}")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
