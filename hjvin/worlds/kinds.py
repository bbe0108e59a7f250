"""The map kinds (``data.world``): a registry that every kind module of :mod:`hjvin.worlds` joins
by calling :func:`register` when it is imported.

A kind says how to draw maps and what the config checks and the cache key need to know about
them. The registry finds its kinds itself: the first lookup imports every module of the
``hjvin.worlds`` package, so a new world is one module here (plus its ``conf/world/`` file)
and no edit anywhere else.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hjvin.worlds.gridworld import World

# draw(n, size, params, rng) -> (obstacles N x H x W bool, goals N x 2): ``params`` is the
# split's parameters (hjvin.draw's DataParams, read by attribute: this floor never imports it)
Draw = Callable[[int, int, object, np.random.Generator], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class MapKind:
    """One kind of map.

    ``longest_path(size)``: an upper bound on the moves of any shortest path on a map of that
    size (the config refuses detour criteria and start counts beyond it). ``maps_bound(size)``:
    an upper bound on the distinct (map, goal) pairs of that size, where so few exist that a
    split may ask for more (``None``: never). ``obstacle_counts``: are ``data.max_obstacles``
    and ``data.max_obstacle_size`` part of what is drawn (and so of the cache key)?
    ``version``: the kind's generator version, keyed as ``<name>_version`` (bump it when the
    maps drawn from a seed change); ``keyed_by_name``: is ``data.world`` in the cache key (only
    the obstacles world, older than the key, leaves it out). ``noun``: the map in messages (an
    s makes it plural). ``usable_moves(world)``: the actions a map of this kind can ever make
    without a violation under the world's rules, in action order (``None``: all of the
    world's moves); a planner's Q gets a channel per usable move (:meth:`moves`).
    """

    name: str
    draw: Draw
    longest_path: Callable[[int], int]
    maps_bound: Callable[[int], float] | None = None
    obstacle_counts: bool = False
    version: int | None = None
    keyed_by_name: bool = True
    noun: str = "grid"
    usable_moves: Callable[[World], tuple[int, ...]] | None = None

    def moves(self, world: World) -> tuple[int, ...]:
        """The actions usable on this kind of map under ``world``'s rules, in action order."""
        usable = world.move_set if self.usable_moves is None else self.usable_moves(world)
        return tuple(a for a in usable if a in world.move_set)

    def key_entries(self) -> dict[str, int]:
        """What the kind adds to a split's cache key."""
        return {} if self.version is None else {f"{self.name}_version": self.version}


_KINDS: dict[str, MapKind] = {}
_discovered = False


def register(kind: MapKind) -> MapKind:
    """Add a kind (a kind module calls this at import); a name taken by another module is an
    error."""
    known = _KINDS.get(kind.name)
    if known is not None and known.draw.__module__ != kind.draw.__module__:
        raise ValueError(f"map kind {kind.name!r} is registered twice: by "
                         f"{known.draw.__module__} and {kind.draw.__module__}")
    _KINDS[kind.name] = kind
    return kind


def _discover() -> None:
    """Import every module of this package once, so that each kind module registers itself."""
    global _discovered
    if _discovered:
        return
    package = importlib.import_module(__package__)
    for module in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{__package__}.{module.name}")
    _discovered = True


def kind_names() -> tuple[str, ...]:
    """The registered kinds' names, sorted."""
    _discover()
    return tuple(sorted(_KINDS))


def map_kind(name: str) -> MapKind:
    """The kind called ``name`` (KeyError naming the known ones if there is none)."""
    _discover()
    if name not in _KINDS:
        raise KeyError(f"no map kind {name!r}: the kinds are {', '.join(kind_names())}")
    return _KINDS[name]
