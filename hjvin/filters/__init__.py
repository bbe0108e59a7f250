"""Safety filters: the interface (:class:`Filter`), one class a file, and the registry.

Importing the package registers the four shipped filters, in the order the choices are listed
in (``margin``, ``safety``: the kernel, ``robust``, ``risk``), then every other module of this
folder: a filter of one's own is one file here (docs/extending.md).
"""

import importlib
import pkgutil

from hjvin.filters.base import FILTERS, NO_FILTER, Filter, MarginSource, filter_named, register_filter

# isort: off
from hjvin.filters import margin, kernel, robust, risk  # noqa: E402, F401
# isort: on

for _found in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_found.name}")

__all__ = ["FILTERS", "NO_FILTER", "Filter", "MarginSource", "filter_named", "register_filter"]
