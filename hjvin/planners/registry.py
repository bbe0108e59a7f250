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


# The classes a net node may name, by dotted path. A node read back from a file (a checkpoint's
# hyper_parameters, a run folder's .hydra/config.yaml, a stage-1 cache entry) is as untrusted as
# the file, so no ``_target_`` is ever handed to an importer: it is looked up here, and its
# arguments must be plain values. A planner of one's own joins with ``@register_net`` (its
# module imported before the run or the checkpoint that names it).
NETS: dict[str, type[nn.Module]] = {}
# the transfer callbacks a transfer planner's ``transfer`` node may name (imported on first use,
# since they import the training module that imports this one)
TRANSFERS = ("hjvin.imitation.transfer.RewardTransfer",)
PLAIN = (bool, int, float, str, type(None))


def register_net(cls: type[nn.Module]) -> type[nn.Module]:
    """Class decorator: let net nodes name ``cls`` by its dotted path (``module.Class``). A
    class that lacks a method of :class:`hjvin.planners.contracts.PlannerNet` is refused."""
    from hjvin.planners.contracts import missing_methods

    missing = missing_methods(cls)
    if missing:
        raise TypeError(f"{cls.__qualname__} is not a planner: it has no {', '.join(missing)} "
                        "(hjvin/planners/contracts.py, PlannerNet)")
    NETS[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return cls


def registered_nets() -> dict[str, type[nn.Module]]:
    """NETS, with every module of :mod:`hjvin.planners` imported once first, so that each
    planner module registers its nets itself (``@register_net``): a new planner is its module
    and its ``conf/planner/`` file, and no edit here (docs/extending.md)."""
    import importlib
    import pkgutil

    global _discovered
    if not _discovered:
        package = importlib.import_module(__package__)
        for module in pkgutil.iter_modules(package.__path__):
            importlib.import_module(f"{__package__}.{module.name}")
        _discovered = True
    return NETS


_discovered = False


def plain_arguments(node: Mapping, key: str) -> dict:
    """A node's arguments (all but ``_target_``), each a plain value or a list of them."""
    def plain(v):
        return isinstance(v, PLAIN) or (isinstance(v, (list, tuple)) and all(map(plain, v)))

    args = {k: v for k, v in node.items() if k != "_target_"}
    for k, v in args.items():
        if not isinstance(k, str) or not k.isidentifier() or not plain(v):
            raise ConfigError(f"{key}.{k}: must be a plain value (a number, string, bool, null "
                              f"or a list of them), got {type(v).__name__}")
    return args


def plain_node(node, key: str) -> dict:
    """A node as a plain dict (a DictConfig resolved), or a one-line ConfigError."""
    if isinstance(node, DictConfig):
        node = OmegaConf.to_container(node, resolve=True)
    if not isinstance(node, Mapping) or "_target_" not in node:
        raise ConfigError(f"{key}: must be a node with a _target_")
    return dict(node)


def construct(cls, node: Mapping, key: str, **given):
    """``cls`` called with the node's plain arguments and ``given``; a constructor's TypeError
    or ValueError as a one-line ConfigError naming ``key``."""
    try:
        return cls(**plain_arguments(node, key), **given)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{key}: {' '.join(str(err).split())}") from None


def build_net(node: Mapping, key: str = "net") -> nn.Module:
    """A registered net class called with plain arguments; a bad node is a one-line ConfigError.
    Nothing is imported or called by the name a node gives, so a node from a file cannot run code."""
    node = plain_node(node, key)
    nets = registered_nets()
    target = current_target(node["_target_"])
    if target not in nets:
        raise ConfigError(f"{key}._target_={node['_target_']!r}: not a registered planner net "
                          f"(one of {', '.join(sorted(nets))}; a new one is decorated with "
                          "hjvin.planners.registry.register_net)")
    return construct(nets[target], node, key)


def build_transfer(node: Mapping, key: str, **given):
    """A transfer planner's callback: one of TRANSFERS, with plain arguments and ``given``."""
    import importlib

    node = plain_node(node, key)
    target = node["_target_"]
    if target not in TRANSFERS:
        raise ConfigError(f"{key}._target_={target!r}: not a registered transfer "
                          f"(one of {', '.join(TRANSFERS)})")
    module, _, name = target.rpartition(".")
    return construct(getattr(importlib.import_module(module), name), node, key, **given)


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

