"""``rig record``: one take, with a live status line (the helpers the session commands share).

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
import dataclasses
import json
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from rig.coordinator import Coordinator, CoordinatorError, RootLockedError
from rig.coordinator.config import ConfigError, load_config
from rig.store import InvalidNameError, TakeExistsError, validate_name
from rig.take.verdict import format_bound

__all__ = ["record_command", "status_line", "running_rig", "sync_line"]

READY_TIMEOUT = 30.0  # s for every recorder to publish status (JACK and NatNet connect take a few)


def _stop_on_sigterm(_signum, _frame):
    raise KeyboardInterrupt


def _db(values) -> str:
    if not values:
        return "-"
    return "/".join("-inf" if v is None or v == float("-inf") else f"{v:.0f}" for v in values)


def status_line(status: dict) -> str:
    """One line for the operator: take, time, and the health of every recorder.

    While a take records, counters are the take's own (they start at 0 with it) and a fault
    going on now is said in capitals: ``DISCONNECTED``, ``NO PULSES``, ``STALLED``, ``DOWN``.
    """
    parts = []
    if status.get("take"):
        elapsed = status.get("elapsed_s") or 0.0
        parts.append(f"{Path(status['take']).name} {int(elapsed // 60):02d}:{elapsed % 60:04.1f}")
    elif status.get("finalizing"):
        parts.append(f"finalizing {Path(status['finalizing']).name}")
    else:
        parts.append(status.get("state", "?"))
    faults = status.get("take_faults") or {}
    for name, s in (status.get("recorders") or {}).items():
        if s is None:
            parts.append(f"{name} (starting)")
            continue
        alive = (s.get("supervisor") or {}).get("alive", True)
        flag = "" if alive else " DOWN"
        if s.get("state") == "failed":
            flag += " FAILED"
        mine = faults.get(name) or {}
        counts = mine.get("counts") or {}
        conditions = mine.get("conditions") or {}

        def count(key: str) -> int:
            return int(counts[key]) if key in counts else int(s.get(key) or 0)

        kind = s.get("kind")
        if kind == "mocap":
            text = f"{name} {s.get('fps') or 0:.1f} fps drop {count('dropped')}"
            if count("restarts"):
                text += f" MOTIVE RESTARTED {count('restarts')}"
            if "no_frames" in conditions:
                text += " NO FRAMES"
            parts.append(text + flag)
        elif kind == "audio":
            text = f"{name} peak {_db(s.get('peak_dbfs'))} dBFS xrun {count('overflows')}"
            if "stream_stopped" in conditions or "audio_stalled" in conditions or s.get("device_error"):
                text += " STALLED"
            parts.append(text + flag)
        elif kind == "pulse":
            rate = s.get("rate_hz")
            lock = (status.get("pulse_lock") or {}).get(name, "")
            if "disconnected" in conditions:
                lock = "DISCONNECTED"
            elif "no_pulses" in conditions:
                lock = "NO PULSES"
            text = (f"{name} {rate:.2f} Hz" if rate and lock not in ("DISCONNECTED", "NO PULSES") else f"{name}") + (f" {lock}" if lock else "")
            if count("disconnects"):
                text += f" disconnects {count('disconnects')}"
            parts.append(text + flag)
        else:
            parts.append(f"{name}{flag}")
    restarts = sum((status.get("restarts") or {}).values())
    if restarts:
        parts.append(f"restarts {restarts}")
    free = status.get("disk_free_bytes")
    if free is not None:
        parts.append(f"disk {free / 1e9:.1f} GB")
    return "  ".join(parts)


@contextmanager
def running_rig(config: Any, *, sim_overrides: dict | None = None, log_level: str = "WARNING") -> Iterator[Coordinator]:
    """The coordinator of ``config`` (and the simulator, when a device is ``sim://``), stopped on exit."""
    from .simdevices import start_simulated_devices

    sim = None
    devices = None
    if config.uses_sim:
        sim, devices = start_simulated_devices(config, **(sim_overrides or {}))
    try:
        coordinator = Coordinator(config, devices=devices, recorder_log_level=log_level).start()
        try:
            yield coordinator
        finally:
            coordinator.shutdown()
    finally:
        if sim is not None:
            sim.stop()


def _wait_ready(coordinator: Coordinator) -> None:
    if not coordinator.wait_ready(READY_TIMEOUT):
        missing = [name for name, s in coordinator.supervisor.status().items() if s is None]
        raise CoordinatorError(f"recorder(s) {', '.join(missing)} did not come up within {READY_TIMEOUT:g} s (see the log above)")


def _record_one(coordinator: Coordinator, take: str, *, session: str | None, participants: tuple[str, ...],
                protocol_step: str | None, duration: float | None, live: bool, marks: dict[float, str] | None = None) -> dict:  # fmt: skip
    """Record one take until ``duration`` or Ctrl-C; returns the finalized manifest (or the error)."""
    path = coordinator.start_take(take, session=session, participants=participants, protocol_step=protocol_step).path
    started = time.monotonic()
    tty = live and sys.stdout.isatty()
    last_print = 0.0
    pending = sorted((marks or {}).items())
    try:
        while duration is None or time.monotonic() - started < duration:
            time.sleep(0.1)
            status = coordinator.status()
            if coordinator.take is None:  # the coordinator stopped it: a write error, a full disk
                break
            while pending and time.monotonic() - started >= pending[0][0]:
                try:
                    coordinator.mark(pending.pop(0)[1])
                except CoordinatorError as exc:  # the take goes on without it
                    print(f"rig record: mark refused: {exc}", file=sys.stderr)
            now = time.monotonic()
            if live and (tty and now - last_print >= 0.25 or now - last_print >= 1.0):
                line = status_line(status)
                print(f"\r{line[:200]:<200}" if tty else line, end="" if tty else "\n", flush=True)
                last_print = now
    except KeyboardInterrupt:
        pass
    finally:
        if tty:
            print(flush=True)
    if coordinator.take is not None:
        return {**coordinator.stop_take(wait=True), "path": str(path)}
    last = coordinator.wait_finalized(120.0) or {}  # the coordinator stopped it and is finalizing
    return {"path": last.get("path"), "state": last.get("state"), "error": coordinator.last_error, "warnings": last.get("warnings", [])}


def sync_line(sync: dict) -> str:
    """``locked by sync_channel (every mapped frame within 1 µs): 2253 of 2259 frames mapped; 1 audio gap (2048 samples)``."""
    line = (f"{sync.get('verdict')} by {sync.get('method')} (every mapped frame within {format_bound(sync.get('bound_s'))}): "
            f"{sync.get('mapped_frames')} of {sync.get('frames')} frames mapped")  # fmt: skip
    gaps = sync.get("audio_gaps")
    if gaps:
        lost = sync.get("samples_lost")
        line += f"; {gaps} audio gap{'s' if gaps > 1 else ''} (" + (f"{lost:.0f} samples lost)" if lost is not None else "size undecided)")
    if sync.get("frames_lost"):
        line += f"; {sync['frames_lost']} mocap frames lost"
    return line


def _summary(manifest: dict) -> list[str]:
    mocap = manifest.get("mocap") or {}
    audio = manifest.get("audio_summary") or {}
    sync = manifest.get("sync") or {}
    motion = manifest.get("motion") or {}
    path = manifest.get("path") or (Path(manifest["session"]) / manifest["take"] if manifest.get("session") else "?")
    lines = [f"take {path}: {manifest.get('state')}"]
    if mocap:
        lines.append(f"  mocap   {mocap.get('frames')} frames at {mocap.get('fps')} fps, performers {', '.join(motion.get('performers', [])) or '-'}")
    if audio:
        lines.append(f"  audio   {audio.get('seconds', 0):.2f} s, {audio.get('channels')} channels at {audio.get('sample_rate')} Hz, "
                     f"overflows {audio.get('overflows')}, sync edges {audio.get('sync_edges')}")  # fmt: skip
    if sync:
        lines.append(f"  sync    {sync_line(sync)}")
    for w in manifest.get("warnings") or []:
        lines.append(f"  warning {w}")
    for w in sync.get("warnings") or []:
        lines.append(f"  sync warning {w}")
    if manifest.get("error"):
        lines.append(f"  error   {manifest['error']}")
    return lines


def _load(args: argparse.Namespace, prog: str):
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    if getattr(args, "root", None):
        config = dataclasses.replace(config, storage=dataclasses.replace(config.storage, root=Path(args.root).resolve()))
    return config


def record_command(args: argparse.Namespace) -> int:
    """``rig record``: one take, a live status line, Ctrl-C stops cleanly."""
    config = _load(args, "rig record")
    if config is None:
        return 2
    participants = tuple(p for p in (args.participants or "").split(",") if p)
    try:  # names first: a typo must not wait for the whole rig to start
        validate_name("take", args.take)
        validate_name("session", args.session or config.storage.session)
        for p in participants:
            validate_name("participant", p)
    except InvalidNameError as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        with running_rig(config, log_level=args.recorder_log_level) as coordinator:
            _wait_ready(coordinator)
            manifest = _record_one(coordinator, args.take, session=args.session, participants=participants,
                                   protocol_step=args.step, duration=args.duration, live=not args.json)  # fmt: skip
    except RootLockedError as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 3
    except (InvalidNameError, TakeExistsError) as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 2
    except (CoordinatorError, OSError, ValueError) as exc:
        print(f"rig record: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(manifest, indent=2, default=str))
    else:
        print("\n".join(_summary(manifest)))
    return 0 if manifest.get("state") in ("ready", "recovered") and not manifest.get("error") else 1
