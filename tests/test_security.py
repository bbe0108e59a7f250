"""No code from data files, no shell from names, no folder outside outputs/: a pickle placed
where a checkpoint is read never runs, a recorded resume command quotes every word, and a run
name with a path in it is refused before any folder is made."""

from __future__ import annotations

import json
import pickle
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from hjvin import config as C
from hjvin.core.errors import ConfigError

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
    from hjvin.imitation.lit import load_module
    from hjvin.imitation.stages import readable_checkpoint
    from hjvin.imitation.transfer import load_source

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


def test_a_refused_pickle_is_said_without_torchs_advice_to_load_it_unsafely(tmp_path, recwarn):
    from hjvin.imitation.loader import read_checkpoint

    best = plant(tmp_path / "best.ckpt", tmp_path / "ran")
    with pytest.raises(ConfigError) as refused:
        read_checkpoint(best)
    said = str(refused.value)
    assert said.startswith(f"eval.checkpoint={str(best)!r}: not a hjvin checkpoint (it holds "
                           "pickled Python objects, which hjvin never loads")
    assert "weights_only" not in said and "\n" not in said  # torch's "set it to False" advice
    assert not [w for w in recwarn if "pickle protocol" in str(w.message)]  # nor its warning


def test_the_resume_command_quotes_shell_metacharacters(tmp_path, monkeypatch):
    import hjvin.train as train

    marker = tmp_path / "X"
    monkeypatch.setattr(train, "overrides",
                        lambda: ["+experiment=smoke", f"name=a;touch {marker};b", "seed=1"])
    out = tmp_path / "odd folder" / "é;$(touch Y)"
    command = train.resume_command(out)
    assert shlex.split(command)[3:] == ["+experiment=smoke", f"name=a;touch {marker};b",
                                        "seed=1", f"hydra.run.dir='{out}'"]  # quoted for Hydra too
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


def test_a_name_that_resolves_to_a_path_is_one_line(capsys):
    with pytest.raises(SystemExit) as stopped:
        C.check_argv(["+experiment=smoke", "name=${oc.env:HOME}"])
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: name=") and "one folder name" in err


def test_a_bad_name_on_the_command_line_is_one_line_and_no_folder(tmp_path):
    done = subprocess.run([sys.executable, "-m", "hjvin.train", "+experiment=smoke",
                           f"paths.output_dir={tmp_path / 'out'}", "name=../escaped"],
                          capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "name='../escaped'" in done.stderr
    assert not (tmp_path / "escaped").exists() and not (tmp_path / "out").exists()


# ---------------------------------------------------------------- a run names its files relatively


def fake_run(root: Path, best: str | None, files=("best.ckpt",)) -> Path:
    run = root / "run"
    (run / "vin" / "checkpoints").mkdir(parents=True)
    for name in files:
        (run / "vin" / "checkpoints" / name).write_bytes(b"x")
    if best is not None:
        (run / "vin" / "done.json").write_text(json.dumps({"best": best, "best_val_acc": 0.9}))
    return run


def test_done_json_names_the_best_checkpoint_relative_to_the_run(tmp_path):
    from hjvin.reporting.run_record import best_checkpoint, done_record

    run = fake_run(tmp_path, None, files=("best.ckpt", "best-v1.ckpt"))
    record = done_record(run, run / "vin" / "checkpoints" / "best-v1.ckpt", 0.5)
    assert record == {"best": "vin/checkpoints/best-v1.ckpt", "best_val_acc": 0.5}
    (run / "vin" / "done.json").write_text(json.dumps(record))
    # Lightning wrote best-v1.ckpt after a resume: readers follow done.json, not best.ckpt
    assert best_checkpoint(run, "vin") == run / "vin" / "checkpoints" / "best-v1.ckpt"
    moved = tmp_path / "moved"
    run.rename(moved)  # a moved folder reads its own files
    assert best_checkpoint(moved, "vin") == moved / "vin" / "checkpoints" / "best-v1.ckpt"


def test_a_copied_old_run_reads_its_own_checkpoint_not_the_original(tmp_path):
    import shutil

    from hjvin.reporting.run_record import best_checkpoint

    original = fake_run(tmp_path / "a", None)
    absolute = str(original / "vin" / "checkpoints" / "best.ckpt")  # as records before named it
    (original / "vin" / "done.json").write_text(json.dumps({"best": absolute}))
    copy = tmp_path / "copy"
    shutil.copytree(original, copy)
    assert best_checkpoint(copy, "vin") == copy / "vin" / "checkpoints" / "best.ckpt"
    assert best_checkpoint(fake_run(tmp_path / "b", None), "vin").name == "best.ckpt"  # no done
    assert best_checkpoint(tmp_path / "nowhere", "vin") is None


def test_eval_run_takes_the_checkpoints_done_json_names(tmp_path):
    from hjvin.reporting.run_folder import run_checkpoints

    run = fake_run(tmp_path, "vin/checkpoints/best-v1.ckpt", files=("best.ckpt", "best-v1.ckpt"))
    paths = run_checkpoints(str(run))
    assert paths == [str(run / "vin" / "checkpoints" / "best-v1.ckpt")]
    with pytest.raises(ConfigError, match="no such run folder"):
        run_checkpoints(str(tmp_path / "gone"))


# ------------------------------------------------- no file names code (S1-S4 of the fault probe)


def payloads(marker: Path) -> list[dict]:
    """Net nodes that run code if anything instantiates them: each makes the folder ``marker``
    (``os.makedirs`` as the call, at the top and nested in an argument)."""
    call = {"_target_": "os.makedirs", "name": str(marker), "exist_ok": True}
    return [call, {"_target_": "hjvin.planners.networks.VIN", "k": call},
            {"_target_": "torch.load", "f": str(marker)}]


def small_vin_checkpoint(path: Path, net: dict | None = None) -> Path:
    """A checkpoint as training writes it (hyper_parameters, state_dict), of a tiny VIN, with
    its net node optionally replaced."""
    import torch

    from hjvin.imitation.lit import PlannerModule

    node = {"_target_": "hjvin.planners.networks.VIN", "k": 3, "l_h": 4, "l_q": 8}
    module = PlannerModule("vin", node, {"lr": 0.01}, {})
    hp = dict(module.hparams)
    if net is not None:
        hp["net"] = net
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"hyper_parameters": hp, "state_dict": module.state_dict()}, path)
    return path


def test_a_checkpoint_whose_net_names_code_is_refused_and_runs_nothing(tmp_path):
    from hjvin.imitation.lit import load_module
    from hjvin.imitation.transfer import load_source

    good = small_vin_checkpoint(tmp_path / "good.ckpt")
    assert type(load_module(good).net).__name__ == "VIN"  # the real thing still loads
    marker = tmp_path / "ran"
    for i, node in enumerate(payloads(marker)):
        bad = small_vin_checkpoint(tmp_path / f"bad{i}.ckpt", node)
        for load in (load_module, load_source):  # evaluate, figures, eval.run; stage 2's source
            with pytest.raises(ConfigError) as err:
                load(bad)
            assert "\n" not in str(err.value)
    assert not marker.exists()


def test_a_stage1_cache_entry_naming_a_crafted_checkpoint_runs_nothing(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from hjvin.core.digest import file_sha256
    from hjvin.imitation import reuse
    from hjvin.imitation.transfer import load_source
    from hjvin.planners.registry import PlannerSpec

    marker = tmp_path / "ran"
    bad = small_vin_checkpoint(tmp_path / "crafted.ckpt", payloads(marker)[1])
    spec = PlannerSpec("vin", "VIN", "scratch", {"_target_": "hjvin.planners.networks.VIN"})
    cfg = OmegaConf.create({"stage2": {"vin_cache": str(tmp_path / "cache")}})
    key = "0123456789abcdef"
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / f"{key}.json").write_text(json.dumps(
        {"run": str(tmp_path), "checkpoint": str(bad), "sha256": file_sha256(bad)}))
    monkeypatch.setattr(reuse, "stage1_key", lambda cfg, spec: key)
    assert reuse.cached_stage1(cfg, spec) is None  # not a checkpoint of ours: trained afresh
    with pytest.raises(ConfigError, match="planner.vin.net.k: must be a plain value"):
        load_source(str(bad))  # what it names is read as data, wherever it is read
    assert not marker.exists()


def test_a_rerun_of_a_tampered_folder_does_not_enter_its_checkpoint_in_the_cache(tmp_path, caplog):
    """A rerun of a finished folder whose best checkpoint was replaced by a crafted one: the
    checkpoint is not entered into the shared stage-1 cache (the probe found every later run of
    that config refused through it)."""
    from omegaconf import OmegaConf

    from hjvin.imitation import reuse
    from hjvin.planners.registry import PlannerSpec

    marker = tmp_path / "ran"
    bad = small_vin_checkpoint(tmp_path / "best.ckpt", payloads(marker)[1])
    spec = PlannerSpec("vin", "VIN", "scratch", {"_target_": "hjvin.planners.networks.VIN"})
    cfg = OmegaConf.create({"stage2": {"vin_cache": str(tmp_path / "cache"), "reuse_vin": True}})
    reuse.remember_stage1(cfg, spec, tmp_path, bad)
    assert not (tmp_path / "cache").exists() and not marker.exists()
    assert "not entered" in caplog.text


def test_torch_force_no_weights_only_load_does_not_turn_pickle_back_on(tmp_path, monkeypatch):
    from hjvin.imitation.lit import load_module

    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    marker = tmp_path / "ran"
    with pytest.raises(ConfigError, match="not a hjvin checkpoint") as refused:
        load_module(plant(tmp_path / "best.ckpt", marker))
    assert not marker.exists()
    assert "\x1b" not in str(refused.value)  # torch's terminal codes left out of the one line


def test_a_run_folder_config_whose_net_names_code_is_refused(tmp_path):
    from omegaconf import OmegaConf

    from hjvin.planners.registry import build_net, build_transfer

    marker = tmp_path / "ran"
    for node in payloads(marker):  # stage2_probe RUN builds planner.hjvin.net from the folder
        with pytest.raises(ConfigError, match="planner.hjvin.net"):
            build_net(OmegaConf.create(node), "planner.hjvin.net")
        with pytest.raises(ConfigError, match="planner.hjvin.transfer"):
            build_transfer(node, "planner.hjvin.transfer", source_checkpoint="x")
    assert not marker.exists()


def test_stage2_probe_refuses_a_run_folder_whose_net_names_code(tmp_path):
    import yaml

    from hjvin import stage2_probe

    marker = tmp_path / "ran"
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    small_vin_checkpoint(run / "vin" / "checkpoints" / "best.ckpt")
    cfg = {"seed": 0, "planner": {"hjvin": {"net": payloads(marker)[0], "transfer": {}}},
           "model": {}, "data": {}}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    cfg = stage2_probe.run_config(run, [])
    with pytest.raises(ConfigError, match="not a registered planner net"):
        stage2_probe.build_net(cfg.planner.hjvin.net, "planner.hjvin.net")  # as main() builds it
    assert not marker.exists()


@pytest.mark.parametrize("node", ["trainer", "logger", "callbacks.epoch_summary"])
def test_stage2_probe_imports_no_class_a_run_folder_names(tmp_path, monkeypatch, node):
    """N6 of the second probe round: a run folder's trainer, logger or callback ``_target_`` was
    imported by the probe's checks (a module in the working folder ran at import)."""
    import yaml
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from hjvin import stage2_probe
    from hjvin.imitation.checks import validate

    marker = tmp_path / "ran"
    (tmp_path / "planted.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).touch()\nclass Thing:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))  # as `python -m` puts the working folder first
    monkeypatch.delitem(sys.modules, "planted", raising=False)  # an earlier case's import
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = OmegaConf.to_container(compose("config", overrides=["+experiment=smoke"]))
    where = cfg
    *parents, leaf = node.split(".")
    for part in parents:
        where = where.setdefault(part, {})
    where[leaf] = {"_target_": "planted.Thing"}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    validate(stage2_probe.run_config(run, []))  # what main() checks before it probes
    assert not marker.exists()


def test_stage2_probe_reads_a_transfer_node_as_plain_registered_arguments(tmp_path):
    """A run folder's planner.hjvin.transfer edited to name code or odd arguments: refused in one
    line (the probe's N2 was a TypeError traceback from deep inside the calibration)."""
    from omegaconf import OmegaConf

    from hjvin import stage2_probe

    marker = tmp_path / "ran"
    good = {"_target_": "hjvin.imitation.transfer.RewardTransfer", "calibration_maps": 8}
    assert stage2_probe.transfer_arguments(OmegaConf.create({"planner": {"hjvin": {
        "transfer": good}}})) == {"calibration_maps": 8}
    for node, said in ((payloads(marker)[0], "not a registered transfer"),
                       ({**good, "command": {"_target_": "os.system", "command": f"touch {marker}"}},
                        "must be a plain value")):
        cfg = OmegaConf.create({"planner": {"hjvin": {"transfer": node}}})
        with pytest.raises(ConfigError, match=said):
            stage2_probe.transfer_arguments(cfg)
    assert not marker.exists()


# ------------------------------------------------ no shell from a name (S5-S7 of the fault probe)

ODD = "a b;touch MARK;$(touch MARK2)`touch MARK3`$HOME'\""


def echo_program(folder: Path, name: str) -> None:
    """``folder/name``: a program that prints its words, one a line (stands for tensorboard)."""
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("#!/bin/sh\nfor w in \"$@\"; do printf '%s\\n' \"$w\"; done\n")
    path.chmod(0o755)


def no_marks(folder: Path) -> bool:
    return not any(folder.glob("MARK*")) and not any(Path.cwd().glob("MARK*"))


def test_the_printed_tensorboard_command_runs_no_shell_from_a_name(tmp_path, monkeypatch):
    from hjvin.imitation.hparams import tensorboard_command

    logs = tmp_path / ODD / "tb"
    echo_program(tmp_path, "env/bin/tensorboard")  # the one beside this Python
    monkeypatch.setattr(sys, "executable", str(tmp_path / "env" / "bin" / "python"))
    assert tensorboard_command(logs).startswith(f"{tmp_path}/env/bin/tensorboard ")
    done = subprocess.run(["bash", "-c", tensorboard_command(logs)], cwd=tmp_path,
                          capture_output=True, text=True, check=True)
    assert done.stdout.splitlines() == ["--logdir", str(logs)]
    assert no_marks(tmp_path)
    monkeypatch.setattr(sys, "executable", str(tmp_path / "none" / "python"))
    assert tensorboard_command(logs).startswith("tensorboard ")  # else the one on the PATH


def test_the_sweep_summarys_make_command_passes_the_folder_as_one_word(tmp_path):
    from hjvin.reporting.sweep_summary import SweepJob, summary

    sweep = tmp_path / ODD
    job = SweepJob("0", sweep / "0", ["seed=0"], "ok", {})
    command = summary(sweep, [job]).splitlines()[-1].removeprefix("next: ")
    assert command.startswith("make tables ")
    # the real Makefile, with its python standing for a program that prints its words
    echo_program(tmp_path, "bin/python")
    words = shlex.split(command)
    done = subprocess.run(["make", "-s", "-C", str(ROOT), *words[1:], f"PY={tmp_path}/bin/python",
                           f"STAMP={ROOT / 'Makefile'}"],
                          cwd=tmp_path, capture_output=True, text=True, check=True)
    assert done.stdout.splitlines() == ["-m", "hjvin.tables", str(sweep)]
    assert no_marks(tmp_path) and no_marks(ROOT)


def test_make_tensorboard_binds_to_localhost_by_default():
    target = (ROOT / "Makefile").read_text().split("\ntensorboard:", 1)[1].split("\n\n")[0]
    recipe = target.split("\n", 1)[1]  # below the help line, which names the opt-in
    assert "--bind_all" not in recipe and '--logdir "$$OUT"' in recipe


@pytest.mark.parametrize("where", [".", "hjvin", "hjvin/planners", "conf", "tests", "tests/data", "docs"])
def test_a_run_is_not_written_into_the_source(where):
    from hjvin.core.errors import FolderRefused
    from hjvin.reporting.run_folder import TRAINING, check_kind

    with pytest.raises(FolderRefused, match="source folder"):
        check_kind(ROOT / where, TRAINING)
    check_kind(ROOT / "outputs" / "somewhere", TRAINING)  # a results folder is fine
    check_kind(ROOT / "runs" / "mine", TRAINING)  # ... and any other folder of one's own


def test_stage2_probe_checks_its_overrides_as_training_does(tmp_path, capsys):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from hjvin import stage2_probe

    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        OmegaConf.save(compose("config", overrides=["+experiment=smoke"]),
                       run / ".hydra" / "config.yaml")
    with pytest.raises(SystemExit) as stopped:
        stage2_probe.main([str(run), "model.lam=1.5"])
    assert stopped.value.code == 2
    assert "model.lam=1.5" in capsys.readouterr().err
