"""A sweep ends with its summary: one line per job and planner with the override that sets the
job apart and its test and detour success and violations at the run's own setting, a job that
did not finish ok as its status, and the command that tabulates the sweep; an evaluation
sweep's jobs, whose folders are beside their runs, are found through the sweep's job list."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from hjvin.reporting.run_record import JOBS, REFUSED, SWEEP_ID, SweepStatus, this_sweep
from hjvin.reporting.sweep_summary import SweepJob, job_labels, summary


def row(model: str, split: str, success: float, violations: float, **setting) -> dict:
    return {"model": model, "split": split, "success_rate": success,
            "violation_rate": violations, "accuracy": 0.5, "grid_size": 8, "k": 10,
            "slip": 0.0, **setting}


def record(status: str = "ok", results: list | None = None, error: str | None = None) -> dict:
    return {"status": status, "error": error, "config": {"data": {"grid_size": 8}, "eval": {}},
            "planners": {"vin": "VIN", "hjvin": "HJ-VIN", "expert": "Expert"},
            "results": results or []}


def cells(text: str) -> list[list[str]]:
    """The summary's table lines, split on runs of two or more spaces."""
    import re

    return [re.split(r" {2,}", line.strip()) for line in text.splitlines()[1:-1]]


def test_the_summary_has_a_line_per_job_and_planner_and_the_next_command(tmp_path):
    sweep = tmp_path / "multirun"
    ok = record(results=[
        row("expert", "test", 1.0, 0.0), row("vin", "test", 0.9, 0.1),
        row("hjvin", "test", 0.875, 0.0), row("vin", "detour", 0.25, 0.75),
        row("hjvin", "detour", 0.5, 0.0),
        row("vin", "test", 0.1, 0.9, grid_size=16, k=20),  # eval.plan_sizes: not the own size
        row("vin", "test", 0.2, 0.8, slip=0.3),  # eval.slips: not the own slip
        row("vin+shield", "test", 1.0, 0.0),  # a filtered row: not a planner of the run
    ])
    failed = record("failed", error="ConfigError: model.k=0: must be an integer in [1, 1000]")
    jobs = [SweepJob("0", sweep / "0", ["+experiment=smoke", "seed=0", "model.k=4"], "ok", ok),
            SweepJob("1", sweep / "1", ["+experiment=smoke", "seed=0", "model.k=0"], "failed",
                     failed),
            SweepJob("2", sweep / "2", ["+experiment=smoke", "seed=1", "model.k=4"], "refused")]
    text = summary(sweep, jobs)
    lines = text.splitlines()
    assert lines[0] == f"sweep {sweep}: 3 jobs, 1 ok"
    assert lines[-1] == f"next: make tables OUT={sweep}"
    assert cells(text) == [
        ["job", "override", "planner", "test success", "test violations", "detour success",
         "detour violations"],
        ["0", "seed=0 model.k=4", "VIN", "90.00", "10.00", "25.00", "75.00"],
        ["0", "seed=0 model.k=4", "HJ-VIN", "87.50", "0.00", "50.00", "0.00"],
        ["1", "seed=0 model.k=0", "failed: ConfigError: model.k=0: must be an integer in [1, 1000]"],
        ["2", "seed=1 model.k=4", "refused"],
    ]


def test_a_sweep_of_test_only_runs_has_no_detour_columns_and_one_job_shows_its_overrides():
    sweep = Path("/s")
    jobs = [SweepJob("0", sweep / "0", ["name=a", "seed=3"], "ok",
                     record(results=[row("vin", "test", 1.0, 0.0)]))]
    text = summary(sweep, jobs)
    assert "detour" not in text
    assert cells(text)[1] == ["0", "name=a seed=3", "VIN", "100.00", "0.00"]


def test_job_labels_are_the_overrides_that_differ():
    jobs = [SweepJob(str(i), Path(str(i)), words, "ok")
            for i, words in enumerate([["a=1", "b=2"], ["a=1", "b=3", "+c=4"], ["a=1", "b=3"]])]
    assert job_labels(jobs) == ["b=2", "b=3 c=4", "b=3"]


def write_job(folder: Path, status: str | None, results: list | None = None) -> None:
    (folder / ".hydra").mkdir(parents=True)
    if status is not None:
        (folder / "metrics.json").write_text(json.dumps(record(status, results)))


def test_the_end_of_an_evaluation_sweep_finds_its_jobs_beside_their_runs(tmp_path, capsys,
                                                                         monkeypatch):
    """``hjvin.evaluate -m``: each job's folder is RUN/eval/<time>, listed by on_job_end."""
    monkeypatch.setenv(SWEEP_ID, "")  # a job list from before sweeps were named
    sweep = tmp_path / "sweep"
    runs = [tmp_path / "runA" / "eval" / "t0", tmp_path / "run B" / "eval" / "t1"]
    for num, (folder, status) in enumerate(zip(runs, ("ok", "failed"), strict=True)):
        write_job(folder, status, [row("vin", "test", 0.5, 0.25)])
        job = OmegaConf.create({"hydra": {
            "mode": "MULTIRUN", "job": {"name": "evaluate", "num": num},
            "runtime": {"output_dir": str(folder)}, "sweep": {"dir": str(sweep)},
            "overrides": {"task": [f"eval.run={folder.parent.parent}"]}}})
        from hydra.types import RunMode

        job.hydra.mode = RunMode.MULTIRUN
        SweepStatus().on_job_end(job)
    assert sorted(p.name for p in (sweep / JOBS).iterdir()) == ["0.json", "1.json"]
    end = OmegaConf.create({"hydra": {"job": {"name": "evaluate"}, "sweep": {"dir": str(sweep)}}})
    with pytest.raises(SystemExit) as stopped:
        SweepStatus().on_multirun_end(end)
    assert stopped.value.code == 1
    out, err = capsys.readouterr()
    assert cells(out)[1] == ["0", f"eval.run={runs[0].parent.parent}", "VIN", "50.00", "25.00"]
    assert cells(out)[2][:2] == ["1", f"eval.run={runs[1].parent.parent}"]
    assert out.splitlines()[-1] == f"next: python -m hjvin.tables {runs[0]} '{runs[1]}'"
    assert f"{runs[1]} (failed)" in err
    SweepStatus().on_multirun_start(end)  # a new sweep into the same folder: a new job list
    assert not (sweep / JOBS).exists()


def sweep_config(sweep: Path, name: str = "train", **hydra) -> OmegaConf:
    from hydra.types import RunMode

    config = OmegaConf.create({"hydra": {"job": {"name": name, **hydra.pop("job", {})},
                                         "sweep": {"dir": str(sweep)}, **hydra}})
    config.hydra.mode = RunMode.MULTIRUN
    return config


def test_a_refused_sweep_leaves_multirun_yaml_and_a_concurrent_sweeps_list_alone(
        tmp_path, capsys, monkeypatch):
    import os
    import subprocess
    import sys

    monkeypatch.setenv(SWEEP_ID, "")
    sweep = tmp_path / "sweep"
    job = sweep / "0"
    write_job(job, "ok", [row("vin", "test", 0.5, 0.0)])  # the earlier sweep's job, finished
    (sweep / "multirun.yaml").write_text("earlier: sweep\n")
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        beside = sweep / REFUSED / f"{other.pid}-"  # a sweep still running beside this one
        beside.mkdir(parents=True)
        (beside / "0.json").write_text("{}")
        ended = sweep / JOBS / "999999999-1"  # a sweep whose process has ended
        ended.mkdir(parents=True)
        SweepStatus().on_multirun_start(sweep_config(sweep))
        assert os.environ[SWEEP_ID].startswith(f"{os.getpid()}-")
        assert (beside / "0.json").exists() and not ended.exists()
        (sweep / "multirun.yaml").write_text("this: sweep\n")  # as Hydra rewrites it
        mine = this_sweep(sweep, REFUSED)
        mine.mkdir(parents=True)
        (mine / "0.json").write_text("{}")  # the job refused its folder (mark_refused)
        SweepStatus().on_job_end(sweep_config(sweep, job={"num": 0}, runtime={
            "output_dir": str(job)}, overrides={"task": ["seed=0"]}))
        with pytest.raises(SystemExit):
            SweepStatus().on_multirun_end(sweep_config(sweep))
        out, err = capsys.readouterr()
        assert cells(out)[1] == ["0", "seed=0", "refused"]
        assert (sweep / "multirun.yaml").read_text() == "earlier: sweep\n"
        assert "left as it was" in err
        # the sweep beside it, ending now, sees its own job only: refused there, not here
        monkeypatch.setenv(SWEEP_ID, beside.name)
        SweepStatus().on_job_end(sweep_config(sweep, job={"num": 0}, runtime={
            "output_dir": str(job)}, overrides={"task": ["seed=0"]}))
        (beside / "0.json").unlink()  # it ran the job
        SweepStatus().on_multirun_end(sweep_config(sweep))
        assert cells(capsys.readouterr().out)[1][:3] == ["0", "seed=0", "VIN"]
    finally:
        other.kill()
        other.wait()
