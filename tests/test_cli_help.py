"""Every argparse entry point answers --help (a '%' in a docstring once broke the bench's).

Each module runs as ``python -m`` runs it (``runpy`` with ``__name__ == "__main__"``), in this
process: the interpreter and torch are already loaded, so a module costs milliseconds, not the
few seconds of a fresh interpreter."""

import runpy
import sys

import pytest


@pytest.mark.parametrize("module", ["hjvin.bench", "hjvin.tables", "hjvin.figures",
                                    "hjvin.stage2_probe", "hjvin.bench.step_vi",
                                    "hjvin.bench.step_gppn", "hjvin.bench.epoch",
                                    "hjvin.bench.gpu"])
def test_help_prints_usage(module, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [module, "--help"])
    monkeypatch.delitem(sys.modules, module, raising=False)  # as in a fresh interpreter
    with pytest.raises(SystemExit) as stopped:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    out, err = capsys.readouterr()
    assert stopped.value.code in (0, None), err[-500:]
    assert "usage:" in out


@pytest.mark.parametrize("module, says", [("hjvin.train", "Train the run's planners"),
                                          ("hjvin.evaluate", "Evaluate a training run's"),
                                          ("hjvin.draw", "Draw the splits")])
def test_the_hydra_entry_points_say_what_they_do(module, says, monkeypatch, capsys):
    """--help: what the command does, two examples, where the keys are; not Hydra's template."""
    monkeypatch.setattr(sys, "argv", [module, "--help"])
    monkeypatch.delitem(sys.modules, module, raising=False)
    monkeypatch.delitem(sys.modules, "hjvin.data.__main__", raising=False)
    with pytest.raises(SystemExit) as stopped:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    out = capsys.readouterr().out
    assert stopped.value.code == 0
    assert says in out and out.count("python -m " + module) >= 2 and "docs/configuration.md" in out
    assert "powered by Hydra" not in out and len(out.splitlines()) < 25


def test_the_results_table_goes_to_the_log_file_and_not_twice_to_the_console(tmp_path, capsys):
    import logging

    from hjvin.core.logfile import to_log_file

    root = logging.getLogger()
    file = logging.FileHandler(tmp_path / "train.log")
    console = logging.StreamHandler(sys.stdout)
    root.addHandler(file)
    root.addHandler(console)
    try:
        to_log_file("results:\nVIN | 99.00")
    finally:
        root.removeHandler(file)
        root.removeHandler(console)
        file.close()
    assert (tmp_path / "train.log").read_text() == "results:\nVIN | 99.00\n"
    assert capsys.readouterr().out == ""


def test_the_stage2_line_is_readable():
    from hjvin.imitation.transfer import transfer_line

    line = transfer_line({"loaded": ["h.weight", "r.weight"], "frozen": ["h", "r"],
                          "calibration": {"source": "reward", "theta": 7.353656841234408}})
    assert line == "loaded=h.weight,r.weight frozen=h,r source=reward theta=7.354"
