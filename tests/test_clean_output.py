"""What goes wrong ends in one clear line, and a valid record where one is due: a divergence
names the learning rate that drove it, a fraction of batches that is none names its key, a run
folder that cannot be written is refused, a full disk leaves a failed record and the last whole
checkpoint (never a truncated one), the figures and tables read records whose results are not
a list and say so of an OUT they cannot write, an interpolation that does not resolve is named,
a resume command reads back for a folder with spaces, quotes and accents; and the per-epoch log
line stands on a line of its own beside a progress bar."""

from __future__ import annotations

import errno
import io
import json
import logging
import re
import shlex
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from test_train import TINY, InterruptAt, run_in

import hjvin.imitation.lit
from hjvin import evaluate, figures, tables, train
from hjvin.config import check_argv, hydra_quoted
from hjvin.imitation import fitting
from hjvin.imitation.lit import EpochSummary


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("clean") / "run"
    assert run_in(out, "trainer.max_epochs=1")["status"] == "ok"
    return out


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def failed_run(out: Path, capsys, code: int, *overrides: str) -> tuple[str, dict]:
    """Run the tiny training into ``out``: its exit status must be ``code``; its one line on
    stderr and its record."""
    with pytest.raises(SystemExit) as stopped:
        run_in(out, *overrides)
    assert stopped.value.code == code
    return one_line(capsys), json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("key,stage", [("optim.lr", "VIN"), ("stage2.lr", "HJ-VIN")])
def test_a_divergence_ends_in_one_line_naming_its_learning_rate(tmp_path, capsys, key, stage):
    err, record = failed_run(tmp_path / "run", capsys, 1, f"{key}=10", "trainer.max_epochs=2")
    assert err.startswith(f"error: {stage}: train loss") and f"lower {key} " in err
    assert record["status"] == "failed" and f"lower {key} " in record["error"]


def test_a_fraction_of_batches_that_is_none_names_its_key(tmp_path, capsys):
    err, record = failed_run(tmp_path / "run", capsys, 2, "trainer.limit_train_batches=0.001")
    assert err.startswith("error: trainer.limit_train_batches=0.001: ")
    assert record["status"] == "failed" and "trainer.limit_train_batches" in record["error"]


def refused_before_hydra(entry, argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as stopped:
        check_argv(argv, then=entry.before_hydra(argv))
    assert stopped.value.code == 2
    return one_line(capsys)


def test_a_run_folder_that_is_a_file_is_refused_in_one_line(trained, tmp_path, capsys):
    folder = tmp_path / "a_file"
    folder.write_text("not a folder")
    said = "cannot be written (a file, not a folder)"
    assert said in refused_before_hydra(train, [*TINY, f"hydra.run.dir={folder}"], capsys)
    assert said in refused_before_hydra(
        evaluate, [f"eval.run={trained}", f"hydra.run.dir={folder}"], capsys)
    with pytest.raises(SystemExit) as stopped:  # inside the job, where a sweep's job checks it
        run_in(folder)
    assert stopped.value.code == 2 and said in one_line(capsys)
    assert folder.read_text() == "not a folder"


def test_a_read_only_run_folder_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    def read_only(self):  # what a folder this user may not write gives (root may write any)
        raise PermissionError(errno.EACCES, "Permission denied", str(self.folder / ".lock.x"))

    monkeypatch.setattr("hjvin.core.lock.FolderLock._create", read_only)
    err = refused_before_hydra(train, [*TINY, f"hydra.run.dir={tmp_path / 'ro'}"], capsys)
    assert err == (f"error: hydra.run.dir='{tmp_path / 'ro'}': cannot be written "
                   "(Permission denied); use another folder")


def test_a_full_disk_leaves_a_failed_record_and_the_last_whole_checkpoint(tmp_path, monkeypatch,
                                                                          capsys):
    writes = []

    def fills_the_disk(path: Path, data) -> None:  # the second epoch's last.ckpt: half of it
        writes.append(path)
        if len([p for p in writes if ".last.ckpt." in p.name]) == 2:
            path.write_bytes(bytes(data)[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        path.write_bytes(data)

    monkeypatch.setattr(fitting, "write_bytes", fills_the_disk)
    out = tmp_path / "run"
    err, record = failed_run(out, capsys, 1, "trainer.max_epochs=2")
    assert "No space left on device" in err
    assert record["status"] == "failed" and "No space left on device" in record["error"]
    checkpoints = out / "vin" / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == ["best.ckpt", "last.ckpt"]  # no .tmp
    last = torch.load(checkpoints / "last.ckpt", map_location="cpu", weights_only=True)
    assert last["epoch"] == 0  # the first epoch's, whole: what a resume starts from
    monkeypatch.setattr(fitting, "write_bytes", lambda path, data: path.write_bytes(data))
    assert run_in(out, "trainer.max_epochs=2")["status"] == "ok"  # the disk freed: it resumes


@pytest.mark.parametrize("results", [[], None, {"vin": 1}, [1, "a", None]])
def test_figures_and_tables_read_a_record_whose_results_are_not_rows(trained, tmp_path, capsys,
                                                                     results):
    record = json.loads((trained / "metrics.json").read_text())
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metrics.json").write_text(json.dumps({**record, "results": results}))
    assert figures.run_problem(tmp_path / "r") == "not an ok run with planner results"
    assert figures.main([str(tmp_path), "--out", str(tmp_path / "figures")]) == 1  # none made
    assert tables.main([str(tmp_path), "--out", str(tmp_path / "tables")]) in (0, 1)
    assert "Traceback" not in capsys.readouterr().err


def test_tables_into_an_out_they_cannot_write_say_so_in_one_line(trained, tmp_path, monkeypatch,
                                                                 capsys):
    in_the_way = tmp_path / "file"
    in_the_way.write_text("")
    assert tables.main([str(trained), "--out", str(in_the_way)]) == 2
    err = one_line(capsys)
    assert err.startswith(f"error: {in_the_way}: cannot write the tables there (a file is in "
                          "the way")

    def read_only(path, text):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(tables, "write_text_atomic", read_only)
    assert tables.main([str(trained), "--out", str(tmp_path / "ro")]) == 2
    assert "cannot write the tables there (Permission denied: " in one_line(capsys)


def test_an_interpolation_that_does_not_resolve_is_named_in_one_line(capsys):
    with pytest.raises(SystemExit) as stopped:
        check_argv([*TINY, "name=${IFS}"])
    assert stopped.value.code == 2
    assert one_line(capsys).startswith("error: name=${IFS}: does not resolve (Interpolation key "
                                       "'IFS' not found)")


TRICKY = ["/tmp/a b/ü", "it's", "a\\b", "end\\", "q\\'x", "${IFS}", "x=y,z", "plain/run-1.2",
          "tab\there", "日本", "$HOME"]


@pytest.mark.parametrize("text", TRICKY)
def test_a_hydra_quoted_value_reads_back_as_itself(text):
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    value = OverridesParser.create().parse_overrides([f"k={hydra_quoted(text)}"])[0].value()
    assert OmegaConf.create({"k": value}).k == text  # as Hydra, then OmegaConf, read it


def test_the_resume_command_of_a_folder_with_spaces_quotes_and_accents_reads_back(tmp_path,
                                                                                   monkeypatch):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    monkeypatch.setattr(hjvin.imitation.lit, "EpochSummary", InterruptAt)
    monkeypatch.setattr(InterruptAt, "at", ("VIN", 1))
    out = tmp_path / "a b" / "ü 'x'"
    with pytest.raises(SystemExit):
        run_in(out, "trainer.max_epochs=1")
    record = json.loads((out / "metrics.json").read_text())
    assert record["status"] == "interrupted"
    words = shlex.split(record["resume"])  # as the shell reads it
    assert words[:3] == ["python", "-m", "hjvin.train"]
    parsed = OverridesParser.create().parse_overrides(words[3:])  # as Hydra reads it
    assert parsed[-1].key_or_group == "hydra.run.dir" and parsed[-1].value() == str(out)


def render(screen: str) -> list[str]:
    """The lines a terminal shows for ``screen``: a carriage return goes back to the line's
    start and what follows overwrites it (trailing blanks dropped)."""
    lines = []
    for line in screen.split("\n"):
        shown: list[str] = []
        for part in line.split("\r"):
            shown[: len(part)] = part
        lines.append("".join(shown).rstrip())
    return lines


def test_the_epoch_line_stands_on_its_own_line_beside_a_progress_bar(monkeypatch):
    from lightning.pytorch.callbacks import TQDMProgressBar
    from tqdm import tqdm

    terminal = io.StringIO()  # the bar and the log on one terminal
    monkeypatch.setattr(sys, "stderr", terminal)
    handler = logging.StreamHandler(terminal)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger = logging.getLogger("hjvin.imitation.lit")
    logger.addHandler(handler)
    level = logger.level
    logger.setLevel(logging.INFO)
    bar = tqdm(total=10, desc="Epoch 0", file=terminal, ascii=True, mininterval=0)
    try:
        bar.update(4)
        trainer = SimpleNamespace(callback_metrics={"train/loss": torch.tensor(0.5)},
                                  current_epoch=0, max_epochs=2,
                                  progress_bar_callback=TQDMProgressBar())
        summary = EpochSummary("VIN")
        summary.started = 0.0
        summary.on_train_epoch_end(trainer, None)
    finally:
        bar.close()
        logger.removeHandler(handler)
        logger.setLevel(level)
    shown = render(terminal.getvalue())
    epoch = [line for line in shown if "VIN epoch 1/2" in line]
    assert len(epoch) == 1 and re.fullmatch(r"VIN epoch 1/2: train/loss=0\.5000 \(\S+ s\)",
                                            epoch[0]), shown
    assert any(line.startswith("Epoch 0:") for line in shown)  # the bar, drawn again below it
