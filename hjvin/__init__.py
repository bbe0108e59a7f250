"""hjvin: Hamilton-Jacobi Value Iteration Networks, trained by imitation on grid worlds.

The Python API, for planning on a map of one's own (docs/plan.md)::

    from hjvin import load_planners, plan, read_map

``load_planners`` (:mod:`hjvin.imitation.loader`), ``plan`` and ``read_map``
(:mod:`hjvin.route`) are imported on first use, so that ``import hjvin`` stays light for the
modules that read run records only.
"""

API = {"load_planners": "hjvin.imitation.loader", "LoadedPlanner": "hjvin.imitation.loader",
       "plan": "hjvin.route", "read_map": "hjvin.route", "PlanResult": "hjvin.route",
       "GridMap": "hjvin.route"}
__all__ = sorted(API)


def __getattr__(name: str):
    if name in API:
        import importlib

        return getattr(importlib.import_module(API[name]), name)
    raise AttributeError(f"module 'hjvin' has no attribute {name!r}")
