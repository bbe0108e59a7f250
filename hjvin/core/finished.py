"""The signals that end a command, around its whole life: SIGTERM ends it as Ctrl-C does (a
:class:`Terminated` raised where it is, so that a claimed folder and its lock are cleaned up at
exit, never left behind by a silent kill), and once its results are complete what is left (its
log lines, the lock given back, Hydra's teardown, Python's exit) is not cut short into a
traceback from an atexit callback, a complete record rewritten as "interrupted", or the start-up
hook's "nothing was written". From :func:`results_complete` on, SIGINT and SIGTERM are only
noted; the entry point's ``interruptible`` then ends in one line that names the complete record,
and a sweep's next job gets the handlers back (:func:`reopen`), raising the noted signal there."""

from __future__ import annotations

import atexit
import signal
from pathlib import Path

SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's stop, ``kill``), raised where the command is, so that it ends as
    Ctrl-C does: a record that says "interrupted", its lock given back, one line."""


class State:
    terminated: str | None = None  # "SIGTERM" once on_sigterm raised in this job
    written: Path | None = None  # the record that is complete
    asked: str | None = None  # the signal that arrived after it
    previous: dict = {}  # the handlers before


def on_sigterm(signum, frame) -> None:
    State.terminated = "SIGTERM"
    raise Terminated("SIGTERM")


def signalled() -> str | None:
    """"SIGTERM" once :func:`on_sigterm` has raised: an exception other than Terminated after
    it (numba's cache loader turns one raised inside a generator into "RuntimeError: generator
    raised StopIteration") is the signal's doing, not a failure of the code."""
    return State.terminated


def clear_signalled() -> None:
    """A new job (a sweep's next, a test's next command in one process): no SIGTERM yet."""
    State.terminated = None


def signal_name(err: BaseException) -> str:
    """The signal behind a KeyboardInterrupt: SIGTERM for :class:`Terminated`, else SIGINT."""
    return "SIGTERM" if isinstance(err, Terminated) else "SIGINT"


def results_complete(path: Path) -> None:
    """The command's results are complete in ``path``: SIGINT and SIGTERM from here on are noted,
    not raised (a signal a job started with ignored stays ignored)."""
    State.written, State.asked = Path(path), None
    for sig in SIGNALS:
        current = signal.getsignal(sig)
        if current is signal.SIG_IGN or current is note:
            continue
        State.previous[sig] = current
        signal.signal(sig, note)
    atexit.unregister(ignore_at_exit)  # once, however many jobs: and the first to run at exit
    atexit.register(ignore_at_exit)


def note(signum, frame) -> None:
    State.asked = signal.Signals(signum).name


def ignore_at_exit() -> None:
    """Python's exit: after the atexit callbacks its finalisation (torch's and numba's teardown:
    seconds) runs no Python handler, and a signal there killed the process silently (exit -2 or
    -15) with its results complete. They are ignored there; the command exits as it would have."""
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def reopen() -> None:
    """A sweep's job ended: SIGINT and SIGTERM as before, for the next job, and a signal noted
    during this job's last steps raised now, where nothing of the job is left to write."""
    asked = State.asked
    for sig, previous in State.previous.items():
        if signal.getsignal(sig) is note:
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
    State.written, State.asked, State.previous = None, None, {}
    if asked == "SIGTERM":
        raise Terminated("SIGTERM")
    if asked:
        raise KeyboardInterrupt


def give_back(sig: int, previous, mine) -> None:
    """Put ``previous`` back as ``sig``'s handler where ``mine`` is still the one installed:
    after :func:`results_complete` the noting handler stays until the command ends."""
    if signal.getsignal(sig) == mine:  # ==: a bound method is a new object at each access
        signal.signal(sig, previous if previous is not None else signal.SIG_DFL)


def noted() -> str | None:
    """The signal noted after the results were complete, or None."""
    return State.asked if State.written is not None else None


def late_interrupt(name: str | None = None) -> str | None:
    """The line to end with where a signal (``name``, else the one noted) came after the results
    were complete, else None."""
    name = name or State.asked
    if not name or State.written is None:
        return None
    return f"interrupted by {name} after the results were complete: they are in {State.written}"
