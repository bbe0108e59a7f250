"""Writes that must not be lost (datasets, checkpoints' companions, metrics, tables, figures):
a temporary file beside the target, renamed into place, so a reader never sees half a file.
Standard library only: the tables and figures may import it."""

from __future__ import annotations

import errno
import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def current_umask() -> int:
    """The process's umask. Linux shows it in /proc; elsewhere os.umask is the only way to read
    it, and it sets a new one, so the old one is put straight back."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def writable_dir(path: str | Path) -> Path:
    """Create folder ``path`` if needed and check that files can be made in it, so a caller can
    fail (with an OSError) before the work it means to save rather than after."""
    path = Path(path)
    if path.exists() and not path.is_dir():  # clearer than mkdir's "File exists"
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path))
    path.mkdir(parents=True, exist_ok=True)
    if not os.access(path, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
    return path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; renamed to ``path`` on success, removed on error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        # mkstemp makes the file 0600 and the rename keeps that; give it the mode any new
        # file gets (0644 under umask 022), so others may read datasets, exports and results
        os.chmod(tmp, 0o666 & ~current_umask())
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def strict_json(value):
    """``value`` with NaN and infinities as null (strict JSON has neither)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    return value


def write_json_atomic(path: str | Path, payload: dict) -> None:
    """Strict JSON (NaN as null; anything else unserialisable, e.g. a config node, as text)."""
    write_text_atomic(path, json.dumps(strict_json(payload), indent=2, default=str, allow_nan=False))
