"""Lines for the job's log file alone (Hydra's ``train.log``, ``evaluate.log``): what the console
has printed already, such as the results table, kept with the run. Standard library only."""

from __future__ import annotations

import logging


def to_log_file(text: str, name: str = "hjvin") -> None:
    """Write ``text`` (one record, any number of lines) to every file handler of the root logger,
    and to no console."""
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(logging.LogRecord(name, logging.INFO, __file__, 0, text, None, None))
