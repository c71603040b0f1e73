"""What several ``rig`` commands share: the configuration, the running rig, the operator's status line.

::

    config = config_from_args(args, "rig record")      # None: the error is printed, exit 2
    signal.signal(signal.SIGTERM, stop_on_sigterm)     # SIGTERM stops like Ctrl-C
    with running_rig(config) as coordinator:
        wait_ready(coordinator)
        print(status_line(coordinator.status()))

The coordinator, the bus, calibration and the store load inside the functions that use them,
so that importing this module (``rig --help`` does) stays quick.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

log = logging.getLogger(__name__)

__all__ = [
    "READY_TIMEOUT",
    "MANIFEST_LIMIT",
    "config_from_args",
    "stop_on_sigterm",
    "running_rig",
    "wait_ready",
    "status_line",
    "session_takes",
    "newest_profiles",
    "bus_client_curve",
]

#: Seconds for every recorder to publish status (JACK and NatNet take a few to connect).
READY_TIMEOUT = 30.0
#: A take's manifest is tens of kB; this bounds what listing a session reads of one that is not.
MANIFEST_LIMIT = 64 << 20


def config_from_args(args: argparse.Namespace, prog: str) -> Any | None:
    """The rig configuration of ``--config`` (the embedded default without it), ``--root`` applied.

    A configuration that cannot be read is printed as ``prog: problem`` on stderr and gives
    None: the command then exits 2.
    """
    from rig.coordinator.config import ConfigError, load_config

    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    if getattr(args, "root", None):
        storage = dataclasses.replace(config.storage, root=Path(args.root).resolve())
        config = dataclasses.replace(config, storage=storage)
    return config


def bus_client_curve(config: Any, endpoint: str) -> Any:
    """The CURVE keys to connect to ``endpoint`` of the coordinator (``None`` on loopback without ``[bus.curve]``).

    :class:`ValueError` when ``endpoint`` is on another host and ``[bus.curve]`` does not name
    the coordinator's public key and this host's keys: the bus refuses such a connection.
    """
    from rig.bus import is_loopback

    if config.bus.curve is not None and config.bus.curve.server_public_key_file is not None:
        return config.bus.curve.client_curve()
    if not is_loopback(endpoint):
        raise ValueError(
            f"{endpoint} is not on this host: [bus.curve] needs server_public_key_file (the coordinator's "
            "public key) and secret_key_file (this host's keys) to subscribe with CURVE"
        )
    return None


def stop_on_sigterm(_signum: int, _frame: Any) -> None:
    """A SIGTERM handler that stops the command as Ctrl-C does (its ``KeyboardInterrupt`` cleanup runs)."""
    raise KeyboardInterrupt


@contextmanager
def running_rig(config: Any, *, sim_overrides: dict | None = None, log_level: str = "WARNING") -> Iterator[Any]:
    """The started coordinator of ``config`` (and the simulator, when a device is ``sim://``), stopped on exit."""
    from rig.coordinator import Coordinator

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


def wait_ready(coordinator: Any, timeout: float = READY_TIMEOUT) -> None:
    """Wait until every recorder publishes status; raises ``CoordinatorError`` naming those that did not."""
    from rig.coordinator import CoordinatorError

    if not coordinator.wait_ready(timeout):
        missing = [name for name, s in coordinator.supervisor.status().items() if s is None]
        raise CoordinatorError(
            f"recorder(s) {', '.join(missing)} did not come up within {timeout:g} s (see the log above)"
        )


def _db(values: list | None) -> str:
    if not values:
        return "-"
    return "/".join("-inf" if v is None or v == float("-inf") else f"{v:.0f}" for v in values)


def status_line(status: dict) -> str:
    """One line for the operator: take, time, and the health of every recorder.

    While a take records, counters are the take's own (they start at 0 with it, whatever the
    recorder counted before; between takes, the recorder's) and a fault going on now is said
    in capitals: ``DISCONNECTED``, ``NO PULSES``, ``STALLED``, ``DOWN``.
    """
    parts = [_take_part(status)]
    faults = status.get("take_faults") or {}
    for name, s in (status.get("recorders") or {}).items():
        parts.append(_recorder_part(name, s, status, faults.get(name) or {}))
    restarts = sum((status.get("restarts") or {}).values())
    if restarts:
        parts.append(f"restarts {restarts}")
    free = status.get("disk_free_bytes")
    if free is not None:
        parts.append(f"disk {free / 1e9:.1f} GB")
    return "  ".join(parts)


def _take_part(status: dict) -> str:
    if status.get("take"):
        elapsed = status.get("elapsed_s") or 0.0
        return f"{Path(status['take']).name} {int(elapsed // 60):02d}:{elapsed % 60:04.1f}"
    if status.get("finalizing"):
        return f"finalizing {Path(status['finalizing']).name}"
    return status.get("state", "?")


def _recorder_part(name: str, s: dict | None, status: dict, mine: dict) -> str:
    """One recorder's part of the status line; ``mine`` is its entry of the take's faults."""
    if s is None:
        return f"{name} (starting)"
    alive = (s.get("supervisor") or {}).get("alive", True)
    flag = "" if alive else " DOWN"
    if s.get("state") == "failed":
        flag += " FAILED"
    counts = mine.get("counts") or {}
    conditions = mine.get("conditions") or {}
    in_take = bool(status.get("take"))

    def count(key: str) -> int:
        # in a take, only the take's own counts (none yet: 0), never what the recorder counted before it
        if in_take:
            return int(counts.get(key) or 0)
        return int(s.get(key) or 0)

    kind = s.get("kind")
    if kind == "mocap":
        text = f"{name} {s.get('fps') or 0:.1f} fps drop {count('dropped')}"
        if count("restarts"):
            text += f" MOTIVE RESTARTED {count('restarts')}"
        if "no_frames" in conditions:
            text += " NO FRAMES"
        return text + flag
    if kind == "audio":
        text = f"{name} peak {_db(s.get('peak_dbfs'))} dBFS xrun {count('overflows')}"
        if "stream_stopped" in conditions or "audio_stalled" in conditions or s.get("device_error"):
            text += " STALLED"
        return text + flag
    if kind == "pulse":
        rate = s.get("rate_hz")
        lock = (status.get("pulse_lock") or {}).get(name, "")
        if "disconnected" in conditions:
            lock = "DISCONNECTED"
        elif "no_pulses" in conditions:
            lock = "NO PULSES"
        text = f"{name} {rate:.2f} Hz" if rate and lock not in ("DISCONNECTED", "NO PULSES") else f"{name}"
        text += f" {lock}" if lock else ""
        if count("disconnects"):
            text += f" disconnects {count('disconnects')}"
        return text + flag
    return f"{name}{flag}"


def session_takes(session_dir: Path, *, include_calibration: bool = False) -> list[Path]:
    """The take folders of a session (every folder with a ``take.json``), calibration takes left out unless asked."""
    from rig.store.layout import MANIFEST, take_dirs
    from rig.store.textfile import read_text_file

    takes = []
    for take in take_dirs(session_dir):
        manifest = take / MANIFEST
        try:  # a regular file only (a FIFO or /dev/zero in its place would block this loop for ever)
            data = json.loads(read_text_file(manifest, limit=MANIFEST_LIMIT))
        except (OSError, ValueError, RecursionError):
            data = None  # unreadable: the job refuses it with the reason
        step = data.get("protocol_step") if isinstance(data, dict) else None
        step = step if isinstance(step, str) else ""  # not a manifest (a list, a number): the job refuses it
        if include_calibration or not step.startswith("calibration"):
            takes.append(take)
    return takes


def newest_profiles(root: Path) -> dict[str, dict]:
    """:func:`calibration.profile.newest_profiles` (imported when called: ``rig --help`` stays light)."""
    from calibration.profile import newest_profiles as newest

    return newest(root)
