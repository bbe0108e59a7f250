"""Rooms joined by doorways (``world=rooms``, docs/method.md#rooms), in the family of the
four-rooms benchmark (Sutton, Precup & Singh 1999), with rooms of random sizes and doorways at
random places.

A walled grid is cut by recursive division. The interior is one region. A region is cut by a
wall line across its longer side (either way when it is square), at a random place that leaves
both sides at least ``MIN_SIDE`` cells wide. One or two doorway gaps (``MAX_DOORS``) are opened
in the line at random places, and both sides are cut again. A region longer than ``MAX_SIDE``
on a side is always cut. A smaller one is cut with probability ``CUT_P``, or else kept as a
room. The interior itself is always cut. The goal is a uniform free cell.

Wall lines lie on even rows and columns and doorways on odd ones, so no later line can end in
a doorway and block it. Each cut joins its two sides through a doorway, so every free cell
reaches every other, by straight moves alone.

Registered as the map kind ``rooms`` (:mod:`hjvin.worlds.kinds`). Its cache keys leave out the
obstacle squares and carry ``rooms_version``. Pure numpy. The walls are drawn one map at a time
(a handful of cuts each), and the goals of all maps at once.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from hjvin.worlds.kinds import MapKind, register

ROOMS_VERSION = 1  # bump when the maps drawn from a seed change: it is part of every cache key
MIN_SIDE = 2  # no room is narrower than this, in cells
MAX_SIDE = 7  # a region longer than this on a side is always cut
CUT_P = 0.25  # the chance that a region within MAX_SIDE is cut again rather than kept as a room
MAX_DOORS = 2  # doorways per wall line: 1 to this many, uniform
MIN_SIZE = 8  # the smallest grid whose interior can be cut (a line on an even row, rooms of MIN_SIDE)
COUNT_CAP = 10**15  # layouts counted beyond this are as good as infinitely many: maps_bound is inf
BLOCK = 256  # uniform numbers drawn from the generator at a time for the cuts


def _line_offsets(length: int) -> list[int]:
    """Where a wall line may cut a side of ``length`` cells whose first cell is on an odd row
    (or column): odd offsets from the first cell (even rows), MIN_SIDE cells either side."""
    return list(range(MIN_SIDE + (MIN_SIDE + 1) % 2, length - MIN_SIDE, 2))


@cache
def _cuts(height: int, width: int) -> list[tuple[int, list[int]]]:
    """The cuts of a ``height x width`` region: ``(axis, offsets)``, axis 0 a line along a row
    (cutting the height), axis 1 along a column, across the longer side (both when square)."""
    sides = (height, width)
    return [(axis, _line_offsets(sides[axis])) for axis in (0, 1)
            if sides[axis] == max(sides) and _line_offsets(sides[axis])]


def _door_places(length: int) -> int:
    """How many doorway places a line of ``length`` cells has, starting on an odd row or column:
    its even offsets (odd rows and columns)."""
    return (length + 1) // 2


class _Uniforms:
    """Uniform numbers from ``rng``, drawn BLOCK at a time (one generator call per number would
    cost more than the cut it decides)."""

    def __init__(self, rng: np.random.Generator):
        self.rng, self.numbers = rng, iter(())

    def next(self) -> float:
        u = next(self.numbers, None)
        if u is None:
            self.numbers = iter(self.rng.random(BLOCK).tolist())
            u = next(self.numbers)
        return u

    def below(self, n: int) -> int:
        """A uniform integer in [0, n)."""
        return min(int(self.next() * n), n - 1)


def _draw_walls(size: int, uniforms: _Uniforms) -> bytearray:
    """One map's walls by the recursive division above: ``size * size`` cells, row-major, 1 for
    a wall (a bytearray: a line is one slice assignment)."""
    walls = bytearray(size * size)
    for start, stride in ((0, 1), ((size - 1) * size, 1), (0, size), (size - 1, size)):
        walls[start : start + stride * size : stride] = b"\x01" * size  # the outer ring
    regions = [(1, 1, size - 2, size - 2, True)]  # top, left, height, width, is the interior
    while regions:
        top, left, height, width, interior = regions.pop()
        cuts = _cuts(height, width)
        if not cuts:
            continue
        if not interior and max(height, width) <= MAX_SIDE and uniforms.next() >= CUT_P:
            continue  # kept as a room
        axis, offsets = cuts[uniforms.below(len(cuts))] if len(cuts) > 1 else cuts[0]
        at = offsets[uniforms.below(len(offsets))]
        if axis == 0:  # a line along row top + at
            start, stride, length = (top + at) * size + left, 1, width
            regions += [(top, left, at, width, False),
                        (top + at + 1, left, height - at - 1, width, False)]
        else:  # along column left + at
            start, stride, length = top * size + left + at, size, height
            regions += [(top, left, height, at, False),
                        (top, left + at + 1, height, width - at - 1, False)]
        walls[start : start + stride * length : stride] = b"\x01" * length
        places = list(range(_door_places(length)))
        n_doors = 1 + uniforms.below(min(MAX_DOORS, len(places)))
        for i in range(n_doors):  # distinct places, by a partial shuffle
            j = i + uniforms.below(len(places) - i)
            places[i], places[j] = places[j], places[i]
            walls[start + 2 * places[i] * stride] = 0  # place i: offset 2i along the line
    return walls


def generate_rooms(n: int, size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Draw n maps of rooms on ``size x size`` grids (``size >= MIN_SIZE``).

    Draws from ``rng``, in this order: uniform numbers, BLOCK at a time, that decide the walls
    of each map in turn (per region: whether to cut it, the axis when it is square, the line's
    place, its number of doorways, their places); then the goal of every map, a uniform free
    cell.

    Returns obstacles ``N x H x W`` (bool, True = wall) and goals ``N x 2`` (row, col), as
    :func:`hjvin.worlds.gridworld.generate_maps` does.
    """
    if size < MIN_SIZE:
        raise ValueError(f"rooms need a grid of at least {MIN_SIZE}x{MIN_SIZE}, not {size}x{size}")
    uniforms = _Uniforms(rng)
    walls = b"".join(_draw_walls(size, uniforms) for _ in range(n))
    obstacles = np.frombuffer(walls, dtype=np.uint8).reshape(n, size, size).astype(bool)
    flat = ~obstacles.reshape(n, -1)
    pick = rng.integers(0, flat.sum(1))  # the rank of the goal among the map's free cells
    rank = np.cumsum(flat, axis=1) - 1
    goal_flat = np.argmax(flat & (rank == pick[:, None]), axis=1)
    goals = np.stack(np.divmod(goal_flat, size), axis=1).astype(np.int64)
    return obstacles, goals


def longest_path(size: int) -> int:
    """An upper bound on any path's moves: the free cells, at most the interior less the first
    line across it (all but its doorways), less one."""
    return (size - 2) ** 2 - (size - 2 - MAX_DOORS) - 1


@cache
def _layouts(height: int, width: int, interior: bool) -> int:
    """How many ways the division can draw a region's walls (an upper bound on the distinct
    layouts: two ways may give one), saturated at COUNT_CAP."""
    cuts = _cuts(height, width)
    if not cuts:
        return 1
    total = 0 if interior or max(height, width) > MAX_SIDE else 1  # kept as one room
    for axis, offsets in cuts:
        places = _door_places(width if axis == 0 else height)
        doorings = sum(math.comb(places, k) for k in range(1, min(MAX_DOORS, places) + 1))
        for at in offsets:
            if axis == 0:
                sides = _layouts(at, width, False) * _layouts(height - at - 1, width, False)
            else:
                sides = _layouts(height, at, False) * _layouts(height, width - at - 1, False)
            total = min(COUNT_CAP, total + doorings * sides)
    return total


def rooms_maps_bound(size: int) -> float:
    """An upper bound on the distinct (map, goal) pairs of this size: the ways to draw the walls
    times the most free cells. ``inf`` where the ways pass COUNT_CAP (no split is that large)."""
    layouts = _layouts(size - 2, size - 2, True)
    return math.inf if layouts >= COUNT_CAP else float(layouts * (longest_path(size) + 1))


def _draw(n: int, size: int, params, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return generate_rooms(n, size, rng)


KIND = register(MapKind(name="rooms", draw=_draw, longest_path=longest_path,
                        maps_bound=rooms_maps_bound, version=ROOMS_VERSION, noun="rooms map"))
