"""A file's content as a name: its SHA-256, read in chunks. What a run locks where it names a
file it depends on but does not own (a stage-2 run's source VIN, the stage-1 cache's entries),
so that a file replaced under the same name is told apart. Standard library only."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of the file at ``path``, in hex (an OSError where it cannot be read)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@functools.cache
def source_sha256() -> str:
    """The SHA-256 of the package's own Python source (every ``hjvin/**/*.py``, by relative path
    and content): what a cache keyed on the code must hold beside the commit, since a tree with
    uncommitted changes has the commit of the one without them."""
    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()
