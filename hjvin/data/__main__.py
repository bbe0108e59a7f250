"""``python -m hjvin.data``: generate, cache and export the splits (hjvin.data.cli)."""

from hjvin.data.cli import cli

cli()
