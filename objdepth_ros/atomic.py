"""Atomic file writes: a file appears complete under its name or not at all, and a failed write leaves
nothing behind (no half-written file, no temporary file).

The data goes to a hidden temporary sibling (same folder, so `os.replace` is an atomic rename on the same
file system; same suffix, so writers that choose a format by it still work), which replaces the target
only after the writer finished. The temporary file is opened by the writer in the usual way, so the
user's umask applies (tempfile.mkstemp would make it 0600).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path, fsync: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write `path`'s content to; on success it replaces `path`, on any error
    (or KeyboardInterrupt) it is removed and the old `path`, if any, is untouched.

    `fsync`: flush the file to disk before the rename (checkpoints: survive a power cut, not just a crash).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{secrets.token_hex(4)}.partial{path.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer did not create {tmp} for {path}")
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes, fsync: bool = False) -> Path:
    """Write `data` to `path` atomically; returns `path`."""
    with atomic_path(path, fsync) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically; returns `path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
