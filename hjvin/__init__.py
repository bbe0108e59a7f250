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


def _started_from_the_command_line() -> bool:
    """True when this process is one of hjvin's commands (``python -m hjvin.X``, ``hjvin-X``)."""
    import os
    import sys

    argv = getattr(sys, "orig_argv", [])
    module = len(argv) > 2 and argv[1] == "-m" and argv[2].startswith("hjvin")
    return module or (len(argv) > 1 and os.path.basename(argv[1]).startswith("hjvin-"))


def _one_line_interrupt() -> None:
    """Ctrl-C while a command is still importing torch and Lightning (its first seconds): one
    line, not a traceback from inside an import. Nothing has been written yet."""
    import sys

    shown = sys.excepthook

    def hook(kind, value, tb):
        if issubclass(kind, KeyboardInterrupt):
            print("interrupted (SIGINT) while starting: nothing was written", file=sys.stderr)
            return
        shown(kind, value, tb)

    sys.excepthook = hook


if _started_from_the_command_line():
    _one_line_interrupt()
