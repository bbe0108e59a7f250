"""``python -m hjvin.data``: the old name of ``python -m hjvin.draw`` (build, cache and export
the splits), kept for one release. It says so on stderr and runs that command with the same
arguments. By name, through runpy: the data package imports nothing above its floor."""

import runpy
import sys

print("python -m hjvin.data is deprecated: use python -m hjvin.draw (hjvin-data), the same keys",
      file=sys.stderr)
runpy.run_module("hjvin.draw", run_name="__main__", alter_sys=True)
