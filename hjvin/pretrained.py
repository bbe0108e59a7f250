"""The trained runs that ship with hjvin (hjvin/core/shipped.py): ``python -m hjvin.pretrained``
lists them with their numbers; ``python -m hjvin.pretrained ship RUN NAME`` copies a finished
training run into ``hjvin/weights/NAME`` (a maintainer's step).

A shipped run keeps the best checkpoint of each planner without its optimizer state, its
``done.json``, its ``metrics.json`` and ``run_config.json``, and a ``manifest.json``: the command
and commit that trained it, its seed and size, each planner's SHA-256 and its test and detour
numbers from the run, and a check: the numbers of each planner on a small split drawn afresh
(:func:`check_split`), which ``tests/test_pretrained.py`` recomputes. ``python -m hjvin.route MAP
--planner NAME`` plans with them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from hjvin.core.atomic import write_json_atomic
from hjvin.core.digest import file_sha256
from hjvin.core.shipped import MANIFEST, SHIPPED, manifest, names

CHECK_MAPS = 48  # maps of the check split
CHECK_SEED = 2026  # its data seed, apart from every training seed


def check_split(config: dict):
    """The small test split a shipped run is checked on: the run's data config with
    :data:`CHECK_MAPS` maps drawn with seed :data:`CHECK_SEED`."""
    from dataclasses import replace

    from omegaconf import OmegaConf

    from hjvin.config import data_params
    from hjvin.data.splits import generate_split

    params = replace(data_params(OmegaConf.create(config)), n_test=CHECK_MAPS, seed=CHECK_SEED)
    return generate_split(params, "test")


def check_rows(folder: Path, config: dict) -> dict[str, dict[str, float]]:
    """{planner: {success_rate, violation_rate, accuracy}} of a run folder's planners on the
    check split, at the run's K and horizon."""
    from hjvin.imitation.loader import load_planners
    from hjvin.metrics.protocol import evaluate_planners

    planners = load_planners(folder)
    nets = {p.name: p.net for p in planners}
    rows = evaluate_planners(nets, {"test": check_split(config)},
                             float(config["eval"]["horizon_factor"]))
    keys = ("success_rate", "violation_rate", "accuracy")
    return {r["model"]: {k: r[k] for k in keys} for r in rows if r["model"] in nets}


def ship(run: Path, name: str, command: str, keep: list[str] | None = None) -> Path:
    """Copy the finished training run ``run`` (its planners ``keep``, default all) into
    ``hjvin/weights/<name>``, replacing it."""
    import torch

    from hjvin.reporting.run_record import DONE, best_checkpoint

    record = json.loads((run / "metrics.json").read_text())
    if record.get("status") != "ok":
        raise SystemExit(f"error: {run}: not a finished run (status {record.get('status')})")
    dest = SHIPPED / name
    tmp = dest.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    planners = {}
    for planner in record["planners"]:
        best = best_checkpoint(run, planner)
        if best is None or (keep and planner not in keep):
            continue
        ckpt = torch.load(best, map_location="cpu", weights_only=True)
        out = tmp / planner / "checkpoints" / "best.ckpt"
        out.parent.mkdir(parents=True)
        torch.save({k: ckpt[k] for k in ("hyper_parameters", "state_dict")}, out)
        write_json_atomic(tmp / planner / DONE, {"best": f"{planner}/checkpoints/best.ckpt",
                                                 "best_val_acc": None})
        rows = {r["split"]: r for r in record["results"] if r["model"] == planner
                and r.get("slip", 0.0) == 0.0}
        planners[planner] = {
            "display": record["planners"][planner], "sha256": file_sha256(out),
            **{split: {k: rows[split][k] for k in ("success_rate", "violation_rate", "accuracy")}
               for split in ("test", "detour") if split in rows}}
    kept = set(planners) | {"expert"}
    trimmed = {**record, "results": [r for r in record["results"] if r["model"] in kept],
               "planners": {k: v for k, v in record["planners"].items() if k in kept},
               "reused": {}, "shipped_from": run.name}
    write_json_atomic(tmp / "metrics.json", trimmed)
    shutil.copy2(run / "run_config.json", tmp / "run_config.json")
    config = record["config"]
    write_json_atomic(tmp / MANIFEST, {
        "name": name, "command": command, "git_commit": record.get("git_commit"),
        "seed": record.get("seed"), "grid_size": config["data"]["grid_size"],
        "recipe": config.get("recipe", "prior"), "planners": planners,
        "check": {"maps": CHECK_MAPS, "seed": CHECK_SEED, "rows": check_rows(tmp, config)}})
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


def listing() -> str:
    lines = []
    for name in names():
        m = manifest(name)
        lines.append(f"{name}: {m.get('grid_size')}x{m.get('grid_size')}, recipe "
                     f"{m.get('recipe')}, seed {m.get('seed')}, commit {m.get('git_commit', '')[:7]}")
        for planner, info in (m.get("planners") or {}).items():
            said = ", ".join(f"{split} {100 * v['success_rate']:.2f} / "
                             f"{100 * v['violation_rate']:.2f} %" for split, v in info.items()
                             if isinstance(v, dict))
            lines.append(f"  {planner:<10} {info.get('display', '')}: {said} (success / violations)")
        lines.append(f"  made by: {m.get('command')}")
    return "\n".join(lines) or "no shipped runs"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hjvin.pretrained", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what")
    s = sub.add_parser("ship", help="copy a finished run into hjvin/weights/NAME")
    s.add_argument("run", type=Path)
    s.add_argument("name")
    s.add_argument("--command", required=True, help="the command that trained the run")
    s.add_argument("--planners", help="the planners to ship, comma-separated (default: all)")
    args = p.parse_args(argv)
    if args.what == "ship":
        keep = args.planners.split(",") if args.planners else None
        print(f"shipped {ship(args.run, args.name, args.command, keep)}")
    else:
        try:
            print(listing(), flush=True)
        except BrokenPipeError:  # `python -m hjvin.pretrained | head`: the reader has enough
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115  (no flush error at exit)
    return 0


if __name__ == "__main__":
    sys.exit(main())
