"""Atomic writes and checksums: one policy for every file that must never be seen half-written.

The policy (crash-safe on a POSIX file system): the content goes to a temporary sibling
created exclusively (``.<name>.<random>.tmp``, so two writers never share one), is flushed
and ``fsync``'ed, renamed over the target with :func:`os.replace`, and the folder is
``fsync``'ed so that the rename itself survives a power cut. A reader sees the old file or
the new one, never a part; a failed write removes its temporary file and leaves the old
one. New files take the mode the process's umask gives (the access policy,
:mod:`rig.store.access`), or ``mode`` when one is given (key files: 0600).

Use::

    write_json_atomic(take / MANIFEST, manifest)               # indent 2, no NaN
    write_text_atomic(path, "text\\n", mode=0o600)
    with atomic_file(path) as f:                               # any binary writer
        np.savez(f, **arrays)
    sha256_file(path)                                          # hex digest, read in 1 MiB blocks
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from rig.store.access import match_umask

__all__ = [
    "atomic_file",
    "fsync_dir",
    "sha256_file",
    "stat_key",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]

_BLOCK = 1 << 20


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Push a folder's entries (a rename, a new file) to disk; a no-op where folders cannot be opened."""
    if os.name != "posix":
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str], *, mode: int | None = None) -> Iterator[IO[bytes]]:
    """A binary file that replaces ``path`` when the block ends without an exception (see module docstring)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if mode is None:
            match_umask(fd)
        else:
            os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            fd = -1
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, *, mode: int | None = None) -> None:
    """Replace ``path`` with ``data`` atomically."""
    with atomic_file(path, mode=mode) as f:
        f.write(data)


def write_text_atomic(path: str | os.PathLike[str], text: str, *, mode: int | None = None) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically."""
    write_bytes_atomic(path, text.encode("utf-8"), mode=mode)


def write_json_atomic(
    path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2, sort_keys: bool = False, mode: int | None = None
) -> None:
    """Replace ``path`` with ``obj`` as JSON and a final newline; NaN and infinities are refused (ValueError)."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"
    write_text_atomic(path, text, mode=mode)


def sha256_file(path: str | os.PathLike[str], limit: int | None = None) -> str:
    """The SHA-256 of a file (of its first ``limit`` bytes when given), as a hex string."""
    digest = hashlib.sha256()
    left = limit
    with open(path, "rb") as f:
        while left is None or left > 0:
            chunk = f.read(_BLOCK if left is None else min(_BLOCK, left))
            if not chunk:
                break
            digest.update(chunk)
            if left is not None:
                left -= len(chunk)
    return digest.hexdigest()


def stat_key(path: str | os.PathLike[str]) -> tuple[int, int, int] | None:
    """What identifies a file's present content cheaply (inode, size, mtime in ns); None if it is gone.

    A result computed from a file (a checksum, decoded edges) is still valid while its key is unchanged.
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)
