"""An evaluation belongs to its run: ``python -m hjvin.evaluate eval.run=RUN`` with nothing else
reproduces the run's own table, under the run's own config, into ``RUN/eval/<timestamp>/``;
the command line changes only the evaluation and, said in the record, the data; an unfinished
run is refused in one line unless asked for."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import open_dict

from hjvin import config as C
from hjvin import evaluate
from hjvin.core import finished
from hjvin.imitation import eval_setup

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
SMOKE = ["+experiment=smoke", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
         "eval.image_maps=0"]


def cli(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", f"hjvin.{module}", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def evaluate_in(out: Path, *overrides: str) -> dict:
    """``python -m hjvin.evaluate`` in this process, into ``out``, with only ``overrides``."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", return_hydra_config=True, overrides=list(overrides))
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(out)
        cfg.hydra.overrides.task = list(overrides)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    evaluate.main(cfg)
    return json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    """The smoke experiment trained by its command line into a folder of its own."""
    root = tmp_path_factory.mktemp("evaluate_run")
    out = root / "run"
    done = cli("train", *SMOKE, f"data.dir={root / 'data'}", f"hydra.run.dir={out}")
    assert done.returncode == 0, done.stderr[-2000:]
    return out, json.loads((out / "metrics.json").read_text())


def cache_files(run_dir: Path) -> set[str]:
    return {p.name for p in (run_dir.parent / "data").glob("*.npz")}


def test_eval_run_alone_reproduces_the_runs_table_beside_the_run(run):
    out, record = run
    cached = cache_files(out)
    done = cli("evaluate", f"eval.run={out}")  # no +experiment: the run's own config
    assert done.returncode == 0, done.stderr[-2000:]
    folders = list((out / "eval").iterdir())
    assert len(folders) == 1 and (folders[0] / "metrics.json").is_file()
    ev = json.loads((folders[0] / "metrics.json").read_text())
    assert ev["status"] == "ok" and ev["kind"] == "evaluation"
    assert ev["results"] == record["results"]  # every row, to the last digit
    assert (ev["seed"], ev["experiment"]) == (record["seed"], "smoke")
    # the same model node as the training record's, its training-only keys included, so that
    # the tables put the evaluation in its run's group (da7b257 left model.calibration out)
    assert ev["config"]["model"] == record["config"]["model"]
    assert ev["evaluated"] == {"run": str(out), "run_status": "ok", "unfinished": False,
                               "checkpoints": [str(out / p / "checkpoints" / "best.ckpt")
                                               for p in ("vin", "hjvin")],
                               "data_changed": {}}
    assert cache_files(out) == cached  # no split generated: the run's own, from the cache
    table = done.stdout[:done.stdout.index("wrote")]
    assert "VIN" in table and "detour" in table  # the run's eval.splits: test and detour


def test_eval_checkpoint_runs_under_its_runs_training_config(run, tmp_path, caplog):
    out, record = run
    ckpt = out / "hjvin" / "checkpoints" / "best.ckpt"
    ev = evaluate_in(tmp_path / "ev", f"eval.checkpoint={ckpt}", "optim.lr=0.1",
                     "trainer.max_epochs=30")
    trained = record["config"]
    assert ev["config"]["optim"]["lr"] == trained["optim"]["lr"]  # what trained it, not 0.1
    assert ev["config"]["trainer"]["max_epochs"] == 1
    assert ev["config"]["data"] == trained["data"]  # n_test 32, 8x8: the smoke run's data
    said = " ".join(r.getMessage() for r in caplog.records)
    assert "optim.lr=0.1 ignored" in said and "trainer.max_epochs=30 ignored" in said
    own = [r for r in record["results"] if r["model"] in ("hjvin", "expert")]
    assert ev["results"] == own


def test_data_asked_for_is_evaluated_and_recorded_as_not_the_runs(run, tmp_path):
    out, record = run
    trained_maps = {n for n in cache_files(out) if n.startswith(("train", "val"))}
    ev = evaluate_in(tmp_path / "ev", f"eval.run={out}", "data.n_test=8", "eval.splits=[test]")
    assert ev["config"]["data"]["n_test"] == 8
    assert ev["evaluated"]["data_changed"] == {"data.n_test": {"trained": 32, "evaluated": 8}}
    assert {r["split"] for r in ev["results"]} == {"test"}
    expert = next(r for r in ev["results"] if r["model"] == "expert")
    assert expert["n_trajectories"] == 8 * 7
    # the test maps are drawn apart from the run's own train and val maps, read from the cache
    assert {n for n in cache_files(out) if n.startswith(("train", "val"))} == trained_maps


def unfinished_copy(run: Path, where: Path, status: str | None) -> Path:
    """A copy of the run whose record says ``status`` (None: no record at all)."""
    copy = where / "copy"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("eval"))
    record = json.loads((copy / "metrics.json").read_text())
    if status is None:
        (copy / "metrics.json").unlink()
    else:
        (copy / "metrics.json").write_text(json.dumps({**record, "status": status}))
    return copy


def test_a_ctrl_c_after_the_record_keeps_it_and_says_it_is_complete(run, tmp_path, monkeypatch,
                                                                   capsys):
    # a real SIGINT while the results go into evaluate.log, after metrics.json was written "ok"
    written = []

    def pressed(text):
        written.append(text)
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(evaluate, "to_log_file", pressed)
    out = tmp_path / "late"
    with pytest.raises(SystemExit) as stopped, C.interruptible():
        evaluate_in(out, f"eval.run={run[0]}")
    assert stopped.value.code == 130
    assert written and json.loads((out / "metrics.json").read_text())["status"] == "ok"
    assert not (out / "metrics.interrupted.json").exists()
    err = capsys.readouterr().err.strip()
    assert err == ("error: interrupted by SIGINT after the results were complete: they are in "
                   f"{out / 'metrics.json'}")
    assert signal.getsignal(signal.SIGINT) is not signal.default_int_handler  # noted, until exit
    with pytest.raises(KeyboardInterrupt):  # as a sweep's next job would: the noted one raised
        finished.reopen()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_unfinished_run_is_refused_in_one_line_before_hydra_makes_a_folder(run, tmp_path):
    copy = unfinished_copy(run[0], tmp_path, "interrupted")
    done = cli("evaluate", f"eval.run={copy}")
    assert done.returncode == 2
    err = done.stderr.strip()
    assert len(err.splitlines()) == 1 and "status interrupted" in err, err
    assert "eval.allow_unfinished=true" in err
    assert not (copy / "eval").exists()


@pytest.mark.parametrize("status", ["failed", None])
def test_every_unfinished_run_is_refused(run, tmp_path, capsys, status):
    from hjvin.config import check_argv

    copy = unfinished_copy(run[0], tmp_path, status)
    with pytest.raises(SystemExit) as stopped:  # what python -m hjvin.evaluate checks first
        check_argv([f"eval.run={copy}"], then=eval_setup.evaluated_run)
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert ("status failed" if status else "has no record") in err


def test_an_unfinished_run_is_evaluated_when_asked_and_marked_so(run, tmp_path):
    out, record = run
    copy = unfinished_copy(out, tmp_path, None)  # killed before it wrote its record
    ev = evaluate_in(tmp_path / "ev", f"eval.run={copy}", "eval.allow_unfinished=true")
    assert ev["status"] == "ok"
    assert ev["evaluated"]["unfinished"] is True and ev["evaluated"]["run_status"] == "unfinished"
    assert ev["config"]["data"] == record["config"]["data"]  # from its .hydra/config.yaml
    assert [r["accuracy"] for r in ev["results"]] == [r["accuracy"] for r in record["results"]]


def test_a_hydra_config_the_run_did_not_train_with_is_refused(run, tmp_path):
    copy = unfinished_copy(run[0], tmp_path, None)
    saved = copy / ".hydra" / "config.yaml"
    saved.write_text(saved.read_text().replace("max_epochs: 1", "max_epochs: 7"))
    with pytest.raises(SystemExit) as stopped:
        evaluate_in(tmp_path / "ev", f"eval.run={copy}", "eval.allow_unfinished=true")
    assert stopped.value.code == 2
    assert not (tmp_path / "ev" / "metrics.json").exists()


def test_a_checkpoint_outside_a_run_folder_is_refused(run, tmp_path, capsys):
    stray = tmp_path / "best.ckpt"
    shutil.copy(run[0] / "vin" / "checkpoints" / "best.ckpt", stray)
    with pytest.raises(SystemExit):
        evaluate_in(tmp_path / "ev", f"eval.checkpoint={stray}")
    assert "not in a training run folder" in capsys.readouterr().err


def test_the_tables_read_a_runs_evaluations_only_when_pointed_at_them(run):
    from hjvin.reporting.collect import find_metrics

    out, _ = run
    if not list((out / "eval").glob("*/metrics.json")):  # the first test's, on another worker
        evaluate_in(out / "eval" / "here", f"eval.run={out}", f"data.dir={out.parent / 'data'}")
    evaluations = set((out / "eval").glob("*/metrics.json"))
    assert evaluations
    assert find_metrics([out.parent]) == [out / "metrics.json"]  # a sweep's table: its runs
    assert set(find_metrics([out / "eval"])) == evaluations


def test_a_run_is_evaluated_on_its_own_data_cache_from_another_working_directory(tmp_path,
                                                                                monkeypatch):
    """A run trained in ``proj`` with the default ``data.dir`` (``outputs/data``, relative):
    an evaluation started elsewhere reads ``proj/outputs/data``, not a new ``./outputs/data``."""
    from types import SimpleNamespace

    from hjvin.imitation.eval_setup import run_data_dir

    folder = tmp_path / "proj" / "outputs" / "case1" / "2026-01-01_00-00-00_000000"
    folder.mkdir(parents=True)
    (tmp_path / "proj" / "outputs" / "data").mkdir()
    monkeypatch.chdir(tmp_path)
    trained = SimpleNamespace(folder=folder)
    assert run_data_dir(trained, "outputs/data") == str(tmp_path / "proj" / "outputs" / "data")
    assert run_data_dir(trained, "/abs/data") == "/abs/data"
    assert run_data_dir(trained, "elsewhere/data") == "elsewhere/data"  # none above: as it is
    # a run written outside its project (hydra.run.dir=/somewhere): the folder Hydra says it
    # started in holds its data
    away = tmp_path / "away" / "run"
    (away / ".hydra").mkdir(parents=True)
    (away / ".hydra" / "hydra.yaml").write_text(
        f"hydra:\n  runtime:\n    cwd: {tmp_path / 'proj'}\n")
    trained = SimpleNamespace(folder=away)
    assert run_data_dir(trained, "outputs/data") == str(tmp_path / "proj" / "outputs" / "data")
    (away / ".hydra" / "hydra.yaml").write_text("[unreadable")
    assert run_data_dir(trained, "outputs/data") == "outputs/data"


def test_an_error_a_sigterm_caused_is_an_interruption_not_a_failure(run, tmp_path, monkeypatch,
                                                                    capsys):
    # a SIGTERM raised inside numba's cache loader came out as "RuntimeError: generator raised
    # StopIteration" and Hydra's traceback; the record said "failed"
    monkeypatch.setattr(finished.State, "terminated", None)

    def torn(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGTERM)  # main's handler raises Terminated here
        except finished.Terminated:
            raise RuntimeError("generator raised StopIteration") from None

    monkeypatch.setattr(evaluate, "evaluate_into", torn)
    out = tmp_path / "torn"
    with pytest.raises(SystemExit) as stopped:
        evaluate_in(out, f"eval.run={run[0]}")
    assert stopped.value.code == 143
    assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"
    err = capsys.readouterr().err.strip()
    assert err == f"error: interrupted by SIGTERM (recorded in {out / 'metrics.json'})"
