"""Export to and import from the public VIN's dataset format: the ``.npz`` written by the
public PyTorch VIN's make_training_data.py, one 2 x H x W image per (state, action) sample.

Layout: ``arr_0..arr_3`` = train X, S1, S2, labels; ``arr_4..arr_7`` = the same for test.
X is ``M x 2 x H x W`` float (channel 0 obstacles 1 / free 0, channel 1 10 at the goal, 0
elsewhere); S1 = row, S2 = col and labels = action index (N S E W NE NW SE SW), each
``M x 1`` as the public script writes them (``M`` is accepted too). A file may hold one half
only: an evaluation split alone is arr_4..arr_7, the training split alone arr_0..arr_3.

The export streams each array into the archive in chunks of about :data:`CHUNK_BYTES`, so its
memory stays bounded at any size (the format repeats a whole image per sample: 64x64 detours are
34 GiB uncompressed); an import that would not fit in memory is refused in one line.
"""

from __future__ import annotations

import logging
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hjvin.core.atomic import atomic_path
from hjvin.core.errors import ConfigError
from hjvin.data.splits import GridData
from hjvin.worlds.experts import (
    expert_policy,
    goal_distances,
    mask_to_bits,
    optimal_actions,
    policy_steps,
)
from hjvin.worlds.gridworld import DELTAS, N_ACTIONS, World, network_input

log = logging.getLogger(__name__)

PARTS = {"train": 0, "test": 4}  # index of the part's X array
CHUNK_BYTES = 64 << 20  # the export writes X this many bytes at a time


def _part(data: GridData) -> list[tuple[tuple[int, ...], np.dtype, Iterator[np.ndarray]]]:
    """The four arrays of one half as (shape, dtype, chunks): X is cut into pieces of about
    :data:`CHUNK_BYTES` from one image per map (the format's per-sample copies are made one
    chunk at a time)."""
    images = network_input(data.obstacles, data.goals)
    m = len(data.pair_map)
    step = max(1, CHUNK_BYTES // max(1, images[0].nbytes))
    pos = data.pair_pos.astype(np.int64)

    def x_chunks():
        for i in range(0, m, step):
            yield images[data.pair_map[i:i + step]]

    def whole(a):
        yield a

    return [((m, *images.shape[1:]), np.dtype(np.float32), x_chunks()),
            ((m, 1), np.dtype(np.int64), whole(pos[:, :1])),
            ((m, 1), np.dtype(np.int64), whole(pos[:, 1:])),
            ((m, 1), np.dtype(np.int64), whole(data.pair_action.astype(np.int64)[:, None]))]


def export_bytes(*splits: GridData | None) -> int:
    """The uncompressed size of an export of these splits, in bytes."""
    total = 0
    for data in splits:
        if data is not None:
            total += len(data.pair_map) * (2 * data.obstacles[0].size * 4 + 3 * 8)
    return total


def export_vin(path: str | Path, train: GridData | None, other: GridData | None) -> None:
    """Write ``train`` as arr_0..arr_3 and ``other`` (the evaluation split) as arr_4..arr_7
    (either may be None: a file of one half), compressed as ``np.savez_compressed`` does,
    streamed chunk by chunk through a temporary file renamed into place."""
    if train is None and other is None:
        raise ValueError("export_vin: nothing to export")
    path = Path(path)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED,
                                                   allowZip64=True) as archive:
        for data, at in ((train, PARTS["train"]), (other, PARTS["test"])):
            if data is None:
                continue
            for i, (shape, dtype, chunks) in enumerate(_part(data)):
                with archive.open(f"arr_{at + i}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_1_0(
                        f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                            "shape": shape})
                    for chunk in chunks:
                        f.write(np.ascontiguousarray(chunk, dtype=dtype).tobytes())


def free_memory() -> int:
    """Bytes of memory available now (the whole physical memory where that is not known)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def import_vin(path: str | Path, world: World, part: str = "test") -> GridData:
    """Read one part (``train`` or ``test``) of a VIN-format file back into a :class:`GridData`.

    Repeated images become one map each (in order of first appearance). Goals, optimal-action
    sets and the trajectories' costs are recomputed with our Dijkstra under ``world``'s rules.
    Trajectories: when the rows run path by path (each run of rows that step into each other
    ends with a move into the goal, as the public script writes them and as
    :func:`export_vin` does), each run is one trajectory and ``pair_traj`` is exact.
    Otherwise a start is a labelled state that no other labelled pair of its map steps into,
    its length is our expert's, and ``pair_traj`` is -1 (unknown) for every pair.
    """
    if part not in PARTS:
        raise ConfigError(f"part={part!r}: must be one of {', '.join(PARTS)}")
    x, s1, s2, labels = _read(Path(path), PARTS[part])
    bad = _problem(x, s1, s2, labels)
    if bad:
        raise ConfigError(f"{path}: not a VIN-format file ({part} part): {bad}")
    s1, s2, labels = (a.reshape(-1).astype(np.int64) for a in (s1, s2, labels))
    m, h, w = len(x), x.shape[2], x.shape[3]
    obstacles = x[:, 0] == 1
    goal_flat = (x[:, 1] > 0).reshape(m, -1).argmax(1).astype(np.int64)
    pos = np.stack([s1, s2], axis=1)

    pair_map, first_rows = _distinct_maps(obstacles, goal_flat)
    maps_obstacles = obstacles[first_rows]
    goals = np.stack(np.divmod(goal_flat[first_rows], w), axis=1)
    rows = np.arange(m)
    blocked = obstacles[rows, s1, s2] | obstacles.reshape(m, -1)[rows, goal_flat]
    if blocked.any():
        raise ConfigError(f"{path}: sample {int(np.argmax(blocked))} of the {part} part has its "
                          "state or its goal on an obstacle")

    dist, allowed = goal_distances(maps_obstacles, goals, world)
    opt = optimal_actions(dist, allowed)
    pair_opt = opt[pair_map, :, s1, s2]
    not_optimal = int((~pair_opt[np.arange(m), labels]).sum())
    if not_optimal:
        log.warning("%s: %d of %d labelled actions are not optimal under %s",
                    path, not_optimal, m, world)

    trajectories = _runs(pair_map, pos, labels, goals)
    if trajectories is not None:
        pair_traj, traj_steps = trajectories
        first_rows = np.searchsorted(pair_traj, np.arange(len(traj_steps)))
        traj_map, traj_start = pair_map[first_rows], pos[first_rows]
    else:
        traj_map, traj_start = _unreached_states(pair_map, pos, labels, len(goals), h, w)
        steps = policy_steps(expert_policy(opt), goals)
        traj_steps = steps[traj_map, traj_start[:, 0], traj_start[:, 1]]
        pair_traj = np.full(m, -1)
    traj_cost = dist[traj_map, traj_start[:, 0], traj_start[:, 1]]
    reaches = np.isfinite(traj_cost) & (traj_steps > 0)
    if not reaches.all():  # the file's moves are not ours (e.g. a corner cut, disallowed here)
        log.warning("%s: dropped %d of %d trajectories whose start cannot reach the goal under "
                    "%s", path, int((~reaches).sum()), len(reaches), world)
        renumber = np.where(reaches, np.cumsum(reaches) - 1, -1)
        pair_traj = np.where(pair_traj >= 0, renumber[np.maximum(pair_traj, 0)], -1)
        traj_map, traj_start = traj_map[reaches], traj_start[reaches]
        traj_steps, traj_cost = traj_steps[reaches], traj_cost[reaches]

    return GridData(
        obstacles=maps_obstacles,
        goals=goals.astype(np.int16),
        traj_map=traj_map.astype(np.int32),
        traj_start=traj_start.astype(np.int16),
        traj_steps=traj_steps.astype(np.int16),
        traj_cost=traj_cost.astype(np.float32),
        pair_map=pair_map.astype(np.int32),
        pair_pos=pos.astype(np.int16),
        pair_action=labels.astype(np.int8),
        pair_opt=mask_to_bits(pair_opt),
        pair_traj=pair_traj.astype(np.int32),
        world=world,
        draws=0,
    )


def _read(path: Path, at: int) -> list[np.ndarray]:
    names = [f"arr_{i}" for i in range(at, at + 4)]
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [n for n in names if n not in f.files]
            if missing:
                raise ConfigError(
                    f"{path}: not a VIN-format file: missing {', '.join(missing)} "
                    f"(it has {', '.join(f.files) or 'no arrays'})"
                )
            _check_fits(path, f.zip, names[0])
            return [f[n] for n in names]
    except (ConfigError, FileNotFoundError):
        raise
    except (AttributeError, TypeError) as err:  # np.load gave a plain array, not an archive
        raise ConfigError(f"{path}: not a VIN-format file: not an .npz archive ({err})") from None
    except Exception as err:  # unreadable: not a zip, damaged, pickled objects
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"{path}: not a VIN-format file: {msg}") from None


def _check_fits(path: Path, archive: zipfile.ZipFile, name: str) -> None:
    """Refuse in one line an X array that would not fit in the memory available now."""
    with archive.open(f"{name}.npy") as f:
        read = {(1, 0): np.lib.format.read_array_header_1_0,
                (2, 0): np.lib.format.read_array_header_2_0}.get(np.lib.format.read_magic(f))
        if read is None:  # a header version numpy reads but we do not: let np.load judge
            return
        shape, _, dtype = read(f)
    need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if need > free_memory():
        raise ConfigError(f"{path}: its {name} ({' x '.join(map(str, shape))} {dtype}) needs "
                          f"{need / 2**30:.1f} GiB of memory; {free_memory() / 2**30:.1f} GiB "
                          "are free")


def _problem(x, s1, s2, labels) -> str | None:
    """What makes these arrays not VIN-format, or None."""
    if x.ndim != 4:
        return f"X has shape {x.shape}, expected M x 2 x H x W"
    if x.shape[1] != 2:
        return f"X has {x.shape[1]} channels, expected 2 (obstacles, goal)"
    if len(x) == 0:
        return "no samples"
    for name, a in (("S1", s1), ("S2", s2), ("labels", labels)):
        if not (a.ndim == 1 or (a.ndim == 2 and a.shape[1] == 1)):
            return f"{name} has shape {a.shape}, expected M or M x 1"
        if len(a) != len(x):
            return f"{name} has {len(a)} rows but X has {len(x)}"
        if a.dtype.kind not in "iuf" or not np.array_equal(a, np.round(a)):
            return f"{name} holds non-integer values"
    channel = x[:, 0]
    if not ((channel == 0) | (channel == 1)).all():
        return "obstacle channel (X[:, 0]) is not binary 0/1"
    n_goals = (x[:, 1] > 0).reshape(len(x), -1).sum(1)
    if (n_goals != 1).any():
        i = int(np.flatnonzero(n_goals != 1)[0])
        return f"image {i} has {int(n_goals[i])} goal cells in X[:, 1], expected exactly 1"
    h, w = x.shape[2:]
    for name, a, hi in (("S1", s1, h), ("S2", s2, w), ("labels", labels, N_ACTIONS)):
        if (a < 0).any() or (a >= hi).any():
            return f"{name} has values outside [0, {hi - 1}]"
    return None


def _distinct_maps(obstacles: np.ndarray, goal_flat: np.ndarray):
    """Number the distinct (obstacles, goal) images by first appearance. Returns the map of
    every sample (``M``) and the first sample of every map (``N``)."""
    m = len(obstacles)
    keys = np.concatenate(
        [np.packbits(obstacles.reshape(m, -1), axis=1), goal_flat.reshape(m, 1).view(np.uint8)],
        axis=1,
    )
    _, first, inverse = np.unique(
        np.ascontiguousarray(keys).view(np.dtype((np.void, keys.shape[1]))).ravel(),
        return_index=True, return_inverse=True,
    )
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse.ravel()], first[order]


def _runs(pair_map, pos, labels, goals):
    """Trajectories as runs of consecutive rows, or None if the rows do not run path by path.
    Returns (trajectory of each row, moves of each trajectory)."""
    succ = pos + DELTAS[labels]
    arrives = (succ == goals[pair_map]).all(1)
    cont = np.zeros(len(pos), dtype=bool)
    cont[1:] = (pair_map[1:] == pair_map[:-1]) & (pos[1:] == succ[:-1]).all(1) & ~arrives[:-1]
    last = np.append(~cont[1:], True)
    if not arrives[last].all():
        return None
    pair_traj = np.cumsum(~cont) - 1
    return pair_traj, np.bincount(pair_traj)


def _unreached_states(pair_map, pos, labels, n_maps, h, w):
    """Labelled states that no labelled pair of the same map steps into, in order of first
    appearance: ``T`` map indices and ``T x 2`` cells."""
    cell = (pair_map * h + pos[:, 0]) * w + pos[:, 1]
    succ = pos + DELTAS[labels]
    inside = (succ >= 0).all(1) & (succ[:, 0] < h) & (succ[:, 1] < w)
    reached = np.zeros(n_maps * h * w, dtype=bool)
    reached[((pair_map * h + succ[:, 0]) * w + succ[:, 1])[inside]] = True
    _, first = np.unique(cell, return_index=True)
    first = np.sort(first)
    first = first[~reached[cell[first]]]
    return pair_map[first], pos[first]

