"""One writer a folder: ``<folder>/.lock`` names the process that writes the folder (its host,
pid and start time, so that a reused pid is not taken for the writer), and a second writer is
refused while that process lives. A lock whose process has died is stale and is taken over.

A lock from another host (a cluster job requeued on another node) cannot be checked by its pid:
it is stale once the folder's record says its run ended after the lock was taken, once an
earlier start of the same SLURM job took it (a requeued job), or once its heartbeat stops: the
holder touches the lock every :data:`HEARTBEAT_S` seconds, and a lock left untouched for
``HJVIN_LOCK_STALE_S`` seconds (default :data:`STALE_S`, 15 minutes) is taken over
(docs/configuration.md, "Clusters"). Standard library only."""

from __future__ import annotations

import json
import os
import socket
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from hjvin.core.errors import FolderRefused

LOCK = ".lock"
HEARTBEAT_S = 60.0  # how often a holder touches its lock
STALE_S = 900.0  # a lock from another host untouched this long is stale (HJVIN_LOCK_STALE_S)


def stale_after() -> float:
    """Seconds without a heartbeat after which another host's lock is stale: ``HJVIN_LOCK_STALE_S``
    where it is a positive number, else :data:`STALE_S`."""
    try:
        value = float(os.environ.get("HJVIN_LOCK_STALE_S", STALE_S))
    except ValueError:
        return STALE_S
    return value if value > 0 else STALE_S


def process_start(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, Linux's /proc), or None where that
    cannot be read: with the pid it names one process, even after the pid is reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]  # field 22: starttime
    except (OSError, IndexError):
        return None


def this_process() -> dict:
    """This process: its pid, start time and host (what tells it from any other)."""
    pid = os.getpid()
    return {"pid": pid, "start": process_start(pid), "host": socket.gethostname()}


def me() -> dict:
    """This process, as a lock names it (and its SLURM job, where it runs in one)."""
    return {**this_process(), "job": os.environ.get("SLURM_JOB_ID")}


def holds(holder: dict) -> bool:
    """True where the lock ``holder`` names this very process."""
    mine = this_process()
    return {k: holder.get(k) for k in mine} == mine


def earlier_start_of_my_job(holder: dict) -> bool:
    """True for a lock an earlier start of this SLURM job took (a requeued job keeps its job id,
    and SLURM runs one start of a job at a time: that start has ended)."""
    job = os.environ.get("SLURM_JOB_ID")
    return bool(job) and holder.get("job") == job and not holds(holder)


def alive(holder: dict) -> bool:
    """True while the process a lock names still runs (on another host: assumed so; see
    :meth:`FolderLock.stale_elsewhere`)."""
    pid = holder.get("pid")
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    if elsewhere(holder):
        return True  # cannot be checked from here
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    started = holder.get("start")
    return started is None or process_start(pid) in (None, started)


def elsewhere(holder: dict) -> bool:
    """True for a lock taken on another host."""
    return holder.get("host") not in (None, socket.gethostname())


class FolderLock:
    """The writer's lock of ``folder``, for a ``purpose`` ("training run", "evaluation") the
    refusal names. :meth:`acquire` takes it or refuses (FolderRefused, one line);
    :meth:`release` gives it back if this process holds it."""

    def __init__(self, folder: str | Path, purpose: str, record: str | None = None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK
        self.purpose = purpose
        self.record = None if record is None else self.folder / record  # the run's record
        self._beating: threading.Event | None = None

    def holder(self) -> dict:
        """The process the lock names ({} where there is no lock, or it cannot be read)."""
        try:
            holder = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}
        return holder if isinstance(holder, dict) else {}

    def mine(self) -> bool:
        held = self.holder()
        return bool(held) and holds(held)

    def acquire(self) -> bool:
        """Take the lock: True if this call took it, False if this process holds it already. A
        live other holder is refused in one line; a dead one's lock is taken over, and a folder
        that cannot be written (read-only, a file) is refused in one line too."""
        for _ in range(3):
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                if self._create():
                    self._heartbeat()
                    return True
            except OSError as err:
                why = err.strerror or type(err).__name__
                if isinstance(err, FileExistsError) or self.folder.is_file():
                    why = "a file, not a folder"
                raise FolderRefused(f"hydra.run.dir={str(self.folder)!r}: cannot be written "
                                    f"({why}); use another folder") from None
            if self.mine():
                return False
            held = self.holder()
            if held and alive(held) and not self.stale_elsewhere(held) \
                    and not earlier_start_of_my_job(held):
                since = f", since {held['since']}" if held.get("since") else ""
                host = f" on {held['host']}" if elsewhere(held) else ""
                later = (f"; taken over once its heartbeat is {stale_after():.0f} s old"
                         if host else "")
                raise FolderRefused(
                    f"hydra.run.dir={str(self.folder)!r}: another process writes this folder "
                    f"({held.get('purpose', 'a run')}, pid {held['pid']}{host}{since}); wait for "
                    f"it to end or use another folder (a stale lock is {self.path}{later})")
            self.path.unlink(missing_ok=True)  # stale: its process has died
        raise FolderRefused(f"hydra.run.dir={str(self.folder)!r}: could not take its lock "
                            f"{self.path}; another process keeps taking it")

    def _create(self) -> bool:
        """Create the lock, whole, only where none exists (a hard link: never seen empty)."""
        holder = {**me(), "purpose": self.purpose,
                  "since": datetime.now(UTC).isoformat(timespec="seconds")}
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".lock.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(holder, f)
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return False
        finally:
            os.unlink(tmp)

    def stale_elsewhere(self, held: dict) -> bool:
        """True for another host's lock whose run has ended (the folder's record was finished
        after the lock was taken) or whose heartbeat stopped :func:`stale_after` seconds ago."""
        if not elsewhere(held):
            return False
        since = held.get("since")
        if self.record is not None and isinstance(since, str):
            try:
                finished = json.loads(self.record.read_text()).get("finished")
            except (OSError, ValueError, AttributeError):
                finished = None
            if isinstance(finished, str) and finished >= since:  # both ISO times in UTC
                return True
        try:
            return time.time() - self.path.stat().st_mtime > stale_after()
        except OSError:
            return True

    def _heartbeat(self) -> None:
        """Touch the lock every :data:`HEARTBEAT_S` seconds while this process holds it."""
        self._beating = beating = threading.Event()

        def beat():
            while not beating.wait(HEARTBEAT_S):
                try:
                    os.utime(self.path)
                except OSError:
                    return

        threading.Thread(target=beat, name="hjvin-lock-heartbeat", daemon=True).start()

    def release(self) -> None:
        if self._beating is not None:
            self._beating.set()
        if self.mine():
            self.path.unlink(missing_ok=True)
