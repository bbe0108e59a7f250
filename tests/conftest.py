"""Shared test settings."""

import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread per test: the nets here are tiny, and on 2 shared cores a waiting thread
    can cost seconds."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _test_folders_importable() -> None:
    """The tests mirror the package (tests/planners/ for hjvin/planners/, ...), and some import
    a helper of another's (``from test_train import run_in``): every folder of tests/ is on the
    path, so such an import does not depend on which folder pytest collected first."""
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    for folder in sorted(p for p in here.iterdir() if p.is_dir() and any(p.glob("test_*.py"))):
        if str(folder) not in sys.path:
            sys.path.append(str(folder))


_test_folders_importable()
