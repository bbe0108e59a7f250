"""docs/extending.md's worked example, run as written: its two files (a planner module and its
config) make a planner that trains, is evaluated and is recorded, with no other edit."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

from test_train import run_in

ROOT = Path(__file__).resolve().parents[1]


def blocks(language: str) -> list[str]:
    text = (ROOT / "docs" / "extending.md").read_text()
    section = text.split("## A worked example", 1)[1]
    return re.findall(rf"```{language}\n(.*?)```", section, re.S)


def test_the_worked_example_planner_trains_from_its_two_files(tmp_path, monkeypatch):
    (code,), (config,) = blocks("python"), blocks("yaml")
    assert code.startswith("# hjvin/planners/toy.py") and config.startswith("# conf/planner/local.yaml")
    module_file = tmp_path / "toy.py"
    module_file.write_text(code)
    spec = importlib.util.spec_from_file_location("hjvin.planners.toy", module_file)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "hjvin.planners.toy", module)
    spec.loader.exec_module(module)  # as the registry's import of hjvin/planners/toy.py would
    (tmp_path / "conf" / "planner").mkdir(parents=True)
    (tmp_path / "conf" / "planner" / "local.yaml").write_text(config)
    record = run_in(tmp_path / "run", "trainer.max_epochs=1", "planner=[vin,local]",
                    f"hydra.searchpath=[file://{tmp_path / 'conf'}]")
    assert record["status"] == "ok"
    assert record["planners"]["local"] == "Local policy"
    rows = [r for r in record["results"] if r["model"] == "local"]
    assert rows and all(0 <= r["success_rate"] <= 1 for r in rows)
    assert (tmp_path / "run" / "local" / "checkpoints").is_dir()
