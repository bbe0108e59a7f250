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
