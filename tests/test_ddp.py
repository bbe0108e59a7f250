"""Lightning multi-process training on the CPU (trainer=ddp: 2 processes, gloo, ddp_spawn)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_smoke_trains_on_two_cpu_processes(tmp_path):
    cmd = [sys.executable, "-m", "hjvin.train", "+experiment=smoke", "trainer=ddp",
           "trainer.enable_progress_bar=false", "eval.splits=[test]",
           f"data.dir={tmp_path}/data", f"hydra.run.dir={tmp_path}/run"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "ok"
    assert record["config"]["trainer"]["devices"] == 2
    assert record["config"]["trainer"]["strategy"] == "ddp_spawn"
    assert {r["model"] for r in record["results"]} == {"expert", "vin", "hjvin"}
    assert (tmp_path / "run" / "hjvin" / "checkpoints" / "best.ckpt").is_file()
