"""Perfect mazes (``world=maze``, docs/method.md#mazes): one-cell corridors and one-cell walls,
carved by a randomised depth-first search on the odd lattice, like the GPPN paper's maze
benchmark (15x15 and 28x28).

The rooms are the cells (2i+1, 2j+1); the search knocks down the wall cell between a room and a
random unvisited neighbour room, or backtracks when there is none, so the free cells are a
spanning tree of the rooms. Every other cell is wall, the outer ring included. On an even size
the maze is that of the odd size one below it, and the last row and column stay wall.

Registered as the map kind ``maze`` (:mod:`hjvin.worlds.kinds`); its cache keys leave out the
obstacle squares and carry ``maze_version``.

Pure numpy, vectorised across mazes: a depth-first search on R rooms makes exactly 2R - 1 stack
operations (R - 1 pushes, R pops) whatever the maze, so all mazes drawn together advance in lockstep,
one vector step per operation.
"""

from __future__ import annotations

import math

import numpy as np

from hjvin.worlds.gridworld import World
from hjvin.worlds.kinds import MapKind, register

# bump when the mazes drawn from a seed change: it is part of every maze cache key
MAZE_VERSION = 1
# the search's moves between rooms, two cells at a time: N, S, E, W
ROOM_STEPS = np.array([(-1, 0), (1, 0), (0, 1), (0, -1)], dtype=np.int64)


def lattice(size: int) -> int:
    """The odd side the maze is carved on: ``size`` if odd, else ``size - 1``."""
    return size if size % 2 else size - 1


def rooms_per_side(size: int) -> int:
    return (lattice(size) - 1) // 2


def free_cells(size: int) -> int:
    """Free cells of every maze of this size: its R rooms and the R - 1 walls knocked down."""
    return 2 * rooms_per_side(size) ** 2 - 1


def maze_maps_bound(size: int) -> float:
    """An upper bound on the distinct (maze, goal) maps of this size: the spanning trees of the
    rooms' grid graph (Kirchhoff's matrix-tree theorem) times the free cells. The search reaches
    fewer trees (88 of the 192 on 8x8, in 20000 draws). ``inf`` from 13x13 on (6 x 6 rooms
    and more), where the trees number 3e13 and more: no split is that large."""
    r = rooms_per_side(size)
    if r > 5:
        return math.inf
    nb = _room_neighbours(r)
    laplacian = np.zeros((r * r, r * r))
    for room, row in enumerate(nb):
        for other in row[row >= 0]:
            laplacian[room, other] = -1.0
        laplacian[room, room] = float((row >= 0).sum())
    trees = np.linalg.det(laplacian[1:, 1:]) if r > 1 else 1.0
    return float(round(trees)) * free_cells(size)


def _room_neighbours(r: int) -> np.ndarray:
    """``R x 4``: the room N, S, E, W of each room (row-major index i * r + j), -1 off the lattice."""
    i, j = np.divmod(np.arange(r * r), r)
    ni, nj = i[:, None] + ROOM_STEPS[:, 0], j[:, None] + ROOM_STEPS[:, 1]
    inside = (ni >= 0) & (ni < r) & (nj >= 0) & (nj < r)
    return np.where(inside, ni * r + nj, -1)


def generate_mazes(n: int, size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Draw n perfect mazes on ``size x size`` grids (``size >= 5``).

    Draws from ``rng``, in this order: the search's root room of every maze (uniform), then at
    every stack operation one uniform number per maze and direction (the unvisited neighbour room
    with the largest one is carved to next), then the goal of every maze, a uniform free cell.

    Returns obstacles ``N x H x W`` (bool, True = wall) and goals ``N x 2`` (row, col), as
    :func:`hjvin.worlds.gridworld.generate_maps` does.
    """
    if size < 5:
        raise ValueError(f"a maze needs a grid of at least 5x5, not {size}x{size}")
    r = rooms_per_side(size)
    n_rooms = r * r
    neighbours = _room_neighbours(r)
    room_row, room_col = (2 * k + 1 for k in np.divmod(np.arange(n_rooms), r))
    maps = np.arange(n)

    root = rng.integers(0, n_rooms, size=n)
    visited = np.zeros((n, n_rooms), dtype=bool)
    visited[maps, root] = True
    stack = np.empty((n, n_rooms), dtype=np.int64)
    stack[:, 0] = root
    depth = np.ones(n, dtype=np.int64)
    free = np.zeros((n, size, size), dtype=bool)
    free[:, room_row, room_col] = True  # all rooms: the (odd, odd) cells
    # 2R - 1 operations in all; the last pops the root, after every push: 2R - 2 suffice
    for _ in range(2 * n_rooms - 2):
        top = stack[maps, depth - 1]
        nb = neighbours[top]  # N x 4
        ok = (nb >= 0) & ~visited[maps[:, None], np.maximum(nb, 0)]
        score = np.where(ok, rng.random((n, 4)), -1.0)
        push = ok.any(1)
        p = maps[push]
        nxt = nb[p, score[p].argmax(1)]
        here = top[push]
        visited[p, nxt] = True
        stack[p, depth[p]] = nxt
        depth[p] += 1
        depth[~push] -= 1
        # the wall cell between the two rooms: their midpoint
        free[p, (room_row[here] + room_row[nxt]) // 2, (room_col[here] + room_col[nxt]) // 2] = True

    n_free = free_cells(size)
    pick = rng.integers(0, n_free, size=n)
    flat = free.reshape(n, -1)
    rank = np.cumsum(flat, axis=1) - 1  # rank of each free cell in row-major order
    goal_flat = np.argmax(flat & (rank == pick[:, None]), axis=1)
    goals = np.stack(np.divmod(goal_flat, size), axis=1).astype(np.int64)
    return ~free, goals


def longest_path(size: int) -> int:
    """No path is longer than a maze's free cells (a fixed number: a tree of them) allow."""
    return free_cells(size) - 1


def _draw(n: int, size: int, params, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return generate_mazes(n, size, rng)


def usable_moves(world: World) -> tuple[int, ...]:
    """The moves a maze can make: every 2x2 block of a maze holds an (even, even) wall cell, so
    without corner cutting no diagonal move is ever legal and only the 4 straight moves remain."""
    return tuple(range(world.n_actions)) if world.corner_cutting else world.straight_moves


KIND = register(MapKind(name="maze", draw=_draw, longest_path=longest_path,
                        maps_bound=maze_maps_bound, version=MAZE_VERSION, noun="maze",
                        usable_moves=usable_moves))
