"""The default map kind (``world=obstacles``, docs/method.md#maps): random squares on a walled
grid, drawn as the public PyTorch VIN draws them (:func:`hjvin.worlds.gridworld.generate_maps`).

Its cache keys are those from before worlds were a config group: ``data.world`` is not in them,
the square counts are, and there is no version of its own (the splits' generator version
covers it).
"""

from __future__ import annotations

import numpy as np

from hjvin.worlds.gridworld import generate_maps
from hjvin.worlds.kinds import MapKind, register


def draw(n: int, size: int, params, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n maps of ``params.max_obstacles`` squares of side up to ``params.max_obstacle_size``."""
    return generate_maps(n, size, params.max_obstacles, params.max_obstacle_size, rng)


def longest_path(size: int) -> int:
    """No path is longer than the interior's free cells allow."""
    return (size - 2) ** 2 - 1


KIND = register(MapKind(name="obstacles", draw=draw, longest_path=longest_path,
                        obstacle_counts=True, keyed_by_name=False))
