"""The trained runs that ship with hjvin (``hjvin/weights/<name>/``): small run folders, each a
VIN and its HJ-VINs as one training run left them (best checkpoints without optimizer state,
``done.json``, ``metrics.json``, ``run_config.json``) and a ``manifest.json`` saying how they were
made (command, commit, seed) and what they scored. ``python -m hjvin.pretrained`` lists them;
a name stands for its folder wherever :func:`hjvin.imitation.loader.load_planners` reads one."""

from __future__ import annotations

import json
from pathlib import Path

SHIPPED = Path(__file__).resolve().parents[1] / "weights"
MANIFEST = "manifest.json"


def names() -> list[str]:
    """The shipped runs' names, sorted."""
    return sorted(p.parent.name for p in SHIPPED.glob(f"*/{MANIFEST}"))


def manifest(name: str) -> dict:
    """A shipped run's manifest ({} for a name that is not one)."""
    try:
        value = json.loads((SHIPPED / name / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def path_of(source: str) -> Path:
    """``source`` as a path: a shipped run's folder for its name, else the path it names."""
    return SHIPPED / source if source in names() else Path(source)
