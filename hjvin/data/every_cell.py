"""Every-cell labels (``data.train_labels=all_cells``): the training split's labelled states
become every free cell that reaches its map's goal, each with the Dijkstra expert's move.

This is the supervision of the GPPN authors' protocol (Lee et al. 2018): their loss runs over
the expert's policy at every free cell of a maze, where VIN's generator (the default,
``paths``) labels the cells of ``data.paths_per_domain`` expert paths from random starts. A
planner computes its logits at every cell either way, so the extra labels cost little time.

The maps, trajectories (the rollout starts) and cache stay the split's own; only the pairs
change, rebuilt from the maps on load (they are a function of the maps, the world and the tie
rule), with ``pair_traj = -1`` since no path produced them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hjvin.core.errors import ConfigError
from hjvin.data.splits import CHUNK_CELLS, DataParams, GridData
from hjvin.worlds.experts import expert_cells

TRAIN_LABELS = ("paths", "all_cells")  # data.train_labels
TIE_STREAM = 0x4A11  # the random tie rule's rng for these labels: (data seed, this)


def labelled(splits: dict[str, GridData], labels: str, params: DataParams) -> dict[str, GridData]:
    """``splits`` with the training split's pairs as ``labels`` (``data.train_labels``, read by
    :func:`hjvin.config.train_labels`) says; the other splits always keep their paths."""
    if labels == "all_cells" and "train" in splits:
        return {**splits, "train": every_cell_labels(splits["train"], params)}
    return splits


def every_cell_labels(data: GridData, params: DataParams) -> GridData:
    """``data`` with one labelled pair per free, goal-reaching, non-goal cell of every map (in
    map, row, column order): the action of the expert under ``params.tie_break`` (``random``
    draws its ties from the stream (seed, TIE_STREAM)) and the cell's optimal set."""
    if params.expert != "dijkstra":
        raise ConfigError(f"data.train_labels=all_cells: labels with the Dijkstra expert; "
                          f"data.expert={params.expert!r} labels paths only")
    n, h, w = data.obstacles.shape
    rng = np.random.default_rng([params.seed, TIE_STREAM]) if params.tie_break == "random" else None
    per = max(1, CHUNK_CELLS // (h * w))
    parts = []
    for lo in range(0, n, per):
        goals = data.goals[lo : lo + per].astype(np.int64)
        _, _, (m, r, c), action, opt = expert_cells(data.obstacles[lo : lo + per], goals,
                                                    data.world, rng)
        parts.append((m + lo, np.stack([r, c], 1), action, opt))
    pair_map, pair_pos, pair_action, pair_opt = (np.concatenate(p) for p in zip(*parts, strict=True))
    return replace(
        data,
        pair_map=pair_map.astype(np.int32),
        pair_pos=pair_pos.astype(np.int16),
        pair_action=pair_action.astype(np.int8),
        pair_opt=pair_opt,
        pair_traj=np.full(len(pair_map), -1, np.int32),
    )
