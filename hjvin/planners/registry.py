"""The planner registry: a planner is an ``nn.Module``, one config file ``conf/planner/<name>.yaml``
and a role in the pipeline. Training, evaluation, tables and figures ask here; none names one.

A config file holds one node named after the planner::

    gppn:
      display: GPPN            # its name in logs, tables and figures
      role: scratch            # scratch: trained from its init | transfer: built from `source`
      net: {_target_: hjvin.planners.gppn.GPPN, k: ${model.k}, ...}
      # transfer only: source (a scratch planner) and transfer (a Lightning callback that
      # receives source_checkpoint=... and prepares the net before training)
      optim: {}                # overrides of the global optim.* for this planner

and a run trains the planners its ``planner`` list selects: ``planner=[vin,hjvin,gppn]``. A
variant reuses another planner's file: ``hjvin.yaml`` states its package (``# @package
planner.hjvin``) and holds the node's contents, so ``rhjvin.yaml`` includes it as
``defaults: [hjvin@rhjvin]`` and overrides only its display name and ``net.backup``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import hydra
from omegaconf import DictConfig, OmegaConf
from torch import nn

from hjvin.core.errors import ConfigError

ROLES = ("scratch", "transfer")


@dataclass(frozen=True)
class PlannerSpec:
    name: str
    display: str
    role: str
    net: dict  # the nn.Module's node, with _target_ (resolved, plain)
    source: str | None = None
    transfer: dict | None = None
    optim: dict = field(default_factory=dict)

    def build(self) -> nn.Module:
        return build_net(self.net, f"planner.{self.name}.net")


# where the planners' classes lived before the package had its layers (e80c0c9): checkpoints
# saved then name them so, and still load
MOVED = {"hjvin.modules.": "hjvin.planners.networks.", "hjvin.gppn.": "hjvin.planners.gppn."}


def current_target(target):
    """A net's ``_target_`` as the package names it now (MOVED)."""
    for old, new in MOVED.items():
        if isinstance(target, str) and target.startswith(old):
            return new + target.removeprefix(old)
    return target


def build_net(node: Mapping, key: str = "net") -> nn.Module:
    """Instantiate a net node (``_target_`` + arguments); a bad value is a one-line ConfigError."""
    node = {**node, "_target_": current_target(node.get("_target_"))} if "_target_" in node \
        else dict(node)
    try:
        net = hydra.utils.instantiate(node, _convert_="all")
    except Exception as err:  # instantiate wraps the constructor's ValueError in its own error
        cause = err.__cause__ or err
        raise ConfigError(f"{key}: {' '.join(str(cause).split())}") from None
    if not isinstance(net, nn.Module):
        raise ConfigError(f"{key}._target_={node.get('_target_')!r}: is not an nn.Module")
    return net


def planner_specs(cfg: DictConfig) -> list[PlannerSpec]:
    """The run's planners from ``cfg.planner``, checked, in pipeline order (scratch first)."""
    node = OmegaConf.select(cfg, "planner")
    if not node:
        raise ConfigError("planner: no planner selected (e.g. planner=[vin,hjvin])")
    specs = []
    for name in node:
        key = f"planner.{name}"
        p = OmegaConf.to_container(node[name], resolve=True)
        if not isinstance(p, dict) or not isinstance(p.get("net"), dict) or "_target_" not in p["net"]:
            raise ConfigError(f"{key}.net: must be a node with a _target_")
        role = p.get("role", "scratch")
        if role not in ROLES:
            raise ConfigError(f"{key}.role={role!r}: must be one of {', '.join(ROLES)}")
        if role == "transfer" and (not p.get("source") or not isinstance(p.get("transfer"), dict)):
            raise ConfigError(f"{key}: a transfer planner needs `source` and a `transfer` node")
        specs.append(PlannerSpec(name, str(p.get("display", name)), role, p["net"],
                                 p.get("source"), p.get("transfer"), dict(p.get("optim") or {})))
    scratch = {s.name for s in specs if s.role == "scratch"}
    external = OmegaConf.select(cfg, "stage2.vin_checkpoint") is not None
    for s in specs:
        if s.role == "transfer" and s.source not in scratch and not external:
            raise ConfigError(f"planner.{s.name}.source={s.source!r}: not a scratch planner of "
                              f"this run ({', '.join(sorted(scratch)) or 'none'}); add it to "
                              "planner=[...] or set stage2.vin_checkpoint")
    return sorted(specs, key=lambda s: ROLES.index(s.role))


def display_names(cfg: DictConfig) -> dict[str, str]:
    """{planner name: display name} of the run, in pipeline order."""
    return {s.name: s.display for s in planner_specs(cfg)}
