"""One coordinator per storage root: an exclusive ``flock`` on ``<root>/.coordinator.lock``.

Also the takes a coordinator that died left in state ``recording`` under a root
(:func:`abandoned_takes`), which the next coordinator on that root lists.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path

from rig.store.layout import take_dirs
from rig.take import TakeError, read_manifest

from .errors import CoordinatorError, RootLockedError

__all__ = ["LOCK_FILE", "RootLock", "abandoned_takes"]

log = logging.getLogger(__name__)

LOCK_FILE = ".coordinator.lock"


class RootLock:
    """An exclusive lock on a storage root (``<root>/.coordinator.lock``, ``flock``).

    The file holds the holder's pid, host and start time, so a refusal can say who holds it.
    The kernel drops the lock when the holder dies, however it dies.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.path = self.root / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> "RootLock":
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise CoordinatorError(f"storage root {str(self.root)!r} is not usable: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
            os.close(fd)
            raise RootLockedError(
                f"storage root {str(self.root)!r} is in use by another coordinator ({holder or 'unknown holder'}); "
                "stop it first, or give this one another root"
            ) from None
        try:
            text = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since_utc_ns": time.time_ns()})
            os.ftruncate(fd, 0)
            os.pwrite(fd, text.encode() + b"\n", 0)
        except OSError as exc:  # a full disk still lets us hold the lock; the holder line is a courtesy
            log.warning("could not write %s: %s", self.path, exc)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def abandoned_takes(root: Path) -> list[str]:
    """Takes under ``root`` still in state ``recording`` (their coordinator died)."""
    out = []
    for take_dir in take_dirs(root, depth=2):
        try:
            if read_manifest(take_dir)["state"] == "recording":
                out.append(str(take_dir))
        except TakeError:
            continue
    return out
