"""Strict keys: an override of a key the config lacks, a ``+key`` no config file holds, or a
config group option that does not exist is refused in one line, exit 2, with "did you mean",
before Hydra makes a run folder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hjvin.config import ConfigError, check_overrides

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("argv, said", [
    (["model.kk=3"], "model.kk=3: the config has no key model.kk (did you mean model.k?)"),
    (["+model.kk=3"], "+model.kk=3: no config file has model.kk, so the run would ignore it "
                      "(did you mean model.k?)"),
    (["+experiment=papr"], "did you mean paper?"),
    (["+experiment=paper", "trainer.max_epochz=3"], "(did you mean trainer.max_epochs?)"),
    (["-m", "+experiment=paper", "seed=0,1", "model.lamm=0.5,0.9"], "model.lamm=0.5"),
    (["variant=reach_avoid"], "add it with +variant=reach_avoid"),
    (["name=a;b"], "not an override Hydra can read"),
    (["+experiment=maze", "+planner.gppn.optim.lrr=0.001"], "no config file has "
                                                            "planner.gppn.optim.lrr"),
    (["+planner.gppn.optim.lr=0.001"], "no config file has planner.gppn.optim.lr"),  # no GPPN
    (["++model.kk=3"], "++model.kk=3: no config file has model.kk"),  # ++ adds where none is
    (["+experiment=smoke", "+experiment=nosuch"], "+experiment=nosuch: no such experiment"),
    (["+experiment=smoke", "hydra.nosuch=1"], "hydra.nosuch=1: Hydra's config has no key "
                                               "hydra.nosuch"),
    (["hydra.job.chdir=maybe"], "hydra.job.chdir=maybe: Hydra cannot take this value "
                                "(Value 'maybe' is not a valid bool"),
    (["hydra/launcher=joblb"], "hydra/launcher=joblb: Hydra has no such launcher (one of basic, "
                               "joblib, submitit_local, submitit_slurm) (did you mean joblib?)"),
])
def test_unknown_keys_are_refused_with_a_hint(argv, said):
    with pytest.raises(ConfigError) as err:
        check_overrides(argv)
    assert said in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("argv", [
    ["+experiment=paper", "model.k=30", "seed=3"],
    ["-m", "+experiment=paper", "seed=0,1,2", "data.grid_size=8,16"],
    ["+data.splits=[test]", "export.path=x.npz"],  # read by the code, set by no file
    ["+variant=reach_avoid", "~export.split"],
    ["--help"],  # Hydra's own flags are Hydra's
    ["hydra.run.dir=/tmp/x", "hydra.job.chdir=false"],
    ["+experiment=smoke", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
    ["+experiment=maze", "+planner.gppn.optim.lr=0.001"],  # GPPN's own lr, over optim.lr
    ["++model.k=30", "++optim.lr=0.01"],  # ++ on a key the config has: an override
])
def test_known_keys_pass(argv):
    check_overrides(argv)


def test_the_entry_point_says_one_line_exits_2_and_makes_no_folder(tmp_path):
    out = subprocess.run([sys.executable, "-m", "hjvin.train", "+experiment=smoke", "+model.kk=3",
                          f"hydra.run.dir={tmp_path / 'run'}", f"paths.output_dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "did you mean model.k?" in lines[0], out.stderr
    assert not (tmp_path / "run").exists()


def test_a_bad_value_is_refused_before_hydra_makes_a_folder(tmp_path):
    """train.validate runs before Hydra: model.k=0 is one line, exit 2, and no run folder."""
    out = subprocess.run([sys.executable, "-m", "hjvin.train", "+experiment=smoke", "model.k=0",
                          f"paths.output_dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: model.k=0"), out.stderr
    assert not any(tmp_path.iterdir())
