"""The shipped runs (hjvin/weights/, hjvin/core/shipped.py): each checkpoint is the file its
manifest hashes, its numbers are the run's own, and its planners score on a small split drawn
afresh what the manifest says they scored when they were shipped."""

from __future__ import annotations

import json

import pytest

from hjvin.core.digest import file_sha256
from hjvin.core.shipped import SHIPPED, manifest, names
from hjvin.pretrained import check_rows, listing


def test_every_shipped_run_has_a_vin_and_an_hjvin_of_each_recipe():
    assert names() == ["prior-16x16-seed0", "prior-28x28-seed0", "thesis-16x16-seed0",
                       "thesis-28x28-seed0"]
    for name in names():
        assert set(manifest(name)["planners"]) == {"vin", "hjvin"}
    assert "thesis-28x28-seed0: 28x28, recipe thesis, seed 0" in listing()
    assert sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file()) < 400_000


@pytest.mark.parametrize("name", names())
def test_a_shipped_run_is_what_its_manifest_says(name):
    m = manifest(name)
    record = json.loads((SHIPPED / name / "metrics.json").read_text())
    rows = {(r["model"], r["split"]): r for r in record["results"] if r.get("slip", 0.0) == 0.0}
    for planner, info in m["planners"].items():
        assert file_sha256(SHIPPED / name / planner / "checkpoints" / "best.ckpt") == info["sha256"]
        for split in ("test", "detour"):
            assert info[split]["success_rate"] == rows[planner, split]["success_rate"]
    again = check_rows(SHIPPED / name, record["config"])
    for planner, said in m["check"]["rows"].items():  # the last digits may differ across CPUs
        for key, value in said.items():
            assert again[planner][key] == pytest.approx(value, abs=0.02), (planner, key)


def test_a_shipped_run_is_evaluated_by_its_name_into_outputs(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "hjvin.evaluate", "eval.run=prior-16x16-seed0",
                           "data.n_train=20", "data.n_val=5", "data.n_test=6", "eval.splits=[test]"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    written = list((tmp_path / "outputs" / "pretrained" / "prior-16x16-seed0" / "eval").glob(
        "*/metrics.json"))
    assert len(written) == 1 and json.loads(written[0].read_text())["status"] == "ok"
    assert not list(SHIPPED.rglob("eval"))  # nothing written into the package
