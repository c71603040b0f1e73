"""Device faults during one take: counters that start at 0 with the take, and conditions the operator must see.

The recorders publish counters that run for their whole life (frames dropped, audio
overflows, Motive restarts, pulse-box disconnects). An operator needs them *per take*, and
needs a fault that is going on now (the pulse box unplugged, the audio stalled, a recorder
down) to be said in words, on the status line and in the take. :class:`TakeFaults` takes a
baseline of every recorder's status when the take starts and is then fed the statuses as
they come::

    >>> faults = TakeFaults({"mocap": {"kind": "mocap", "dropped": 40, "restarts": 1}})
    >>> events = faults.update({"mocap": {"kind": "mocap", "dropped": 43, "restarts": 2}}, now=12.0)
    >>> faults.counts["mocap"]["dropped"], faults.counts["mocap"]["restarts"]
    (3, 1)
    >>> [(e["recorder"], e["fault"], e["count"]) for e in events]
    [('mocap', 'frames_lost', 3), ('mocap', 'motive_restart', 1)]

Each new fault (a counter that went up, a condition that began or ended) is returned as an
event for the take's journal (``events.jsonl``, kind ``device_fault``), at most one per
recorder and fault every :data:`JOURNAL_INTERVAL_S`; finalize turns them into the take's
warnings (:func:`rig.take.journal.device_fault_warnings`), so ``rig take info`` and the
session summary show them.
A recorder that restarts (a new process, counters from 0) keeps its deltas: the baseline
follows it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

__all__ = ["COUNTERS", "JOURNAL_INTERVAL_S", "TakeFaults"]

#: Per recorder kind: status counter → the fault it counts (words for it: rig.take.journal.COUNTED_FAULTS).
COUNTERS: dict[str, dict[str, str]] = {
    "mocap": {
        "dropped": "frames_lost",
        "restarts": "motive_restart",
        "malformed": "malformed_packets",
        "foreign": "foreign_datagrams",
        "queue_overflows": "queue_overflows",
        "out_of_sequence": "out_of_sequence_frames",
    },
    "audio": {"overflows": "xrun"},
    "pulse": {"disconnects": "disconnect", "bad_lines": "bad_lines"},
}
JOURNAL_INTERVAL_S = 1.0
NO_PULSE_S = 1.0  # a pulse box silent this long is "no pulses"


def _conditions(name: str, s: Mapping[str, Any] | None) -> dict[str, str]:
    """Faults going on now, by name: what the operator must see in words."""
    if s is None:
        return {}
    out: dict[str, str] = {}
    if not (s.get("supervisor") or {}).get("alive", True):
        out["recorder_down"] = "recorder process down"
    kind = s.get("kind")
    if s.get("state") == "failed" and s.get("error"):
        out["failed"] = str(s["error"])
    if kind == "pulse":
        age = s.get("last_pulse_age_s")
        if s.get("connected") is False:
            out["disconnected"] = "pulse box disconnected"
        elif age is None or age > NO_PULSE_S:
            out["no_pulses"] = "no pulses" + (f" for {age:.1f} s" if age is not None else "")
    if kind == "audio" and s.get("device_error"):
        out["audio_stalled"] = str(s["device_error"])
    elif kind == "audio" and s.get("running") is False:
        out["stream_stopped"] = "audio stream stopped"
    if kind == "mocap" and s.get("frames") is not None and not s.get("fps"):
        out["no_frames"] = "no mocap frames"
    return out


class TakeFaults:
    """Per-take fault counters and conditions from the recorders' statuses (see the module docstring)."""

    def __init__(self, baseline: Mapping[str, Mapping[str, Any] | None]):
        self._base: dict[str, dict[str, int]] = {}
        self._last_raw: dict[str, dict[str, int]] = {}
        self._pid: dict[str, Any] = {}
        self.counts: dict[str, dict[str, int]] = {}
        self.conditions: dict[str, dict[str, str]] = {}
        self._journaled: dict[tuple[str, str], tuple[float, int]] = {}
        for name, s in baseline.items():
            self._observe_base(name, s)

    def _observe_base(self, name: str, s: Mapping[str, Any] | None) -> None:
        counters = COUNTERS.get((s or {}).get("kind", ""), {})
        raw = {k: int(s.get(k) or 0) for k in counters} if s else {}
        self._base[name] = raw
        self._last_raw[name] = dict(raw)
        self._pid[name] = (s or {}).get("pid")
        self.counts[name] = {k: 0 for k in raw}

    def update(self, statuses: Mapping[str, Mapping[str, Any] | None], now: float) -> list[dict]:
        """Take in the latest statuses; the new fault events to journal."""
        events: list[dict] = []
        for name, s in statuses.items():
            if s is None:
                continue
            kind = s.get("kind", "")
            counters = COUNTERS.get(kind, {})
            if name not in self._base or not self._base[name] and counters:
                self._observe_base(name, s)
            pid = s.get("pid")
            raw = {k: int(s.get(k) or 0) for k in counters}
            if pid is not None and self._pid.get(name) is not None and pid != self._pid[name]:
                # a restarted recorder counts from 0 again: carry what the take had so far
                self._base[name] = {k: -self.counts[name].get(k, 0) for k in counters}
                self._pid[name] = pid
            self._pid.setdefault(name, pid)
            self._last_raw[name] = raw
            counts = {k: max(0, raw[k] - self._base[name].get(k, 0)) for k in counters}
            for key, value in counts.items():
                before = self.counts.get(name, {}).get(key, 0)
                if value > before:
                    fault = counters[key]
                    events += self._journal(name, fault, value, now, f"{value} in this take")
            self.counts[name] = counts
            current = _conditions(name, s)
            previous = self.conditions.get(name, {})
            for fault, text in current.items():
                if fault not in previous:
                    events += self._journal(name, fault, 1, now, text, force=True)
            for fault in previous:
                if fault not in current:
                    events += self._journal(name, f"{fault}_ended", 1, now, f"{previous[fault]}: over", force=True)
            self.conditions[name] = current
        return events

    def _journal(self, name: str, fault: str, count: int, now: float, detail: str, force: bool = False) -> list[dict]:
        last = self._journaled.get((name, fault))
        if not force and last is not None and now - last[0] < JOURNAL_INTERVAL_S:
            return []
        self._journaled[(name, fault)] = (now, count)
        return [{"recorder": name, "fault": fault, "count": int(count), "detail": detail}]

    def status(self) -> dict[str, dict]:
        """Per recorder: ``{"counts": {...}, "conditions": {...}}``, for the status line."""
        names = set(self.counts) | set(self.conditions)
        return {
            n: {"counts": dict(self.counts.get(n, {})), "conditions": dict(self.conditions.get(n, {}))}
            for n in sorted(names)
        }
