"""The Trainer, its logger and its callbacks come from conf/ (trainer/, logger/, callbacks/):
the same Trainer the code used to build by hand, the same folders, CSV as an option, and a bad
node (or a GPU the machine lacks) refused in one line before any work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from lightning.pytorch.accelerators import CUDAAccelerator, MPSAccelerator
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from test_train import TINY, run_in

import hjvin.config  # noqa: F401  (resolvers)
from hjvin.core.errors import ConfigError
from hjvin.imitation.fitting import BEST, logger_folder, stage_trainer, writes_tensorboard
from hjvin.imitation.lit import EpochSummary
from hjvin.train import validate

CONF = Path(__file__).resolve().parents[2] / "conf"


def composed(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=[*TINY, *overrides])


def test_the_trainer_from_config_is_the_one_built_by_hand(tmp_path):
    cfg = composed("trainer.gradient_clip_val=0.5", "trainer.limit_val_batches=2")
    trainer, best = stage_trainer(cfg, tmp_path, "hjvin", 7)
    assert trainer.max_epochs == 7  # given per planner (stage 2: stage2.max_epochs)
    assert trainer.gradient_clip_val == 0.5 and trainer.limit_val_batches == 2
    assert trainer.log_every_n_steps == 50 and trainer.num_sanity_val_steps == 0
    assert trainer.default_root_dir == str(tmp_path / "hjvin")
    assert trainer.progress_bar_callback is None  # TINY: enable_progress_bar=false
    mine = [c for c in trainer.callbacks if isinstance(c, ModelCheckpoint | EpochSummary)]
    assert [type(c) for c in mine] == [EpochSummary, ModelCheckpoint, ModelCheckpoint]  # Lightning
    best_cb, last_cb = mine[1:]  # puts checkpoints last, in their config order
    assert best is best_cb and (best.filename, best.monitor, best.mode) == ("best", "val/acc", "max")
    assert (last_cb.filename, last_cb.monitor, last_cb.save_top_k) == ("last", None, 1)
    assert best.dirpath == last_cb.dirpath == str(tmp_path / "hjvin" / "checkpoints")
    assert isinstance(trainer.logger, TensorBoardLogger)
    assert Path(trainer.logger.log_dir) == tmp_path / "tb" / "hjvin"
    assert writes_tensorboard(cfg) and logger_folder(cfg, tmp_path) == tmp_path / "tb"


def test_callbacks_follow_the_config_and_extras_come_last(tmp_path):
    cfg = composed("callbacks=[default,early_stopping]", "~callbacks.epoch_summary")
    extra = EpochSummary("stage 2")
    trainer, best = stage_trainer(cfg, tmp_path, "vin", 1, [extra])
    ours = [c for c in trainer.callbacks if isinstance(c, ModelCheckpoint | EpochSummary | EarlyStopping)]
    assert [type(c) for c in ours] == [EarlyStopping, EpochSummary, ModelCheckpoint, ModelCheckpoint]
    assert ours[1] is extra and best is ours[2]
    cfg = composed("~callbacks.best_checkpoint")
    assert stage_trainer(cfg, tmp_path, "vin", 1)[1] is None  # last.ckpt is then evaluated


def test_csv_logger_trains_the_same_numbers_into_csv(tmp_path):
    tb = run_in(tmp_path / "tb_run", "trainer.max_epochs=1")
    csv = run_in(tmp_path / "csv_run", "trainer.max_epochs=1", "logger=csv", "eval.image_maps=1")
    assert tb["status"] == csv["status"] == "ok", csv["error"]
    assert csv["results"] == tb["results"]  # the logger changes no number
    out = tmp_path / "csv_run"
    assert (out / "csv" / "vin" / "metrics.csv").is_file()
    columns = (out / "csv" / "hjvin" / "metrics.csv").read_text().splitlines()[0]
    assert "val/acc" in columns and "calibration/theta" in columns  # stage 2's calibration too
    assert not (out / "tb").exists()  # no TensorBoard files, no hparams beside them
    for planner in ("vin", "hjvin"):  # the same checkpoints and done.json as with TensorBoard
        done = json.loads((out / planner / "done.json").read_text())
        assert done["best"] == f"{planner}/checkpoints/best.ckpt"
    cfg = composed("logger=csv")
    assert isinstance(stage_trainer(cfg, tmp_path, "vin", 1)[0].logger, CSVLogger)
    assert not writes_tensorboard(cfg) and logger_folder(cfg, tmp_path) == tmp_path / "csv"


@pytest.mark.parametrize("accelerator", ["gpu", "cuda", "GPU"])
def test_a_gpu_the_machine_lacks_is_one_line(tmp_path, capsys, monkeypatch, accelerator):
    monkeypatch.setattr(CUDAAccelerator, "is_available", staticmethod(lambda: False))
    monkeypatch.setattr(MPSAccelerator, "is_available", staticmethod(lambda: False))
    with pytest.raises(ConfigError, match=rf"trainer.accelerator='{accelerator}': no GPU is visible"):
        validate(composed(f"trainer.accelerator={accelerator}"))
    with pytest.raises(SystemExit) as stopped:  # the entry point: one line, exit 2, no traceback
        run_in(tmp_path / "run", f"trainer.accelerator={accelerator}")
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: trainer.accelerator='{accelerator}'")
    assert "trainer.accelerator=cpu" in err[0]


@pytest.mark.parametrize("override, said", [
    ("+trainer.max_epoch=3", "trainer.max_epoch=3: lightning.pytorch.Trainer takes no argument"),
    ("trainer.deterministic=maybe", "trainer.deterministic='maybe': must be true, false or warn"),
    ("trainer.enable_progress_bar=sometimes", "trainer.enable_progress_bar='sometimes'"),
    ("trainer.log_every_n_steps=0", "trainer.log_every_n_steps=0: must be an integer >= 1"),
    ("trainer.vi_threads=-2", "trainer.vi_threads=-2: must be an integer >= 0"),
    ("trainer.gradient_clip_val=-1", "trainer.gradient_clip_val=-1: must be a number"),
    ("trainer._target_=torch.Nope", "trainer._target_='torch.Nope': no such class"),
    ("logger.name=???", "logger.name=???: must be set (filled in per planner: save_dir, version)"),
    ("+callbacks.best_checkpoint.monitr=val/acc", "callbacks.best_checkpoint.monitr='val/acc': "),
    ("callbacks.last_checkpoint._target_=nowhere.Callback", "callbacks.last_checkpoint._target_"),
    ("+callbacks.epoch_summary.display=???", "callbacks.epoch_summary.display=???: must be set"),
])
def test_a_bad_trainer_logger_or_callback_node_is_one_line(override, said):
    with pytest.raises(ConfigError) as err:
        validate(composed(override))
    assert said in str(err.value) and "\n" not in str(err.value)


def test_the_callbacks_config_names_the_best_checkpoint():
    cfg = composed()
    assert list(cfg.callbacks) == [BEST, "last_checkpoint", "epoch_summary"]


def test_lightning_says_no_banner_or_tip(tmp_path):
    """Quiet output: building a Trainer after quiet_lightning logs none of Lightning's INFO
    banners (GPU/TPU available, the cloud tips); before it, the same Trainer does."""
    import logging

    import lightning as L

    from hjvin.imitation.fitting import LIGHTNING_LOGGERS, quiet_lightning

    class Keep(logging.Handler):
        def __init__(self):
            super().__init__(logging.DEBUG)
            self.lines = []

        def emit(self, record):
            self.lines.append(record.getMessage())

    def said() -> str:
        keep = Keep()
        loggers = [logging.getLogger(n) for n in LIGHTNING_LOGGERS]
        for log in loggers:
            log.addHandler(keep)
        try:
            L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                      enable_progress_bar=False, default_root_dir=str(tmp_path))
        finally:
            for log in loggers:
                log.removeHandler(keep)
        return "\n".join(keep.lines)

    levels = {n: logging.getLogger(n).level for n in LIGHTNING_LOGGERS}
    try:
        for n in LIGHTNING_LOGGERS:
            logging.getLogger(n).setLevel(logging.INFO)
        assert "GPU available" in said()  # the banner is live
        quiet_lightning()
        assert "GPU available" not in said() and "Tip" not in said()
        assert logging.getLogger("lightning.pytorch").isEnabledFor(logging.WARNING)
    finally:
        for n, level in levels.items():
            logging.getLogger(n).setLevel(level)
