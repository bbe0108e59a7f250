"""Files on disk: new files follow the umask, and a cache folder or export path that cannot be
written is one line naming its key (exit 2), found before any split is generated."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from hjvin.config import one_line_errors
from hjvin.core.atomic import write_text_atomic
from hjvin.core.errors import ConfigError
from hjvin.data import cache
from hjvin.data.splits import SPLITS, DataParams
from hjvin.data.vin_format import export_vin
from hjvin.draw import run

ROOT = Path(__file__).resolve().parents[2]
TINY = DataParams(grid_size=8, n_train=4, n_val=2, n_test=2, n_detour=2, paths_per_domain=2,
                  max_obstacles=6, detour_min_extra_steps=2)
CLI_TINY = ["data.grid_size=8", "data.n_train=4", "data.n_val=2", "data.n_test=2",
            "data.n_detour=2", "data.paths_per_domain=2", "data.max_obstacles=6",
            "data.detour.min_extra_steps=2"]


def run_data(tmp_path, *overrides):
    return subprocess.run(
        [sys.executable, "-m", "hjvin.draw", *CLI_TINY, f"hydra.run.dir={tmp_path / 'run'}",
         *overrides],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def never(*args, **kwargs):
    raise AssertionError("a split was generated")


@pytest.fixture
def umask():
    """Set a umask for the test; the old one comes back afterwards."""
    old = os.umask(0o022)
    yield os.umask
    os.umask(old)


@pytest.fixture
def read_only(monkeypatch):
    """Make a folder read-only for os.access. Root ignores permission bits, so a chmod cannot
    show the check to these tests when they run as root."""
    denied: list[Path] = []
    real = os.access

    def access(path, how, **kwargs):
        if how & os.W_OK and any(Path(path) == d for d in denied):
            return False
        return real(path, how, **kwargs)

    monkeypatch.setattr(os, "access", access)
    return denied.append


# ---------------------------------------------------------------- modes


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600)],
                         ids=["022", "027", "077"])
def test_new_files_follow_the_umask(tmp_path, umask, mask, want):
    umask(mask)
    write_text_atomic(tmp_path / "r.json", "{}")
    data = cache.load_splits(TINY, ("train", "test"), tmp_path / "data")
    export_vin(tmp_path / "x.npz", data["train"], data["test"])
    cached = list((tmp_path / "data").glob("*.npz"))
    assert len(cached) == 3  # train, val, test
    for path in [tmp_path / "r.json", tmp_path / "x.npz", *cached]:
        assert mode(path) == want, (path.name, oct(mode(path)))
    assert os.umask(mask) == mask  # reading the umask did not change it


# ---------------------------------------------------------------- one-line errors


def test_data_dir_that_is_a_file(tmp_path):
    (tmp_path / "data").write_text("not a folder")
    out = run_data(tmp_path, f"data.dir={tmp_path / 'data'}")
    assert out.returncode == 2, out.stderr
    line = one_line(out.stderr)
    assert line.startswith("error: data.dir=") and str(tmp_path / "data") in line
    assert (tmp_path / "data").read_text() == "not a folder"


def test_export_path_that_is_a_directory_fails_before_any_split(tmp_path):
    (tmp_path / "x.npz").mkdir()
    out = run_data(tmp_path, f"data.dir={tmp_path / 'data'}", f"export.path={tmp_path / 'x.npz'}")
    assert out.returncode == 2, out.stderr
    line = one_line(out.stderr)
    assert line.startswith("error: export.path=") and str(tmp_path / "x.npz") in line
    assert not (tmp_path / "data").exists()  # nothing was generated


def test_export_path_under_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    out = run_data(tmp_path, f"data.dir={tmp_path / 'data'}", f"export.path={tmp_path / 'f/x.npz'}")
    assert out.returncode == 2, out.stderr
    assert one_line(out.stderr).startswith("error: export.path=")


def test_read_only_data_dir_fails_before_generating(tmp_path, read_only, monkeypatch, capsys):
    from hydra import compose, initialize_config_dir

    (tmp_path / "data").mkdir()
    read_only(tmp_path / "data")
    monkeypatch.setattr(cache, "generate_split", never)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*CLI_TINY, f"data.dir={tmp_path / 'data'}"])
    with pytest.raises(SystemExit) as exit_:
        one_line_errors(run)(cfg)  # what main() does, without Hydra's own setup
    assert exit_.value.code == 2
    assert one_line(capsys.readouterr().err).startswith("error: data.dir=")


def test_ctrl_c_while_making_data_is_one_line_and_leaves_no_file(tmp_path, monkeypatch, capsys):
    from hydra import compose, initialize_config_dir

    def pressed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cache, "generate_split", pressed)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*CLI_TINY, f"data.dir={tmp_path / 'data'}"])
    with pytest.raises(SystemExit) as exit_:
        one_line_errors(run)(cfg)
    assert exit_.value.code == 130
    assert one_line(capsys.readouterr().err).startswith("interrupted (SIGINT)")
    assert not [p for p in (tmp_path / "data").rglob("*") if p.is_file()]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_read_only_data_dir_by_chmod(tmp_path):
    (tmp_path / "data").mkdir(mode=0o500)
    try:
        out = run_data(tmp_path, f"data.dir={tmp_path / 'data'}")
    finally:
        (tmp_path / "data").chmod(0o700)
    assert out.returncode == 2, out.stderr
    assert one_line(out.stderr).startswith("error: data.dir=")


def test_intact_cache_is_read_from_a_read_only_folder(tmp_path, read_only, monkeypatch):
    first = cache.load_splits(TINY, SPLITS, tmp_path / "data")
    read_only(tmp_path / "data")
    monkeypatch.setattr(cache, "generate_split", never)
    again = cache.load_splits(TINY, SPLITS, tmp_path / "data")
    for split in SPLITS:
        assert again[split].arrays()["obstacles"].tobytes() == \
            first[split].arrays()["obstacles"].tobytes()
    # one damaged file must be regenerated, so then the read-only folder is an error
    next((tmp_path / "data").glob("test-*.npz")).write_bytes(b"damaged")
    with pytest.raises(ConfigError, match=r"^data\.dir="):
        cache.load_splits(TINY, SPLITS, tmp_path / "data")


def test_folder_in_the_way_of_a_cache_file(tmp_path):
    cache.cache_path(tmp_path / "data", TINY, "train").mkdir(parents=True)
    with pytest.raises(ConfigError, match=r"^data\.dir="):
        cache.load_splits(TINY, ("train",), tmp_path / "data")
