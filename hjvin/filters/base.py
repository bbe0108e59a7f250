"""The safety filter's interface and its registry (docs/method.md#the-safety-filter).

A least-restrictive filter (Fisac et al. 2019, Hsu et al. 2021) keeps a policy's own choice
wherever that choice keeps the agent in the safe set, and takes away only the moves that would
leave it. A :class:`Filter` has three parts:

- a **value source**: any function from a batch of network inputs (``B x C x H x W``) to a
  margin l (``B x 1 x H x W``, >= 0 safe), such as HJ-VIN's learned margin
  (:meth:`hjvin.planners.networks.HJVIN.filter_margin`) or, as a privileged reference, the true
  obstacle map;
- the **safety value** S it reads from that margin (:meth:`Filter.from_margin`): l itself, or a
  kernel of it;
- the **moves it allows** given S, the goal, the world's corner rule and a slip
  (:meth:`Filter.moves`), and whether those moves read the slip the rollouts move under
  (:attr:`Filter.reads_world_slip`) or only the slip the filter assumes.

A filter is one class in one file of this package, registered under its name with
:func:`register_filter`; ``eval.shield`` and ``model.shield`` take the registered names.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import torch

from hjvin.filters.moves import ASSUMED_SLIP, mask_logits, safe_moves

NO_FILTER = "none"  # a planner's own filter when it has none
FILTERS: dict[str, type[Filter]] = {}  # name -> class, in the order registered

MarginSource = Callable[[torch.Tensor], torch.Tensor]


class Filter:
    """A safety filter on the margin of ``source`` under the corner rule ``corner_cutting``;
    ``slip``: the slip it assumes (its robust kernel plays against it; a filter that reads the
    world's slip uses it when told none)."""

    name: ClassVar[str]
    reads_world_slip: ClassVar[bool] = False  # its moves depend on the slip the rollouts move under
    privileged: ClassVar[str | None] = None  # what it knows beyond the planner, for its rows' label

    def __init__(self, source: MarginSource, corner_cutting: bool = True,
                 slip: float = ASSUMED_SLIP):
        self.source = source
        self.corner_cutting = bool(corner_cutting)
        self.slip = float(slip)

    def from_margin(self, l: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The safety value S (``B x 1 x H x W``) of margin ``l``; ``goal`` (``B x H x W`` bool):
        where a rollout ends. Here S = l."""
        return l

    def moves(self, value: torch.Tensor, goal: torch.Tensor,
              world_slip: float | None = None) -> torch.Tensor:
        """``B x A x H x W`` bool: the moves allowed on safety value ``value``. Here every move
        that does not land on (or, without corner cutting, squeeze past) a cell with S < 0."""
        return safe_moves(value, self.corner_cutting)

    @torch.no_grad()
    def value(self, images: torch.Tensor) -> torch.Tensor:
        """S on a batch of network inputs (channel 1: the goal). Not differentiated: a filter
        decides which moves exist; the logits it masks stay learned."""
        return self.from_margin(self.source(images), images[:, 1] > 0)

    def allowed(self, images: torch.Tensor, world_slip: float | None = None) -> torch.Tensor:
        """``B x A x H x W`` bool: the moves allowed at every cell of ``images``."""
        return self.moves(self.value(images), images[:, 1] > 0, world_slip)

    def mask(self, logits: torch.Tensor, images: torch.Tensor,
             world_slip: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``logits`` (``B x A x H x W``) with the moves taken away at -inf, and where no move
        was allowed (every logit kept: the fallback)."""
        return mask_logits(logits, self.allowed(images, world_slip))


def register_filter(cls: type[Filter]) -> type[Filter]:
    """Class decorator: ``cls`` becomes the filter named ``cls.name``."""
    if not isinstance(getattr(cls, "name", None), str) or cls.name == NO_FILTER:
        raise TypeError(f"{cls.__name__}: a filter needs a class attribute name (not {NO_FILTER!r})")
    if cls.name in FILTERS and FILTERS[cls.name] is not cls:
        raise TypeError(f"filter {cls.name!r} is registered twice")
    FILTERS[cls.name] = cls
    return cls


def filter_named(name: str, key: str = "eval.shield") -> type[Filter]:
    """The filter class registered as ``name``; ValueError naming ``key`` and the choices."""
    try:
        return FILTERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"{key}={name!r}: must be one of {', '.join(FILTERS)}") from None
