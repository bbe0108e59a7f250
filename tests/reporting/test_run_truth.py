"""A run folder is the truth: a stage-2-only run locks its source checkpoint by content, a copied
run folder is evaluated from its own files, TensorBoard's HParams tab holds one session a run
with its test and detour metrics, an evaluation sweep writes each evaluation beside its run, a
planner typed on an evaluation's command line is refused, and Ctrl-C during an evaluation is
recorded as an interruption."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import sys
from pathlib import Path

import pytest
from test_evaluate_run import evaluate_in
from test_train import TINY, main_in, run_in

from hjvin import evaluate, train
from hjvin.config import check_argv
from hjvin.metrics.schema import HEADLINE


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A tiny training run, evaluated on test and detour maps."""
    out = tmp_path_factory.mktemp("truth") / "run"
    record = run_in(out, "trainer.max_epochs=1", "eval.splits=[test,detour]")
    assert record["status"] == "ok"
    return out


def copy_of(run: Path, where: Path) -> Path:
    shutil.copytree(run, where, ignore=shutil.ignore_patterns("eval"))
    return where


def one_line_exit(capsys, code: int) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def stage2_only(trained: Path, source: Path) -> list[str]:
    """The overrides of a stage-2-only run from ``source``, on the data of ``trained``."""
    return [f"data.dir={trained.parent / 'data'}", "planner=[hjvin]",
            f"stage2.vin_checkpoint={source}", "trainer.max_epochs=1"]


def stage2_in(out: Path, trained: Path, source: Path) -> dict:
    return main_in(train.run, out, *stage2_only(trained, source))


def test_a_stage2_source_is_locked_by_its_content(trained, tmp_path, capsys):
    source = tmp_path / "vin.ckpt"
    shutil.copy(trained / "vin" / "checkpoints" / "best.ckpt", source)
    out = tmp_path / "stage2"
    first = stage2_in(out, trained, source)
    assert first["status"] == "ok"
    assert first["sources"] == {"vin": {"checkpoint": str(source),
                                        "sha256": hashlib.sha256(source.read_bytes()).hexdigest()}}
    assert stage2_in(out, trained, source)["status"] == "ok"  # the same file: a rerun
    before = (out / "metrics.json").read_text()
    shutil.copy(trained / "hjvin" / "checkpoints" / "best.ckpt", source)  # another checkpoint
    with pytest.raises(SystemExit) as stopped:
        stage2_in(out, trained, source)
    assert stopped.value.code == 2
    err = one_line_exit(capsys, 2)
    assert f"stage2.vin_checkpoint='{source}': not the file" in err and "put that checkpoint back" in err
    assert (out / "metrics.json").read_text() == before  # refused: nothing recorded
    argv = [*TINY, *stage2_only(trained, source), f"hydra.run.dir={out}"]
    with pytest.raises(SystemExit):  # and before Hydra rewrites the folder's .hydra/
        check_argv(argv, then=train.before_hydra(argv))
    assert "not the file" in one_line_exit(capsys, 2)
    with pytest.raises(SystemExit) as stopped:  # an evaluation of the run refuses it too
        evaluate_in(tmp_path / "ev", f"eval.run={out}")
    assert stopped.value.code == 2
    assert "is no longer the file the run read" in one_line_exit(capsys, 2)
    assert not (tmp_path / "ev" / "metrics.json").exists()


def test_a_copied_run_folder_is_evaluated_from_its_own_files(trained, tmp_path):
    copy = copy_of(trained, tmp_path / "copy")
    for planner in ("vin", "hjvin"):
        done = json.loads((copy / planner / "done.json").read_text())
        assert done["best"] == f"{planner}/checkpoints/best.ckpt"  # relative to the run folder
    old = copy / "hjvin" / "done.json"  # a done.json from before: the original's absolute path
    old.write_text(json.dumps({"best": str(trained / "hjvin" / "checkpoints" / "best.ckpt")}))
    ev = evaluate_in(tmp_path / "ev", f"eval.run={copy}")
    assert ev["status"] == "ok"
    assert ev["evaluated"]["checkpoints"] == [str(copy / p / "checkpoints" / "best.ckpt")
                                              for p in ("vin", "hjvin")]
    own = json.loads((trained / "metrics.json").read_text())["results"]
    assert ev["results"] == own


def hparams_sessions(tb: Path) -> dict[str, list]:
    """{logger folder: its HParams plugin's summaries} for each folder under ``tb`` with event
    files, read with TensorBoard's own reader."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    found = {}
    for folder in sorted(p for p in tb.iterdir() if p.is_dir()):
        for events in sorted(folder.glob("events.out.tfevents.*")):
            reader = EventAccumulator(str(events), size_guidance={"scalars": 0})
            reader.Reload()
            try:
                content = reader.PluginTagToContent("hparams")
            except KeyError:
                continue
            found.setdefault(folder.name, []).extend(
                (events.name, plugin_data_pb2.HParamsPluginData.FromString(v), reader)
                for v in content.values())
    return found


def test_the_hparams_tab_holds_one_session_a_run_with_its_test_and_detour_metrics(trained):
    sessions = hparams_sessions(trained / "tb")
    assert list(sessions) == ["hparams"]  # not one "hp_metric = -1" session a planner
    assert len(list((trained / "tb" / "hparams").glob("events.out.tfevents.*"))) == 1
    data = sessions["hparams"]
    experiments = [d for _, d, _ in data if d.HasField("experiment")]
    assert len(experiments) == 1 and len([d for _, d, _ in data
                                          if d.HasField("session_start_info")]) == 1
    record = json.loads((trained / "metrics.json").read_text())
    wanted = {f"hp/{r['model']}/{r['split']}/{m}": r[m] for r in record["results"] for m in HEADLINE}
    assert {"test", "detour"} == {r["split"] for r in record["results"]}
    tags = {m.name.tag for m in experiments[0].experiment.metric_infos}
    assert tags == set(wanted)
    reader = data[0][2]
    for tag, value in wanted.items():  # the metric values, as the record has them
        assert reader.Scalars(tag)[-1].value == pytest.approx(value, abs=1e-6)


def sweep_in_process(module, argv: list[str], monkeypatch) -> None:
    """``python -m hjvin.<module> -m ARGV``, its Hydra main run in this process (seconds, where
    a new interpreter takes ten), as its ``__main__`` block runs it."""
    from hydra.core.global_hydra import GlobalHydra

    monkeypatch.setattr(sys, "argv", [module.__file__, "-m", *argv])
    extra = module.sweep_folders(sys.argv[1:])
    # the config folder by path: Hydra finds ../conf from the module's file only as __main__
    monkeypatch.setattr(sys, "argv", [*sys.argv, *([extra] if extra else []),
                                      "--config-path", str(Path(module.__file__).parent.parent / "conf")])
    GlobalHydra.instance().clear()
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level  # Hydra configures logging for its jobs
    try:
        module.main()
    finally:
        GlobalHydra.instance().clear()
        root.handlers[:] = handlers
        root.setLevel(level)


def test_an_evaluation_sweep_writes_each_evaluation_beside_its_run(trained, tmp_path, capsys,
                                                                   monkeypatch):
    runs = [copy_of(trained, tmp_path / name) for name in ("a", "b")]
    sweep = tmp_path / "sweep"
    sweep_in_process(evaluate, [f"eval.run={runs[0]},{runs[1]}", f"hydra.sweep.dir={sweep}"],
                     monkeypatch)
    done = capsys.readouterr()
    for run in runs:
        folders = list((run / "eval").iterdir())
        assert len(folders) == 1
        ev = json.loads((folders[0] / "metrics.json").read_text())
        assert ev["status"] == "ok" and ev["kind"] == "evaluation"
        assert ev["evaluated"]["run"] == str(run)
    assert not [p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")]
    lines = done.out.strip().splitlines()
    assert f"sweep {sweep}: 2 jobs, 2 ok" in lines
    assert lines[-1].startswith("next: python -m hjvin.tables ")
    first = [line.split() for line in lines if line.startswith("0 ")]  # job 0: VIN and HJ-VIN
    assert [words[1:3] for words in first] == [[f"eval.run={runs[0]}", "VIN"],
                                               [f"eval.run={runs[0]}", "HJ-VIN"]]


def test_a_planner_on_an_evaluations_command_line_is_refused(trained, tmp_path, capsys):
    argv = [f"eval.run={trained}", "planner=[vin]"]
    with pytest.raises(SystemExit) as stopped:
        check_argv(argv, then=evaluate.before_hydra(argv))
    assert stopped.value.code == 2
    err = one_line_exit(capsys, 2)
    assert err.startswith("error: planner=[vin]: ") and "eval.checkpoint=" in err
    with pytest.raises(SystemExit) as stopped:  # inside the job, where a sweep's job checks it
        evaluate_in(tmp_path / "ev", f"eval.run={trained}", "planner=[vin]")
    assert stopped.value.code == 2 and "planner=[vin]" in one_line_exit(capsys, 2)
    assert not (tmp_path / "ev" / "metrics.json").exists()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_during_an_evaluation_is_recorded_as_interrupted(trained, tmp_path, monkeypatch,
                                                                capsys, sig, code):
    def press_ctrl_c(*args, **kwargs):
        os.kill(os.getpid(), sig)

    monkeypatch.setattr(evaluate, "evaluate_into", press_ctrl_c)
    out = tmp_path / "ev"
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as stopped:
        evaluate_in(out, f"eval.run={trained}")
    assert stopped.value.code == code
    assert one_line_exit(capsys, code) == (f"error: interrupted by {sig.name} (recorded in "
                                           f"{out / 'metrics.json'})")
    record = json.loads((out / "metrics.json").read_text())
    assert record["status"] == "interrupted"
    assert record["error"] in ("KeyboardInterrupt", "Terminated: SIGTERM")
    assert not [p for p in out.iterdir() if "lock" in p.name]  # the lock given back
    assert signal.getsignal(signal.SIGTERM) == before


def test_a_full_disk_at_an_evaluations_record_is_one_line_naming_the_file(trained, tmp_path,
                                                                          monkeypatch, capsys):
    import errno

    import hjvin.reporting.run_record as run_record

    def full(path, payload):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(run_record, "write_json_atomic", full)
    out = tmp_path / "ev"
    with pytest.raises(SystemExit) as stopped:
        evaluate_in(out, f"eval.run={trained}")
    assert stopped.value.code == 1
    err = one_line_exit(capsys, 1)
    assert "No space left on device" in err and str(out / "metrics.json") in err, err
    assert not [p for p in out.iterdir() if "lock" in p.name]  # the lock given back
