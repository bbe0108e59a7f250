"""No code from data files, no shell from names, no folder outside outputs/: a pickle placed
where a checkpoint is read never runs, a recorded resume command quotes every word, and a run
name with a path in it is refused before any folder is made."""

from __future__ import annotations

import pickle
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from hjvin import config as C
from hjvin.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


class Planted:
    """A pickle that, when loaded, creates the file ``marker`` (harmless, and visible)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def plant(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps({"state_dict": Planted(marker)}))
    return path


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_a_planted_pickle_never_runs_where_checkpoints_are_read(tmp_path):
    from hjvin.lit import load_module
    from hjvin.train import readable_checkpoint
    from hjvin.transfer import load_source

    marker = tmp_path / "ran"
    last = plant(tmp_path / "run" / "vin" / "checkpoints" / "last.ckpt", marker)
    best = plant(tmp_path / "run" / "vin" / "checkpoints" / "best.ckpt", marker)
    with pytest.raises(ConfigError, match="cannot resume"):
        readable_checkpoint(last, "vin")  # the resume check
    with pytest.raises(ConfigError, match="not a hjvin checkpoint"):
        load_module(best)  # evaluate, eval.run, the figures
    with pytest.raises(ConfigError, match="not a hjvin checkpoint"):
        load_source(best)  # stage2.vin_checkpoint, stage2_probe
    assert not marker.exists()
    pickle.loads(best.read_bytes())  # the trap is live: a plain unpickler runs it
    assert marker.exists()


def test_the_resume_command_quotes_shell_metacharacters(tmp_path, monkeypatch):
    import hjvin.train as train

    marker = tmp_path / "X"
    monkeypatch.setattr(train, "overrides",
                        lambda: ["+experiment=smoke", f"name=a;touch {marker};b", "seed=1"])
    out = tmp_path / "odd folder" / "é;$(touch Y)"
    command = train.resume_command(out)
    assert shlex.split(command)[3:] == ["+experiment=smoke", f"name=a;touch {marker};b",
                                        "seed=1", f"hydra.run.dir={out}"]
    # run it through a shell, with `python` standing for a program that only prints its words
    done = subprocess.run(["bash", "-c", "python() { printf '%s\\n' \"$@\"; }; " + command],
                          capture_output=True, text=True, cwd=tmp_path, check=True)
    assert f"name=a;touch {marker};b" in done.stdout.splitlines()
    assert not marker.exists() and not (tmp_path / "Y").exists()


@pytest.mark.parametrize("name", ["../../../tmp/x", "a/b", "..", ".", "a\\b", "", "a\nb"])
def test_a_run_name_with_a_path_is_refused(name):
    with pytest.raises(ConfigError, match="name="):
        C.run_name(name)


@pytest.mark.parametrize("name", ["quickstart", "maze28_gppn", "a b", "été"])
def test_ordinary_names_pass(name):
    assert C.run_name(name) == name


def test_a_bad_name_on_the_command_line_is_one_line_and_no_folder(tmp_path):
    done = subprocess.run([sys.executable, "-m", "hjvin.train", "+experiment=smoke",
                           f"paths.output_dir={tmp_path / 'out'}", "name=../escaped"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "name='../escaped'" in done.stderr
    assert not (tmp_path / "escaped").exists() and not (tmp_path / "out").exists()
