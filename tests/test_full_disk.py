"""A disk that refuses the run's first files (issue 32, N5): Hydra writes ``.hydra/*.yaml``
before any code of ours runs, and a full disk there was Hydra's traceback. Simulated with a
file-size limit of 2000 bytes (writes past it fail with EFBIG, as a full disk fails with ENOSPC)."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def small_files_only() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails, not kills
    resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))


@pytest.mark.parametrize("entry, words", [
    ("hjvin.train", ["+experiment=smoke"]),
    ("hjvin.train", ["+experiment=smoke", "-m", "seed=0,1"]),
])
def test_a_disk_that_refuses_the_first_files_is_one_line(tmp_path, entry, words):
    folder = tmp_path / "run"
    where = f"hydra.{'sweep' if '-m' in words else 'run'}.dir={folder}"
    done = subprocess.run([sys.executable, "-m", entry, *words, where], cwd=ROOT,
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=small_files_only)
    assert done.returncode == 1, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr
    assert lines[0].startswith(f"error: cannot write the run's folder {str(folder)!r}")
    assert "File too large" in lines[0]
    assert not folder.exists() and list(tmp_path.iterdir()) == []  # nothing left behind


def files_up_to(limit: int):
    def set_limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return set_limit


def test_a_disk_that_fills_during_training_is_one_line_per_writer(tmp_path):
    # past the first files: TensorBoard's writer thread printed threading's traceback, and the
    # run's own error named no file
    data = [f"data.dir={tmp_path / 'data'}"]
    subprocess.run([sys.executable, "-m", "hjvin.data", "+experiment=smoke", *data], cwd=ROOT,
                   capture_output=True, check=True, timeout=300)
    folder = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "hjvin.train", "+experiment=smoke", *data,
                           "stage2.reuse_vin=false", "trainer.enable_progress_bar=false",
                           f"hydra.run.dir={folder}"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, preexec_fn=files_up_to(70_000))
    assert done.returncode == 1, done.stderr[-2000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    lines = [line for line in done.stderr.splitlines() if not line.startswith("[")]  # log lines
    assert any(line.startswith("error: ") and "File too large" in line for line in lines), lines
    said = [line for line in lines if line.startswith("error: ")]
    assert len(said) == 1 and (str(folder) in said[0] or "/" in said[0]), said
    assert all(line.startswith(("error: ", "warning: ")) for line in lines), lines
