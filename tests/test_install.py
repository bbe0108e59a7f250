"""hjvin installs as a package: the wheel carries the code and the Hydra config tree (as
hjvin/conf), its console scripts run from any folder, and pyproject's package list matches the
tree. The wheel is built without network (``--no-build-isolation``, the venv's setuptools)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_list_is_the_tree():
    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    code = {str(p.parent.relative_to(ROOT)).replace(os.sep, ".")
            for p in (ROOT / "hjvin").rglob("__init__.py")}
    conf = {"hjvin.conf"} | {f"hjvin.conf.{d.name}" for d in (ROOT / "conf").iterdir() if d.is_dir()}
    assert sorted(listed) == sorted(code | conf | {"hjvin.weights"})


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel, built from this checkout and installed (without its dependencies, which this
    Python has) into a folder of its own."""
    where = tmp_path_factory.mktemp("wheel")
    source = where / "source"  # a copy: the build writes nothing into the checkout
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "outputs", "build", "*.egg-info", "__pycache__", ".*_cache", ".gpu"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                    "-w", str(where / "dist"), str(source)], check=True, capture_output=True)
    wheel = next((where / "dist").glob("hjvin-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                    str(where / "site"), str(wheel)], check=True, capture_output=True)
    return where


def test_the_wheel_carries_the_code_the_configs_and_the_scripts(installed):
    wheel = zipfile.ZipFile(next((installed / "dist").glob("hjvin-*.whl")))
    names = set(wheel.namelist())
    code = {str(p.relative_to(ROOT)) for p in (ROOT / "hjvin").rglob("*.py")}
    configs = {"hjvin/" + str(p.relative_to(ROOT)) for p in (ROOT / "conf").rglob("*.yaml")}
    shipped = {str(p.relative_to(ROOT)) for p in (ROOT / "hjvin" / "weights").rglob("*")
               if p.is_file()}
    assert code <= names and configs <= names and shipped <= names and shipped
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    assert "License-Expression: MIT" in wheel.read(meta).decode()
    scripts = wheel.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    for name in ("hjvin-train", "hjvin-evaluate", "hjvin-data", "hjvin-tables", "hjvin-figures",
                 "hjvin-plan", "hjvin-pretrained"):
        assert f"{name} = " in scripts


def in_installed(installed: Path, *words: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(installed / "site"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([*words], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_installed_package_finds_its_configs_from_any_folder(installed, tmp_path):
    done = in_installed(installed, sys.executable, "-c",
                        "import hjvin, hjvin.config as c; print(hjvin.__file__); print(c.CONF)",
                        cwd=tmp_path)
    package, conf = done.stdout.split()
    assert Path(package).is_relative_to(installed / "site")  # not this checkout
    assert Path(conf) == installed / "site" / "hjvin" / "conf"
    done = in_installed(installed, str(installed / "site" / "bin" / "hjvin-train"), "--cfg", "job",
                        "+experiment=smoke", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "grid_size: 8" in done.stdout
    done = in_installed(installed, str(installed / "site" / "bin" / "hjvin-train"),
                        "+experiment=nosuch", cwd=tmp_path)
    assert done.returncode == 2 and "no such experiment" in done.stderr


@pytest.mark.slow
def test_the_installed_scripts_train_evaluate_and_tabulate(installed, tmp_path):
    bin_ = installed / "site" / "bin"
    done = in_installed(installed, str(bin_ / "hjvin-train"), "+experiment=smoke",
                        "trainer.max_epochs=1", f"hydra.run.dir={tmp_path}/run", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    done = in_installed(installed, str(bin_ / "hjvin-evaluate"), f"eval.run={tmp_path}/run",
                        cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    done = in_installed(installed, str(bin_ / "hjvin-tables"), str(tmp_path / "run"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
