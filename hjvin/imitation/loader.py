"""The trained planners of a run folder, a checkpoint file or a shipped run
(:mod:`hjvin.core.shipped`), loaded for use outside training: :func:`load_planners`, the first
half of ``from hjvin import load_planners, plan`` (:mod:`hjvin.route`)."""

from __future__ import annotations

import re
import warnings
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



def read_checkpoint(path: str | Path, key: str = "eval.checkpoint") -> tuple[dict, dict]:
    """A planner checkpoint's ``(hyper_parameters, checkpoint)``, or a one-line ConfigError
    naming ``key``. The file is read with ``weights_only=True`` (said, so that
    TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD cannot turn pickle back on): nothing in it is code. The one
    reader of a planner checkpoint, for :func:`load_net` and the LightningModule's
    :func:`hjvin.imitation.lit.load_module`."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{key}={str(path)!r}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # torch's note on the pickle protocol: the line says it
            warnings.filterwarnings("ignore", message=".*pickle protocol.*")
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise not_a_checkpoint(path, key, load_error(err)) from None
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    if not isinstance(hp, dict) or not all(isinstance(hp.get(k), dict) for k in ("net", "optim", "eval")) \
            or not isinstance(hp.get("name"), str) or not isinstance(ckpt.get("state_dict"), dict):
        raise not_a_checkpoint(path, key, "no planner hyper_parameters and state_dict")
    return hp, ckpt


def load_error(err: Exception) -> str:
    """Why ``torch.load(weights_only=True)`` refused a file, without torch's advice to load it
    with pickle turned back on (which would run the code in it): the global it would have
    built, where it names one."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    if lines and lines[0].startswith("Weights only load failed"):
        at = next((i for i, line in enumerate(lines) if "WeightsUnpickler error:" in line), None)
        said = "" if at is None else (lines[at].partition("WeightsUnpickler error:")[2].strip()
                                      or (lines[at + 1] if at + 1 < len(lines) else ""))
        said = "" if said.startswith("Check the documentation") else said
        return "it holds pickled Python objects, which hjvin never loads" + (f": {said}" if said else "")
    return lines[0] if lines else type(err).__name__


def not_a_checkpoint(path: Path, key: str, why: str) -> ConfigError:
    why = re.sub(r"\x1b\[[0-9;]*m", "", why)  # torch's bold and reset codes: plain text here
    return ConfigError(f"{key}={str(path)!r}: not a hjvin checkpoint ({why})")


def load_net(path: str | Path, key: str = "eval.checkpoint") -> tuple[dict, object]:
    """A checkpoint's ``(hyper_parameters, network)`` without Lightning (planning needs the
    network alone, and importing Lightning costs seconds): the net built through the registry
    (:func:`hjvin.planners.registry.build_net`, which instantiates nothing a file names) and
    its weights loaded."""
    from hjvin.planners.registry import build_net

    hp, ckpt = read_checkpoint(path, key)
    net = build_net(hp["net"], f"planner.{hp['name']}.net")
    prefix = "net."
    state = {k[len(prefix):]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}
    try:
        net.load_state_dict(state)
    except RuntimeError as err:
        raise not_a_checkpoint(Path(path), key, " ".join(str(err).split())[:300]) from None
    return hp, net


def load_planners(source: str | Path, name: str | None = None) -> list[LoadedPlanner]:
    """The trained planners of a run folder (in the run's order), of one checkpoint file, or of
    a shipped run's name (``hjvin/weights/``, ``python -m hjvin.pretrained``); ``name`` keeps
    one planner of a run. A one-line ConfigError where there is none."""
    from hjvin.core.shipped import path_of
    from hjvin.reporting.run_folder import read_json_object
    from hjvin.reporting.run_record import best_checkpoint

    def loaded(path: Path, n: str | None = None) -> LoadedPlanner:
        hp, net = load_net(path, "--planner")
        display = hp.get("display") if isinstance(hp.get("display"), str) else hp["name"]
        return LoadedPlanner(n or hp["name"], display, net, str(path), given)

    given, source = str(source), path_of(str(source))
    if source.is_file():
        found = [loaded(source)]
    elif source.is_dir():
        order = list(read_json_object(source / "metrics.json").get("planners") or {})
        found = []
        for n in dict.fromkeys([*order, *sorted(p.name for p in source.iterdir())]):
            best = best_checkpoint(source, n) if (source / n).is_dir() else None
            if best is not None:
                found.append(loaded(best, n))
    else:
        raise ConfigError(f"--planner={str(source)!r}: no such run folder, checkpoint or "
                          "shipped checkpoint name")
    if name is not None:
        found = [p for p in found if p.name == name]
    if not found:
        raise ConfigError(f"--planner={str(source)!r}: no finished planner"
                          + (f" named {name!r}" if name else ""))
    return found
