"""The session journal: every step of a capture session, appended and fsynced as it happens.

::

    from sessions.journal import SessionJournal

    journal = SessionJournal.create(root / "S01", {"protocol": "...", "participants": [...]})
    journal.append("step_started", unit="conversation1/talk", take="conversation1-talk-pair")
    ...
    state = JournalState.replay(SessionJournal.open(root / "S01").entries())
    state.done, state.interrupted, state.attempts["conversation1/talk"]

``<root>/<session>/session.jsonl`` holds one JSON object per line, ``seq`` counting from 0,
``kind`` saying what happened, ``utc`` and ``mono_ns`` when. The first entry is
``session_started`` with what the runner needs to continue the session exactly: the
protocol's text and the overrides it was loaded with. Each line is flushed and fsynced before
the runner goes on, so after ``kill -9`` or a power loss the journal ends at the last step
that began. A torn last line (the crash hit mid-write) is ignored with a warning; a damaged
line anywhere else is a :class:`JournalError` with ``file:line``.

The kinds the runner writes, and what :class:`JournalState` makes of them:

``step_started`` {unit, take?, attempt}   a unit of the protocol began (a take was created)
``step_done`` {unit, take?, ...}          it finished
``step_skipped`` {unit, reason}           the operator skipped it (its take, if any, is kept)
``step_redo`` {unit, take?}               stopped to be redone: the next attempt starts over
``step_failed`` {unit, error}             it could not finish; a resume starts it again
``take_stopped`` {unit, take, state, ...} a take's outcome (state, duration, sync verdict)
``take_recovered`` {unit, take, state}    a take interrupted by a crash, recovered on resume
``mark`` {label, take?}                   an operator mark
``aborted`` {reason}                      the operator aborted; ``rig session resume`` continues
``resumed`` {interrupted?}                a resume began
``session_finished`` {}                   the last unit is done; nothing to resume
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .errors import SessionsError

__all__ = ["JOURNAL_FILE", "JournalError", "SessionExistsError", "SessionJournal", "JournalState"]

log = logging.getLogger(__name__)

JOURNAL_FILE = "session.jsonl"
_ENDS_UNIT = ("step_done", "step_skipped", "step_redo", "step_failed")


class JournalError(SessionsError, ValueError):
    """The journal is missing or damaged; the message names the file and line."""


class SessionExistsError(SessionsError, FileExistsError):
    """A session of this name already has a journal: resume it, or choose another name."""


class SessionJournal:
    """Append-only, fsynced JSON lines in ``<session_dir>/session.jsonl``."""

    def __init__(self, path: Path, handle) -> None:
        self.path = path
        self._handle = handle
        self._seq = 0

    @classmethod
    def create(cls, session_dir: str | os.PathLike[str], header: dict[str, Any]) -> "SessionJournal":
        """Start the journal of a new session (exclusively: an existing one is :class:`SessionExistsError`)."""
        session_dir = Path(session_dir)
        session_dir.mkdir(parents=True, exist_ok=True)
        path = session_dir / JOURNAL_FILE
        try:
            handle = open(path, "x", encoding="utf-8")
        except FileExistsError:
            raise SessionExistsError(
                f"session {session_dir.name} already exists ({path}): `rig session resume "
                f"{session_dir.name}` continues it, or choose another session name"
            ) from None
        journal = cls(path, handle)
        journal.append("session_started", **header)
        return journal

    @classmethod
    def open(cls, session_dir: str | os.PathLike[str]) -> "SessionJournal":
        """Open an existing journal for appending (after :meth:`entries` has been read)."""
        path = Path(session_dir) / JOURNAL_FILE
        if not path.is_file():
            raise JournalError(
                f"{path}: no session journal here (is {Path(session_dir).name} a session started by `rig session run`?)"
            )
        entries = read_entries(path)
        handle = open(path, "a", encoding="utf-8")
        journal = cls(path, handle)
        journal._seq = entries[-1]["seq"] + 1 if entries else 0
        if _torn_tail(path):
            handle.write("\n")  # close the torn line so the next entry starts on its own
        return journal

    def entries(self) -> list[dict[str, Any]]:
        return read_entries(self.path)

    def append(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Write one entry and fsync it; returns the entry."""
        entry = {
            "seq": self._seq,
            "kind": kind,
            "utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
            "mono_ns": time.monotonic_ns(),
            **fields,
        }
        self._handle.write(json.dumps(entry, default=str, allow_nan=False) + "\n")
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self._seq += 1
        return entry

    def close(self) -> None:
        if not self._handle.closed:
            self._handle.close()

    def __enter__(self) -> "SessionJournal":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _torn_tail(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return False
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"


def read_entries(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every complete entry of the journal at ``path``; a torn last line is left out."""
    path = Path(path)
    lines = path.read_bytes().split(b"\n")
    entries = []
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        last = number == len(lines)  # no newline after it: the write was cut short
        try:
            entry = json.loads(raw)
            if (
                not isinstance(entry, dict)
                or not isinstance(entry.get("kind"), str)
                or not isinstance(entry.get("seq"), int)
            ):
                raise ValueError("not a journal entry (an object with 'seq' and 'kind')")
        except ValueError as exc:
            if last:
                log.warning(
                    "%s:%d: ignoring a torn last line (%d bytes): the session stopped mid-write", path, number, len(raw)
                )
                break
            raise JournalError(f"{path}:{number}: damaged journal line: {exc}") from None
        entries.append(entry)
    if not entries or entries[0]["kind"] != "session_started":
        raise JournalError(f"{path}:1: the journal does not begin with session_started")
    return entries


@dataclass
class JournalState:
    """What a journal says about its session: which units are done, which one was interrupted."""

    header: dict[str, Any]
    done: set[str] = field(default_factory=set)
    skipped: set[str] = field(default_factory=set)
    attempts: dict[str, int] = field(default_factory=dict)
    interrupted: dict[str, Any] | None = None  # the step_started entry of a unit that never ended
    takes: dict[str, dict[str, Any]] = field(default_factory=dict)  # take name -> its last take_stopped/recovered entry
    marks: int = 0
    finished: bool = False
    aborted: bool = False

    @classmethod
    def replay(cls, entries: Iterable[dict[str, Any]]) -> "JournalState":
        entries = list(entries)
        state = cls(header=entries[0])
        for entry in entries[1:]:
            state._apply(entry)
        return state

    def _apply(self, entry: dict[str, Any]) -> None:
        kind, unit = entry["kind"], entry.get("unit")
        if kind == "step_started":
            self.attempts[unit] = self.attempts.get(unit, 0) + 1
            self.interrupted = entry
        elif kind in _ENDS_UNIT:
            if kind == "step_done":
                self.done.add(unit)
            elif kind == "step_skipped":
                self.skipped.add(unit)
            if self.interrupted is not None and self.interrupted.get("unit") == unit:
                self.interrupted = None
        elif kind in ("take_stopped", "take_recovered", "calibration_take"):
            self.takes[entry["take"]] = entry
        elif kind == "mark":
            self.marks += 1
        elif kind == "aborted":
            self.aborted = True
        elif kind == "resumed":
            self.aborted = False
        elif kind == "session_finished":
            self.finished = True

    def is_settled(self, unit: str) -> bool:
        """Done or skipped: a resume does not run it again."""
        return unit in self.done or unit in self.skipped
