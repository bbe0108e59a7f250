"""A command whose results are complete: what is left (its log lines, the lock given back,
Hydra's teardown, Python's exit) must not be cut short by a Ctrl-C into a traceback from an
atexit callback, a complete record rewritten as "interrupted", or the start-up hook's "nothing
was written". From :func:`results_complete` on, SIGINT is only noted; the entry point's
``interruptible`` then ends in one line that names the complete record (exit 130), and a
sweep's next job gets the handler back (:func:`reopen`), raising the noted Ctrl-C there."""

from __future__ import annotations

import atexit
import signal
from pathlib import Path


class State:
    written: Path | None = None  # the record that is complete
    asked = False  # a Ctrl-C arrived after it
    previous = None  # the SIGINT handler before


def results_complete(path: Path) -> None:
    """The command's results are complete in ``path``: a Ctrl-C from here on is noted, not raised."""
    State.written, State.asked = Path(path), False
    current = signal.getsignal(signal.SIGINT)
    if current is signal.SIG_IGN or current is note:  # a job started with SIGINT ignored stays so
        return
    State.previous = current
    signal.signal(signal.SIGINT, note)
    atexit.register(ignore_at_exit)


def ignore_at_exit() -> None:
    """Python's exit: after the atexit callbacks its finalisation (torch's and numba's teardown:
    seconds) runs no Python handler, and a Ctrl-C there killed the process silently (exit -2)
    with its results complete. It is ignored there; the command exits as it would have."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def note(signum, frame) -> None:
    State.asked = True


def reopen() -> None:
    """A sweep's job ended: SIGINT as before, for the next job, and a Ctrl-C noted during this
    job's last steps raised now, where nothing of the job is left to write."""
    asked = State.asked
    if signal.getsignal(signal.SIGINT) is note:
        signal.signal(signal.SIGINT, State.previous or signal.default_int_handler)
    State.written, State.asked, State.previous = None, False, None
    if asked:
        raise KeyboardInterrupt


def late_interrupt() -> str | None:
    """The line to end with where a Ctrl-C came after the results were complete, else None."""
    if not State.asked or State.written is None:
        return None
    return f"interrupted by SIGINT after the results were complete: they are in {State.written}"
