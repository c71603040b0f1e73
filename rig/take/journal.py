"""A take's journal (``events.jsonl``) read back, and what its device-fault events say to an operator.

The journal is append-only, one JSON object a line (:class:`rig.take.lifecycle.Take.event`
writes it); a line cut short by a crash is skipped, not fatal::

    >>> events = read_events(take_dir)                          # doctest: +SKIP
    >>> device_fault_warnings(events)                           # doctest: +SKIP
    ['during the take: mocap: Motive restarted: 1', 'during the take: pulse: pulse box disconnected']

``device_fault`` events (``recorder``, ``fault``, ``count``, ``detail``) are written by the
coordinator while a take records (:mod:`rig.coordinator.take_faults`): a counter's fault
(``count`` is the running total for the take, the largest one counts) or a condition
(``detail`` says it in words; ``<fault>_ended`` when it is over).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from rig.store.layout import JOURNAL

__all__ = ["COUNTED_FAULTS", "append_event", "device_fault_warnings", "event_line", "read_events", "utc_text"]

log = logging.getLogger(__name__)

#: Faults that count something, and how an operator reads them.
COUNTED_FAULTS = {
    "frames_lost": "frames lost",
    "motive_restart": "Motive restarted",
    "malformed_packets": "malformed NatNet packets",
    "foreign_datagrams": "datagrams from other senders than Motive (dropped)",
    "out_of_sequence_frames": "frames out of Motive's sequence (ignored)",
    "queue_overflows": "frames dropped by the client queue",
    "xrun": "audio overflows/xruns",
    "disconnect": "pulse box disconnects",
    "bad_lines": "garbled pulse-box lines",
}


def utc_text(ns: int) -> str:
    """A UTC time in ns since the epoch as ISO 8601 text, as the manifest and the journal write times."""
    return _dt.datetime.fromtimestamp(ns / 1e9, _dt.timezone.utc).isoformat()


def event_line(kind: str, **fields: Any) -> str:
    """One journal line: ``{"utc", "host_ns", "kind", **fields}`` as JSON (values JSON cannot hold as text)."""
    entry = {"utc": utc_text(time.time_ns()), "host_ns": time.perf_counter_ns(), "kind": str(kind), **fields}
    return json.dumps(entry, default=str)


def append_event(take_dir: str | os.PathLike[str], kind: str, **fields: Any) -> None:
    """Append one event to a take's journal, flushed (for a take no :class:`rig.take.lifecycle.Take` holds open)."""
    with open(Path(take_dir) / JOURNAL, "a", encoding="utf-8") as f:
        f.write(event_line(kind, **fields) + "\n")
        f.flush()


def read_events(take_dir: str | os.PathLike[str], name: str = JOURNAL) -> list[dict]:
    """Every readable event of the journal, in order (a torn or garbled line is logged and skipped)."""
    path = Path(take_dir) / name
    out: list[dict] = []
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return out
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except json.JSONDecodeError as exc:
            log.warning("%s:%d: unreadable journal line skipped (%s)", path, number, exc.msg)
            continue
        if isinstance(entry, dict):
            out.append(entry)
    return out


def device_fault_warnings(events: Iterable[Mapping[str, Any]]) -> list[str]:
    """One warning per recorder and fault that happened during the take (and per recorder that failed to stop)."""
    events = list(events)
    counts: dict[tuple[str, str], int] = {}
    began: dict[tuple[str, str], int] = {}
    details: dict[tuple[str, str], str] = {}
    for e in events:
        if e.get("kind") != "device_fault":
            continue
        key = (str(e.get("recorder")), str(e.get("fault")))
        if key[1].endswith("_ended"):
            continue
        if key[1] in COUNTED_FAULTS:
            counts[key] = max(counts.get(key, 0), int(e.get("count") or 0))
        else:
            began[key] = began.get(key, 0) + 1
            details.setdefault(key, str(e.get("detail") or key[1]))
    out = [f"during the take: {name}: {COUNTED_FAULTS[fault]}: {n}" for (name, fault), n in sorted(counts.items()) if n]
    # a recorder that did not answer the stop was ended: its files hold what it wrote until then
    out += [
        f"the {e.get('name')} recorder did not stop the take when asked ({e.get('error')}): it was ended, its files "
        "keep every complete record it wrote"
        for e in events
        if e.get("kind") == "recorder_stop_failed"
    ]
    out += [
        f"during the take: {name}: {details[(name, fault)]}" + (f" ({n} times)" if n > 1 else "")
        for (name, fault), n in sorted(began.items())
    ]
    return out
