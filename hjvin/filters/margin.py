"""The margin filter: S = l (thesis eq. 3.6), from the reward of the map without its goal (an
obstacle next to the goal cannot inherit the goal's reward there). A move is allowed unless it
lands on a cell with l < 0."""

from __future__ import annotations

from hjvin.filters.base import Filter, register_filter


@register_filter
class MarginFilter(Filter):
    name = "margin"
