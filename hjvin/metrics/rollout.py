"""Greedy rollouts (docs/method.md#evaluation-protocol): a policy table applied to maps.

One forward pass per map gives the greedy action of every cell; rollouts of all starts of all
maps then run together as array look-ups, with no network call per step. The metrics computed
from them live in :mod:`hjvin.metrics.protocol`.

Slipping dynamics (``eval.slip``, the world's slip; docs/method.md#slipping-dynamics): the
executed move is drawn from the world's outcomes of the chosen one
(:meth:`hjvin.worlds.gridworld.World.outcome_table`: with probability ``slip`` one of the two
moves 45 degrees either side, ``slip / 2`` each) and judged by the same rules as a chosen move.
The policy table is the same; only the executed move changes, and each start is rolled out
``samples`` times, all at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hjvin.data.splits import GridData
from hjvin.planners.contracts import NO_FILTER, SafetyValued, own_filter
from hjvin.worlds.gridworld import World, network_input

if TYPE_CHECKING:
    import torch

SUCCESS, VIOLATION, TIMEOUT = 0, 1, 2
OUTCOME_NAMES = {SUCCESS: "success", VIOLATION: "violation", TIMEOUT: "timeout"}


@dataclass
class Rollouts:
    outcome: np.ndarray  # T: SUCCESS / VIOLATION / TIMEOUT
    steps: np.ndarray  # T: moves made (a violating move is not made)
    cost: np.ndarray  # T: path cost of the moves made
    paths: list[np.ndarray] | None = None  # per trajectory, visited cells (steps + 1) x 2
    samples: int = 1  # rollouts per start of a split, consecutive (start-major): T = starts x samples
    # with a safety filter's marks: per trajectory, the moves the filter changed and the moves
    # made where it allowed none (the fallback); None without a filter
    changed: np.ndarray | None = None
    fallback: np.ndarray | None = None


def rollout(
    obstacles: np.ndarray,
    goals: np.ndarray,
    policy: np.ndarray,
    traj_map: np.ndarray,
    traj_start: np.ndarray,
    horizon: np.ndarray,
    world: World,
    keep_paths: bool = False,
    slip: float = 0.0,
    rng: np.random.Generator | None = None,
    marks: np.ndarray | None = None,
) -> Rollouts:
    """Follow ``policy`` (``N x H x W`` action per cell) from every start at once, moving by
    ``world``'s rules.

    A rollout succeeds on reaching the goal, fails on a violation (the rollout ends there), and
    times out after ``horizon`` (``T``) moves otherwise.

    ``slip`` > 0 (the world's slip): the executed move is sampled from ``world``'s outcomes of
    the chosen one (:meth:`hjvin.worlds.gridworld.Outcomes.sample`) with draws from ``rng``: one
    ``rng.random(T)`` per time step for every rollout, alive or not, so that rollout j's t-th
    draw is the same whichever policy runs (common random numbers across planners). At 0 no
    number is drawn and the moves are the chosen ones.

    ``marks`` (``N x H x W`` uint8, a safety filter's: bit 0, the filter changed the policy's
    move at that cell; bit 1, it allowed no move there): counted along each rollout, once per
    decision (every move made, and the violating one).
    """
    if slip > 0 and rng is None:
        raise ValueError("rollout: slip > 0 needs an rng")
    executed = world.outcome_table(slip) if slip > 0 else None
    t = len(traj_map)
    pos = traj_start.astype(np.int64).copy()
    outcome = np.full(t, TIMEOUT)
    steps = np.zeros(t, dtype=np.int64)
    cost = np.zeros(t)
    at_goal = (pos == goals[traj_map]).all(1)
    outcome[at_goal] = SUCCESS
    alive = ~at_goal & (horizon > 0)
    trace = [pos.copy()] if keep_paths else None
    changed = np.zeros(t, dtype=np.int64) if marks is not None else None
    fallback = np.zeros(t, dtype=np.int64) if marks is not None else None
    while alive.any():
        i = np.flatnonzero(alive)
        a = policy[traj_map[i], pos[i, 0], pos[i, 1]]
        if marks is not None:
            mark = marks[traj_map[i], pos[i, 0], pos[i, 1]]
            changed[i] += mark & 1
            fallback[i] += (mark >> 1) & 1
        if executed is not None:
            a = executed.sample(a, rng.random(t)[i])
        new, violated = world.step(obstacles, traj_map[i], pos[i], a)
        outcome[i[violated]] = VIOLATION
        moved = i[~violated]
        pos[moved] = new[~violated]
        steps[moved] += 1
        cost[moved] += world.costs[a[~violated]]
        done = (pos[moved] == goals[traj_map[moved]]).all(1)
        outcome[moved[done]] = SUCCESS
        alive[i[violated]] = False
        alive[moved[done]] = False
        alive &= steps < horizon
        if keep_paths:  # finished agents stay put, so the first steps + 1 rows are the path
            trace.append(pos.copy())
    paths = None
    if keep_paths:
        stacked = np.stack(trace, 1)  # T x (max steps + 1) x 2
        paths = [stacked[j, : steps[j] + 1] for j in range(t)]
    return Rollouts(outcome, steps, cost, paths, changed=changed, fallback=fallback)


def _jit(fn):
    try:
        import numba
    except ImportError:  # the same loop in Python: slower, the same numbers
        return fn
    return numba.njit(cache=True)(fn)


GOAL_END, VIOLATION_END, LOOP_END = 1, 2, 3


@_jit
def _path_ends(nxt, goal):
    """Where a deterministic walk from every cell ends: ``end`` (GOAL_END, VIOLATION_END, or
    LOOP_END for a cycle that never reaches either) and ``length``, the moves made before it
    (to the goal; before the violating move). ``nxt[x]``: the cell a move from x leads to, -1
    where it violates; ``goal[x]``: x is a goal. Each cell is walked once (memoised)."""
    n = nxt.shape[0]
    end = np.zeros(n, np.int8)
    length = np.zeros(n, np.int64)
    on_walk = np.zeros(n, np.bool_)
    walk = np.empty(n, np.int64)
    for s in range(n):
        if end[s]:
            continue
        top, x = 0, s
        while True:
            if end[x]:
                e, steps = end[x], length[x]
                break
            if goal[x]:
                end[x], length[x] = GOAL_END, 0
                e, steps = GOAL_END, 0
                break
            if on_walk[x]:  # a cycle: the walk and every cell on it loop
                e, steps = LOOP_END, 0
                break
            if nxt[x] < 0:  # the first move from x violates
                end[x], length[x] = VIOLATION_END, 0
                e, steps = VIOLATION_END, 0
                break
            on_walk[x] = True
            walk[top] = x
            top += 1
            x = nxt[x]
        for j in range(top - 1, -1, -1):
            z = walk[j]
            on_walk[z] = False
            steps += 1
            end[z], length[z] = e, steps
    return end, length


def greedy_outcomes(policy: np.ndarray, data: GridData, horizon_factor: float) -> np.ndarray:
    """The outcome of every start's rollout without slip (SUCCESS / VIOLATION / TIMEOUT), as
    :func:`rollout` finds it, from one move per cell instead of one per start and step.

    Without slip the move from a cell is the same whichever start the agent came from, so the
    walks form a graph with one edge a cell (:meth:`World.step` of the cell's greedy action):
    each cell's walk ends at the goal, in a violation or in a cycle, after a number of moves
    found once for all cells (:func:`_path_ends`). A start then succeeds iff its walk reaches
    the goal within the horizon, and violates iff its violating move comes before the horizon.
    For the every-cell split (%Suc over all free cells, thousands of starts a map) this is
    about 100x fewer steps than rolling each start out."""
    n, h, w = data.obstacles.shape
    m, r, c = (x.ravel() for x in np.indices((n, h, w)))
    new, violated = data.world.step(data.obstacles, m, np.stack([r, c], 1), policy.ravel())
    nxt = np.where(violated, -1, (m * h + new[:, 0]) * w + new[:, 1])
    goal = np.zeros(n * h * w, bool)
    goal[(np.arange(n) * h + data.goals[:, 0]) * w + data.goals[:, 1]] = True
    end, length = _path_ends(nxt.astype(np.int64), goal)
    start = (data.traj_map.astype(np.int64) * h + data.traj_start[:, 0]) * w + data.traj_start[:, 1]
    e, steps, horizon = end[start], length[start], horizon_of(data, horizon_factor)
    outcome = np.full(len(start), TIMEOUT)
    outcome[(e == GOAL_END) & (steps <= horizon)] = SUCCESS
    outcome[(e == VIOLATION_END) & (steps < horizon)] = VIOLATION
    return outcome


def horizon_of(data: GridData, horizon_factor: float) -> np.ndarray:
    """Rollout horizon: ``horizon_factor`` x the expert path length (public VIN: 2x)."""
    return np.ceil(horizon_factor * data.traj_steps.astype(float)).astype(np.int64)


def per_map_batch(nets, data: GridData, fn, outputs: int = 1,
                  batch_maps: int = 256) -> list[np.ndarray]:
    """``fn(images)`` on every map of a split, ``batch_maps`` maps at a time, with ``nets`` in
    eval mode (restored after) and no gradients: ``fn`` returns a tuple of ``outputs`` tensors,
    each with one entry per map, and each comes back concatenated over the maps as a numpy
    array (empty ``0 x H x W`` ones for a split without maps)."""
    import torch  # here, so that the tables (which read the metric schema) never load torch

    nets = list(nets)
    was_training = [net.training for net in nets]
    for net in nets:
        net.eval()
    device = next(nets[0].parameters()).device
    images = torch.from_numpy(network_input(data.obstacles, data.goals))
    parts = []
    try:
        with torch.no_grad():
            for start in range(0, data.n_maps, batch_maps):
                out = fn(images[start : start + batch_maps].to(device))
                parts.append([t.cpu().numpy() for t in out])
    finally:
        for net, was in zip(nets, was_training, strict=True):
            net.train(was)
    if not parts:
        empty = np.zeros((0,) + data.obstacles.shape[1:], np.int64)
        return [empty] * outputs
    return [np.concatenate(column) for column in zip(*parts, strict=True)]


def greedy_policy(net: torch.nn.Module, data: GridData, batch_maps: int = 256) -> np.ndarray:
    """The network's argmax action at every cell of every map, ``N x H x W``."""
    return per_map_batch([net], data, lambda x: (net.policy_logits(x).argmax(1),),
                         batch_maps=batch_maps)[0]


def _raw_logits(net: torch.nn.Module, images: torch.Tensor) -> torch.Tensor:
    """A planner's logits at every cell before any filter of its own."""
    if own_filter(net) != NO_FILTER:
        return net.policy_logits(images, shield=NO_FILTER)
    return net.policy_logits(images)


def shielded_policy(net: torch.nn.Module, data: GridData, guard: torch.nn.Module, kind: str,
                    batch_maps: int = 256, world_slip: float | None = None,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``net``'s greedy policy under the safety filter of ``guard`` (an HJ-VIN; ``kind``: its
    filter, :data:`hjvin.filters.FILTERS`), judged by the split's corner rule:
    (the filtered argmax ``N x H x W``, the rollout marks ``N x H x W`` uint8, bit 0 where the
    filter changed the argmax and bit 1 where it allowed no move, and the filter's safety value
    ``N x H x W``). ``world_slip``: the slip the rollouts move under, which the ``risk`` filter
    reads (None: the slip ``guard`` assumes)."""
    cut = data.world.corner_cutting

    def filtered(x):
        return filtered_argmax(net, guard, kind, x, cut, world_slip)

    policy, marks, values = per_map_batch((net, guard), data, filtered, 3, batch_maps)
    return policy, marks.astype(np.uint8), values


def filtered_argmax(net: torch.nn.Module, guard: torch.nn.Module, kind: str, x: torch.Tensor,
                    corner_cutting: bool, world_slip: float | None = None) -> tuple:
    """On input images ``x``: ``net``'s move at every cell under ``guard``'s filter of ``kind``
    (``B x H x W``), its marks (bit 0: the filter changed the move; bit 1: it allowed none)
    and the filter's safety value (``B x H x W``)."""
    from hjvin.filters.moves import mask_logits

    raw = _raw_logits(net, x)
    safety = guard.safety_filter(kind, corner_cutting)
    value = safety.value(x)
    masked, none = mask_logits(raw, safety.moves(value, x[:, 1] > 0, world_slip))
    chosen = masked.argmax(1)
    mark = (chosen != raw.argmax(1)).to(chosen.dtype) | (none.to(chosen.dtype) << 1)
    return chosen, mark, value[:, 0]


def margin_table(net: torch.nn.Module, data: GridData, batch_maps: int = 256) -> np.ndarray | None:
    """The margin l a planner's own backup reads, ``N x H x W``; None for a planner without one."""
    if not isinstance(net, SafetyValued):
        return None
    return per_map_batch([net], data, lambda x: (net.margins(x, net.reward(x))["l"][:, 0],),
                         batch_maps=batch_maps)[0]


def rollout_split(policy: np.ndarray, data: GridData, horizon_factor: float,
                  keep_paths: bool = False, slip: float = 0.0, samples: int = 1,
                  rng: np.random.Generator | None = None,
                  marks: np.ndarray | None = None) -> Rollouts:
    """Rollouts of ``policy`` from every start of a split, under the split's own rules.

    ``slip`` > 0: ``samples`` Monte Carlo rollouts per start, all at once, start-major (start
    t's are rows ``t * samples`` to ``(t + 1) * samples - 1``), slipping with draws from ``rng``.
    At ``slip`` 0 a rollout is deterministic: one per start, whatever ``samples`` says."""
    horizon = horizon_of(data, horizon_factor)
    if slip <= 0:
        return rollout(data.obstacles, data.goals, policy, data.traj_map, data.traj_start,
                       horizon, data.world, keep_paths, marks=marks)
    n = int(samples)
    ro = rollout(data.obstacles, data.goals, policy, np.repeat(data.traj_map, n),
                 np.repeat(data.traj_start, n, axis=0), np.repeat(horizon, n), data.world,
                 keep_paths, slip, rng, marks)
    ro.samples = n
    return ro
