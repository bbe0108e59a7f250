"""``python -m hjvin.stage2_probe RUN_DIR [KEY=VALUE ...] [--lr 0.005 0.0001]``: stage 2's first
optimiser steps, measured.

From a training run's VIN (the best checkpoint ``RUN_DIR/vin/done.json`` names, or ``--vin
PATH``) and the run's config (``RUN_DIR/.hydra/config.yaml``, with ``KEY=VALUE`` overrides such
as ``model.lam=0.9999``), HJ-VIN starts as stage 2 starts it
(:func:`hjvin.imitation.transfer.start_stage2`) and takes ``--steps`` Adam steps on random training
batches at each learning rate, printing its validation accuracy along the way. ``--control``
steps the VIN itself too (h and r frozen) from the same point. This is how the 28x28 maze
stage-2 collapse was traced to Adam's restart at full learning rate (docs/method.md#mazes). A
diagnostic, not a test: nothing here fails a build.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import yaml
from omegaconf import OmegaConf

from hjvin.config import CONF, data_params, one_line_errors
from hjvin.core.compat import V1_CONFIG_KEYS
from hjvin.core.errors import ConfigError
from hjvin.data.cache import load_splits
from hjvin.imitation.batches import MapBatch, MapCollate
from hjvin.imitation.checks import validate
from hjvin.imitation.transfer import FROZEN, load_source, start_stage2
from hjvin.planners.registry import TRANSFERS, build_net, plain_arguments, plain_node
from hjvin.reporting.run_record import best_checkpoint

REPORT_AT = (1, 2, 5, 10, 20, 40, 80, 120, 200, 400)
HJVIN_NODE = CONF / "planner" / "hjvin.yaml"
# the probe steps the nets by hand and builds no Trainer, logger or callback: a run folder's
# nodes for them are replaced by the project's own, so that no class a folder names is imported
# (a folder's `trainer._target_: mymodule.Trainer` would import mymodule from the working folder)
OWN_NODES = {"trainer": CONF / "trainer" / "default.yaml",
             "callbacks": CONF / "callbacks" / "default.yaml", "logger": None}


def run_config(run: Path, overrides: list[str]):
    path = run / ".hydra" / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run}: no .hydra/config.yaml (not a training run folder?)")
    cfg = OmegaConf.load(path)
    for key, own in OWN_NODES.items():
        cfg[key] = OmegaConf.load(own) if own is not None else None
    for key, value in V1_CONFIG_KEYS.items():  # records written before a key existed
        if OmegaConf.select(cfg, key) is None:
            OmegaConf.update(cfg, key, value, force_add=True)
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or OmegaConf.select(cfg, key) is None:
            raise ConfigError(f"{item!r}: give KEY=VALUE with a key of the run's config")
        OmegaConf.update(cfg, key, yaml.safe_load(value))
    if OmegaConf.select(cfg, "planner.hjvin") is None:  # a VIN-only run: HJ-VIN as configured now
        OmegaConf.update(cfg, "planner.hjvin", OmegaConf.load(HJVIN_NODE), force_add=True)
    return cfg


def accuracy(net: torch.nn.Module, batch: MapBatch) -> float:
    with torch.no_grad():
        logits = net(batch.images, batch.map_index, batch.rows, batch.cols)
    return float((logits.argmax(1) == batch.actions).float().mean())


def transfer_arguments(cfg) -> dict:
    """The arguments of stage 2's start from the run's ``planner.hjvin.transfer`` node: a
    registered transfer's, plain values only (a run folder's config is data, never code)."""
    key = "planner.hjvin.transfer"
    node = plain_node(OmegaConf.select(cfg, key), key)
    if node["_target_"] not in TRANSFERS:
        raise ConfigError(f"{key}._target_={node['_target_']!r}: not a registered transfer "
                          f"(one of {', '.join(TRANSFERS)})")
    return plain_arguments(node, key)


def transfer_report(vin: torch.nn.Module, hjvin: torch.nn.Module, images: torch.Tensor) -> str:
    """How far the calibrated HJ-VIN's starting point is from its VIN, before any step: the
    share of free cells where their greedy moves agree, and the VIN's value V on obstacles
    against HJ-VIN's margin l there (where V > l the HJ backup clamps V, and the VIN's values
    that flowed through obstacles are gone)."""
    with torch.no_grad():
        a, b = vin.plan(images), hjvin.plan(images)
        agree = vin.policy_logits(images).argmax(1) == hjvin.policy_logits(images).argmax(1)
    obstacle = images[:, 0] > 0.5
    v_obs, l_obs = a["value"][:, 0][obstacle], b["l"][:, 0][obstacle]
    q = [f"{float(x):.1f}" for x in torch.quantile(v_obs.double(), torch.tensor(
        [0.05, 0.5, 0.95], dtype=torch.float64))]
    return (f"greedy moves agree on {100 * float(agree[~obstacle].float().mean()):.1f} % of free "
            f"cells; VIN's V on obstacles (5/50/95 %): {' / '.join(q)}, HJ-VIN's l there: "
            f"median {float(l_obs.median()):.1f}; V > l (clamped) on "
            f"{100 * float((v_obs > l_obs).float().mean()):.1f} % of obstacle cells")


def probe(net: torch.nn.Module, collate: MapCollate, n_maps: int, val: MapBatch, lr: float,
          steps: int, batch_maps: int, seed: int) -> list[tuple[int, float, float]]:
    """(step, training loss, validation accuracy) at step 0 and at each of REPORT_AT."""
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr, eps=1e-6)
    rng = np.random.default_rng(seed)
    out = [(0, float("nan"), accuracy(net, val))]
    for step in range(1, steps + 1):
        batch = collate(rng.choice(n_maps, batch_maps, replace=False).tolist())
        loss = F.cross_entropy(net(batch.images, batch.map_index, batch.rows, batch.cols),
                               batch.actions)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step in REPORT_AT or step == steps:
            out.append((step, float(loss.detach()), accuracy(net, val)))
    return out


@one_line_errors
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a training run folder")
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE changes to the run's config")
    parser.add_argument("--vin", type=Path, help="the stage-1 VIN (default: the run's)")
    parser.add_argument("--lr", type=float, nargs="+", default=[0.005, 1e-4])
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--val-maps", type=int, default=150)
    parser.add_argument("--control", action="store_true", help="step the VIN itself too")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = run_config(args.run, args.overrides)
    validate(cfg)  # an override such as model.lam=1.5 is checked as training checks it
    vin_path = args.vin or best_checkpoint(args.run, "vin")
    if vin_path is None:
        raise ConfigError(f"{args.run}: no finished VIN (vin/done.json naming its best checkpoint)")
    data = load_splits(data_params(cfg), ("train", "val"), cfg.data.dir)
    train, val = data["train"], data["val"]
    val_batch = MapCollate(val)(list(range(min(args.val_maps, val.n_maps))))
    collate = MapCollate(train)
    transfer = transfer_arguments(cfg)
    world = OmegaConf.select(cfg, "data.world", default="obstacles")  # obstacles sets no key
    print(f"{args.run}: {world} {cfg.data.grid_size}x{cfg.data.grid_size}, "
          f"K {cfg.model.k}, lam {cfg.model.lam}; validation accuracy on {len(val_batch)} states")
    for lr in args.lr:
        for name in ("HJ-VIN", "VIN (control)")[: 1 + args.control]:
            torch.manual_seed(cfg.seed)
            vin = load_source(vin_path)  # fresh weights for every run
            if name == "HJ-VIN":
                net = build_net(cfg.planner.hjvin.net, "planner.hjvin.net")
                try:
                    start_stage2(net, vin, train, **transfer)
                except TypeError as err:  # an argument the run folder's config names wrongly
                    raise ConfigError(f"planner.hjvin.transfer: {' '.join(str(err).split())}") from None
                if lr == args.lr[0]:
                    print(transfer_report(vin, net, val_batch.images))
            else:
                net = vin  # stage 2's frozen layers frozen here too
                for layer in FROZEN:
                    getattr(net, layer).requires_grad_(False)
            rows = probe(net, collate, train.n_maps, val_batch, lr, args.steps,
                         int(cfg.data.batch_size), int(cfg.seed))
            print(f"\n{name}, Adam lr {lr:g}\n  step    loss   val acc")
            for step, loss, acc in rows:
                print(f"  {step:4d}  {loss:7.3f}   {100 * acc:6.2f} %")


if __name__ == "__main__":
    main()
