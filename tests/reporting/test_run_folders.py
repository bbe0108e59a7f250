"""No record is ever overwritten, and a refusal changes nothing: a folder holds one kind of run
(its record says which), an evaluation into a training folder or the reverse is refused in one
line, two writers on one folder are kept apart by a lock (a dead writer's lock is taken over),
a repeated evaluation gets a folder of its own, a refused rerun leaves the folder's ``.hydra/``
files as they were, and a refused job fails its sweep."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_train import TINY, main_in, run_in

import hjvin.core.lock
from hjvin import evaluate, train
from hjvin.config import check_argv
from hjvin.core.errors import FolderRefused
from hjvin.core.lock import LOCK, STALE_S, FolderLock, process_start
from hjvin.reporting.run_folder import EVALUATION, TRAINING, folder_kind

ROOT = Path(__file__).resolve().parents[2]
FAST = [*TINY, "trainer.max_epochs=1"]


def cli(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", f"hjvin.{module}", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file of a folder by relative path (its eval/ folder and Hydra's job log aside, which
    a sweep's job appends to before it can refuse): what a refusal must leave as it was."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and "eval" not in p.relative_to(folder).parts
            and p.suffix != ".log"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A tiny training run made by its command line, .hydra/ files and all."""
    root = tmp_path_factory.mktemp("folders")
    out = root / "run"
    done = cli("train", *FAST, f"data.dir={root / 'data'}", f"hydra.run.dir={out}")
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def evaluate_in(out: Path, run: Path, *overrides: str) -> dict:
    return main_in(evaluate.main, out, f"data.dir={run.parent / 'data'}", f"eval.run={run}",
                   *overrides)


def one_line(done: subprocess.CompletedProcess) -> str:
    err = done.stderr.strip()
    assert done.returncode == 2 and len(err.splitlines()) == 1, done.stderr[-2000:]
    return err


def refused_before_hydra(entry, argv: list[str], capsys) -> str:
    """What ``python -m hjvin.<entry> ARGV`` checks before Hydra starts, run here: its one line."""
    with pytest.raises(SystemExit) as stopped:
        check_argv(argv, then=entry.before_hydra(argv))
    err = capsys.readouterr().err.strip()
    assert stopped.value.code == 2 and len(err.splitlines()) == 1, err
    return err


def test_a_record_says_which_kind_of_run_it_is(trained, tmp_path):
    assert json.loads((trained / "metrics.json").read_text())["kind"] == TRAINING
    ev = evaluate_in(tmp_path / "ev", trained)
    assert ev["kind"] == EVALUATION
    assert (folder_kind(trained), folder_kind(tmp_path / "ev")) == (TRAINING, EVALUATION)
    old = tmp_path / "old"  # a record from before "kind": told apart by its config
    old.mkdir()
    (old / "metrics.json").write_text(json.dumps({"config": {"eval": {"run": str(trained)}}}))
    assert folder_kind(old) == EVALUATION and folder_kind(tmp_path / "none") is None


def test_an_evaluation_into_a_training_folder_is_refused_and_changes_nothing(trained, capsys):
    before = snapshot(trained)
    err = refused_before_hydra(evaluate, [f"eval.run={trained}", f"hydra.run.dir={trained}"],
                               capsys)
    assert "holds a training run" in err
    assert snapshot(trained) == before  # its record and its .hydra/ files as they were


def test_a_training_run_into_an_evaluation_folder_is_refused(trained, tmp_path, capsys):
    ev = tmp_path / "ev"
    evaluate_in(ev, trained)
    before = snapshot(ev)
    err = refused_before_hydra(train, [*FAST, f"hydra.run.dir={ev}"], capsys)
    assert "holds an evaluation, and a folder holds one kind of run" in err
    with pytest.raises(SystemExit) as stopped:  # and inside the job, where a sweep's job starts
        run_in(ev, "trainer.max_epochs=1")
    assert stopped.value.code == 2 and "evaluation" in capsys.readouterr().err
    assert snapshot(ev) == before


def test_a_repeated_evaluation_gets_its_own_record(trained, tmp_path, capsys):
    first = evaluate_in(tmp_path / "ev", trained)
    with pytest.raises(SystemExit) as stopped:
        evaluate_in(tmp_path / "ev", trained, "eval.horizon_factor=3.0")
    assert stopped.value.code == 2
    assert "a repeated evaluation gets a folder of its own" in capsys.readouterr().err
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text()) == first
    folders = {evaluate.evaluation_folder([f"eval.run={trained}"]) for _ in range(2)}
    assert len(folders) == 2 and all(f"{trained}/eval/" in f for f in folders)


@pytest.fixture
def live_process():
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield sleeper.pid
    sleeper.kill()
    sleeper.wait()


def lock_of(folder: Path, pid: int, start: str | None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    import socket

    (folder / LOCK).write_text(json.dumps({"pid": pid, "start": start, "purpose": "a training run",
                                           "host": socket.gethostname()}))


def test_a_second_writer_is_refused_in_one_line_before_hydra(trained, tmp_path, live_process,
                                                             capsys):
    folder = tmp_path / "busy"
    lock_of(folder, live_process, process_start(live_process))
    err = refused_before_hydra(evaluate, [f"eval.run={trained}", f"hydra.run.dir={folder}"],
                               capsys)
    assert f"pid {live_process}" in err and "another process writes this folder" in err
    assert sorted(p.name for p in folder.iterdir()) == [LOCK]  # Hydra wrote nothing there
    with pytest.raises(FolderRefused):
        FolderLock(folder, "a training run").acquire()


def test_a_dead_writers_lock_is_taken_over(trained, tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    lock_of(tmp_path / "ev", int(dead), None)
    assert evaluate_in(tmp_path / "ev", trained)["status"] == "ok"
    assert not (tmp_path / "ev" / LOCK).exists()  # given back at the end
    # a pid in use again by another process (here: this one) but not since the lock was taken
    lock_of(tmp_path / "reused", os.getpid(), "0")
    lock = FolderLock(tmp_path / "reused", "an evaluation")
    assert lock.acquire() is True and lock.acquire() is False  # taken over; then held: ours
    lock.release()
    assert not (tmp_path / "reused" / LOCK).exists()


def test_a_refused_rerun_leaves_the_folders_hydra_files_alone(trained):
    before = snapshot(trained)
    err = one_line(cli("train", *FAST, "model.k=3", f"hydra.run.dir={trained}"))
    assert "was made with another config: model.k=4 (now 3)" in err
    assert snapshot(trained) == before  # .hydra/config.yaml and overrides.yaml included


def test_a_refused_job_fails_its_sweep_and_its_hydra_files_are_put_back(trained):
    before = snapshot(trained)
    # the run as job "run" of a sweep in its parent folder, started again with another K
    done = cli("train", "-m", *FAST, f"data.dir={trained.parent / 'data'}", "model.k=3",
               f"hydra.sweep.dir={trained.parent}", f"hydra.sweep.subdir={trained.name}")
    said = done.stdout + done.stderr
    assert done.returncode != 0, said[-2000:]
    assert "job refused, nothing recorded" in said and "recorded in" not in said
    assert f"{trained.name} (refused)" in said
    assert snapshot(trained) == before  # Hydra rewrote .hydra/: put back from .hydra/accepted/


def lock_from_host(folder: Path, host: str, since: str, age_s: float = 0.0) -> None:
    """A lock as a job on another node leaves it: its pid cannot be checked from here."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / LOCK).write_text(json.dumps({"pid": 4242, "start": "1", "host": host,
                                           "purpose": "a training run", "since": since}))
    then = time.time() - age_s
    os.utime(folder / LOCK, (then, then))


def test_another_hosts_lock_is_taken_over_when_its_heartbeat_stops(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    lock_from_host(folder, "node-a", "2026-01-01T00:00:00+00:00")
    with pytest.raises(FolderRefused, match="pid 4242 on node-a.*heartbeat is 900 s old"):
        FolderLock(folder, "a training run", "metrics.json").acquire()
    lock_from_host(folder, "node-a", "2026-01-01T00:00:00+00:00", age_s=STALE_S + 60)
    lock = FolderLock(folder, "a training run", "metrics.json")
    assert lock.acquire() is True  # its holder stopped touching it 16 minutes ago
    lock.release()
    monkeypatch.setenv("HJVIN_LOCK_STALE_S", "5")
    lock_from_host(folder, "node-a", "2026-01-01T00:00:00+00:00", age_s=10)
    assert lock.acquire() is True
    lock.release()


def test_the_lock_holder_keeps_its_heartbeat(tmp_path, monkeypatch):
    monkeypatch.setattr(hjvin.core.lock, "HEARTBEAT_S", 0.05)
    lock = FolderLock(tmp_path / "run", "a training run")
    assert lock.acquire() is True
    old = time.time() - 3600
    os.utime(lock.path, (old, old))
    deadline = time.time() + 5
    while lock.path.stat().st_mtime == old and time.time() < deadline:
        time.sleep(0.05)
    assert time.time() - lock.path.stat().st_mtime < 60  # touched again
    lock.release()
    assert not lock.path.exists()


def test_a_job_requeued_on_another_node_resumes_its_folder(tmp_path, monkeypatch):
    """SLURM requeue, simulated: a run stopped on node-a (its record says so, its lock stayed),
    resumed here; then a lock node-b still touches refuses, and is taken over once it is stale."""
    from test_train import InterruptAt

    import hjvin.imitation.lit

    monkeypatch.setattr(hjvin.imitation.lit, "EpochSummary", InterruptAt)
    monkeypatch.setattr(InterruptAt, "at", ("VIN", 1))
    out = tmp_path / "run"
    with pytest.raises(SystemExit):
        run_in(out, "trainer.max_epochs=2")
    cut = json.loads((out / "metrics.json").read_text())
    assert cut["status"] == "interrupted"
    lock_from_host(out, "node-a", cut["started"])  # taken before the record said it ended
    monkeypatch.setattr(InterruptAt, "at", ("", 0))
    resumed = run_in(out, "trainer.max_epochs=2")
    assert resumed["status"] == "ok" and len(resumed["resumes"]) == 1
    assert not (out / LOCK).exists()
    lock_from_host(out, "node-b", "2999-01-01T00:00:00+00:00")  # a live writer elsewhere
    with pytest.raises(SystemExit) as stopped:
        run_in(out, "trainer.max_epochs=2")
    assert stopped.value.code == 2
    assert json.loads((out / "metrics.json").read_text()) == resumed  # nothing written
    lock_from_host(out, "node-b", "2999-01-01T00:00:00+00:00", age_s=STALE_S + 1)
    assert run_in(out, "trainer.max_epochs=2")["status"] == "ok"


def test_a_requeued_slurm_job_takes_over_its_earlier_starts_lock(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    monkeypatch.setenv("SLURM_JOB_ID", "77")
    for job, taken in (("78", False), ("77", True)):  # another job's live lock; this job's own
        lock_from_host(folder, "node-a", "2999-01-01T00:00:00+00:00")
        held = json.loads((folder / LOCK).read_text())
        (folder / LOCK).write_text(json.dumps({**held, "job": job}))
        lock = FolderLock(folder, "a training run", "metrics.json")
        if taken:
            assert lock.acquire() is True
            assert json.loads(lock.path.read_text())["job"] == "77"
            lock.release()
        else:
            with pytest.raises(FolderRefused, match="on node-a"):
                lock.acquire()


@pytest.mark.parametrize("kept", [None, "metrics.json", "evaluate.log"])
def test_a_folder_claimed_and_left_with_hydras_files_only_is_removed_at_exit(tmp_path, kept):
    # a Ctrl-C (or an error) after the folder was claimed and Hydra wrote into it, before the run
    # wrote anything of its own: the folder goes; a record, or a log with lines, keeps it
    folder = tmp_path / "eval" / "2026-12-24_12-00-00"
    code = "\n".join([
        "import os, sys",
        "from hjvin.reporting.run_folder import EVALUATION, claim",
        f"folder = {str(folder)!r}",
        "claim(folder, EVALUATION)",
        "os.makedirs(folder + '/.hydra')",
        "open(folder + '/.hydra/config.yaml', 'w').write('a: 1')",
        "open(folder + '/evaluate.log', 'w').close()",
        f"kept = {kept!r}",
        "if kept: open(folder + '/' + kept, 'w').write('{}')",
        "raise KeyboardInterrupt"])
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0
    assert folder.exists() == (kept is not None)
    assert folder.parent.exists() == (kept is not None)  # no empty eval/ left (probe U2)
    if kept:
        assert not (folder / ".lock").exists() and (folder / kept).is_file()
