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
    # the workers' epoch lines reach the run's train.log (they log nowhere of their own)
    log = (tmp_path / "run" / "train.log").read_text()
    assert "VIN epoch 1/" in log and "HJ-VIN epoch 1/" in log


def test_a_spawned_worker_logs_where_its_launcher_logs(tmp_path):
    # a fresh interpreter (as ddp_spawn starts its workers) with no handler: the launcher's
    # files and format, captured in the launcher when the callback was made
    log = tmp_path / "train.log"
    code = "\n".join([
        "import logging",
        "from hjvin.imitation.lit import log_like_the_launcher",
        f"log_like_the_launcher([{str(log)!r}], '%(levelname)s|%(message)s')",
        "logging.getLogger('hjvin.imitation.lit').info('VIN epoch 3/30: ok')",
        "log_like_the_launcher([], None)  # handlers there now: nothing added twice",
        "print(len(logging.getLogger().handlers))"])
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert log.read_text() == "INFO|VIN epoch 3/30: ok\n"
    assert done.stdout.strip() == "2"  # its file and the console


def test_the_epoch_of_an_interruption_comes_from_last_ckpt_when_workers_trained(tmp_path):
    import torch

    from hjvin.imitation.stages import epoch_after

    last = tmp_path / "last.ckpt"
    assert epoch_after(last) == 1  # none yet: the first epoch
    torch.save({"epoch": 23, "global_step": 312}, last)  # ended 0-based epoch 23: in epoch 25
    assert epoch_after(last) == 25
    last.write_bytes(b"truncated")
    assert epoch_after(last) == 1


@pytest.mark.slow
@pytest.mark.parametrize("name, code, group", [("SIGTERM", 143, False), ("SIGINT", 130, False),
                                               ("SIGTERM", 143, True)])
def test_a_signal_to_the_launcher_alone_stops_its_workers_and_is_recorded(tmp_path, name, code,
                                                                          group):
    """A SIGTERM (a scheduler's time limit, a ``kill``) or a SIGINT (``kill -INT``) to the
    launcher of ddp_spawn workers alone, not to its process group: the workers stop at the end
    of the epoch they are in, the run is recorded as interrupted with the resume command and the
    epoch it reached, it exits 143 or 130, and no worker is left behind. Before the stop file,
    the launcher swallowed SIGTERM and the workers trained on to max_epochs (exit 0); after a
    SIGINT they trained on too, and the record named the epoch of the signal. A SIGTERM to the
    whole group (SLURM's scancel) reached the workers too, whose Lightning handlers deadlocked:
    the run hung for ever; the workers now ignore it and stop by the stop file."""
    import os
    import signal
    import time

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "hjvin.train", "+experiment=smoke", "trainer=ddp",
           "trainer.max_epochs=40", "trainer.enable_progress_bar=false", "eval.splits=[test]",
           f"data.dir={tmp_path}/data", f"hydra.run.dir={run}"]
    job = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True, start_new_session=True)  # its own group, as a batch job
    try:
        deadline = time.monotonic() + 500
        log = run / "train.log"
        while not (log.is_file() and "VIN epoch 1/" in log.read_text()):
            assert job.poll() is None and time.monotonic() < deadline, "no VIN epoch 1"
            time.sleep(1)
        if group:
            os.killpg(job.pid, getattr(signal, name))
        else:
            job.send_signal(getattr(signal, name))
        _, err = job.communicate(timeout=300)
    finally:
        if job.poll() is None:
            os.killpg(job.pid, signal.SIGKILL)
    assert job.returncode == code, err[-3000:]
    record = json.loads((run / "metrics.json").read_text())
    assert record["status"] == "interrupted" and record["interrupted"]["planner"] == "vin"
    assert record["interrupted"]["epoch"] < 40
    epochs = log.read_text().count("VIN epoch ")  # the workers' epoch lines: they stopped early
    assert epochs < 40 and record["interrupted"]["epoch"] >= epochs
    assert "hydra.run.dir=" in record["resume"]
    assert not (run / "vin" / "stop").exists()
    time.sleep(2)
    with pytest.raises(ProcessLookupError):  # the workers are gone with their launcher
        os.killpg(job.pid, 0)
