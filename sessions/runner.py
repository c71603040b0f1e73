"""The session runner: walks the operator through a protocol, one take per recorded phase.

::

    from sessions.protocol import load_protocol
    from sessions.runner import SessionRunner

    runner = SessionRunner(coordinator, load_protocol("S01.toml"), say=print, auto=False)
    summary = runner.run()               # or SessionRunner.resume(coordinator, "S01", ...).run()
    print("\\n".join(summary.lines()))

The protocol is a list of **units**, run in order:

* ``calibration/<participant>`` for each participant (when the protocol has calibration
  steps): :class:`calibration.routine.CalibrationRoutine` records its takes into the
  session. With ``reuse_profiles``, a participant who already has a profile is skipped.
* ``<subsession>/<phase>`` for every phase: ``talk`` (a free conversation), and for a
  retelling ``watch`` (no take: the video plays on the playback machine while the other
  participant waits outside), ``tell`` and ``retell``.

For each unit the runner tells the operator what to say and do (``say``), waits for *next*,
starts the take (named by :meth:`sessions.protocol.Protocol.take_name`, ``-2``, ``-3`` … for
a redo; an existing take is never overwritten), shows the elapsed time against the target
(``tick``), and stops the take on *next* or *stop*, at the phase's ``max_s``, or, with
``auto``, at its target. Commands come from :meth:`command` (the terminal, an OSC tablet —
:class:`sessions.osc.RemoteControl` — or a test): ``next``, ``stop``, ``mark [text]``,
``skip`` (stop and go on; the take is kept), ``redo`` (stop, keep the take, record the
phase again) and ``abort`` (stop, journal it, and return: ``rig session resume`` continues).

Every step goes to the session journal (:mod:`sessions.journal`) before the runner acts on
it, so :meth:`SessionRunner.resume` continues exactly where a crash or an abort left off:
settled units are not run again, a take that was recording when the runner died is recovered
(``rig.take.lifecycle.recover``: everything up to its last flushed record) and kept, and its
unit is recorded again into a new take. OSC cues (:class:`sessions.osc.CueSender`) go out
for take start and stop, video play and stop, and the session's start and end. On the
simulated rig (``simulated=True``) the simulated participants are cued too, through
Motive's command channel: both converse in a ``talk``, the one outside is absent during
``watch``, and the teller speaks while the listener is silent.
"""

from __future__ import annotations

import logging
import queue
import time
from pathlib import Path
from typing import Any, Callable

from calibration.profile import ProfileError, ProfileStore
from calibration.routine import CUE_SETTLE_S, CalibrationFailed, CalibrationRoutine, calibration_steps
from rig.coordinator import Coordinator, CoordinatorError
from rig.coordinator.take_args import check_mark
from rig.store import validate_name
from rig.store.layout import MANIFEST, take_dirs
from rig.take import TakeError, read_manifest, recover
from rig.take.verdict import format_bound

from .errors import SessionsError
from .journal import JournalState, SessionJournal
from .osc import CueSender
from .protocol import Protocol, parse_protocol
from .summary import GOOD_VERDICTS, SessionSummary, TakeRow, summarize, take_facts
from .units import Unit, units_of

__all__ = [
    "SessionRunner",
    "SessionAborted",
    "SessionError",
    "SessionSummary",
    "Unit",
    "COMMANDS",
    # defined in sessions.summary and sessions.units, importable from here as before
    "GOOD_VERDICTS",
    "TakeRow",
    "summarize",
    "take_facts",
    "units_of",
]

log = logging.getLogger(__name__)

COMMANDS = ("next", "stop", "mark", "skip", "redo", "abort")
TICK_S = 1.0  # how often ``tick`` hears the elapsed time


class SessionError(SessionsError, RuntimeError):
    """The session cannot go on (a take could not start, the journal is damaged …)."""


class SessionAborted(SessionsError, RuntimeError):
    """The operator aborted; the journal says where, and ``rig session resume`` continues."""


class SessionRunner:
    """Runs ``protocol`` on ``coordinator``; see the module docstring."""

    def __init__(
        self,
        coordinator: Coordinator,
        protocol: Protocol,
        *,
        say: Callable[[str], None] = log.info,
        tick: Callable[[dict], None] | None = None,
        auto: bool = False,
        simulated: bool = False,
        cues: CueSender | None = None,
        protocol_text: str | None = None,
        overrides: dict | None = None,
        journal: SessionJournal | None = None,
        state: JournalState | None = None,
    ) -> None:
        self.coordinator = coordinator
        self.protocol = protocol
        self.say = say
        self.tick = tick
        self.auto = auto
        self.simulated = simulated
        self.cues = cues or CueSender()
        self.commands: queue.Queue[tuple[str, tuple]] = queue.Queue()
        self.session_dir = Path(coordinator.root) / protocol.session
        self._protocol_text = (
            protocol_text if protocol_text is not None else Path(protocol.source).read_text(encoding="utf-8")
        )
        self._overrides = dict(overrides or {})
        self.journal = journal
        self.state = state or JournalState(header={})
        self.units = units_of(protocol)

    # ------------------------------------------------------------------ construction

    @classmethod
    def resume(cls, coordinator: Coordinator, session: str, **options: Any) -> "SessionRunner":
        """The runner of an existing session, from its journal (the protocol as it was when it started)."""
        session_dir = Path(coordinator.root) / validate_name("session", session)
        journal = SessionJournal.open(session_dir)
        state = JournalState.replay(journal.entries())
        if state.finished:
            journal.close()
            raise SessionError(f"session {session} is finished ({journal.path}); nothing to resume")
        header = state.header
        overrides = header.get("overrides") or {}
        protocol = parse_protocol(
            header["protocol_text"],
            source=header.get("protocol_source", "<journal>"),
            base_dir=header.get("protocol_dir"),
            **overrides,
        )
        return cls(
            coordinator,
            protocol,
            protocol_text=header["protocol_text"],
            overrides=overrides,
            journal=journal,
            state=state,
            **options,
        )

    # ------------------------------------------------------------------ commands

    def command(self, name: str, *args: Any) -> None:
        """Queue an operator command (thread-safe: the terminal, OSC and tests call it)."""
        if name not in COMMANDS:
            raise ValueError(f"unknown session command {name!r}; the commands are {', '.join(COMMANDS)}")
        self.commands.put((name, tuple(args)))

    def _next_command(self, timeout: float) -> tuple[str, tuple] | None:
        try:
            return self.commands.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    # ------------------------------------------------------------------ the run

    def run(self) -> SessionSummary:
        """Run every unit not yet settled; returns the summary (also after an abort, with what is left)."""
        resumed = self.journal is not None
        if not resumed:
            self.journal = SessionJournal.create(self.session_dir, self._header())
            self.cues.session_event("started", self.protocol.session)
        else:
            self._recover_interrupted()
        try:
            for unit in self.units:
                if not self.state.is_settled(unit.id):
                    self._current = unit
                    try:
                        self._run_unit(unit)
                    except KeyboardInterrupt:
                        self._interrupted(unit)
            self._log("session_finished")
            self.cues.session_event("finished", self.protocol.session)
            self.say(f"session {self.protocol.session} finished")
        except SessionAborted as exc:
            self.cues.session_event("aborted", self.protocol.session, str(exc))
            self.say(
                f"session {self.protocol.session} aborted: {exc}; "
                f"`rig session resume {self.protocol.session}` continues it"
            )
        finally:
            self.journal.close()
        return summarize(self.session_dir)

    def _interrupted(self, unit: Unit) -> None:
        """Ctrl-C (or SIGTERM) mid-unit: stop the take cleanly, journal it, and abort the session."""
        take = self.coordinator.take
        if take is not None:
            name = take.path.name
            manifest = self.coordinator.stop_take(reason="interrupted by the operator (Ctrl-C)", wait=True)
            self._log("take_stopped", unit=unit.id, take=name, **take_facts(take.path, manifest))
            self.cues.take_stopped(self.protocol.session, name, manifest.get("state", "?"))
        self._log("step_failed", unit=unit.id, error="interrupted by the operator (Ctrl-C)")
        self._log("aborted", unit=unit.id, reason="interrupted by the operator (Ctrl-C)")
        raise SessionAborted(f"interrupted during {unit.id}")

    def _header(self) -> dict[str, Any]:
        p = self.protocol
        return {
            "session": p.session,
            "protocol_source": p.source,
            "protocol_text": self._protocol_text,
            "protocol_dir": str(Path(p.source).parent) if p.source and not p.source.startswith("<") else None,
            "overrides": self._overrides,
            "seed": p.seed,
            "participants": [
                {"id": x.id, "role": x.role, "asset": x.asset, "channel": x.channel} for x in p.participants
            ],
            "subsessions": [
                {"name": s.name, "kind": s.kind, "topics": list(s.topics), "watcher": s.watcher} for s in p.subsessions
            ],
            "units": [u.id for u in self.units],
        }

    def _log(self, kind: str, **fields: Any) -> dict:
        entry = self.journal.append(kind, **fields)
        self.state._apply(entry)
        return entry

    def _recover_interrupted(self) -> None:
        """After a crash: recover every take left recording (kept, state ``recovered``); its unit runs again."""
        interrupted = self.state.interrupted
        unit = interrupted.get("unit") if interrupted else None
        self._log("resumed", interrupted=unit)
        self.cues.session_event("resumed", self.protocol.session)
        for take in take_dirs(self.session_dir):
            state = read_manifest(take)["state"]
            if state not in ("recording", "stopped"):
                continue
            try:
                recover(take)
                state = read_manifest(take)["state"]
            except (TakeError, OSError) as exc:
                log.error("could not recover %s: %s", take, exc)
                state = f"unrecoverable: {exc}"
            self._log("take_recovered", unit=unit, take=take.name, state=state)
            self.say(f"the take {take.name} was interrupted by a crash: recovered ({state}) and kept")
        if unit is not None:
            self._log("step_failed", unit=unit, error="interrupted: the runner stopped during it")
            self.say(f"{unit} was interrupted: it is recorded again")

    # ------------------------------------------------------------------ units

    def _run_unit(self, unit: Unit) -> None:
        if unit.participant is not None:
            self._calibrate(unit)
        elif unit.phase.record:
            self._record_phase(unit)
        else:
            self._watch(unit)

    def _wait_for_next(self, unit: Unit, what: str) -> None:
        """Before a unit: the operator says next (or skip/abort). In auto mode, go at once."""
        if self.auto:
            return
        self.say(f"ready for {unit.id}: {what} — next to start, skip, or abort")
        while True:
            got = self._next_command(3600.0)
            if got is None:
                continue
            name, args = got
            if name in ("next", "stop"):
                return
            if name == "skip":
                self._log("step_skipped", unit=unit.id, reason="skipped by the operator before it started")
                raise _Skipped
            if name == "abort":
                self._log("aborted", unit=unit.id, reason="aborted by the operator")
                raise SessionAborted(f"aborted before {unit.id}")
            if name == "mark":
                self.say("no take is recording: nothing to mark")
            elif name == "redo":
                self.say(f"{unit.id} has not started: nothing to redo (next starts it)")

    def _calibrate(self, unit: Unit) -> None:
        p = self.protocol.participant(unit.participant)
        store = ProfileStore(self.coordinator.root)
        if self.protocol.calibration.reuse_profiles and store.versions(p.id):
            try:
                profile = store.load(p.id)
            except ProfileError as exc:  # a damaged profile is never used: calibrate again
                self.say(f"calibration of {p.id}: the stored profile cannot be used ({exc}); calibrating again")
                profile = None
            if profile is not None:
                self._log(
                    "step_skipped",
                    unit=unit.id,
                    reason=f"profile v{profile.version} exists",
                    profile_version=profile.version,
                )
                self.say(f"calibration of {p.id}: reusing profile v{profile.version}")
                return
        try:
            self._wait_for_next(unit, f"calibrate {p.id} ({', '.join(self.protocol.calibration.steps)})")
        except _Skipped:
            return
        other = next(x for x in self.protocol.participants if x.id != p.id)
        steps = calibration_steps(self.protocol.calibration.steps, rom=self.protocol.calibration.rom)
        attempt = self.state.attempts.get(unit.id, 0) + 1
        self._log("step_started", unit=unit.id, attempt=attempt)
        routine = CalibrationRoutine(
            self.coordinator,
            p.id,
            asset=p.asset,
            channel=p.channel - 1,
            store=store,
            other_asset=other.asset if self.simulated else None,
            other_channel=other.channel - 1,
            prompt=self.say,
            simulated=self.simulated,
            steps=steps,
            session=self.protocol.session,
        )
        try:
            result = routine.run()
        except CalibrationFailed as exc:
            self._journal_calibration_takes(unit, routine)
            self._log("step_failed", unit=unit.id, error=str(exc))
            self._calibration_failed(unit, exc)
            return
        self._journal_calibration_takes(unit, routine)
        self._log(
            "step_done",
            unit=unit.id,
            profile_version=result.profile.version,
            profile=str(result.path),
            warnings=result.warnings,
        )
        for line in result.report_lines():
            self.say(f"calibration {p.id}: {line}")

    def _journal_calibration_takes(self, unit: Unit, routine: CalibrationRoutine) -> None:
        for path in sorted(self.session_dir.glob(f"{routine.participant}-*")):
            if path.name not in self.state.takes and (path / MANIFEST).exists():
                self._log("take_stopped", unit=unit.id, take=path.name, **self._take_facts(path))

    def _calibration_failed(self, unit: Unit, exc: CalibrationFailed) -> None:
        self.say(f"calibration failed: {exc}")
        if self.auto:  # unattended: go on; the summary says so and `rig calibrate` can redo it later
            self._log("step_skipped", unit=unit.id, reason=f"calibration failed: {exc}")
            return
        self.say("redo to calibrate again, skip to go on without a new profile, abort to stop here")
        while True:
            name, _ = self._next_command(3600.0) or ("", ())
            if name == "redo" or name == "next":
                return self._calibrate(unit)
            if name == "skip":
                self._log("step_skipped", unit=unit.id, reason=f"calibration failed: {exc}")
                return
            if name == "abort":
                self._log("aborted", unit=unit.id, reason="aborted after a failed calibration")
                raise SessionAborted(f"aborted at {unit.id}")

    def _watch(self, unit: Unit) -> None:
        phase, sub = unit.phase, unit.subsession
        self.say(phase.instructions)
        try:
            self._wait_for_next(unit, f"the video {phase.video!r}")
        except _Skipped:
            return
        self._cue_sim(unit)
        self._log("step_started", unit=unit.id, attempt=self.state.attempts.get(unit.id, 0) + 1, video=phase.video)
        self.cues.video_play(phase.video or "", sub.name)
        started = time.monotonic()
        outcome = self._wait_phase(unit, started, take=None)
        self.cues.video_stop(phase.video or "")
        if outcome == "redo":
            self._log("step_redo", unit=unit.id)
            return self._watch(unit)
        if outcome == "skip":
            self._log("step_skipped", unit=unit.id, reason="skipped by the operator")
            return
        self._log("step_done", unit=unit.id, seconds=round(time.monotonic() - started, 3))
        if outcome == "abort":
            self._log("aborted", unit=unit.id, reason="aborted by the operator")
            raise SessionAborted(f"aborted after {unit.id}")

    def _record_phase(self, unit: Unit) -> None:
        phase, sub = unit.phase, unit.subsession
        self.say(phase.instructions)
        try:
            self._wait_for_next(unit, f"record {phase.name} of {sub.name}")
        except _Skipped:
            return
        self._cue_sim(unit)
        take = self._take_name(unit)
        attempt = self.state.attempts.get(unit.id, 0) + 1
        self._log("step_started", unit=unit.id, take=take, attempt=attempt)
        participants = tuple(p.id for p in self.protocol.participants if p.id != phase.outside)
        step = f"{sub.kind}: {sub.name} {phase.name}" + (f" (topics: {'; '.join(sub.topics)})" if sub.topics else "")
        try:
            cast = {
                p.id: {"asset": p.asset, "channel": p.channel}
                for p in self.protocol.participants
                if p.id in participants
            }
            self.coordinator.start_take(
                take, session=self.protocol.session, participants=participants, protocol_step=step, cast=cast
            )
        except (CoordinatorError, OSError, ValueError) as exc:
            self._log("step_failed", unit=unit.id, take=take, error=str(exc))
            raise SessionError(f"{unit.id}: the take {take} could not start: {exc}") from exc
        self.cues.take_started(self.protocol.session, take, sub.name, phase.name)
        self.say(
            f"recording {take} (target {_clock(phase.target_s)}"
            + (f", at most {_clock(phase.max_s)})" if phase.max_s else ")")
        )
        outcome = self._wait_phase(unit, time.monotonic(), take=take)
        manifest = self._stop(take, reason=_STOP_REASONS.get(outcome))
        facts = self._take_facts(self.session_dir / take, manifest)
        self._log("take_stopped", unit=unit.id, take=take, **facts)
        self.cues.take_stopped(self.protocol.session, take, facts["state"])
        bound = (
            f" (every mapped frame within {format_bound(facts['bound_s'])})" if facts.get("bound_s") is not None else ""
        )
        self.say(
            f"{take}: {facts['state']}, {facts['duration_s'] or 0:.1f} s, sync {facts['verdict']}{bound}"
            + "".join(f"; warning: {w}" for w in facts["warnings"])
        )
        if outcome == "redo":
            self._log("step_redo", unit=unit.id, take=take)
            self.say(f"redoing {unit.id}; {take} is kept")
            return self._record_phase(unit)
        if outcome == "skip":
            self._log("step_skipped", unit=unit.id, take=take, reason="stopped and skipped by the operator")
            return
        if outcome == "failed":
            self._log("step_failed", unit=unit.id, take=take, error=facts.get("error") or "the take stopped by itself")
            raise SessionError(
                f"{unit.id}: the take {take} stopped by itself: {facts.get('error') or self.coordinator.last_error}"
            )
        self._log("step_done", unit=unit.id, take=take)
        if outcome == "abort":
            self._log("aborted", unit=unit.id, reason="aborted by the operator")
            raise SessionAborted(f"aborted after {unit.id}")

    def _wait_phase(self, unit: Unit, started: float, take: str | None) -> str:
        """Until the phase ends: "next" (the operator), "target" (auto), "max", "skip", "redo", "abort", "failed"."""
        phase = unit.phase
        last_tick = 0.0
        while True:
            elapsed = time.monotonic() - started
            if phase.max_s is not None and elapsed >= phase.max_s:
                self.say(f"{unit.id}: the maximum {_clock(phase.max_s)} is reached")
                return "max"
            if (self.auto or not phase.record) and elapsed >= phase.target_s:
                return "target"
            if take is not None and self.coordinator.take is None:
                return "failed"  # the coordinator stopped it: a full disk, a write error
            if self.tick is not None and elapsed - last_tick >= TICK_S:
                last_tick = elapsed
                self.tick(
                    {
                        "unit": unit.id,
                        "take": take,
                        "elapsed_s": elapsed,
                        "target_s": phase.target_s,
                        "max_s": phase.max_s,
                        "status": self.coordinator.status() if take else None,
                    }
                )
            got = self._next_command(0.1)
            if got is None:
                continue
            name, args = got
            if name == "mark":
                self._mark(take, unit, " ".join(str(a) for a in args) or "mark")
            elif name in ("next", "stop"):
                return "next"
            else:
                return name

    def _mark(self, take: str | None, unit: Unit, label: str) -> None:
        try:
            check_mark(label)  # also when no take records: the session journal takes the label too
            if take is not None and self.coordinator.take is not None:
                self.coordinator.mark(label, unit=unit.id)
        except CoordinatorError as exc:  # a label too long (from a tablet, say): refused, the take goes on
            self.say(f"mark refused: {exc}")
            return
        self._log("mark", unit=unit.id, take=take, label=label)

    def _stop(self, take: str, reason: str | None) -> dict:
        if self.coordinator.take is not None:
            return self.coordinator.stop_take(reason=reason, wait=True)
        return self.coordinator.wait_finalized(120.0) or {}

    def _take_name(self, unit: Unit) -> str:
        """The protocol's name for the unit's take; ``-2``, ``-3`` … for a redo or when the name is taken."""
        base = self.protocol.take_name(unit.subsession, unit.phase)
        n = self.state.attempts.get(unit.id, 0) + 1
        name = base if n == 1 else f"{base}-{n}"
        while (self.session_dir / name).exists():
            n += 1
            name = f"{base}-{n}"
        return validate_name("take", name)

    def _take_facts(self, path: Path, manifest: dict | None = None) -> dict[str, Any]:
        return take_facts(path, manifest)

    # ------------------------------------------------------------------ the simulated participants

    def _cue_sim(self, unit: Unit) -> None:
        if not self.simulated:
            return
        phase = unit.phase
        for p in self.protocol.participants:
            if phase.name == "talk":
                activity = "conversation"
            elif p.id == phase.outside:
                activity = "absent"
            elif phase.name == "watch":
                activity = "silent"
            else:
                activity = "speak" if p.id == phase.speaker else "silent"
            reply = self.coordinator.natnet_command(f"SimActivity,{p.asset},{activity}")
            if not reply.get("ok"):
                log.warning(
                    "the simulated participant %s did not take the cue %r: %s", p.id, activity, reply.get("error")
                )
        time.sleep(CUE_SETTLE_S)  # the take starts when both are in their activity (a returning one in view)


class _Skipped(Exception):
    """A control-flow signal, not an error: the operator skipped the unit (never leaves the runner)."""


_STOP_REASONS = {
    "max": "the phase's maximum time was reached",
    "skip": "stopped by the operator: skip",
    "redo": "stopped by the operator: redo",
    "abort": "stopped by the operator: abort",
}


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    return f"{int(seconds // 60)}:{seconds % 60:04.1f}"
