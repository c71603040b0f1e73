"""``rig record``: one take, with a live status line.

::

    rig record --take T003 [--session S01] [--duration 60] [--config rig.toml] [--participants P01,P02]

With no ``--config`` the embedded default records from the simulated rig. Ctrl-C (or
SIGTERM) stops the take cleanly: the recorders stop, the take is finalized, the summary
printed. Exit codes: 0 the take is ready, 1 it ended with an error (disk full, a recorder
that would not start; the take is kept), 2 bad arguments or configuration, 3 the storage
root is held by another coordinator.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

from .common import config_from_args, running_rig, status_line, stop_on_sigterm, wait_ready

# The coordinator loads only when a take records (``rig --help`` stays quick).

__all__ = ["register", "record_command", "sync_line", "summary_lines", "finalize_wait_s"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig record`` to the ``rig`` parser's commands."""
    record = commands.add_parser("record", help="record one take (from the simulated rig without --config)")
    record.add_argument("--take", required=True, help="take name ([A-Za-z0-9_-], 1-64 characters)")
    record.add_argument("--session", help="session name (default: [storage] session of the config)")
    record.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    record.add_argument(
        "--config", metavar="rig.toml", help="the rig configuration (default: the embedded simulated rig)"
    )
    record.add_argument("--root", metavar="DIR", help="storage root (overrides the config's)")
    record.add_argument("--participants", metavar="P01,P02", help="participant names")
    record.add_argument("--step", help="protocol step, free text for the manifest")
    record.add_argument(
        "--json", action="store_true", help="print the manifest as JSON instead of the status line and summary"
    )
    record.add_argument("--recorder-log-level", default="WARNING", help="log level of the recorder processes")
    record.set_defaults(run=record_command)


def _show_status(status: dict, tty: bool) -> None:
    line = status_line(status)
    print(f"\r{line[:200]:<200}" if tty else line, end="" if tty else "\n", flush=True)


#: How long ``rig record`` waits for a finalize the coordinator started itself (a write error, a full disk):
#: this much, and this much more per second recorded (finalize runs many times faster than the take).
FINALIZE_WAIT_S = 120.0
FINALIZE_WAIT_PER_SECOND = 1.0


def finalize_wait_s(recorded_s: float) -> float:
    """The wait for the finalize of a take of ``recorded_s`` seconds: 2 min for a short one, 62 min for an hour."""
    return FINALIZE_WAIT_S + FINALIZE_WAIT_PER_SECOND * max(0.0, recorded_s)


def _record_one(
    coordinator: Any,
    take: str,
    *,
    session: str | None,
    participants: tuple[str, ...],
    protocol_step: str | None,
    duration: float | None,
    live: bool,
    quiet: int = 0,
) -> dict:
    """Record one take until ``duration`` or Ctrl-C; returns the finalized manifest (or the error)."""
    from .progress import stage_printer

    path = coordinator.start_take(take, session=session, participants=participants, protocol_step=protocol_step).path
    started = time.monotonic()
    tty = live and sys.stdout.isatty()
    last_print = 0.0
    try:
        while duration is None or time.monotonic() - started < duration:
            time.sleep(0.1)
            status = coordinator.status()
            if coordinator.take is None:  # the coordinator stopped it: a write error, a full disk
                break
            now = time.monotonic()
            if live and (tty and now - last_print >= 0.25 or now - last_print >= 1.0):
                _show_status(status, tty)
                last_print = now
    except KeyboardInterrupt:
        pass
    finally:
        if tty:
            print(flush=True)
    recorded_s = time.monotonic() - started
    if coordinator.take is not None:
        on_stage = stage_printer(f"finalizing {path.name}", quiet=quiet)
        try:
            return {**coordinator.stop_take(wait=True, on_stage=on_stage), "path": str(path)}
        finally:
            if on_stage is not None:
                on_stage(None)
    last = coordinator.wait_finalized(finalize_wait_s(recorded_s)) or {}  # the coordinator stopped it
    return {
        "path": last.get("path"),
        "state": last.get("state"),
        "error": coordinator.last_error,
        "warnings": last.get("warnings", []),
    }


def sync_line(sync: dict) -> str:
    """The sync verdict in one line, e.g.::

    locked by sync_channel (every mapped frame within 1 µs): 2253 of 2259 frames mapped; 1 audio gap (2048 samples)
    """
    from rig.take.verdict import format_bound

    line = (
        f"{sync.get('verdict')} by {sync.get('method')} (every mapped frame within "
        f"{format_bound(sync.get('bound_s'))}): {sync.get('mapped_frames')} of {sync.get('frames')} frames mapped"
    )
    gaps = sync.get("audio_gaps")
    if gaps:
        lost = sync.get("samples_lost")
        size = f"{lost:.0f} samples lost)" if lost is not None else "size undecided)"
        line += f"; {gaps} audio gap{'s' if gaps > 1 else ''} (" + size
    if sync.get("frames_lost"):
        line += f"; {sync['frames_lost']} mocap frames lost"
    return line


def summary_lines(manifest: dict) -> list[str]:
    """What ``rig record`` prints when a take ends: its state, mocap, audio, sync, warnings and error."""
    mocap = manifest.get("mocap") or {}
    audio = manifest.get("audio_summary") or {}
    sync = manifest.get("sync") or {}
    motion = manifest.get("motion") or {}
    path = manifest.get("path") or (Path(manifest["session"]) / manifest["take"] if manifest.get("session") else "?")
    lines = [f"take {path}: {manifest.get('state')}"]
    if mocap:
        performers = ", ".join(motion.get("performers", [])) or "-"
        lines.append(f"  mocap   {mocap.get('frames')} frames at {mocap.get('fps')} fps, performers {performers}")
    if audio:
        lines.append(
            f"  audio   {audio.get('seconds', 0):.2f} s, {audio.get('channels')} channels at "
            f"{audio.get('sample_rate')} Hz, overflows {audio.get('overflows')}, "
            f"sync edges {audio.get('sync_edges')}"
        )
    if sync:
        lines.append(f"  sync    {sync_line(sync)}")
    for w in manifest.get("warnings") or []:
        lines.append(f"  warning {w}")
    for w in sync.get("warnings") or []:
        lines.append(f"  sync warning {w}")
    if manifest.get("error"):
        lines.append(f"  error   {manifest['error']}")
    if manifest.get("report"):
        lines.append(f"  report  {manifest['report']}")
    return lines


def _participants(args: argparse.Namespace, config: Any) -> tuple[str, ...] | None:
    """The ``--participants``, every name checked before the rig starts (a typo must not wait for it); None: refused."""
    from rig.store import InvalidNameError, validate_name

    participants = tuple(p for p in (args.participants or "").split(",") if p)
    try:
        validate_name("take", args.take)
        validate_name("session", args.session or config.storage.session)
        for p in participants:
            validate_name("participant", p)
    except InvalidNameError as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return None
    return participants


def record_command(args: argparse.Namespace) -> int:
    """``rig record``: one take, a live status line, Ctrl-C stops cleanly."""
    from rig.coordinator import CoordinatorError, RootLockedError
    from rig.store import InvalidNameError, TakeExistsError

    config = config_from_args(args, "rig record")
    if config is None:
        return 2
    participants = _participants(args, config)
    if participants is None:
        return 2
    signal.signal(signal.SIGTERM, stop_on_sigterm)
    try:
        with running_rig(config, log_level=args.recorder_log_level) as coordinator:
            wait_ready(coordinator)
            manifest = _record_one(
                coordinator,
                args.take,
                session=args.session,
                participants=participants,
                protocol_step=args.step,
                duration=args.duration,
                live=not args.json,
                quiet=args.quiet,
            )
    except RootLockedError as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 3
    except (InvalidNameError, TakeExistsError) as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 2
    except (CoordinatorError, OSError, ValueError) as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 1
    if manifest.get("state") in ("ready", "recovered") and manifest.get("path"):
        from .report import write_report_quietly

        page = write_report_quietly(manifest["path"])
        manifest = {**manifest, "report": str(page) if page else None}
    if args.json:
        print(json.dumps(manifest, indent=2, default=str))
    else:
        print("\n".join(summary_lines(manifest)))
    return 0 if manifest.get("state") in ("ready", "recovered") and not manifest.get("error") else 1
