"""On-disk cache of generated splits, keyed by a hash of the generating config.

Files are written to a temporary name and renamed into place; a file that fails to load or
fails its checksum is regenerated with a warning, never trusted and never a crash.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from hjvin.core.atomic import atomic_path, writable_dir
from hjvin.core.errors import ConfigError
from hjvin.data.splits import SPLITS, DataParams, GridData, generate_split

log = logging.getLogger(__name__)


def checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` plus their checksum to ``path`` via a temporary file and a rename."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: savez adds no suffix
        np.savez(f, checksum=np.array(checksum(arrays)), **arrays)


def load_checked(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a cache file, or None (with a warning) if it is unreadable or corrupt."""
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        stored = str(arrays.pop("checksum"))
        if stored != checksum(arrays):
            raise ValueError("checksum mismatch")
        return arrays
    except Exception as err:  # any damage means: regenerate
        log.warning("cache file %s is unusable (%s); regenerating it", path, err)
        return None


def cache_path(data_dir: str | Path, params: DataParams, split: str) -> Path:
    g = params.grid_size
    return Path(data_dir) / f"{split}-{g}x{g}-{params.cache_key(split)}.npz"


def data_dir_error(data_dir: str | Path, err: OSError) -> ConfigError:
    """An OSError from the cache folder, as the one-line error that names ``data.dir``."""
    return ConfigError(f"data.dir={str(data_dir)!r}: cannot write the dataset cache there "
                       f"({err.strerror or err})")


def file_key(params: DataParams, split: str) -> dict:
    """What a cache file says it holds (stored in it as JSON): its split, its key and the
    parameters the key hashes."""
    return {"split": split, "key": params.cache_key(split), "params": asdict(params)}


def mismatch(arrays: dict[str, np.ndarray], params: DataParams, split: str) -> str | None:
    """Why a cache file's arrays are not ``split`` of ``params`` (a file copied or renamed onto
    another's name passes its checksum), or None. Files from before the key was stored are
    checked by their shapes alone."""
    stored = arrays.get("key")
    if stored is not None:
        said = json.loads(str(stored))
        if said.get("split") != split or said.get("key") != params.cache_key(split):
            return f"it holds {said.get('split')} under key {said.get('key')}"
    obstacles = arrays.get("obstacles")
    g = params.grid_size
    if obstacles is None or obstacles.ndim != 3 or obstacles.shape[1:] != (g, g):
        return f"its maps are not {g}x{g}"
    if len(obstacles) != params.split_size(split):  # a split is drawn whole, or not at all
        return f"{len(obstacles)} maps, not {params.split_size(split)}"
    return None


def load_cached(params: DataParams, split: str, data_dir: str | Path) -> GridData | None:
    """The cached split if its file is there, intact and the one asked for, else None (with a
    warning: it is then regenerated). Only reads."""
    path = cache_path(data_dir, params, split)
    if path.exists():
        arrays = load_checked(path)
        why = mismatch(arrays, params, split) if arrays is not None else None
        if why is not None:
            log.warning("cache file %s is not this split (%s); regenerating it", path, why)
        elif arrays is not None:
            arrays.pop("key", None)
            draws = int(arrays.pop("draws"))
            try:
                return GridData(**arrays, world=params.world(), draws=draws)
            except TypeError as err:  # an array too many or missing
                log.warning("cache file %s is unusable (%s); regenerating it", path, err)
    return None


def build_split(
    params: DataParams, split: str, data_dir: str | Path, exclude: set[bytes] = frozenset()
) -> GridData:
    """Generate the split and cache it."""
    data = generate_split(params, split, exclude)
    try:
        save_npz_atomic(cache_path(data_dir, params, split),
                        {**data.arrays(), "key": np.array(json.dumps(file_key(params, split)))})
    except OSError as err:  # e.g. a folder in the way of the file, or a full disk
        raise data_dir_error(data_dir, err) from err
    return data


def load_splits(
    params: DataParams, splits: tuple[str, ...], data_dir: str | Path,
    trained_on: DataParams | None = None,
) -> dict[str, GridData]:
    """Load or build the wanted splits. Val/test/detour maps are kept disjoint from train
    (and from val), so those splits are built in order, each excluding the maps before it.

    ``trained_on``: the data parameters of the run being evaluated. Where they draw the same
    train and val maps as ``params`` (:meth:`DataParams.same_training_maps`: an evaluation that
    changes only the test and detour splits), the unwanted train and val splits are the run's
    own, read under its cache key, instead of a copy generated under a new one."""
    unknown = [s for s in splits if s not in SPLITS]
    if unknown:
        allowed = ", ".join(SPLITS)
        raise ConfigError(f"splits={list(splits)!r}: {unknown[0]!r} is not one of {allowed}")
    out: dict[str, GridData] = {}
    exclude: set[bytes] = set()
    # a split is built if wanted, or if a wanted split after it must exclude its maps
    needed = [
        s for i, s in enumerate(SPLITS)
        if s in splits or (s in ("train", "val") and set(splits) & set(SPLITS[i + 1 :]))
    ]
    earlier = trained_on if trained_on is not None and params.same_training_maps(trained_on) \
        else params
    source = {s: params if s in splits else earlier for s in needed}
    cached = {s: load_cached(source[s], s, data_dir) for s in needed}
    if any(data is None for data in cached.values()):
        # something must be generated: check that it can be saved before spending the time
        # (a complete cache may still be read from a read-only folder)
        try:
            writable_dir(data_dir)
        except OSError as err:
            raise data_dir_error(data_dir, err) from err
    for split in needed:
        out[split] = cached[split]
        if out[split] is None:
            out[split] = build_split(source[split], split, data_dir, exclude)
        if split in ("train", "val"):
            exclude |= set(out[split].map_hashes())
    return {s: out[s] for s in splits}
