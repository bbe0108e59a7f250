"""`python -m hjvin.draw`: build (or load from the cache) the configured splits, print their
statistics, and with ``export.path=FILE.npz`` write one split in the public VIN's format.

Which splits: ``+data.splits=[train,test]`` (default: all four). Which one to export:
``export.split=test|val|detour|train``: that split alone (arr_4..7; train is arr_0..3), or with
``export.with_train=true`` beside the training split, as the public files hold both halves.
"""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, ListConfig, OmegaConf

import hjvin.config  # noqa: F401  registers the resolvers before main() composes the tree
from hjvin.config import (
    CONF,
    answer_help,
    check_argv,
    check_bool,
    check_choice,
    data_params,
    one_line_errors,
    train_labels,
)
from hjvin.core.atomic import writable_dir
from hjvin.core.errors import ConfigError
from hjvin.data.cache import load_splits
from hjvin.data.every_cell import labelled
from hjvin.data.splits import SPLITS, GridData
from hjvin.data.vin_format import export_bytes, export_vin

STATS = (  # (row label, GridData.stats() key, format)
    ("domains", "domains", "d"),
    ("labelled pairs", "labelled_pairs", "d"),
    ("trajectories", "trajectories", "d"),
    ("mean path length", "mean_path_length", ".2f"),
    ("max path length", "max_path_length", "d"),
    ("obstacle density", "obstacle_density", ".3f"),
    ("mean detour ratio", "mean_detour_ratio", ".2f"),
    ("optimal actions/state", "mean_optimal_actions", ".2f"),
    ("draws needed", "draws", "d"),
)


def data_splits(cfg: DictConfig) -> tuple[str, ...]:
    """``data.splits`` (a list, or one name), in SPLITS order; all four when it is absent."""
    value = OmegaConf.select(cfg, "data.splits", default=None)
    if value is None:
        return SPLITS
    names = list(value) if isinstance(value, ListConfig | list | tuple) else [value]
    if not names or any(n not in SPLITS for n in names):
        shown = OmegaConf.to_container(value) if isinstance(value, ListConfig) else value
        raise ConfigError(f"data.splits={shown!r}: must be a non-empty list of "
                          f"{', '.join(SPLITS)}")
    return tuple(s for s in SPLITS if s in names)


def export_error(path: str | Path, err: OSError, more: str = "") -> ConfigError:
    return ConfigError(f"export.path={str(path)!r}: cannot write the file "
                       f"({err.strerror or err}{more})")


def check_export_path(path: str | Path) -> None:
    """Fail before any split is built if ``export.path`` cannot be written: a folder is in the
    way, or its folder cannot be made or written in."""
    path = Path(path)
    try:
        if path.is_dir():  # the final rename would fail, after all the work
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
        writable_dir(path.parent)
    except OSError as err:
        raise export_error(path, err) from err


def stats_table(data: dict[str, GridData]) -> str:
    """One column per split, one row per statistic."""
    stats = {split: d.stats() for split, d in data.items()}
    grid = next(iter(stats.values()))["grid"]
    width = max(len(label) for label, _, _ in STATS)
    lines = [f"{'split (' + grid + ')':<{width}}" + "".join(f"{s:>10}" for s in data)]
    for label, key, fmt in STATS:
        lines.append(f"{label:<{width}}" + "".join(f"{stats[s][key]:>10{fmt}}" for s in data))
    return "\n".join(lines)


def run(cfg: DictConfig) -> dict[str, GridData]:
    params = data_params(cfg)
    labels = train_labels(cfg)
    shown = data_splits(cfg)
    export_path = OmegaConf.select(cfg, "export.path", default=None)
    wanted = set(shown)
    if export_path is not None:
        export_split = check_choice(cfg, "export.split", SPLITS)
        with_train = check_bool(cfg, "export.with_train")
        check_export_path(export_path)
        halves = {"train"} if export_split == "train" else {export_split} | (
            {"train"} if with_train else set())
        wanted = (wanted if OmegaConf.select(cfg, "data.splits") is not None else set()) | halves
        shown = tuple(s for s in SPLITS if s in wanted)
    data = labelled(load_splits(params, tuple(s for s in SPLITS if s in wanted), cfg.data.dir),
                    labels, params)
    print(stats_table({s: data[s] for s in shown}))
    if export_path is not None:
        train = data["train"] if "train" in halves else None
        other = data[export_split] if export_split != "train" else None
        try:
            export_vin(export_path, train, other)
        except OSError as err:  # whatever the check could not foresee, e.g. a full disk
            size = export_bytes(train, other) / 2**30
            raise export_error(export_path, err, f"; the export is {size:.1f} GiB "
                               "uncompressed") from err
        parts = [f"{name} ({len(d.pair_map)} samples, {arrays})" for name, d, arrays in
                 (("train", train, "arr_0..3"), (export_split, other, "arr_4..7")) if d is not None]
        print(f"exported {' and '.join(parts)} to {export_path}")
    return data


@hydra.main(config_path=str(CONF), config_name="config", version_base="1.3")
@one_line_errors
def main(cfg: DictConfig) -> None:
    run(cfg)



HELP = """usage: python -m hjvin.draw [KEY=VALUE ...]   (hjvin-data)

Draw the splits a config asks for (train, val, test, detour) into the data cache, print their
statistics, and export one to the VIN format (export.path=FILE.npz).

examples:
  python -m hjvin.draw +experiment=case2                      # build and cache the splits
  python -m hjvin.draw export.split=test export.path=test.npz  # the test split as a VIN file"""


def cli() -> None:
    """The command line (``python -m hjvin.draw``, ``hjvin-data``)."""
    answer_help(sys.argv[1:], HELP)
    check_argv(sys.argv[1:])
    main()


if __name__ == "__main__":
    cli()
