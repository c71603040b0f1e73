"""Hand-off of finished takes: a ``take.ready`` message plus a spool a late consumer reads.

The coordinator, when a take is finalized::

    >>> from rig.bus.handoff import HandoffPublisher, Spool
    >>> pub = HandoffPublisher("tcp://127.0.0.1:5702", spool="/data/rig/spool")   # doctest: +SKIP
    >>> pub.publish_ready("/data/rig/takes/s01_t003", manifest)                  # doctest: +SKIP

A consumer (the feature extractor, a backup job) catches up on what it missed while it
was down, then listens; it acknowledges each take once it has handled it::

    >>> from rig.bus.handoff import HandoffSubscriber, Spool
    >>> spool, sub = Spool("/data/rig/spool"), HandoffSubscriber("tcp://127.0.0.1:5702")  # doctest: +SKIP
    >>> for entry in spool.pending():                                            # doctest: +SKIP
    ...     handle(entry); spool.ack(entry["name"])
    >>> while (msg := sub.receive(timeout=1.0)) is not None:                     # doctest: +SKIP
    ...     handle(msg[1]); spool.ack(msg[1]["name"])

Delivery is at least once: a take can arrive both from the spool and as a message, so
consumers key on ``name``; :meth:`Spool.ack` is idempotent. A spool entry and a
``take.ready`` payload have the same fields: ``name``, ``take_path``, ``manifest``,
``t_wall_ns``, ``t_mono_ns``, ``seq``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from rig.store.atomic import write_bytes_atomic

from .curve import ClientCurve, ServerCurve
from .errors import BusError, BusMessageError
from .messages import TAKE_READY
from .status import TopicPublisher, TopicSubscriber

__all__ = ["HandoffPublisher", "HandoffSubscriber", "Spool", "SpoolError", "validate_name"]

log = logging.getLogger(__name__)

_NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,128}")


class SpoolError(BusError, OSError):
    """A spool entry could not be written or read."""


def validate_name(name: Any) -> str:
    """``name`` if it is a take/spool name (1–128 of ``A-Z a-z 0-9 _ -``), else :class:`ValueError`."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"name {name!r} must be 1-128 characters of A-Z, a-z, 0-9, '_' and '-'")
    return name


class Spool:
    """A directory of ready takes: ``pending/<name>.json`` until acknowledged, then ``acked/<name>.json``.

    Entries are written atomically (a temporary file, fsync, :func:`os.replace`), so a
    reader never sees half an entry, even after a crash.
    """

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self._pending = self.root / "pending"
        self._acked = self.root / "acked"
        try:
            self._pending.mkdir(parents=True, exist_ok=True)
            self._acked.mkdir(exist_ok=True)
        except OSError as exc:
            raise SpoolError(f"cannot create the spool at {self.root}: {exc}") from exc

    def add(self, entry: Mapping[str, Any]) -> Path:
        """Write ``entry`` (which has a valid ``name``) as pending; returns its path. Re-adding replaces it."""
        name = validate_name(entry.get("name"))
        try:
            data = json.dumps(dict(entry), allow_nan=False, indent=1, sort_keys=True).encode("utf-8")
        except (TypeError, ValueError) as exc:
            raise BusMessageError("manifest", f"not JSON-serializable ({exc})") from None
        path = self._pending / f"{name}.json"
        try:
            write_bytes_atomic(path, data)
        except OSError as exc:
            raise SpoolError(f"cannot write spool entry {name}: {exc}") from exc
        (self._acked / f"{name}.json").unlink(missing_ok=True)  # ready again: pending again
        log.info("spooled take %s", name)
        return path

    def pending(self) -> list[dict[str, Any]]:
        """The entries not yet acknowledged, oldest first (unreadable ones are logged and skipped)."""
        entries = []
        for path in self._pending.glob("*.json"):
            if not _NAME_RE.fullmatch(path.stem):
                continue
            try:
                entry = json.loads(path.read_text(encoding="utf-8"))
                if not isinstance(entry, dict) or entry.get("name") != path.stem:
                    raise ValueError("not an entry of this name")
            except (OSError, ValueError) as exc:
                log.warning("skipping unreadable spool entry %s: %s", path, exc)
                continue
            entries.append(entry)
        entries.sort(key=lambda e: (e.get("t_wall_ns") if isinstance(e.get("t_wall_ns"), int) else 0, e["name"]))
        return entries

    def ack(self, name: str) -> None:
        """Mark ``name`` handled. Acknowledging twice is fine; an unknown name is :class:`KeyError`."""
        validate_name(name)
        src, dst = self._pending / f"{name}.json", self._acked / f"{name}.json"
        try:
            os.replace(src, dst)
        except FileNotFoundError:
            if dst.exists():
                return
            raise KeyError(f"no spool entry {name!r} in {self.root}") from None
        except OSError as exc:
            raise SpoolError(f"cannot acknowledge spool entry {name}: {exc}") from exc
        log.info("acknowledged take %s", name)

    def acked(self) -> list[str]:
        """The names acknowledged so far."""
        return sorted(p.stem for p in self._acked.glob("*.json"))


class HandoffPublisher(TopicPublisher):
    """Publishes ``take.ready`` on ``endpoint`` and, with ``spool``, records each take there first."""

    prefix = "take."

    def __init__(
        self, endpoint: str, *, spool: Spool | str | os.PathLike[str] | None = None, curve: ServerCurve | None = None
    ) -> None:
        self.spool = spool if isinstance(spool, Spool) or spool is None else Spool(spool)
        super().__init__(endpoint, curve=curve)

    def publish_ready(self, take_path: str, manifest: Mapping[str, Any], *, name: str | None = None) -> dict[str, Any]:
        """Announce the finalized take at ``take_path``; returns the message as sent.

        ``name`` defaults to the take directory's name and must match ``[A-Za-z0-9_-]+``.
        The spool entry is written before the message goes out, so a consumer that
        hears the message can always find the entry too.
        """
        if not isinstance(take_path, (str, os.PathLike)):
            raise BusMessageError("take_path", f"must be a path string, not {type(take_path).__name__}")
        take_path = os.fspath(take_path)
        name = validate_name(Path(take_path).name if name is None else name)
        if not isinstance(manifest, Mapping):
            raise BusMessageError("manifest", f"must be a mapping, not {type(manifest).__name__}")
        payload = {"name": name, "take_path": take_path, "manifest": dict(manifest)}
        if self.spool is not None:
            # Stamped here too so the spool entry matches the message (the message's stamps are the publisher's).
            self.spool.add(
                {
                    **payload,
                    "t_wall_ns": time.time_ns(),
                    "t_mono_ns": time.monotonic_ns(),
                    "seq": self._seq.get(TAKE_READY, 0),
                }
            )
        return self._publish(TAKE_READY, payload)


class HandoffSubscriber(TopicSubscriber):
    """Receives ``take.ready`` messages."""

    def __init__(
        self, endpoint: str, topics: Iterable[str] = (TAKE_READY,), *, curve: ClientCurve | None = None
    ) -> None:
        super().__init__(endpoint, topics, curve=curve)
