"""How well a safety value classifies the true map (numpy, for the result rows): the margin
diagnostics beside every HJ-VIN row and every filtered one."""

from __future__ import annotations

import numpy as np


def near_goal(obstacles: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``N x H x W`` bool: the 8 cells around each map's goal (Chebyshev distance 1)."""
    n, h, w = obstacles.shape
    rows, cols = np.arange(h)[None, :, None], np.arange(w)[None, None, :]
    dr = np.abs(rows - goals[:, 0, None, None])
    dc = np.abs(cols - goals[:, 1, None, None])
    return np.maximum(dr, dc) == 1


def margin_errors(value: np.ndarray, obstacles: np.ndarray, goals: np.ndarray) -> dict[str, float]:
    """The classification errors of a safety value (``N x H x W``, >= 0 safe) against the true
    map: the false-safe rate (obstacle and wall cells with value >= 0, over those cells) and the
    false-unsafe rate (free cells, the goal included, with value < 0, over those), overall and
    on the 8 cells around the goal (``*_goal``). NaN where a set is empty."""
    safe = value >= 0
    near = near_goal(obstacles, goals)

    def rate(hit: np.ndarray, among: np.ndarray) -> float:
        count = among.sum()
        return float((hit & among).sum() / count) if count else float("nan")

    return {"margin_false_safe": rate(safe, obstacles),
            "margin_false_unsafe": rate(~safe, ~obstacles),
            "margin_false_safe_goal": rate(safe, obstacles & near),
            "margin_false_unsafe_goal": rate(~safe, ~obstacles & near)}
