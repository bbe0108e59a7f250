"""The trained planners of a run folder, a checkpoint file or a shipped run
(:mod:`hjvin.core.shipped`), loaded for use outside training: :func:`load_planners`, the first
half of ``from hjvin import load_planners, plan`` (:mod:`hjvin.route`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hjvin.core.errors import ConfigError


@dataclass
class LoadedPlanner:
    """A trained planner: its name in the run, its display name and the network."""

    name: str
    display: str
    net: object
    source: str  # its checkpoint file
    origin: str = ""  # what --planner named: a run folder, a file or a shipped name



def load_planners(source: str | Path, name: str | None = None) -> list[LoadedPlanner]:
    """The trained planners of a run folder (in the run's order), of one checkpoint file, or of
    a shipped run's name (``hjvin/weights/``, ``python -m hjvin.pretrained``); ``name`` keeps
    one planner of a run. A one-line ConfigError where there is none."""
    from hjvin.core.shipped import path_of
    from hjvin.imitation.lit import load_module
    from hjvin.reporting.run_folder import read_json_object
    from hjvin.reporting.run_record import best_checkpoint

    given, source = str(source), path_of(str(source))
    if source.is_file():
        module = load_module(source, "--planner")
        found = [LoadedPlanner(module.hparams.name, module.display, module.net, str(source), given)]
    elif source.is_dir():
        order = list(read_json_object(source / "metrics.json").get("planners") or {})
        found = []
        for n in dict.fromkeys([*order, *sorted(p.name for p in source.iterdir())]):
            best = best_checkpoint(source, n) if (source / n).is_dir() else None
            if best is not None:
                module = load_module(best, "--planner")
                found.append(LoadedPlanner(n, module.display, module.net, str(best), given))
    else:
        raise ConfigError(f"--planner={str(source)!r}: no such run folder, checkpoint or "
                          "shipped checkpoint name")
    if name is not None:
        found = [p for p in found if p.name == name]
    if not found:
        raise ConfigError(f"--planner={str(source)!r}: no finished planner"
                          + (f" named {name!r}" if name else ""))
    return found
