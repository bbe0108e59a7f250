"""``python -m hjvin.data``: generate, cache and export the splits (hjvin.data.cli)."""

import sys

from hjvin.config import check_argv
from hjvin.data.cli import main

check_argv(sys.argv[1:])
main()
