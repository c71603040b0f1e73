"""The coordinator: one per storage root; runs takes over the recorder processes.

::

    from rig.coordinator import Coordinator, load_config

    with Coordinator(load_config("rig.toml")) as coord:     # locks the root, starts the recorders
        coord.wait_ready(10.0)
        coord.start_take("T003", participants=("P01", "P02"), protocol_step="topic 1")
        coord.mark("laugh")
        ...
        manifest = coord.stop_take()                        # stopped, finalized: state "ready"

It binds a control server (``cfg.bus.control``) with the commands ``status``, ``start_take``
{take, session?, participants?, protocol_step?, cast?}, ``stop_take`` {wait?}, ``mark`` {label, ...}
and ``shutdown``, and publishes ``status.coordinator`` on ``cfg.bus.status`` at
:data:`STATUS_HZ`. Over the bus ``stop_take`` returns once the recorders have stopped and the
take is marked stopped; finalize then runs in the background (``status.coordinator`` shows
``finalizing`` and then the take's verdict) unless ``wait=true`` is asked.

What it guards, so a capture day is not lost to one fault:

* **One coordinator per root.** An exclusive ``flock`` on ``<root>/.coordinator.lock``
  (released by the kernel even after ``kill -9``); a second coordinator on the same root
  raises :class:`RootLockedError` naming the holder's pid.
* **The disk.** Before a take, the root must have :attr:`Coordinator.min_free_bytes` free;
  during one, the take is stopped cleanly (recorders stop, files closed, the take marked
  stopped and finalized as far as the disk allows) when the free space falls below
  :attr:`Coordinator.stop_free_bytes` or a recorder reports a write error (``state:
  failed``). Earlier takes are never touched; the error says what and where.
* **Abandoned takes.** Takes under the root left in state ``recording`` by a coordinator
  that died are listed in the status and the log (``rig take recover PATH`` finalizes them).
* **Hand-off.** Every take that finalizes ``ready`` or ``recovered`` is written to the spool
  (``<root>/spool/pending/<session>-<take>.json``) and announced as ``take.ready`` on
  ``cfg.bus.handoff``, so feature extraction and exports can start; a consumer that was down
  finds it in the spool. A hand-off that fails is logged; it never fails the take.
* **Motive's own recording** (``[motive] record = true``): ``SetRecordTakeName``,
  ``StartRecording`` with every take and ``StopRecording`` after it, sent through the mocap
  recorder's NatNet client; the frames' recording flag is checked and a mismatch goes to the
  take's journal as a warning.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import threading
import time
from pathlib import Path
from typing import Any, Callable

import zmq

from rig.bus import BusError, ControlServer, RateLimiter, StatusPublisher
from rig.bus.handoff import HandoffPublisher, Spool
from rig.store import validate_name
from rig.take import Take, finalize, TakeError

from .errors import CoordinatorError, RootLockedError
from .pulse_lock import PULSE_RATE_PPM, pulse_lock
from .root_lock import LOCK_FILE, RootLock, abandoned_takes
from .take_args import MAX_MARK_FIELDS, MAX_MARK_TEXT, MAX_PARTICIPANTS, MAX_PROTOCOL_STEP, check_mark, check_take_args
from .take_faults import TakeFaults

from .supervisor import Supervisor

__all__ = [
    "Coordinator",
    "CoordinatorError",
    "RootLockedError",
    "RootLock",
    "STATUS_HZ",
    "LOCK_FILE",
    # defined in rig.coordinator.root_lock and rig.coordinator.take_args, importable from here as before
    "abandoned_takes",
    "PULSE_RATE_PPM",
    "check_mark",
    "check_take_args",
    "MAX_MARK_FIELDS",
    "MAX_MARK_TEXT",
    "MAX_PARTICIPANTS",
    "MAX_PROTOCOL_STEP",
]

log = logging.getLogger(__name__)

STATUS_HZ = 2.0
MIN_FREE_BYTES = 1 << 30  # refuse to start a take with less than 1 GiB free
STOP_FREE_BYTES = 64 << 20  # stop a running take below 64 MiB free (the recorders flush each 0.5 s)
MOTIVE_FLAG_GRACE = 2.0  # s after StartRecording before the frames' recording flag must be set
MONITOR_INTERVAL = 0.1  # s


class Coordinator:
    """Supervises the recorders of one config and runs the take lifecycle; see the module docstring.

    ``devices`` overrides ``config.devices`` with resolved ``{role: (kind, url)}`` (the CLI
    resolves ``sim://`` URLs to the simulated rig's real endpoints). ``control`` / ``status``
    override the bus endpoints (tests pass ``tcp://127.0.0.1:*``).
    """

    def __init__(
        self,
        config: Any,
        *,
        devices: dict[str, tuple[str, str]] | None = None,
        control: str | None = None,
        status: str | None = None,
        server_curve: Any = None,
        min_free_bytes: int = MIN_FREE_BYTES,
        stop_free_bytes: int = STOP_FREE_BYTES,
        recorder_log_level: str = "INFO",
        handoff: str | None = None,
    ) -> None:
        self.config = config
        self.root = Path(config.storage.root)
        self.session = config.storage.session
        if devices is None:
            devices = {role: (d.kind, d.url) for role, d in config.devices.items()}
        if any(url.startswith("sim:") for _, url in devices.values()):
            raise CoordinatorError(
                "sim:// device URLs must be resolved to the simulated rig's endpoints first (rig record does)"
            )
        self.devices = dict(devices)
        self.control_endpoint = control or config.bus.control
        self.status_endpoint = status or config.bus.status
        self.handoff_endpoint = handoff or config.bus.handoff
        self.server_curve = server_curve
        self.min_free_bytes = int(min_free_bytes)
        self.stop_free_bytes = int(stop_free_bytes)
        lsl = {**dataclasses.asdict(config.lsl), "fps": config.rates.fps} if config.lsl.enabled else None
        self.supervisor = Supervisor(
            self.devices,
            base_port=config.bus.recorder_base_port,
            log_level=recorder_log_level,
            root=self.root,
            lsl=lsl,
        )
        self._markers = None  # the live LSL marker outlet (rig.lsl), with [lsl] enabled and markers on
        if config.lsl.enabled and config.lsl.markers:
            from rig.lsl import LslSettings, MarkerOutlet

            self._markers = MarkerOutlet(LslSettings.from_dict(dataclasses.asdict(config.lsl)))
        self._lock = threading.RLock()
        self._root_lock = RootLock(self.root)
        self._server: ControlServer | None = None
        self._publisher: StatusPublisher | None = None
        self._handoff: HandoffPublisher | None = None
        self._spool: Spool | None = None
        self._monitor: threading.Thread | None = None
        self._stop = threading.Event()
        self.take: Take | None = None
        self.state = "starting"  # starting | idle | recording | stopping | finalizing | shut down
        self.last_take: dict | None = None  # {"path", "state", "verdict", "warnings", "error"}
        self.finalizing: str | None = None  # the take being finalized now
        self._faults: TakeFaults | None = None
        self.last_error: str | None = None
        self.abandoned: list[str] = []
        self._take_started = 0.0
        self._motive_checked = False
        self._finalizer: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Coordinator":
        # One access policy for participants' data: the umask is inherited by the recorder
        # processes, the root's group and set-group-ID bit by every folder made under it.
        access = getattr(self.config.storage, "access", None)
        if access is not None:
            access.apply()
            try:
                access.prepare_root(self.root)
            except OSError as exc:
                raise CoordinatorError(
                    f"storage root {str(self.root)!r} is not usable: cannot give it the access "
                    f"policy ({access.describe()}): {exc.strerror or exc}"
                ) from exc
            log.info("participants' data under %s: %s", self.root, access.describe())
        self._root_lock.acquire()
        try:
            self.abandoned = abandoned_takes(self.root)
            for path in self.abandoned:
                log.warning(
                    "take %s was left recording by a coordinator that stopped; `rig take recover %s` finalizes it",
                    path,
                    path,
                )
            self._publisher = StatusPublisher(self.status_endpoint, curve=self.server_curve)
            self._server = ControlServer(self.control_endpoint, self._handlers(), curve=self.server_curve).start()
            self._handoff = self._open_handoff()
            self.supervisor.start()
        except BaseException:
            self._close_bus()
            self._root_lock.release()
            raise
        self.state = "idle"
        self._monitor = threading.Thread(target=self._watch, name="rig.coordinator", daemon=True)
        self._monitor.start()
        log.info(
            "coordinator on %s: control %s, status %s, recorders %s",
            self.root,
            self._server.endpoint,
            self._publisher.endpoint,
            ", ".join(f"{r}={u}" for r, (_, u) in self.devices.items()),
        )
        return self

    @property
    def control(self) -> str:
        """The bound control endpoint (with the port chosen for ``tcp://127.0.0.1:*``)."""
        return self._server.endpoint if self._server is not None else self.control_endpoint

    @property
    def status_address(self) -> str:
        return self._publisher.endpoint if self._publisher is not None else self.status_endpoint

    def wait_ready(self, timeout: float = 15.0) -> bool:
        """True once every recorder has published status."""
        return self.supervisor.wait_ready(timeout)

    def wait_finalized(self, timeout: float | None = None) -> dict | None:
        """Wait for a background finalize (after ``stop_take(wait=False)`` or an automatic stop).

        Returns the last take's summary.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.state in ("stopping", "finalizing") or (self._finalizer is not None and self._finalizer.is_alive()):
            if deadline is not None and time.monotonic() > deadline:
                break
            time.sleep(0.05)
        return self.last_take

    def shutdown(self) -> None:
        """Stop an open take (finalized), the recorders, the bus; release the root."""
        if self.take is not None:
            try:
                self.stop_take(reason="coordinator shutdown")
            except CoordinatorError as exc:
                log.error("%s", exc)
        if self._finalizer is not None:
            self._finalizer.join()
        self._stop.set()
        if self._monitor is not None:
            self._monitor.join(2.0)
        self.supervisor.shutdown()
        self.state = "shut down"
        self._close_bus()
        self._root_lock.release()

    def _open_handoff(self) -> HandoffPublisher | None:
        try:
            self._spool = Spool(self.root / "spool")
        except OSError as exc:  # an unusable root is reported when a take starts
            log.warning("no hand-off spool: %s", exc)
            return None
        try:
            return HandoffPublisher(self.handoff_endpoint, spool=self._spool, curve=self.server_curve)
        except (BusError, zmq.ZMQError) as exc:  # e.g. the port is taken: consumers still find every take in the spool
            log.warning(
                "take.ready will not be published on %s (%s); ready takes still go to the spool %s",
                self.handoff_endpoint,
                exc,
                self._spool.root,
            )
            return None

    def _hand_off(self, path: Path, manifest: dict) -> None:
        name = f"{manifest.get('session')}-{manifest.get('take')}"
        try:
            if self._handoff is not None:
                self._handoff.publish_ready(str(path), manifest, name=name)
            elif self._spool is not None:
                self._spool.add(
                    {
                        "name": name,
                        "take_path": str(path),
                        "manifest": manifest,
                        "t_wall_ns": time.time_ns(),
                        "t_mono_ns": time.monotonic_ns(),
                    }
                )
        except (BusError, OSError, ValueError) as exc:
            log.error("take %s is ready but its hand-off failed: %s", path, exc)

    def _close_bus(self) -> None:
        if self._handoff is not None:
            self._handoff.close()
            self._handoff = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._publisher is not None:
            self._publisher.close()
            self._publisher = None

    def __enter__(self) -> "Coordinator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ takes

    def start_take(
        self,
        take: str,
        *,
        session: str | None = None,
        participants=(),
        protocol_step: str | None = None,
        cast: dict[str, dict] | None = None,
    ) -> Take:
        """Create ``<root>/<session>/<take>`` and start every recorder in it.

        Raises :class:`CoordinatorError` (a take is open, the disk is too full, the root is not
        writable, a recorder refused) and :class:`rig.store.InvalidNameError` /
        :class:`rig.store.TakeExistsError` for names. A take that cannot start on every
        recorder is stopped again, so nothing half-started stays open.
        """
        check_take_args(participants, protocol_step)
        session = validate_name("session", session or self.session)
        validate_name("take", take)
        with self._lock:
            if self._finalizer is not None and self._finalizer.is_alive():
                self._finalizer.join()
            if self.take is not None:
                raise CoordinatorError(f"a take is already recording: {self.take.path}")
            free = self.disk_free()
            if free is not None and free < self.min_free_bytes:
                raise CoordinatorError(
                    f"only {free / 1e6:.0f} MB free on {self.root}; a take needs at least "
                    f"{self.min_free_bytes / 1e6:.0f} MB. Free space or choose another root"
                )
            rates = {k: v for k, v in vars(self.config.rates).items() if v is not None} if self.config.rates else {}
            try:
                t = self.supervisor.start_take(
                    self.root,
                    session,
                    take,
                    participants=participants,
                    protocol_step=protocol_step,
                    cast=cast,
                    rates=rates,
                    devices={r: u for r, (_, u) in self.devices.items()},
                )
            except OSError as exc:
                if isinstance(exc, FileExistsError):
                    raise
                raise CoordinatorError(f"cannot create the take under {self.root}: {exc.strerror or exc}") from exc
            failed = list(self.supervisor.start_failures)
            self.take = t
            self._take_started = time.monotonic()
            self._faults = TakeFaults(self.supervisor.status())
            self._motive_checked = False
            self.state = "recording"
            self.last_error = None
        if failed:
            self.stop_take(reason=f"recorder(s) {', '.join(failed)} did not start")
            raise CoordinatorError(
                f"take {t.path} stopped at once: recorder(s) {', '.join(failed)} did not start (see the log)"
            )
        self._motive_start(t)
        log.info("take %s recording", t.path)
        if self._markers is not None:
            t.listener = self._markers.push_event
            step = f" ({protocol_step})" if protocol_step else ""
            self.lsl_marker(f"take start {t.manifest.get('session')}/{t.manifest.get('take')}{step}")
        return t

    def lsl_marker(self, text: str) -> None:
        """A marker on the live LSL marker stream (nothing without one): e.g. a protocol cue as it is sent."""
        if self._markers is not None:
            try:
                self._markers.push(text)
            except Exception:  # the live view must not stop the capture
                log.exception("LSL marker %r could not be pushed", text[:80])

    def mark(self, label: str, **fields: Any) -> dict:
        """An operator mark in the open take's journal (``kind: mark``).

        A label is a few words (at most :data:`MAX_MARK_TEXT` characters) and the extra fields a few
        scalars: a mark from the network must not fill the journal (CoordinatorError otherwise).
        """
        check_mark(label, fields)
        with self._lock:
            if self.take is None:
                raise CoordinatorError("no take is recording: nothing to mark")
            return self.take.event("mark", label=str(label), **fields)

    def stop_take(
        self, *, reason: str | None = None, wait: bool = True, on_stage: Callable[[str], None] | None = None
    ) -> dict:
        """Stop the recorders, mark the take stopped, finalize it (in the background if not ``wait``).

        Returns the manifest when finalized here, else ``{"path", "state": "stopped"}``.
        ``on_stage`` is finalize's progress callback (each stage's name before it runs).
        Never raises for a disk that is full: the take then stays ``stopped`` (or
        ``recording`` when even its manifest could not be written) and ``rig take recover``
        finishes it once there is space.
        """
        with self._lock:
            t = self.take
            if t is None:
                raise CoordinatorError("no take is recording")
            self.state = "stopping"
            self._motive_stop(t)
            if reason:
                self._journal(t, "stop_reason", reason=reason)
            try:
                self.supervisor.stop_take(finalize_take=False)
            except OSError as exc:  # the manifest could not be rewritten: the disk is full
                self.last_error = f"take {t.path}: could not mark it stopped: {exc}"
                log.error("%s", self.last_error)
            self.take = None
            self.state = "finalizing"
            self.finalizing = str(t.path)
        if wait:
            return self._finalize(t.path, reason, on_stage)
        self._finalizer = threading.Thread(
            target=self._finalize, args=(t.path, reason, on_stage), name="rig.coordinator.finalize", daemon=True
        )
        self._finalizer.start()
        return {"path": str(t.path), "state": "stopped"}

    def _finalize(self, path: Path, reason: str | None, on_stage: Callable[[str], None] | None = None) -> dict:
        try:
            manifest = finalize(path, on_stage=on_stage)
            self.last_take = {
                "path": str(path),
                "state": manifest["state"],
                "verdict": (manifest.get("sync") or {}).get("verdict"),
                "warnings": manifest.get("warnings", []),
                "error": reason,
            }
            log.info("take %s %s (sync %s)", path, manifest["state"], self.last_take["verdict"])
            sync = manifest.get("sync") or {}
            self.lsl_marker(f"take {manifest['state']} {path.parent.name}/{path.name}: sync {sync.get('verdict')}")
            for warning in sync.get("warnings") or []:
                self.lsl_marker(f"sync warning {path.name}: {warning}")
            if manifest["state"] in ("ready", "recovered"):
                self._hand_off(path, manifest)
        except (OSError, TakeError) as exc:
            error = f"take {path} could not be finalized: {exc}; free space, then `rig take recover {path}`"
            log.error("%s", error)
            self.last_error = error
            manifest = {"path": str(path), "state": "stopped", "error": error}
            self.last_take = {
                "path": str(path),
                "state": "stopped",
                "verdict": None,
                "warnings": [],
                "error": reason or error,
            }
        with self._lock:
            if self.state == "finalizing":
                self.state = "idle"
            if self.finalizing == str(path):
                self.finalizing = None
        return manifest

    # ------------------------------------------------------------------ Motive

    def _mocap_role(self) -> str | None:
        return next((r for r, (kind, _) in self.devices.items() if kind == "mocap"), None)

    def natnet_command(self, command: str) -> dict:
        """Send ``command`` to Motive's command port through the mocap recorder's NatNet client; its reply.

        ``{"ok": False, "error": ...}`` when there is no mocap recorder or it did not answer.
        """
        role = self._mocap_role()
        if role is None:
            return {"ok": False, "error": "no mocap recorder"}
        try:
            return self.supervisor.request(role, "natnet_command", command=command)
        except BusError as exc:
            return {"ok": False, "error": str(exc)}

    def _motive_command(self, take: Take, command: str) -> bool:
        if self._mocap_role() is None:
            return False
        reply = self.natnet_command(command)
        ok = bool(reply.get("ok")) and reply.get("result") in (0, None)
        if not ok:
            self._journal(
                take,
                "warning",
                source="motive",
                message=f"Motive command {command!r} failed: {reply.get('error') or reply}",
            )
        return ok

    def _motive_start(self, take: Take) -> None:
        if not self.config.motive.record:
            return
        name = f"{self.config.motive.take_name_prefix}{take.manifest['session']}_{take.manifest['take']}"
        self._motive_command(take, f"SetRecordTakeName,{name}")
        if self._motive_command(take, "StartRecording"):
            self._journal(take, "motive_recording", on=True, take_name=name)

    def _motive_stop(self, take: Take) -> None:
        if self.config.motive.record and self._motive_command(take, "StopRecording"):
            self._journal(take, "motive_recording", on=False)

    def _check_motive_flag(self, take: Take, mocap: dict | None) -> None:
        if self._motive_checked or not (self.config.motive.record and self.config.motive.check_recording_flag):
            return
        if time.monotonic() - self._take_started < MOTIVE_FLAG_GRACE or mocap is None:
            return
        self._motive_checked = True
        flag = mocap.get("motive_recording")
        if flag is not True:
            message = (
                "Motive is not recording: the frames' recording flag is clear after StartRecording"
                if flag is False
                else "Motive's recording flag is unknown (no frames)"
            )
            log.warning("take %s: %s", take.path, message)
            self._journal(take, "warning", source="motive", message=message)

    # ------------------------------------------------------------------ watching

    def disk_free(self) -> int | None:
        try:
            return shutil.disk_usage(self.root).free
        except OSError:
            return None

    def _journal(self, take: Take, kind: str, **fields: Any) -> None:
        try:
            take.event(kind, **fields)
        except (OSError, ValueError) as exc:  # a full disk must not stop the stop
            log.error("could not journal %s in %s: %s", kind, take.path, exc)

    def _watch(self) -> None:
        limiter = RateLimiter(STATUS_HZ)
        while not self._stop.wait(MONITOR_INTERVAL):
            try:
                self._check_take()
                if limiter.ready() and self._publisher is not None:
                    self._publisher.publish("status.coordinator", self.status())
            except Exception:
                log.exception("coordinator monitor failed")

    def _check_take(self) -> None:
        take = self.take
        if take is None or self.state != "recording":
            return
        recorders = self.supervisor.status()
        if self._faults is not None:  # device faults of this take, in its journal as they happen
            for event in self._faults.update(recorders, time.monotonic()):
                log.warning("take %s: %s: %s", take.path, event["recorder"], event["detail"])
                self._journal(take, "device_fault", **event)
        failed = {n: s.get("error") for n, s in recorders.items() if s is not None and s.get("state") == "failed"}
        free = self.disk_free()
        reason = None
        if failed:
            reason = "recorder write error: " + "; ".join(f"{n}: {e}" for n, e in failed.items())
        elif free is not None and free < self.stop_free_bytes:
            reason = (
                f"disk nearly full: {free / 1e6:.1f} MB free on {self.root} "
                f"(stops below {self.stop_free_bytes / 1e6:.0f} MB)"
            )
        if reason is not None:
            log.error("take %s: stopping: %s", take.path, reason)
            self.last_error = f"take {take.path} stopped: {reason}"
            threading.Thread(
                target=self._auto_stop, args=(reason,), name="rig.coordinator.autostop", daemon=True
            ).start()
            self.state = "stopping"
            return
        mocap_role = self._mocap_role()
        self._check_motive_flag(take, recorders.get(mocap_role) if mocap_role else None)

    def _auto_stop(self, reason: str) -> None:
        try:
            with self._lock:
                if self.take is None:
                    return
            self.stop_take(reason=reason, wait=True)
        except Exception:
            log.exception("could not stop the take after: %s", reason)

    # ------------------------------------------------------------------ status and control

    def status(self) -> dict:
        """The coordinator's view: state, take, elapsed, disk, every recorder's latest status."""
        take = self.take
        recorders = self.supervisor.status()
        return {
            "state": self.state,
            "root": str(self.root),
            "take": str(take.path) if take is not None else None,
            "elapsed_s": round(time.monotonic() - self._take_started, 3) if take is not None else None,
            "take_faults": self._faults.status() if take is not None and self._faults is not None else None,
            "finalizing": self.finalizing,
            "disk_free_bytes": self.disk_free(),
            "recorders": recorders,
            "restarts": {n: r.restarts for n, r in self.supervisor.recorders.items()},
            "pulse_lock": pulse_lock(recorders, self.config.rates),
            "last_take": self.last_take,
            "last_error": self.last_error,
            "abandoned_takes": self.abandoned,
        }

    def _handlers(self) -> dict:
        def start_take(
            take: str,
            session: str | None = None,
            participants=(),
            protocol_step: str | None = None,
            cast: dict | None = None,
        ) -> dict:
            check_take_args(participants if participants is not None else (), protocol_step)
            t = self.start_take(
                take, session=session, participants=tuple(participants or ()), protocol_step=protocol_step, cast=cast
            )
            return {"path": str(t.path)}

        def stop_take(wait: bool = False, reason: str | None = None) -> dict:
            result = self.stop_take(reason=reason, wait=bool(wait))
            return {
                "path": result.get("path", str(self.last_take["path"]) if self.last_take else None),
                "state": result.get("state"),
                "verdict": (result.get("sync") or {}).get("verdict"),
            }

        def mark(label: str, **fields: Any) -> dict:
            return {"event": self.mark(label, **fields)}

        def shutdown() -> dict:
            threading.Thread(target=self.shutdown, name="rig.coordinator.shutdown", daemon=True).start()
            return {}

        return {
            "status": self.status,
            "start_take": start_take,
            "stop_take": stop_take,
            "mark": mark,
            "shutdown": shutdown,
        }
