"""What a training run shows TensorBoard: its hyperparameters with the final metrics (the HParams
tab), and the command that serves its logs."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from hjvin.metrics.schema import HEADLINE
from hjvin.reporting.run_record import RunRecord


def tensorboard_command(logs: Path) -> str:
    """The command that serves a run's logs, quoted for a shell (a name may hold $(...)): the
    ``tensorboard`` beside this Python (the project's .venv, or wherever hjvin is installed),
    else the one on the PATH."""
    beside = Path(sys.executable).parent / "tensorboard"
    return shlex.join([str(beside) if beside.is_file() else "tensorboard", "--logdir", str(logs)])


def log_hparams(cfg: DictConfig, folder: Path, record: RunRecord) -> None:
    """Hyperparameters with final metrics, for TensorBoard's HParams tab: one session a run, in
    one event file (``folder``/hparams), with every evaluated split's metrics (hp/<planner>/
    <split>/<metric>). The planners' own loggers write none (conf/logger/tensorboard.yaml:
    ``default_hp_metric: false``, else each would add an ``hp_metric = -1`` session)."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    flat = {}
    for key in ("seed", "name", "data.grid_size", "data.n_train", "data.batch_size", "model.k",
                "model.lam", "model.margin", "model.backup", "model.failure_padding",
                "model.lam_schedule", "optim.lr", "trainer.max_epochs"):
        flat[key] = OmegaConf.select(cfg, key)
    metrics = {f"hp/{r['model']}/{r['split']}{setting_tag(r)}/{m}": r[m]
               for r in record.payload["results"] for m in HEADLINE
               if r.get(m) is not None}  # the max-reach limit has no accuracy
    with SummaryWriter(str(folder / "hparams")) as writer:  # add_hparams would open a second
        for summary in hparams(flat, metrics):
            writer.file_writer.add_summary(summary)
        for tag, value in metrics.items():
            writer.add_scalar(tag, value)


def setting_tag(row: dict) -> str:
    """A row's tag suffix: none at the run's own grid size and K (the row's ``native`` mark),
    else "/<size>x<size>_k<K>" (an eval.plan_sizes row)."""
    size, k = row.get("grid_size"), row.get("k")
    return "" if row.get("native", True) else f"/{size}x{size}_k{k}"
