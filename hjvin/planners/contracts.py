"""What the trainer, the rollouts and the evaluation call on a planner, declared once.

Every registered planner is a :class:`PlannerNet`: an ``nn.Module`` that plans on a batch of maps
and gives action logits (VIN, HJ-VIN, GPPN). The trainer also takes a bare net with ``forward``
and ``policy_logits`` only (a test's stub), and then plans twice a validation batch. The rest
are capabilities a planner may have, each a protocol of its own, asked with ``isinstance`` and
never by probing attribute names:

- :class:`Scheduled`: something changes with the training step (HJ-VIN's lambda annealing);
- :class:`Diagnosed`: values worth logging each epoch (HJ-VIN's lambda and margin);
- :class:`SafetyValued`: a safety value that filters can read, its margin and its own filter
  (HJ-VIN). The filters are in :mod:`hjvin.filters` (docs/method.md#the-safety-filter).

The README's "Adding a planner" names these; tests/planners/test_contracts.py checks that every
registered net is a PlannerNet and has what it declares.
"""

from __future__ import annotations

import copy
from typing import Protocol, runtime_checkable

import torch

from hjvin.core.errors import ConfigError
from hjvin.filters import NO_FILTER, Filter


@runtime_checkable
class PlannerNet(Protocol):
    """A planner: ``k`` planning steps (value iterations, recurrence steps), a plan of a batch
    of maps, and action logits from it (``B x A`` at labelled states, ``B x A x H x W`` at
    every cell)."""

    k: int

    def plan(self, images: torch.Tensor) -> dict[str, torch.Tensor]: ...

    def logits_at(self, plan: dict, map_index: torch.Tensor, rows: torch.Tensor,
                  cols: torch.Tensor) -> torch.Tensor: ...

    def logits_everywhere(self, plan: dict) -> torch.Tensor: ...

    def policy_logits(self, images: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class Scheduled(Protocol):
    """A planner that changes with the training step."""

    def schedule(self, step: int) -> None: ...


@runtime_checkable
class Diagnosed(Protocol):
    """A planner with values to log each validation epoch (``{name: scalar tensor}``)."""

    def diagnostics(self) -> dict[str, torch.Tensor]: ...


@runtime_checkable
class SafetyValued(Protocol):
    """A planner with a safety value: its margin l (``margins``), the margin a filter reads
    (``filter_margin``), a filter of each kind on it (``safety_filter``: a
    :class:`hjvin.filters.Filter`), and its own filter ``shield`` (:data:`NO_FILTER` for none),
    which its ``policy_logits`` applies unless told ``shield="none"``."""

    shield: str

    def reward(self, images: torch.Tensor) -> torch.Tensor: ...

    def margins(self, images: torch.Tensor, reward: torch.Tensor) -> dict: ...

    def margin_of(self, reward: torch.Tensor) -> torch.Tensor: ...

    def filter_margin(self, images: torch.Tensor) -> torch.Tensor: ...

    def safety_filter(self, kind: str, corner_cutting: bool | None = None) -> Filter: ...

    def policy_logits(self, images: torch.Tensor, shield: str | None = None) -> torch.Tensor: ...


def own_filter(net: object) -> str:
    """The filter a planner applies to its own moves (:data:`NO_FILTER` for one without)."""
    return net.shield if isinstance(net, SafetyValued) else NO_FILTER


def planning_k(net: object) -> int | None:
    """The K a planner plans with, None for a policy that does not plan (a test's table)."""
    k = net.k if isinstance(net, PlannerNet) else None
    return k if isinstance(k, int) and not isinstance(k, bool) else None


def at_k(net: torch.nn.Module, k: int | None, name: str = "planner") -> torch.nn.Module:
    """The planner ``net`` planning with ``k`` steps (None: ``net`` itself): a shallow copy with
    its own K that shares every weight. ``net`` is never changed.

    K is a property of planning, not of the weights: the VIN family's layers are convolutions
    (docs/method.md#vin), so a planner trained at one grid size and K runs at any other. A net
    without a K cannot be told one: ConfigError, naming it."""
    if k is None:
        return net
    if planning_k(net) is None:
        raise ConfigError(f"k={k}: planner {name!r} has no K to plan with")
    planned = copy.copy(net)  # the weights (parameters, submodules) are shared, not copied
    planned.k = int(k)
    return planned


def missing_methods(cls: type) -> list[str]:
    """The methods of :class:`PlannerNet` a planner class does not define (its ``k`` is set per
    instance, so it is checked on an instance, by ``isinstance``)."""
    wanted = ("plan", "logits_at", "logits_everywhere", "policy_logits", "forward")
    return [name for name in wanted if not callable(vars_of(cls).get(name))]


def vars_of(cls: type) -> dict:
    """The attributes ``cls`` and its bases define (``nn.Module`` and ``object`` left out: a
    module's ``forward`` stub does not count)."""
    import torch.nn as nn

    out: dict = {}
    for base in reversed(cls.__mro__):
        if base not in (object, nn.Module):
            out |= vars(base)
    return out
