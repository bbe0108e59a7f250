"""A planner's Lightning Trainer, its logger and its callbacks, instantiated from the config
(``conf/trainer/``, ``conf/logger/``, ``conf/callbacks/``: a ``_target_`` and its arguments, as in
the lightning-hydra-template), and the checks of those three nodes: one-line ConfigErrors naming
the key and the value, before any work starts.

What a node cannot know is given here per planner: the Trainer's ``max_epochs`` (stage 2:
``stage2.max_epochs``), ``default_root_dir`` (``<run>/<planner>``), its logger and its callbacks;
a logger's ``save_dir`` (the run folder) and ``version`` (the planner's name), and a callback's
``dirpath`` (``<run>/<planner>/checkpoints``), where the node leaves them ``???``.
"""

from __future__ import annotations

import inspect
import io
import logging
import os
import re
import signal
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import hydra
import lightning as L
import torch
from lightning.fabric.plugins.io.checkpoint_io import CheckpointIO
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.accelerators import CUDAAccelerator, MPSAccelerator
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import Logger, TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from hjvin import config as C
from hjvin.core.atomic import atomic_path
from hjvin.core.errors import ConfigError

# trainer.* keys hjvin reads itself, not Trainer arguments
OWN_TRAINER_KEYS = ("num_threads", "vi_threads", "vi_segment")
LOGGER_PER_PLANNER = ("save_dir", "version")  # what a logger node may leave ??? (filled here)
CALLBACK_PER_PLANNER = ("dirpath",)  # ... and a callback node
BEST = "best_checkpoint"  # the callback whose checkpoint a planner is evaluated from
GPU_ACCELERATORS = ("gpu", "cuda")


# ---------------------------------------------------------------- checks

def check_trainer(cfg: DictConfig) -> None:
    """The ``trainer`` node: a Trainer class, only its arguments (and :data:`OWN_TRAINER_KEYS`),
    the values hjvin relies on, and an accelerator that this machine has."""
    check_node(C.get(cfg, "trainer"), "trainer", (), skip=OWN_TRAINER_KEYS)
    C.check_int(cfg, "trainer.max_epochs", 1)
    C.check_int(cfg, "trainer.num_threads", 0)
    C.check_int(cfg, "trainer.vi_threads", 0)
    if OmegaConf.select(cfg, "trainer.vi_segment") is not None:  # runs from before it had none
        C.check_int(cfg, "trainer.vi_segment", 0)
    C.check_int(cfg, "trainer.log_every_n_steps", 1)
    C.check_batches(cfg, "trainer.limit_train_batches")
    C.check_batches(cfg, "trainer.limit_val_batches")
    if OmegaConf.select(cfg, "trainer.gradient_clip_val") is not None:
        C.check_float(cfg, "trainer.gradient_clip_val", 0.0, 1e12)
    deterministic = C.get(cfg, "trainer.deterministic")
    if not (isinstance(deterministic, bool) or deterministic == "warn"):
        raise ConfigError(f"trainer.deterministic={deterministic!r}: must be true, false or warn")
    progress_bar(cfg)
    check_accelerator(cfg)


def check_accelerator(cfg: DictConfig) -> None:
    """``trainer.accelerator=gpu`` (or ``cuda``) where torch sees no GPU: one line, not the
    traceback Lightning raises once the data is built."""
    value = C.get(cfg, "trainer.accelerator")
    if not isinstance(value, str) or value.lower() not in GPU_ACCELERATORS:
        return
    visible = CUDAAccelerator.is_available() or (
        value.lower() == "gpu" and MPSAccelerator.is_available())
    if not visible:
        raise ConfigError(f"trainer.accelerator={value!r}: no GPU is visible on this machine "
                          "(torch.cuda.is_available() is false); use trainer.accelerator=cpu")


def progress_bar(cfg: DictConfig) -> bool:
    """``trainer.enable_progress_bar``: true, false, or auto (a bar only on a terminal; logs
    and sweeps get the per-epoch log lines instead of walls of carriage returns)."""
    value = C.get(cfg, "trainer.enable_progress_bar")
    if value == "auto":
        return sys.stderr.isatty()
    if not isinstance(value, bool):
        raise ConfigError(f"trainer.enable_progress_bar={value!r}: must be true, false or auto")
    return value


def check_logger(cfg: DictConfig) -> None:
    """The ``logger`` node (``logger=tensorboard``, ``logger=csv``; absent: no logger)."""
    node = OmegaConf.select(cfg, "logger")
    if node is not None:
        check_node(node, "logger", LOGGER_PER_PLANNER)


def check_callbacks(cfg: DictConfig) -> None:
    """The ``callbacks`` node: named callback nodes (a null one is left out)."""
    nodes = OmegaConf.select(cfg, "callbacks")
    if nodes is None:
        return
    if not isinstance(nodes, DictConfig):
        raise ConfigError(f"callbacks={nodes!r}: must be a mapping of names to callback nodes "
                          "(_target_ and arguments)")
    for name, node in nodes.items():
        if node is not None:
            check_node(node, f"callbacks.{name}", CALLBACK_PER_PLANNER)


def check_node(node, key: str, per_planner: Sequence[str], skip: Sequence[str] = ()) -> type:
    """A node to instantiate: a ``_target_`` that names a class, no key its constructor does not
    take, every argument it needs, and ``???`` only where it is given per planner."""
    if not isinstance(node, DictConfig) or "_target_" not in node:
        raise ConfigError(f"{key}={node!r}: must be a mapping with a _target_ (a class) and its "
                          "arguments")
    target = node.get("_target_")
    try:
        cls = hydra.utils.get_class(target)
    except Exception:
        raise ConfigError(f"{key}._target_={target!r}: no such class") from None
    plain = OmegaConf.to_container(node, resolve=False)
    for arg in plain:
        if OmegaConf.is_missing(node, arg) and arg not in per_planner:
            fills = ", ".join(per_planner) or "nothing"
            raise ConfigError(f"{key}.{arg}=???: must be set (filled in per planner: {fills})")
    params = inspect.signature(cls.__init__).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return cls
    for arg, value in plain.items():
        if not arg.startswith("_") and arg not in skip and arg not in params:
            raise ConfigError(f"{key}.{arg}={value!r}: {target} takes no argument {arg!r}")
    for name, p in list(params.items())[1:]:  # past self
        required = p.default is p.empty and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        if required and name not in plain:
            raise ConfigError(f"{key}: {target} needs {name} (add {key}.{name}=...)")
    return cls


def trainer_error(cfg: DictConfig, err: Exception) -> ConfigError:
    """What the Trainer refuses once it sees the data (``trainer.limit_train_batches=0.001``
    of 2 batches is none) as a one-line ConfigError naming the ``trainer.*`` key it mentions."""
    text = first_line(err)
    keys = [k for k in cfg.trainer if k not in OWN_TRAINER_KEYS and re.search(rf"\b{k}\b", text)]
    where = f"trainer.{keys[0]}={OmegaConf.select(cfg, f'trainer.{keys[0]}')!r}" if keys else "trainer"
    return ConfigError(f"{where}: {text}")


# ---------------------------------------------------------------- building


def write_bytes(path: Path, data: bytes) -> None:
    path.write_bytes(data)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written whole or not at all: serialised in memory, written to a temporary
    file beside the target and renamed into place (:func:`hjvin.core.atomic.atomic_path`). A
    full disk then leaves the last whole ``last.ckpt`` (or none), never a truncated one that a
    resume would take up; Lightning's own writer writes the target in place."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        with atomic_path(path) as tmp:
            write_bytes(tmp, buffer.getbuffer())

# Lightning's INFO lines (GPU/TPU available, its cloud tips, "limit_*_batches=1.0 was
# configured ...", "Trainer.fit stopped") say nothing about the run; its warnings stay.
LIGHTNING_LOGGERS = ("lightning.pytorch", "lightning.fabric", "lightning")


def quiet_lightning() -> None:
    """Silence Lightning's banners and tips, its warning that an epoch has fewer batches than
    the logging interval (hjvin logs every epoch itself), and torch's treespec deprecation
    warning that Lightning triggers on every fit: the log then holds hjvin's epoch lines and
    what matters."""
    for name in LIGHTNING_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*treespec.*LeafSpec.*")
    # a small run's epoch has fewer batches than log_every_n_steps: the epoch lines log it anyway
    warnings.filterwarnings("ignore", message=r".*smaller than the logging interval.*")


class PendingInterrupt(L.Callback):
    """Raise a Ctrl-C again at the next batch where Python swallowed it: a KeyboardInterrupt
    raised while a weakref callback runs (torch's WeakKeyDictionary) is printed as "Exception
    ignored in ..." and lost, and the run would train on to its last epoch. It reads
    whether a SIGINT arrived: ``progress.sigint``, which the handler of train's Progress sets
    (an object, not a closure, so that the callback pickles for ddp's workers)."""

    def __init__(self, progress):
        self.progress = progress

    def check(self, *args, **kwargs) -> None:
        if getattr(self.progress, "sigint", False):
            raise KeyboardInterrupt

    on_train_batch_end = on_validation_batch_end = on_train_epoch_end = check


class StopWhenAsked(L.Callback):
    """Stop training at the end of the epoch after the file ``path`` appears: how a SIGTERM to
    the launcher of spawned ddp workers reaches them (their own SIGTERM handling, Lightning's,
    deadlocks two workers; their SIGINT may be ignored, as in a job started in the background).
    Every worker asks at the same point and they agree (``reduce_boolean_decision``), so that
    all stop after the same epoch."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.launcher = os.getpid()  # the process that made it; spawned workers are others

    def on_train_start(self, trainer, pl_module) -> None:
        """In a spawned worker, after Lightning registered its handlers: SIGTERM ignored. A
        SIGTERM to the whole process group (what SLURM's scancel sends) reached both workers,
        whose Lightning handlers broadcast inside the handler and deadlocked; the launcher's
        handler writes the stop file, which stops the workers at the epoch's end."""
        if trainer.world_size > 1 and os.getpid() != self.launcher:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        asked = trainer.strategy.reduce_boolean_decision(self.path.exists(), all=False)
        if asked:
            trainer.should_stop = True


def stage_trainer(cfg: DictConfig, out: Path, planner: str, max_epochs: int,
                  extra: Sequence[L.Callback] = (), cycle: str = "",
                  ) -> tuple[L.Trainer, ModelCheckpoint | None]:
    """The Trainer of ``planner`` in the run folder ``out``: the ``trainer`` node with the
    ``logger`` and the ``callbacks`` (in their config order, then ``extra``, e.g. stage 2's
    transfer). A second cycle of the same planner (``cycle="restart"``, ``optim.restart``)
    checkpoints into ``<planner>/checkpoints/<cycle>`` and logs as ``<planner>/<cycle>``.
    Returns it and its :data:`BEST` checkpoint callback (None without one)."""
    quiet_lightning()
    callbacks = stage_callbacks(cfg, cycle_folder(out, planner, cycle))
    args = {k: v for k, v in OmegaConf.to_container(cfg.trainer, resolve=True).items()
            if k not in OWN_TRAINER_KEYS}
    plugins = hydra.utils.instantiate(args.pop("plugins", None) or [], _convert_="all")
    plugins = plugins if isinstance(plugins, list) else [plugins]
    if not any(isinstance(p, CheckpointIO) for p in plugins):  # the node's own, where it has one
        plugins.append(AtomicCheckpointIO())
    make = hydra.utils.instantiate(args, _partial_=True, _convert_="all")
    try:
        trainer = make(max_epochs=max_epochs, default_root_dir=str(out / planner),
                       enable_progress_bar=progress_bar(cfg),
                       logger=stage_logger(cfg, out, f"{planner}/{cycle}" if cycle else planner),
                       callbacks=[*callbacks.values(), *extra], plugins=plugins)
    except MisconfigurationException as err:  # e.g. more devices than the machine has
        raise ConfigError(f"trainer: {first_line(err)}") from None
    return trainer, callbacks.get(BEST)


def cycle_folder(out: Path, planner: str, cycle: str = "") -> Path:
    """Where a planner's training ``cycle`` keeps its checkpoints ("": the first)."""
    folder = out / planner / "checkpoints"
    return folder / cycle if cycle else folder


def stage_logger(cfg: DictConfig, out: Path, planner: str) -> Logger | bool:
    """The ``logger`` node for ``planner`` (False: no ``logger`` node, no logger)."""
    node = OmegaConf.select(cfg, "logger")
    if node is None:
        return False
    return build(node, "logger", {"save_dir": str(out), "version": planner})


def stage_callbacks(cfg: DictConfig, checkpoints: Path) -> dict[str, L.Callback]:
    """The ``callbacks`` nodes by name, in their config order, checkpointing into ``checkpoints``."""
    nodes = OmegaConf.select(cfg, "callbacks") or {}
    return {str(name): build(node, f"callbacks.{name}", {"dirpath": str(checkpoints)})
            for name, node in nodes.items() if node is not None}


def build(node: DictConfig, key: str, per_planner: Mapping[str, str]):
    """Instantiate ``node``, giving the keys it leaves ``???`` from ``per_planner``."""
    given = {k: v for k, v in per_planner.items() if OmegaConf.is_missing(node, k)}
    try:
        return hydra.utils.instantiate(node, **given)
    except Exception as err:  # a bad argument value: Hydra wraps the constructor's error
        raise ConfigError(f"{key}: {first_line(err)}") from None


def logger_folder(cfg: DictConfig, out: Path) -> Path | None:
    """Where the logger writes in the run folder ``out`` (``<run>/tb``, ``<run>/csv``; None
    without a logger): its ``save_dir`` and ``name``."""
    node = OmegaConf.select(cfg, "logger")
    if node is None:
        return None
    save_dir = out if OmegaConf.is_missing(node, "save_dir") else Path(node.save_dir)
    return save_dir / (node.get("name", "lightning_logs") or "")  # Lightning's default name


def writes_tensorboard(cfg: DictConfig) -> bool:
    """True when the logger is TensorBoard's (the run's hyperparameters go beside it)."""
    node = OmegaConf.select(cfg, "logger")
    return node is not None and issubclass(hydra.utils.get_class(node._target_), TensorBoardLogger)


def first_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text[:300] if text else type(err).__name__
