"""Every argparse entry point answers --help (a '%' in a docstring once broke the bench's)."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize("module", ["hjvin.bench", "hjvin.tables", "hjvin.figures",
                                    "hjvin.stage2_probe", "hjvin.bench.step_vi",
                                    "hjvin.bench.epoch"])
def test_help_prints_usage(module):
    out = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert "usage:" in out.stdout and "Traceback" not in out.stderr
