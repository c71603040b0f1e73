"""Names of sessions, takes and participants, and the exclusive take directory.

Names are restricted to ``[A-Za-z0-9_-]{1,64}`` (ARCHITECTURE "The take on disk"), so a name
is always one safe path component on every OS: no separators, no ``..``, no unicode look-alikes,
no leading dot. A take directory is created exclusively; nothing is ever overwritten.

Use::

    from rig.store.names import validate_name, create_take_dir, InvalidNameError

    validate_name("participant", "P07_left")           # returns the name
    take = create_take_dir("/data/rig", "S01", "T003")  # /data/rig/S01/T003/{mocap,audio,pulse}/
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from .errors import StoreError

log = logging.getLogger(__name__)

__all__ = ["NAME_PATTERN", "TAKE_SUBDIRS", "InvalidNameError", "TakeExistsError", "create_take_dir", "validate_name"]

NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}", re.ASCII)
TAKE_SUBDIRS = ("mocap", "audio", "pulse")
_ALLOWED = "1 to 64 characters, each an ASCII letter, digit, '_' or '-'"


class InvalidNameError(StoreError, ValueError):
    """A session, take or participant name outside ``[A-Za-z0-9_-]{1,64}``."""

    def __init__(self, kind: str, name: object, reason: str) -> None:
        self.kind = kind
        self.name = name
        super().__init__(f"invalid {kind} name {name!r}: {reason}; allowed: {_ALLOWED}")


class TakeExistsError(StoreError, FileExistsError):
    """The take directory already exists (takes are never overwritten or reused)."""


def validate_name(kind: str, name: str) -> str:
    """Return ``name`` if it is a valid ``kind`` ("session", "take", "participant", ...) name.

    Raises :class:`InvalidNameError` quoting the name, saying what is wrong and what is allowed.
    """
    if not isinstance(name, str):
        raise InvalidNameError(kind, name, f"must be a str, not {type(name).__name__}")
    if NAME_PATTERN.fullmatch(name):
        return name
    if not name:
        reason = "it is empty"
    elif len(name) > 64:
        reason = f"it is {len(name)} characters long"
    else:
        bad = sorted({c for c in name if not NAME_PATTERN.fullmatch(c)})
        reason = "it contains " + ", ".join(repr(c) for c in bad)
    raise InvalidNameError(kind, name, reason)


def _fsync_dir(path: Path) -> None:
    # Makes the new directory entry itself survive a power loss (POSIX only; a no-op elsewhere).
    if os.name != "posix":
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def create_take_dir(root: str | os.PathLike[str], session: str, take: str) -> Path:
    """Create ``<root>/<session>/<take>/`` with ``mocap/``, ``audio/``, ``pulse/``; return its path.

    ``root`` must exist (a missing storage root is a configuration error, not something to
    create silently). The session directory is created if needed; the take directory must
    not exist: :class:`TakeExistsError` (a :class:`FileExistsError`) otherwise.
    """
    validate_name("session", session)
    validate_name("take", take)
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"storage root {str(root)!r} does not exist or is not a directory")
    session_dir = root / session
    new_session = not session_dir.exists()
    session_dir.mkdir(exist_ok=True)
    take_dir = session_dir / take
    try:
        take_dir.mkdir()
    except FileExistsError:
        raise TakeExistsError(
            f"take {take!r} of session {session!r} already exists at {str(take_dir)!r}; "
            "takes are never overwritten, choose a new take name"
        ) from None
    for sub in TAKE_SUBDIRS:
        (take_dir / sub).mkdir()
    _fsync_dir(take_dir)
    _fsync_dir(session_dir)
    if new_session:
        _fsync_dir(root)
    log.info("created take directory %s", take_dir)
    return take_dir
