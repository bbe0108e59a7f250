"""One writer a folder: ``<folder>/.lock`` names the process that writes the folder (its pid,
and its start time, so that a reused pid is not taken for the writer), and a second writer is
refused while that process lives. A lock whose process has died is stale and is taken over.
Standard library only."""

from __future__ import annotations

import json
import os
import socket
import tempfile
from datetime import UTC, datetime
from pathlib import Path

from hjvin.core.errors import FolderRefused

LOCK = ".lock"


def process_start(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, Linux's /proc), or None where that
    cannot be read: with the pid it names one process, even after the pid is reused."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]  # field 22: starttime
    except (OSError, IndexError):
        return None


def me() -> dict:
    """This process, as a lock names it."""
    pid = os.getpid()
    return {"pid": pid, "start": process_start(pid), "host": socket.gethostname()}


def alive(holder: dict) -> bool:
    """True while the process a lock names still runs (on another host: assumed so)."""
    pid = holder.get("pid")
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    if holder.get("host") not in (None, socket.gethostname()):
        return True  # cannot be checked from here
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    started = holder.get("start")
    return started is None or process_start(pid) in (None, started)


class FolderLock:
    """The writer's lock of ``folder``, for a ``purpose`` ("training run", "evaluation") the
    refusal names. :meth:`acquire` takes it or refuses (FolderRefused, one line);
    :meth:`release` gives it back if this process holds it."""

    def __init__(self, folder: str | Path, purpose: str):
        self.folder = Path(folder)
        self.path = self.folder / LOCK
        self.purpose = purpose

    def holder(self) -> dict:
        """The process the lock names ({} where there is no lock, or it cannot be read)."""
        try:
            holder = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}
        return holder if isinstance(holder, dict) else {}

    def mine(self) -> bool:
        held = self.holder()
        return bool(held) and {k: held.get(k) for k in ("pid", "start", "host")} == me()

    def acquire(self) -> bool:
        """Take the lock: True if this call took it, False if this process holds it already. A
        live other holder is refused in one line; a dead one's lock is taken over, and a folder
        that cannot be written (read-only, a file) is refused in one line too."""
        for _ in range(3):
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                if self._create():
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
            if held and alive(held):
                since = f", since {held['since']}" if held.get("since") else ""
                raise FolderRefused(
                    f"hydra.run.dir={str(self.folder)!r}: another process writes this folder "
                    f"({held.get('purpose', 'a run')}, pid {held['pid']}{since}); wait for it "
                    f"to end or use another folder (a stale lock is {self.path})")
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

    def release(self) -> None:
        if self.mine():
            self.path.unlink(missing_ok=True)
