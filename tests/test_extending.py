"""docs/extending.md's worked examples, run as written: its two files (a planner module and its
config) make a planner that trains, is evaluated and is recorded, with no other edit; its one
file makes a filter that the evaluation runs."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

from test_train import run_in

ROOT = Path(__file__).resolve().parents[1]


def blocks(language: str, example: str = "a planner that does not plan") -> list[str]:
    text = (ROOT / "docs" / "extending.md").read_text()
    section = text.split(f"## A worked example: {example}", 1)[1].split("\n## ", 1)[0]
    return re.findall(rf"```{language}\n(.*?)```", section, re.S)


def load_as(name: str, code: str, folder: Path, monkeypatch):
    """``code`` imported as module ``name``, as the package's own import of its file would."""
    module_file = folder / f"{name.rsplit('.', 1)[1]}.py"
    module_file.write_text(code)
    spec = importlib.util.spec_from_file_location(name, module_file)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


def test_the_worked_example_planner_trains_from_its_two_files(tmp_path, monkeypatch):
    (code,), (config,) = blocks("python"), blocks("yaml")
    assert code.startswith("# hjvin/planners/toy.py") and config.startswith("# conf/planner/local.yaml")
    load_as("hjvin.planners.toy", code, tmp_path, monkeypatch)  # as the registry's import would
    (tmp_path / "conf" / "planner").mkdir(parents=True)
    (tmp_path / "conf" / "planner" / "local.yaml").write_text(config)
    record = run_in(tmp_path / "run", "trainer.max_epochs=1", "planner=[vin,local]",
                    f"hydra.searchpath=[file://{tmp_path / 'conf'}]")
    assert record["status"] == "ok"
    assert record["planners"]["local"] == "Local policy"
    rows = [r for r in record["results"] if r["model"] == "local"]
    assert rows and all(0 <= r["success_rate"] <= 1 for r in rows)
    assert (tmp_path / "run" / "local" / "checkpoints").is_dir()


def test_the_worked_example_filter_is_one_file_that_the_evaluation_runs(tmp_path, monkeypatch):
    import numpy as np
    import torch
    from test_filters import exact_hjvin

    from hjvin.data.splits import DataParams, generate_split
    from hjvin.filters import FILTERS
    from hjvin.metrics.protocol import evaluate_planners
    from hjvin.metrics.rollout import shielded_policy
    from hjvin.metrics.schema import SHIELD_SUFFIX
    from hjvin.planners.networks import VIN
    from hjvin.worlds.gridworld import DELTAS

    (code,) = blocks("python", "a filter of one's own")
    assert code.startswith("# hjvin/filters/straight.py")
    try:
        load_as("hjvin.filters.straight", code, tmp_path, monkeypatch)
        assert "straight" in FILTERS
        torch.manual_seed(0)
        data = generate_split(DataParams(grid_size=8, n_test=10, max_obstacles=10), "test")
        nets = {"vin": VIN(k=3, l_h=4), "hjvin": exact_hjvin()}
        rows = evaluate_planners(nets, {"test": data}, 2.0, shield="straight")
        filtered = next(r for r in rows if r["model"] == "vin" + SHIELD_SUFFIX)
        assert filtered["violation_rate"] == 0.0  # on the exact margin
        policy, marks, _ = shielded_policy(nets["vin"], data, nets["hjvin"], "straight")
        diagonal = np.array([dr != 0 and dc != 0 for dr, dc in DELTAS])
        moved = ~data.obstacles & ((marks & 2) == 0)  # free cells where the filter allowed a move
        assert not diagonal[policy][moved].any()
    finally:
        FILTERS.pop("straight", None)
