"""The GPPN authors' mazes (``world=gppn_maze``; Lee et al. 2018, docs/method.md#the-gppn-authors-mazes):
a randomised depth-first maze with random wall removal ("decimation"), the maze benchmark of
their repository, written here from its description.

1. **Carve.** The rooms are the cells at odd (row, column) below the size. A depth-first search
   from the room (1, 1) keeps a stack of (room, the step it was reached by): it pops one; a
   room carved already is skipped; else it and the wall cell behind it (between it and the room
   it was reached from) become free, and its unvisited neighbour rooms two cells N, E, W and S
   are pushed in a random order. The free cells are then a spanning tree of the rooms: a
   perfect maze. On an odd size the outer ring stays wall; on an even size (their 28x28) the
   rooms reach the last row and column, which can be free.
2. **Decimate.** A decimation d is drawn per maze, uniform in [0, 1] (their default range), and
   every interior cell (rows and columns 1 .. size - 2, pillars included) is made free with
   probability d. At d = 0 the maze stays perfect; at d = 1 the interior is one open room.
3. **Goal.** A uniform interior cell, made free if it was wall.

What differs from their generator, beside the random stream: a split here holds distinct
(maze, goal) pairs and its splits are disjoint (hjvin.data.splits), where theirs keeps each maze
array once; a map whose goal no cell reaches (a freed pillar whose four walls stand, about 1 map
in 700 on 15x15) is drawn again here, where theirs keeps it.

Registered as the map kind ``gppn_maze`` (:mod:`hjvin.worlds.kinds`); its cache keys carry
``gppn_maze_version`` and leave out the obstacle squares. One maze at a time in Python: 25 000
mazes of 15x15 take a few seconds.
"""

from __future__ import annotations

import numpy as np

from hjvin.worlds.kinds import MapKind, register

GPPN_MAZE_VERSION = 1  # bump when the mazes drawn from a seed change: it is in every cache key
START_ROOM = (1, 1)  # where their search starts
DECIMATION = (0.0, 1.0)  # the range d is drawn from (their generate_dataset defaults)
ROOM_STEPS = ((-1, 0), (0, 1), (0, -1), (1, 0))  # N E W S, one cell; rooms lie two apart
MIN_SIZE = 5


def carve(size: int, rng: np.random.Generator) -> np.ndarray:
    """The perfect maze of step 1: ``size x size`` bool, True = free."""
    free = np.zeros((size, size), dtype=bool)
    stack = [(START_ROOM, (0, 0))]
    while stack:
        (r, c), (dr, dc) = stack.pop()
        if free[r, c]:
            continue
        free[r, c] = free[r - dr, c - dc] = True  # the room, and the wall cell it came through
        for k in rng.permutation(4):
            dr, dc = ROOM_STEPS[k]
            nr, nc = r + 2 * dr, c + 2 * dc
            if 0 <= nr < size and 0 <= nc < size and not free[nr, nc]:
                stack.append(((nr, nc), (dr, dc)))
    return free


def decimate(free: np.ndarray, d: float, rng: np.random.Generator) -> np.ndarray:
    """Step 2: every interior cell made free with probability ``d`` (in place; returned)."""
    inner = free[1:-1, 1:-1]
    inner |= rng.random(inner.shape) < d
    return free


def generate_gppn_mazes(n: int, size: int, rng: np.random.Generator,
                        decimation: tuple[float, float] = DECIMATION
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Draw n mazes (steps 1-3). Per maze, from ``rng`` in this order: the search's
    permutations, d, the decimation's uniforms, the goal's row and column. Returns obstacles
    ``N x H x W`` (bool, True = wall) and goals ``N x 2`` (row, col), as
    :func:`hjvin.worlds.gridworld.generate_maps` does."""
    if size < MIN_SIZE:
        raise ValueError(f"a GPPN maze needs a grid of at least {MIN_SIZE}x{MIN_SIZE}, "
                         f"not {size}x{size}")
    low, high = decimation
    obstacles = np.empty((n, size, size), dtype=bool)
    goals = np.empty((n, 2), dtype=np.int64)
    for i in range(n):
        free = decimate(carve(size, rng), rng.uniform(low, high), rng)
        goal = rng.integers(1, size - 1, size=2)
        free[goal[0], goal[1]] = True
        obstacles[i], goals[i] = ~free, goal
    return obstacles, goals


def longest_path(size: int) -> int:
    """No shortest path is longer than the free cells: at most every cell."""
    return size * size - 1


def _draw(n: int, size: int, params, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return generate_gppn_mazes(n, size, rng)


KIND = register(MapKind(name="gppn_maze", draw=_draw, longest_path=longest_path,
                        version=GPPN_MAZE_VERSION, noun="maze"))
