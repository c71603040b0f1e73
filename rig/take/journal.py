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

import json
import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["COUNTED_FAULTS", "device_fault_warnings", "read_events"]

log = logging.getLogger(__name__)

#: Faults that count something, and how an operator reads them.
COUNTED_FAULTS = {
    "frames_lost": "frames lost", "motive_restart": "Motive restarted", "malformed_packets": "malformed NatNet packets",
    "foreign_datagrams": "datagrams from other senders than Motive (dropped)",
    "out_of_sequence_frames": "frames out of Motive's sequence (ignored)",
    "queue_overflows": "frames dropped by the client queue", "xrun": "audio overflows/xruns",
    "disconnect": "pulse box disconnects", "bad_lines": "garbled pulse-box lines",
}  # fmt: skip


def read_events(take_dir: str | os.PathLike[str], name: str = "events.jsonl") -> list[dict]:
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
    out += [f"the {e.get('name')} recorder did not stop the take when asked ({e.get('error')}): it was ended, its files "
            "keep every complete record it wrote" for e in events if e.get("kind") == "recorder_stop_failed"]  # fmt: skip
    out += [f"during the take: {name}: {details[(name, fault)]}" + (f" ({n} times)" if n > 1 else "")
            for (name, fault), n in sorted(began.items())]  # fmt: skip
    return out
