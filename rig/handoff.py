"""The consumer side of the take hand-off: catch up from the spool, then follow ``take.ready``.

The coordinator spools every take that finalizes ``ready`` or ``recovered`` into
``<root>/spool`` and announces it as ``take.ready`` (:mod:`rig.bus.handoff`). A consumer —
feature extraction, a backup job, the synthesis-data builder — runs as::

    from rig.handoff import TakeConsumer
    from rig.take.aligned import TakeNotReadyError

    consumer = TakeConsumer("/data/rig", "tcp://127.0.0.1:5702", name="features")
    for entry in consumer.iter_ready():          # the backlog first, then live take.ready, forever
        try:
            take = consumer.open(entry)          # an AlignedTake
        except TakeNotReadyError as exc:         # not ready (any more), or failing verification
            log.warning("skipping %s: %s", entry["name"], exc)
            consumer.ack(entry["name"])          # or leave it pending to retry on the next start
            continue
        handle(take)
        consumer.ack(entry["name"])              # only this consumer's acknowledgement

    consumer.pending()                           # what this consumer has not acknowledged yet
    consumer.close()                             # (or use it as a context manager)

Delivery is at least once, deduplicated by entry ``name`` within one :meth:`iter_ready`:
a take that is in the spool *and* heard live is yielded once. What is yielded is the spool
entry (``name``, ``take_path``, ``manifest``, ``t_wall_ns``, ``t_mono_ns``, ``seq``), or the
message itself when its publisher keeps no spool.

Per-consumer acknowledgement. :class:`rig.bus.handoff.Spool` has one acknowledgement for
everybody (``pending/`` → ``acked/``), which cannot serve two consumers. A
:class:`TakeConsumer` therefore never moves the shared entries; it reads both ``pending/``
and ``acked/`` (the spool's documented layout) and keeps its own markers::

    <root>/spool/consumers/<name>/acked/<entry name>.json   {"name", "entry_t_wall_ns", "acked_wall_ns"}

written atomically (temporary file, fsync, rename). A marker acknowledges the entry *as it
was spooled*: when the coordinator spools the same take again (``rig take recover`` of a
take that had failed), the entry's ``t_wall_ns`` changes and the take is pending again for
every consumer. A consumer name seen for the first time has the whole spool history
pending; :meth:`ack_all` starts it from now instead. Single-consumer tools that use
:meth:`Spool.ack <rig.bus.handoff.Spool.ack>` keep working: their global ack is not ours.

Live messages: the subscription is opened in the constructor, before the spool is read, so
a take finalized while the backlog is replayed is heard (PUB/SUB drops what is sent before
the connection is up; the spool covers that). Every ``rescan_s`` seconds the spool is
listed again, so takes are found even when ``take.ready`` cannot be heard at all (the
coordinator could not bind the endpoint; ``endpoint=None``).

Floor 3: imports :mod:`rig.bus` and :mod:`rig.take` only.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rig.bus.curve import ClientCurve
from rig.bus.errors import BusError
from rig.bus.handoff import HandoffSubscriber, SpoolError, validate_name
from rig.bus.messages import TAKE_READY
from rig.take.aligned import AlignedTake, TakeNotReadyError, open_aligned
from rig.store.atomic import write_json_atomic
from rig.take import TakeError

__all__ = ["TakeConsumer"]

log = logging.getLogger(__name__)

Entry = dict[str, Any]


class TakeConsumer:
    """One named consumer of the hand-off of the rig whose storage root is ``root``.

    ``endpoint`` is the coordinator's hand-off PUB (``config.bus.handoff``; ``None``: the spool
    only); ``curve`` the client keys when it is not on this host. See the module docstring.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        endpoint: str | None = None,
        *,
        name: str = "features",
        curve: ClientCurve | None = None,
        rescan_s: float = 5.0,
    ) -> None:
        self.name = validate_name(name)
        self.spool_root = Path(root) / "spool"
        self.endpoint = endpoint
        self.rescan_s = float(rescan_s)
        self._acked = self.spool_root / "consumers" / self.name / "acked"
        try:
            self._acked.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SpoolError(f"cannot create consumer {self.name}'s acknowledgements in {self._acked}: {exc}") from exc
        self._sub = HandoffSubscriber(endpoint, (TAKE_READY,), curve=curve) if endpoint is not None else None

    # ------------------------------------------------------------------ the spool

    def entries(self) -> list[Entry]:
        """Every entry in the spool, acknowledged globally or not, oldest first."""
        found: dict[str, Entry] = {}
        for sub in ("acked", "pending"):  # pending last: a take spooled again wins over its old copy
            for path in (self.spool_root / sub).glob("*.json"):
                entry = _read_entry(path)
                if entry is not None:
                    found[entry["name"]] = entry
        return sorted(found.values(), key=_age)

    def pending(self) -> list[Entry]:
        """The spool entries this consumer has not acknowledged (as spooled now), oldest first."""
        return [e for e in self.entries() if not self._is_acked(e)]

    def acked(self) -> list[str]:
        """The names this consumer has acknowledged (in any version of their entry)."""
        return sorted(p.stem for p in self._acked.glob("*.json"))

    def ack(self, name: str) -> None:
        """Acknowledge ``name`` for this consumer only. Idempotent; :class:`KeyError` if the spool has no such entry."""
        validate_name(name)
        entry = self._entry(name)
        if entry is None:
            raise KeyError(f"no spool entry {name!r} in {self.spool_root}")
        marker = {"name": name, "entry_t_wall_ns": entry.get("t_wall_ns"), "acked_wall_ns": time.time_ns()}
        _write_atomic(self._acked / f"{name}.json", marker)
        log.info("consumer %s acknowledged take %s", self.name, name)

    def ack_all(self) -> list[str]:
        """Acknowledge everything pending now (a new consumer that should start from here); the names."""
        names = [e["name"] for e in self.pending()]
        for name in names:
            self.ack(name)
        return names

    def _entry(self, name: str) -> Entry | None:
        for sub in ("pending", "acked"):
            entry = _read_entry(self.spool_root / sub / f"{name}.json")
            if entry is not None:
                return entry
        return None

    def _is_acked(self, entry: Entry) -> bool:
        try:
            marker = json.loads((self._acked / f"{entry['name']}.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            return False
        except (OSError, ValueError) as exc:
            log.warning(
                "consumer %s: unreadable acknowledgement of %s (%s): treated as not acknowledged",
                self.name,
                entry["name"],
                exc,
            )
            return False
        return isinstance(marker, dict) and marker.get("entry_t_wall_ns") == entry.get("t_wall_ns")

    # ------------------------------------------------------------------ delivery

    def iter_ready(self, timeout: float | None = None) -> Iterator[Entry]:
        """The pending entries, then each new take as it is announced (or found in the spool).

        Ends when nothing new has come for ``timeout`` seconds (``None``: never). Each name is
        yielded once per call, unless it is spooled again meanwhile.
        """
        yielded: dict[str, Any] = {}  # name -> the t_wall_ns of the entry version yielded

        def fresh(entry: Entry) -> bool:
            key = entry.get("t_wall_ns")
            if entry["name"] in yielded and yielded[entry["name"]] == key:
                return False
            yielded[entry["name"]] = key
            return True

        for entry in self.pending():
            if fresh(entry):
                yield entry
        idle_since = time.monotonic()
        next_scan = time.monotonic() + self.rescan_s
        while timeout is None or time.monotonic() - idle_since < timeout:
            wait = next_scan - time.monotonic()
            if timeout is not None:
                wait = min(wait, timeout - (time.monotonic() - idle_since))
            for entry in self.receive(max(0.0, wait)):
                if fresh(entry):
                    idle_since = time.monotonic()
                    yield entry
            if time.monotonic() >= next_scan:
                next_scan = time.monotonic() + self.rescan_s
                for entry in self.pending():
                    if fresh(entry):
                        idle_since = time.monotonic()
                        yield entry

    def receive(self, wait: float) -> list[Entry]:
        """What one live ``take.ready`` brings within ``wait`` s: its spool entry (or the message), unless acknowledged.

        The building block of :meth:`iter_ready` for a consumer with its own loop: ``[]`` when
        nothing came (or without a subscription, after sleeping ``wait``). It does not list the
        spool; :meth:`pending` does.
        """
        if self._sub is None:
            time.sleep(wait)
            return []
        try:
            got = self._sub.receive(timeout=wait)
        except BusError as exc:
            log.warning("consumer %s: take.ready subscription failed (%s); the spool is still scanned", self.name, exc)
            time.sleep(wait)
            return []
        if got is None:
            return []
        message = got[1]
        try:
            name = validate_name(message.get("name"))
        except ValueError as exc:
            log.warning("consumer %s: ignored a take.ready without a valid name: %s", self.name, exc)
            return []
        entry = self._entry(name)
        if entry is None:  # a publisher without a spool: the message is all there is
            return [message]
        return [] if self._is_acked(entry) else [entry]

    # ------------------------------------------------------------------ takes

    def open(self, entry: Entry) -> AlignedTake:
        """The take of ``entry`` as an :class:`~rig.take.aligned.AlignedTake`.

        :class:`~rig.take.aligned.TakeNotReadyError` (with the reason) when the take is not
        ``ready``/``recovered``, fails verification, or is not there any more.
        """
        name, path = entry.get("name"), entry.get("take_path")
        if not isinstance(path, str) or not path:
            raise TakeNotReadyError(f"spool entry {name!r} names no take_path")
        try:
            return open_aligned(path)
        except TakeNotReadyError:
            raise
        except TakeError as exc:
            raise TakeNotReadyError(f"take {name} ({path}) cannot be opened: {exc}") from exc

    def close(self) -> None:
        if self._sub is not None:
            self._sub.close()
            self._sub = None

    def __enter__(self) -> "TakeConsumer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"TakeConsumer({str(self.spool_root.parent)!r}, {self.endpoint!r}, name={self.name!r})"


def _age(entry: Entry) -> tuple[int, str]:
    stamp = entry.get("t_wall_ns")
    return (stamp if isinstance(stamp, int) else 0, entry["name"])


def _read_entry(path: Path) -> Entry | None:
    """A spool entry file, or ``None`` (missing, or unreadable: logged)."""
    try:
        validate_name(path.stem)
    except ValueError:
        return None  # not an entry's file name (the spool itself skips these silently)
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(entry, dict) or entry.get("name") != path.stem:
            raise ValueError("not an entry of this name")
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("skipping unreadable spool entry %s: %s", path, exc)
        return None
    return entry


def _write_atomic(path: Path, obj: dict[str, Any]) -> None:
    try:
        write_json_atomic(path, obj, indent=None)
    except OSError as exc:
        raise SpoolError(f"cannot write {path}: {exc}") from exc
