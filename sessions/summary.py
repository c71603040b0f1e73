"""A session's summary: its takes, their durations, sync verdicts, verification and warnings.

Built from the session journal and the takes as they are on disk (:func:`summarize`), so it
reads the same whether the session just finished, was aborted, or is looked at days later.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.take import TakeError, read_manifest, verify
from rig.take.verdict import format_bound

from .journal import JOURNAL_FILE, JournalState, read_entries

__all__ = ["GOOD_VERDICTS", "SessionSummary", "TakeRow", "summarize", "take_facts"]

GOOD_VERDICTS = ("locked",)  # rig.take.syncmap.VERDICTS: "degraded" and "unlocked" ask for a look


@dataclass
class TakeRow:
    unit: str
    take: str
    state: str
    duration_s: float | None
    verdict: str | None
    verified: bool | None
    warnings: list[str]
    note: str = ""
    bound_s: float | None = None

    @property
    def quality(self) -> str:
        if self.state not in ("ready", "recovered") or self.verified is False:
            return "BAD"
        if self.verdict not in GOOD_VERDICTS or self.warnings or self.state == "recovered":
            return "check"
        return "good"


@dataclass
class SessionSummary:
    """Takes, durations, quality verdicts and warnings of a session, from its journal and takes."""

    session: str
    path: Path
    takes: list[TakeRow]
    calibration: dict[str, str]
    skipped: list[str]
    pending: list[str]
    warnings: list[str] = field(default_factory=list)
    finished: bool = False

    def lines(self) -> list[str]:
        state = "finished" if self.finished else f"{len(self.pending)} unit(s) to go"
        out = [f"session {self.session} ({self.path}): {state}"]
        for participant, text in self.calibration.items():
            out.append(f"  calibration {participant}: {text}")
        for row in self.takes:
            duration = "-" if row.duration_s is None else f"{row.duration_s:6.1f} s"
            bound = f" (≤ {format_bound(row.bound_s)})" if row.verdict and row.bound_s is not None else ""
            out.append(
                f"  {row.quality:5s} {row.take:34s} {row.state:9s} {duration:>8s}  sync {row.verdict or '-'}{bound}"
                + ("" if row.verified is None else "  verified" if row.verified else "  VERIFY FAILED")
                + (f"  ({row.note})" if row.note else "")
            )
            out += [f"        warning: {w}" for w in row.warnings]
        out += [f"  skipped {u}" for u in self.skipped]
        out += [f"  to do   {u}" for u in self.pending]
        out += [f"  warning {w}" for w in self.warnings]
        total = sum(r.duration_s or 0.0 for r in self.takes)
        good = sum(r.quality == "good" for r in self.takes)
        out.append(f"  {len(self.takes)} take(s), {total / 60:.1f} min recorded, {good} good")
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "session": self.session,
            "path": str(self.path),
            "finished": self.finished,
            "calibration": self.calibration,
            "takes": [{**vars(r), "quality": r.quality} for r in self.takes],
            "skipped": self.skipped,
            "pending": self.pending,
            "warnings": self.warnings,
        }


def take_facts(path: Path, manifest: dict | None = None) -> dict[str, Any]:
    """State, duration, sync verdict, verification and warnings of the take at ``path``."""
    try:
        m = read_manifest(path)
    except (TakeError, OSError) as exc:
        return {
            "state": "missing",
            "duration_s": None,
            "verdict": None,
            "bound_s": None,
            "verified": False,
            "warnings": [],
            "error": str(exc),
        }
    duration = None
    if m.get("stopped_host_ns") and m.get("started_host_ns"):
        duration = round((m["stopped_host_ns"] - m["started_host_ns"]) / 1e9, 3)
    report = verify(path) if m.get("state") in ("ready", "recovered") else None
    verified = None if report is None else report.usable  # damaged whole records: usable, and said in the warnings
    error = (manifest or {}).get("error")
    sync = m.get("sync") or {}
    warnings = list(m.get("warnings") or []) + [f"sync: {w}" for w in sync.get("warnings") or []]
    warnings += [f"damaged: {line}" for line in (report.damage_lines() if report is not None else [])]
    return {
        "state": m.get("state"),
        "duration_s": duration,
        "verdict": sync.get("verdict"),
        "bound_s": sync.get("bound_s"),
        "verified": verified,
        "warnings": warnings,
        "error": error,
    }


def summarize(session_dir: str | Path) -> SessionSummary:
    """The summary of the session at ``session_dir``, from its journal and its takes as they are now."""
    session_dir = Path(session_dir)
    entries = read_entries(session_dir / JOURNAL_FILE)
    state = JournalState.replay(entries)
    header = state.header
    units = header.get("units") or []
    rows = []
    for take, entry in state.takes.items():
        facts = take_facts(session_dir / take)
        note = "interrupted by a crash" if entry["kind"] == "take_recovered" else ""
        rows.append(
            TakeRow(
                entry.get("unit", "?"),
                take,
                facts["state"],
                facts["duration_s"],
                facts["verdict"],
                facts["verified"],
                facts["warnings"],
                note,
                facts.get("bound_s"),
            )
        )
    calibration = {}
    warnings = []
    for entry in entries:
        unit = entry.get("unit") or ""
        if not unit.startswith("calibration/"):
            continue
        who = unit.split("/", 1)[1]
        if entry["kind"] == "step_done":
            calibration[who] = f"profile v{entry.get('profile_version')} written"
            warnings += [f"calibration {who}: {w}" for w in entry.get("warnings") or []]
        elif entry["kind"] == "step_skipped":
            calibration[who] = entry.get("reason", "skipped")
            if "failed" in calibration[who]:
                warnings.append(f"calibration {who}: {calibration[who]}")
    skipped = [u for u in units if u in state.skipped and not u.startswith("calibration/")]
    pending = [u for u in units if not state.is_settled(u)]
    return SessionSummary(
        header.get("session", session_dir.name),
        session_dir,
        rows,
        calibration,
        skipped,
        pending,
        warnings,
        state.finished,
    )
