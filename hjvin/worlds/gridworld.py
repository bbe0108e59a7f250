"""Grid worlds (thesis ch. 2 and 4): random obstacle maps and the :class:`World` that holds their
rules and dynamics: the moves, their costs, corner cutting, the safety-checked step, and the
stochastic outcomes of an action (:class:`Outcomes`), of which the slip is one instance
(docs/method.md#8-slip-and-the-robust-oracle).

Pure numpy, vectorised across domains: every function takes a stack of N maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The thesis' action set A = {N, S, E, W, NE, NW, SE, SW}, as (d_row, d_col): the public VIN's order.
DELTAS = np.array(
    [(-1, 0), (1, 0), (0, 1), (0, -1), (-1, 1), (-1, -1), (1, 1), (1, -1)], dtype=np.int64
)
N_ACTIONS = len(DELTAS)
COSTS = np.where(np.abs(DELTAS).sum(1) == 2, np.sqrt(2.0), 1.0)  # Dijkstra edge costs


def _slip_neighbours(deltas: np.ndarray) -> np.ndarray:
    """``A x 2``: for each move, the two moves at 45 degrees either side of it, by angle
    (counter-clockwise first, as drawn with row 0 at the top: N -> NW, NE; NE -> N, E)."""
    eighths = np.rint(np.arctan2(-deltas[:, 0], deltas[:, 1]) / (np.pi / 4)).astype(np.int64) % 8
    index = {int(e): a for a, e in enumerate(eighths)}
    return np.array([[index[(int(e) + 1) % 8], index[(int(e) - 1) % 8]] for e in eighths],
                    dtype=np.int64)


SLIP_NEIGHBOURS = _slip_neighbours(DELTAS)
MOVE_SETS = ("moore", "news")  # data.moves: World.moves
STRAIGHT_MOVES = tuple(int(a) for a in np.flatnonzero(np.abs(DELTAS).sum(1) == 1))  # N S E W


def slip_probability(p) -> float:
    """``p`` as a slip probability: a number in [0, 1] (a ValueError naming it otherwise)."""
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 1:
        raise ValueError(f"slip p={p!r}: must be a number in [0, 1]")
    return float(p)


@dataclass(frozen=True, eq=False)
class Outcomes:
    """The stochastic outcomes of every action, in array form (docs/method.md#slipping-dynamics):
    choosing action a executes move ``moves[a, k]`` with probability ``probs[k]``. Only the moves
    of positive probability are listed (the support O(a)), the chosen move first where it can
    happen; every action has the same probabilities, in the same columns.

    ``draw``: the order in which a uniform draw u in [0, 1) meets the columns, so that sampled
    moves (:meth:`sample`) follow the same table: the first column of ``draw`` takes u below its
    probability, the next the interval after it, and the last the rest.
    """

    moves: np.ndarray  # A x K actions
    probs: np.ndarray  # K, summing to 1
    draw: tuple[int, ...]  # a permutation of the K columns

    def of(self, action: int) -> list[tuple[int, float]]:
        """``[(move, probability)]``: what choosing ``action`` executes."""
        return [(int(m), float(w)) for m, w in zip(self.moves[action], self.probs, strict=True)]

    def support(self) -> np.ndarray:
        """``A x K``: the moves each action may execute, O(a) (what a worst case plays against)."""
        return self.moves

    def sample(self, actions: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The moves executed for chosen ``actions`` (``T``) given uniform draws ``u`` (``T``) in
        [0, 1): the column of ``draw`` whose interval of [0, 1) holds u (inverse CDF)."""
        order = np.asarray(self.draw)
        edges = np.cumsum(self.probs[order])[:-1]  # where each column's interval ends
        pick = (u[:, None] >= edges).sum(1)
        return self.moves[actions, order[pick]]

    def groups(self) -> list[tuple[float, list[int]]]:
        """The columns by probability, ``[(w, columns)]`` in order of first appearance: an
        expectation adds up each group's values, then weighs the sums (for the slip:
        (1 - p) Q_a + p / 2 (Q_a+ + Q_a-))."""
        out: dict[float, list[int]] = {}
        for k, w in enumerate(self.probs.tolist()):
            out.setdefault(w, []).append(k)
        return list(out.items())


def slip_model(p: float) -> Outcomes:
    """The slip (docs/method.md#slipping-dynamics): with probability p the executed move is one of
    the two moves 45 degrees either side of the chosen one, p / 2 each (:data:`SLIP_NEIGHBOURS`,
    counter-clockwise first), else the chosen move. Columns: a, a+, a- with 1 - p, p / 2, p / 2,
    those of probability 0 left out (one outcome at p = 0, the two slips at p = 1). A draw u
    picks a+ below p / 2, a- below p, a itself from p on."""
    p = slip_probability(p)
    chosen = np.arange(len(DELTAS))[:, None]
    if p == 0:
        return Outcomes(chosen, np.array([1.0]), (0,))
    if p == 1:
        return Outcomes(SLIP_NEIGHBOURS, np.array([0.5, 0.5]), (0, 1))
    return Outcomes(np.concatenate([chosen, SLIP_NEIGHBOURS], axis=1),
                    np.array([1.0 - p, p / 2, p / 2]), (1, 2, 0))


# obstacle-mask cells (maps x obstacles x side) built at once: the draws are made for all maps
# first, so chunking the masks leaves the maps unchanged and bounds memory at any grid size
MASK_CELLS = 1 << 22


def generate_maps(
    n: int,
    size: int,
    max_obstacles: int,
    max_obstacle_size: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw n random domains like the public PyTorch VIN's generator.

    Up to ``max_obstacles`` squares of side ``ceil(U * max_obstacle_size)`` at uniform corners
    (clipped at the border), a square that would cover the goal is rejected, then the outer
    ring becomes wall. The goal is a uniform interior cell.

    Returns obstacles ``N x H x W`` (bool, True = obstacle or wall) and goals ``N x 2`` (row, col).
    """
    goals = rng.integers(1, size - 1, size=(n, 2))
    sides = np.ceil(rng.random((n, max_obstacles)) * max_obstacle_size).astype(np.int64)
    sides = np.maximum(sides, 1)
    corners = rng.integers(0, size, size=(n, max_obstacles, 2))
    obstacles = np.empty((n, size, size), dtype=bool)
    idx = np.arange(size)
    per = max(1, MASK_CELLS // (max(1, max_obstacles) * size))  # maps per chunk of the masks
    for s in range(0, n, per):
        lo = corners[s : s + per]
        hi = lo + sides[s : s + per, :, None]  # half-open [lo, hi)
        keep = ~np.all((lo <= goals[s : s + per, None]) & (goals[s : s + per, None] < hi), axis=-1)
        rows = (lo[..., 0, None] <= idx) & (idx < hi[..., 0, None]) & keep[..., None]  # N x O x H
        cols = (lo[..., 1, None] <= idx) & (idx < hi[..., 1, None])  # N x O x W
        # any over obstacles of rows & cols, as one batched matrix product
        obstacles[s : s + per] = np.matmul(rows.transpose(0, 2, 1).astype(np.float32),
                                           cols.astype(np.float32)) > 0
    obstacles[:, 0, :] = obstacles[:, -1, :] = True
    obstacles[:, :, 0] = obstacles[:, :, -1] = True
    return obstacles, goals


def shift(a: np.ndarray, d_row: int, d_col: int, fill) -> np.ndarray:
    """out[..., r, c] = a[..., r + d_row, c + d_col], ``fill`` where that lies off the grid."""
    out = np.full_like(a, fill)
    h, w = a.shape[-2:]
    rs, re = max(0, -d_row), min(h, h - d_row)
    cs, ce = max(0, -d_col), min(w, w - d_col)
    out[..., rs:re, cs:ce] = a[..., rs + d_row : re + d_row, cs + d_col : ce + d_col]
    return out


@dataclass(frozen=True)
class World:
    """The rules and dynamics of a grid world, in one place: every expert, rollout, oracle,
    backup, filter, plot and metric asks it.

    The moves are the thesis' 8 (``DELTAS``, costs 1 and sqrt 2). ``corner_cutting``: may a
    diagonal move squeeze between two blocked cells (the public VIN allows it, our default too)?
    What an action executes is :meth:`outcomes` under a slip probability p: the world's slip
    (``eval.slip``) for rollouts and the exact oracles, the slip a planner assumes
    (``model.backup_slip``) for the robust and expected HJ backups and the robust filter.
    """

    corner_cutting: bool = True
    # which moves the world has: moore, the 8 neighbours (the thesis'); news, the 4 straight
    # moves (the GPPN benchmark's NEWS). The planners keep 8 logits either way; under news a
    # diagonal one is never allowed, and choosing it is a violation
    moves: str = "moore"

    def __post_init__(self):
        if self.moves not in MOVE_SETS:
            raise ValueError(f"data.moves={self.moves!r}: must be one of {', '.join(MOVE_SETS)}")

    @property
    def move_set(self) -> tuple[int, ...]:
        """The actions this world has, in action order (all 8 under moore, N S E W under news)."""
        return tuple(range(N_ACTIONS)) if self.moves == "moore" else STRAIGHT_MOVES

    @property
    def n_actions(self) -> int:
        """A: the number of actions, a planner's logits per cell."""
        return N_ACTIONS

    @property
    def deltas(self) -> np.ndarray:
        """``A x 2`` (d_row, d_col) of the moves, in action order."""
        return DELTAS

    @property
    def costs(self) -> np.ndarray:
        """``A`` path cost of each move (Dijkstra's edge costs)."""
        return COSTS

    @property
    def slip_neighbours(self) -> np.ndarray:
        """``A x 2`` actions: the two moves 45 degrees either side of each move, the moves a
        slip executes instead of it (docs/method.md#slip-and-the-robust-oracle); counter-clockwise
        first: N -> (NW, NE), NE -> (N, E), E -> (NE, SE)."""
        return SLIP_NEIGHBOURS

    @property
    def straight_moves(self) -> tuple[int, ...]:
        """The actions that move along a row or column (N S E W), in action order."""
        return STRAIGHT_MOVES

    def outcome_table(self, slip: float = 0.0) -> Outcomes:
        """What every action executes under slip probability ``slip``, in array form
        (:func:`slip_model`); each executed move is judged by :meth:`step` like a chosen one."""
        return slip_model(slip)

    def outcomes(self, action: int, slip: float = 0.0) -> list[tuple[int, float]]:
        """``[(move, probability)]``: what choosing ``action`` executes under slip ``slip``
        (``[(action, 1.0)]`` without slip)."""
        return self.outcome_table(slip).of(action)

    def move_allowed(self, obstacles: np.ndarray) -> np.ndarray:
        """Which moves are safe: ``N x A x H x W`` bool, True where action a from (r, c) lands
        on a free cell of the grid (without corner cutting, a diagonal move also needs both
        cells it passes between to be free)."""
        free = ~obstacles
        allowed = np.empty((obstacles.shape[0], N_ACTIONS) + obstacles.shape[1:], dtype=bool)
        for a, (dr, dc) in enumerate(DELTAS):
            ok = free & shift(free, dr, dc, False)
            if not self.corner_cutting and dr and dc:
                ok &= shift(free, dr, 0, False) & shift(free, 0, dc, False)
            allowed[:, a] = ok if a in self.move_set else False
        return allowed

    def step(
        self, obstacles: np.ndarray, map_idx: np.ndarray, pos: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Deterministic move of agents at ``pos`` (``T x 2``) on maps ``map_idx`` (``T``).

        Returns the new positions and a violation flag: a move off the grid or into an obstacle
        or wall cell (or, without corner cutting, diagonally between two blocked cells). An agent
        that violates stays where it was; its rollout ends there.
        """
        h, w = obstacles.shape[1:]
        new = pos + DELTAS[actions]
        off = (new[:, 0] < 0) | (new[:, 0] >= h) | (new[:, 1] < 0) | (new[:, 1] >= w)
        r, c = np.clip(new[:, 0], 0, h - 1), np.clip(new[:, 1], 0, w - 1)
        violation = off | obstacles[map_idx, r, c]
        if not self.corner_cutting:
            diag = (DELTAS[actions] != 0).all(1)
            side_a = obstacles[map_idx, r, pos[:, 1]]
            side_b = obstacles[map_idx, pos[:, 0], c]
            violation |= diag & (side_a | side_b)
        if self.moves != "moore":  # a move the world does not have
            violation |= ~np.isin(actions, self.move_set)
        new = np.where(violation[:, None], pos, new)
        return new, violation


def network_input(obstacles: np.ndarray, goals: np.ndarray, goal_value: float = 10.0) -> np.ndarray:
    """The VIN input image ``N x 2 x H x W`` (float32): channel 0 obstacles (1) / free (0),
    channel 1 ``goal_value`` at the goal (the public VIN uses 10), 0 elsewhere."""
    n = obstacles.shape[0]
    x = np.zeros((n, 2) + obstacles.shape[1:], dtype=np.float32)
    x[:, 0] = obstacles
    x[np.arange(n), 1, goals[:, 0], goals[:, 1]] = goal_value
    return x
