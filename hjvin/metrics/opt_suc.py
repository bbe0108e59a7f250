"""The GPPN authors' %Opt and %Suc (Lee et al. 2018), computed their way
(docs/method.md#the-gppn-authors-metrics).

For every free cell of a maze, the greedy policy is followed deterministically, and a move
the world does not allow (into a wall, off the grid, a move it does not have) leaves the agent
where it is, so that it never arrives:

- **%Opt**: the share of free cells from which the policy's path has as many moves as the
  fewest possible (a breadth-first count over the world's moves, every move one step, as their
  Dijkstra counts them). A cell from which neither reaches the goal counts as optimal, as theirs
  does.
- **%Suc**: the share of free cells from which the policy reaches the goal, in any number of
  moves.

Each is averaged over a maze's free cells (the goal included), then over mazes. They differ from
this project's ``optimal_all`` / ``success_all`` (:func:`hjvin.metrics.protocol.every_cell`):
those count only the cells that reach the goal, call the greedy move optimal where it is one of
the optimal moves, and give each rollout twice the expert's moves.
"""

from __future__ import annotations

import numpy as np

from hjvin.worlds.experts import move_counts, policy_steps
from hjvin.worlds.gridworld import World

NEVER = -1


def policy_moves(policy: np.ndarray, obstacles: np.ndarray, goals: np.ndarray,
                 world: World) -> np.ndarray:
    """The moves the greedy ``policy`` (``N x H x W`` actions) takes from every cell to the
    goal (NEVER: it stops at a move the world does not allow, or loops)."""
    allowed = world.move_allowed(obstacles)
    legal = np.take_along_axis(allowed, policy[:, None].astype(np.int64), axis=1)[:, 0]
    return policy_steps(np.where(legal, policy, NEVER), goals.astype(np.int64))


def gppn_rates(policy: np.ndarray, obstacles: np.ndarray, goals: np.ndarray,
               world: World) -> dict[str, float]:
    """``gppn_optimal`` (%Opt) and ``gppn_success`` (%Suc) of a policy table, as fractions."""
    free = ~obstacles
    best = move_counts(obstacles, goals, world)
    taken = policy_moves(policy, obstacles, goals, world)
    cells = free.reshape(len(free), -1).sum(1)
    optimal = (free & (taken == best)).reshape(len(free), -1).sum(1) / cells
    success = (free & (taken != NEVER)).reshape(len(free), -1).sum(1) / cells
    return {"gppn_optimal": float(optimal.mean()), "gppn_success": float(success.mean())}
