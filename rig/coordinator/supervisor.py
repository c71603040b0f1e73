"""The supervisor: one recorder process per device, watched, restarted, and the take told.

::

    from rig.coordinator import Supervisor

    sup = Supervisor({"mocap": ("mocap", "natnet://127.0.0.1?command_port=1510&multicast=1"),
                      "pulse": ("pulse", "serial:///dev/ttyACM0")}).start()
    sup.wait_ready(5.0)                      # every recorder has published status
    take = sup.start_take("/data/rig", "S01", "T003")
    ...
    manifest = sup.stop_take()               # stop on all, Take.stop, finalize -> "ready"
    sup.shutdown()

Each recorder runs ``python -m rig.recorders.process`` on its own loopback TCP control and
status ports (chosen free at construction, or ``base_port + 2*i`` / ``+1``), kept across
restarts so subscribers and clients reconnect by themselves. A watch thread polls every
:data:`POLL_INTERVAL` s: a process that exited, or that has published no status for
:data:`SILENCE_TIMEOUT` s (after it first did, or after :data:`STARTUP_GRACE` s), is
*crashed*: it is reported (:attr:`Supervisor.events` and the log), killed if still there,
and restarted. If a take is open, the take's ``events.jsonl`` gets ``recorder_crashed``
and ``recorder_restarted`` (``name``, ``at_ns`` = ``time.perf_counter_ns()``), and the new
process is started with ``--take-directory`` naming a fresh segment subdirectory
``<role dir>/segment-N/`` (the writers create their files exclusively, so the restarted
recorder cannot reuse ``packets.rec``): it records there as soon as its device is open,
before it first publishes status (which is when ``recorder_resumed`` is journaled; a
process that could not start the take is sent ``start_take`` once more). Each recorder's
exit is awaited by a thread of its own, so a death is handled at once, and the torn tail of
the dead segment is cut after the restart, not before. Beside each recorder waits a
**standby** (``--standby``, started :data:`STANDBY_DELAY` s after its recorder came up): an
interpreter with the kind's modules loaded and nothing opened, which takes over on one line
of orders on its stdin (the endpoints and the segment) and so skips most of what a restart
costs; it exits when its stdin closes (the supervisor shut down or died). Recording resumes
within a second of a ``kill -9`` (``bench/kill_resume.py`` measures it).
Finalize reads the segments in order as one stream per role.

A recorder that crashes again and again (a device that is gone) is restarted after a
delay that doubles per crash in a row (:func:`restart_delay`: 0, 0.5, 1, 2 … 10 s), so the
first restart loses as little as possible and a dead device does not spin.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.bus import BusError, ControlClient, StatusSubscriber
from rig.store import RecordFileError
from rig.store import recover as recover_records
from rig.store.layout import segment_name
from rig.take import Take, create_take, finalize

__all__ = ["Supervisor", "RecorderProcess", "POLL_INTERVAL", "SILENCE_TIMEOUT", "STARTUP_GRACE"]

log = logging.getLogger(__name__)

POLL_INTERVAL = 0.05  # s: a dead recorder is noticed within this (resume within 1 s of a kill -9)
SILENCE_TIMEOUT = 1.0  # s without status after the first one = crashed
STARTUP_GRACE = 10.0  # s a fresh process may take before its first status
CONTROL_TIMEOUT = 3.0  # s
# A recorder that keeps dying (device unplugged, port taken) is restarted after a delay that
# doubles per consecutive crash, so it neither spins the CPU nor floods the journal; a process
# that stayed up for STABLE_AFTER seconds counts as healthy again.
BACKOFF_FIRST = 0.0  # s: the first restart is immediate (the take is losing data)
BACKOFF_BASE = 0.5  # s
BACKOFF_MAX = 10.0  # s
STABLE_AFTER = 10.0  # s
# A standby (``--standby``: interpreter started, modules loaded, nothing opened) waits beside each
# recorder and takes over when it dies: a restart then costs the device's opening only. It is
# started this long after its recorder came up, so that it never competes for the CPU with the
# rig's start or a restart (a recorder dying again within this is restarted from scratch).
STANDBY_DELAY = 5.0  # s
STANDBY_RETRY = 10.0  # s before another standby when one died while waiting


def restart_delay(consecutive: int) -> float:
    """Seconds to wait before restart number ``consecutive`` (1 = the first crash in a row)."""
    if consecutive <= 1:
        return BACKOFF_FIRST
    return min(BACKOFF_MAX, BACKOFF_BASE * 2 ** (consecutive - 2))


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RecorderProcess:
    """One supervised recorder: its role name, kind, device URL, endpoints and current process."""

    name: str
    kind: str
    url: str
    control: str
    status: str
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    last_status_at: float | None = None
    last_seq: int | None = None
    latest: dict | None = None
    restarts: int = 0
    consecutive_crashes: int = 0
    restart_at: float | None = None  # monotonic time of a restart waiting out its backoff
    segment: int = 0  # which take segment the current process writes (0: <role>/, N: <role>/segment-N/)
    resume_pending: bool = False
    subscriber: StatusSubscriber | None = field(default=None, repr=False)
    client: ControlClient | None = field(default=None, repr=False)
    standby: subprocess.Popen | None = field(default=None, repr=False)  # a warm process waiting to take over
    standby_at: float | None = None  # monotonic time to start the next standby

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid


class Supervisor:
    """Starts, watches and restarts one recorder process per entry of ``recorders``.

    ``recorders`` maps a role name (also the take subdirectory: ``mocap``, ``pulse``) to
    ``(kind, device_url)``. ``base_port`` fixes the endpoints (control ``base_port+2i``,
    status ``base_port+2i+1``); without it free loopback ports are chosen.
    """

    def __init__(
        self,
        recorders: dict[str, tuple[str, str]],
        *,
        base_port: int | None = None,
        python: str = sys.executable,
        log_level: str = "INFO",
        restart: bool = True,
        standby: bool = True,
        root: str | os.PathLike[str] | None = None,
        lsl: dict | None = None,
    ) -> None:
        if not recorders:
            raise ValueError("no recorders to supervise")
        self.python = python
        self.base_port = base_port
        self.log_level = log_level
        self.restart = restart
        self.use_standby = standby and restart
        self.root = None if root is None else str(root)  # the recorders refuse takes outside it
        self.lsl = lsl  # the live LSL outlets' settings (rig.lsl), for the recorders that have one
        self.recorders: dict[str, RecorderProcess] = {}
        for i, (name, (kind, url)) in enumerate(recorders.items()):
            if base_port is None:
                cport, sport = _free_tcp_port(), _free_tcp_port()
            else:
                cport, sport = base_port + 2 * i, base_port + 2 * i + 1
            self.recorders[name] = RecorderProcess(
                name, kind, url, f"tcp://127.0.0.1:{cport}", f"tcp://127.0.0.1:{sport}"
            )
        self.events: list[dict] = []  # crashed / restarted / resumed, for reporting
        self.start_failures: list[str] = []  # recorders that refused the last start_take
        self.stop_summaries: dict[str, dict | None] = {}  # each recorder's stop_take summary of the last take
        self.take: Take | None = None
        self._lock = threading.RLock()
        self._crash_lock = threading.Lock()  # one thread at a time ends and restarts a recorder
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ processes

    def start(self) -> "Supervisor":
        for rec in self.recorders.values():
            rec.subscriber = StatusSubscriber(rec.status, topics=(f"status.{rec.kind}",))
            rec.client = ControlClient(rec.control, timeout=CONTROL_TIMEOUT)
            self._spawn(rec)
        self._thread = threading.Thread(target=self._watch, name="rig.coordinator.supervisor", daemon=True)
        self._thread.start()
        return self

    def _spawn(self, rec: RecorderProcess, take_directory: Path | None = None) -> None:
        if not self._promote_standby(rec, take_directory):
            cmd = [
                self.python,
                "-m",
                "rig.recorders.process",
                "--kind",
                rec.kind,
                "--device",
                rec.url,
                "--control",
                rec.control,
                "--status",
                rec.status,
                "--log-level",
                self.log_level,
                *self._root_args(),
            ]
            if take_directory is not None:
                cmd += ["--take-directory", str(take_directory)]
            rec.proc = subprocess.Popen(cmd)
            log.info("started %s recorder %r (pid %d) on %s", rec.kind, rec.name, rec.proc.pid, rec.url)
        rec.started_at = time.monotonic()
        rec.last_status_at = None
        rec.last_seq = None
        rec.standby_at = rec.started_at + STANDBY_DELAY if self.use_standby else None
        threading.Thread(
            target=self._await_exit, args=(rec, rec.proc), name=f"rig.supervisor.wait-{rec.name}", daemon=True
        ).start()

    def _await_exit(self, rec: RecorderProcess, proc: subprocess.Popen) -> None:
        """Block on ``proc``'s exit and handle it at once (the poll would notice it up to a poll later)."""
        code = proc.wait()
        if self._stop.is_set():
            return
        try:
            self._crashed(rec, f"exited with {code}", pid=proc.pid)  # a no-op if that process was already handled
        except Exception:
            log.exception("handling the exit of recorder %r failed", rec.name)

    def _root_args(self) -> list[str]:
        """What every recorder process is told besides its device: the storage root, the LSL outlets."""
        out = [] if self.root is None else ["--root", self.root]
        return out + ([] if not self.lsl else ["--lsl", json.dumps(self.lsl)])

    def _promote_standby(self, rec: RecorderProcess, take_directory: Path | None) -> bool:
        """Hand ``rec``'s endpoints (and the take's segment) to its waiting standby; False if there is none."""
        standby, rec.standby = rec.standby, None
        if standby is None or standby.poll() is not None or standby.stdin is None:
            return False
        orders = {
            "control": rec.control,
            "status": rec.status,
            "take_directory": None if take_directory is None else str(take_directory),
        }
        try:
            standby.stdin.write((json.dumps(orders) + "\n").encode())
            standby.stdin.close()
        except OSError as exc:  # it died just now
            log.warning("standby of recorder %r (pid %d) could not take over: %s", rec.name, standby.pid, exc)
            standby.kill()
            standby.wait(2.0)
            return False
        rec.proc = standby
        log.info("standby %s recorder %r (pid %d) took over on %s", rec.kind, rec.name, standby.pid, rec.url)
        return True

    def _keep_standby(self, rec: RecorderProcess, now: float) -> None:
        """Start ``rec``'s standby when it is due (its recorder is up), and notice one that died waiting."""
        if rec.standby is not None:
            if rec.standby.poll() is not None:
                log.warning(
                    "standby of recorder %r (pid %d) exited with %s while waiting",
                    rec.name,
                    rec.standby.pid,
                    rec.standby.returncode,
                )
                rec.standby = None
                rec.standby_at = now + STANDBY_RETRY
            return
        if rec.standby_at is None or now < rec.standby_at or rec.last_status_at is None:
            return
        rec.standby_at = None
        cmd = [
            self.python,
            "-m",
            "rig.recorders.process",
            "--kind",
            rec.kind,
            "--device",
            rec.url,
            "--log-level",
            self.log_level,
            "--standby",
            *self._root_args(),
        ]
        rec.standby = subprocess.Popen(cmd, stdin=subprocess.PIPE)
        log.debug("standby for recorder %r: pid %d", rec.name, rec.standby.pid)

    def _dismiss_standby(self, rec: RecorderProcess) -> None:
        standby, rec.standby = rec.standby, None
        rec.standby_at = None
        if standby is None:
            return
        if standby.stdin is not None:
            with contextlib.suppress(OSError):
                standby.stdin.close()  # end of its orders: it exits
        try:
            standby.wait(2.0)
        except subprocess.TimeoutExpired:
            standby.kill()
            standby.wait(2.0)

    def wait_ready(self, timeout: float = 10.0) -> bool:
        """Wait until every recorder has published status (True) or ``timeout`` passes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if all(r.last_status_at is not None for r in self.recorders.values()):
                    return True
            time.sleep(0.05)
        return False

    def status(self) -> dict[str, dict | None]:
        """The latest status of each recorder (``None`` until its first), with ``alive``, ``pid``, ``restarts``."""
        with self._lock:
            out = {}
            for name, r in self.recorders.items():
                s = dict(r.latest) if r.latest is not None else None
                if s is not None:
                    s["supervisor"] = {
                        "alive": r.proc is not None and r.proc.poll() is None,
                        "pid": r.pid,
                        "restarts": r.restarts,
                        "segment": r.segment,
                        "standby": r.standby.pid if r.standby is not None else None,
                    }
                out[name] = s
            return out

    def request(self, name: str, cmd: str, **args: Any) -> dict:
        rec = self.recorders[name]
        assert rec.client is not None, "start() the supervisor first"
        return rec.client.request(cmd, **args)

    # ------------------------------------------------------------------ watching

    def _watch(self) -> None:
        while not self._stop.wait(POLL_INTERVAL):
            for rec in self.recorders.values():
                try:
                    self._check(rec)
                except Exception:
                    log.exception("supervising %r failed", rec.name)

    def _check(self, rec: RecorderProcess) -> None:
        now = time.monotonic()
        assert rec.subscriber is not None
        if rec.restart_at is not None:
            if now >= rec.restart_at and not self._stop.is_set():
                self._restart(rec)
            return
        if self.use_standby and not self._stop.is_set():
            self._keep_standby(rec, now)
        while (msg := rec.subscriber.receive(timeout=0)) is not None:
            _, payload = msg
            if rec.proc is not None and payload.get("pid") != rec.proc.pid:
                continue  # a stale message from the process before a restart
            with self._lock:
                rec.latest, rec.last_status_at, rec.last_seq = payload, now, payload.get("seq")
        if self._stop.is_set():
            return
        proc = rec.proc
        reason = None
        if proc is not None and proc.poll() is not None:
            reason = f"exited with {proc.returncode}"
        elif rec.last_status_at is not None and now - rec.last_status_at > SILENCE_TIMEOUT:
            reason = f"no status for {now - rec.last_status_at:.1f} s"
        elif rec.last_status_at is None and now - rec.started_at > STARTUP_GRACE:
            reason = f"no status within {STARTUP_GRACE:g} s of start"
        if reason is not None:
            self._crashed(rec, reason, pid=proc.pid if proc is not None else None)
        elif rec.resume_pending and rec.last_status_at is not None:
            self._resume(rec)

    def _event(self, kind: str, **fields: Any) -> dict:
        entry = {"kind": kind, **fields}
        with self._lock:
            self.events.append(entry)
            if self.take is not None:
                self.take.event(kind, **fields)
        return entry

    def _crashed(self, rec: RecorderProcess, reason: str, pid: int | None = None) -> None:
        """``rec``'s process (``pid``, default the current one) is dead or stuck: end it, close its segment, restart."""
        with self._crash_lock:
            if pid is not None and (rec.pid != pid or rec.restart_at is not None):
                return  # another thread got there first: that process is handled (a new one runs, or will)
            self._crashed_locked(rec, reason)

    def _crashed_locked(self, rec: RecorderProcess, reason: str) -> None:
        at_ns = time.perf_counter_ns()
        pid = rec.pid
        log.error("recorder %r (pid %s) crashed: %s", rec.name, pid, reason)
        self._event("recorder_crashed", name=rec.name, at_ns=at_ns, pid=pid, reason=reason)
        if rec.proc is not None and rec.proc.poll() is None:  # silent but alive: it is stuck; end it
            rec.proc.kill()
            rec.proc.wait(2.0)
        with self._lock:
            dead_segment = (self.take, self._segment_dir(rec)) if self.take is not None else None
        try:
            self._schedule_restart(rec)
        finally:
            # after the restart, not before: cutting a torn tail reads the segment's files (gigabytes
            # after an hour), and the new process writes into a segment of its own meanwhile
            if dead_segment is not None:
                self._close_segment(rec, *dead_segment)

    def _schedule_restart(self, rec: RecorderProcess) -> None:
        if not self.restart:
            rec.proc = None
            return
        now = time.monotonic()
        rec.consecutive_crashes = 1 if now - rec.started_at >= STABLE_AFTER else rec.consecutive_crashes + 1
        delay = restart_delay(rec.consecutive_crashes)
        with self._lock:
            rec.latest = None
            rec.resume_pending = self.take is not None
        if delay > 0:
            log.warning(
                "recorder %r crashed %d times in a row; restarting it in %.1f s",
                rec.name,
                rec.consecutive_crashes,
                delay,
            )
        rec.restart_at = now + delay
        if delay == 0:
            self._restart(rec)

    def _close_segment(self, rec: RecorderProcess, take: Take, directory: Path) -> None:
        """Cut the torn tails the dead process left in its segment ``directory``, so the take stays verifiable.

        Only complete records are kept (what ``rig take recover`` would keep); nothing
        writes there any more, the next process writes into a new segment.
        """
        for path in sorted(directory.glob("*.rec")):
            try:
                report = recover_records(path)
            except (RecordFileError, OSError) as exc:
                log.error("could not check %s after the crash: %s", path, exc)
                continue
            if report.bytes_dropped:
                self._event(
                    "segment_closed",
                    name=rec.name,
                    file=str(path.relative_to(take.path)),
                    records_kept=report.complete_records,
                    bytes_dropped=report.bytes_dropped,
                )

    def _new_ports(self, rec: RecorderProcess) -> None:
        """Fresh free ports for a recorder that never came up: the ones picked at construction may
        have been taken since (any socket's ephemeral port can land on them)."""
        rec.control = f"tcp://127.0.0.1:{_free_tcp_port()}"
        rec.status = f"tcp://127.0.0.1:{_free_tcp_port()}"
        for old in (rec.subscriber, rec.client):
            if old is not None:
                old.close()
        rec.subscriber = StatusSubscriber(rec.status, topics=(f"status.{rec.kind}",))
        rec.client = ControlClient(rec.control, timeout=CONTROL_TIMEOUT)
        log.info("recorder %r gets new endpoints: control %s, status %s", rec.name, rec.control, rec.status)

    def _restart(self, rec: RecorderProcess) -> None:
        rec.restart_at = None
        if rec.last_status_at is None and self.base_port is None:
            self._new_ports(rec)
        with self._lock:
            rec.restarts += 1
            directory = None
            if self.take is not None:  # the new process records into the next segment from its start
                rec.segment += 1
                directory = self._segment_dir(rec)
            rec.resume_pending = directory is not None
            self._spawn(rec, directory)
        self._event(
            "recorder_restarted",
            name=rec.name,
            at_ns=time.perf_counter_ns(),
            pid=rec.pid,
            consecutive=rec.consecutive_crashes,
        )

    def _segment_dir(self, rec: RecorderProcess) -> Path:
        assert self.take is not None
        base = self.take.path / rec.name
        return base if rec.segment == 0 else base / segment_name(rec.segment)

    def _resume(self, rec: RecorderProcess) -> None:
        """The restarted process has published status: it records into its segment (it was started
        with it), or, if it could not, it is told once more and a refusal is reported."""
        with self._lock:
            take = self.take
            rec.resume_pending = False
            if take is None:
                return
            directory = self._segment_dir(rec)
            recording = (rec.latest or {}).get("directory") == str(directory)
        if recording:
            reply = {"ok": True}
        else:
            try:
                reply = self.request(rec.name, "start_take", directory=str(directory))
            except BusError as exc:
                reply = {"ok": False, "error": str(exc)}
        if reply.get("ok"):
            self._event(
                "recorder_resumed",
                name=rec.name,
                at_ns=time.perf_counter_ns(),
                directory=str(directory.relative_to(take.path)),
            )
        else:
            log.error("recorder %r did not resume the take: %s", rec.name, reply.get("error"))
            self._event("recorder_resume_failed", name=rec.name, at_ns=time.perf_counter_ns(), error=reply.get("error"))

    # ------------------------------------------------------------------ takes

    def start_take(self, root: str | os.PathLike[str], session: str, take: str, **take_args: Any) -> Take:
        """Create the take and start every recorder in its subdirectory (``<take>/<name>/``)."""
        with self._lock:
            if self.take is not None:
                raise RuntimeError(f"a take is already open: {self.take.path}")
            devices = take_args.pop("devices", None) or {n: r.url for n, r in self.recorders.items()}
            t = create_take(root, session, take, devices=devices, **take_args)
            self.take = t
            for rec in self.recorders.values():
                rec.segment = 0
                rec.resume_pending = False
        failed = self.start_failures = []
        for name in self.recorders:
            try:
                reply = self.request(name, "start_take", directory=str(t.path / name))
            except BusError as exc:
                reply = {"ok": False, "error": str(exc)}
            if not reply.get("ok"):
                failed.append(name)
                log.error("recorder %r did not start the take: %s", name, reply.get("error"))
                self._event("recorder_start_failed", name=name, at_ns=time.perf_counter_ns(), error=reply.get("error"))
        return t

    def stop_take(self, *, finalize_take: bool = True) -> dict:
        """Stop every recorder, mark the take stopped, finalize it; returns the manifest.

        With ``finalize_take=False`` the take is left ``stopped`` (the caller finalizes it)
        and the manifest as stopped is returned.
        """
        with self._lock:
            t = self.take
            if t is None:
                raise RuntimeError("no take is open")
        self.stop_summaries = {}
        for name in self.recorders:
            unanswered, pid = False, self.recorders[name].pid
            try:
                reply = self.request(name, "stop_take")
            except BusError as exc:
                reply, unanswered = {"ok": False, "error": str(exc)}, True
            if not reply.get("ok"):
                log.error("recorder %r did not stop the take cleanly: %s", name, reply.get("error"))
                self._event("recorder_stop_failed", name=name, at_ns=time.perf_counter_ns(), error=reply.get("error"))
                if unanswered:
                    # it may still be writing into the take: end it (its torn tails cut, as after a crash) before the
                    # take is finalized and hashed; the watcher restarts it for the next take
                    self._crashed(self.recorders[name], f"did not answer stop_take: {reply.get('error')}", pid=pid)
            else:  # its own account of the take (written, lost, errors) goes into the journal
                self.stop_summaries[name] = reply.get("summary")
                self._event("recorder_stopped", name=name, at_ns=time.perf_counter_ns(), summary=reply.get("summary"))
        with self._lock:
            self.take = None
            for rec in self.recorders.values():
                rec.resume_pending = False
            try:
                manifest = t.stop()
            finally:
                t.close()
        return finalize(t.path) if finalize_take else manifest

    def shutdown(self, timeout: float = 5.0) -> None:
        """Stop an open take (finalized), then every process (``shutdown``, SIGTERM, SIGKILL)."""
        if self.take is not None:
            try:
                self.stop_take()
            except Exception:
                log.exception("could not stop the open take on shutdown")
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        for rec in self.recorders.values():
            if rec.proc is not None and rec.proc.poll() is None:
                try:
                    self.request(rec.name, "shutdown")
                except BusError:
                    rec.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for rec in self.recorders.values():
            if rec.proc is None:
                continue
            try:
                rec.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("recorder %r (pid %d) did not exit; killing it", rec.name, rec.proc.pid)
                rec.proc.kill()
                rec.proc.wait(2.0)
        for rec in self.recorders.values():
            self._dismiss_standby(rec)
            if rec.client is not None:
                rec.client.close()
            if rec.subscriber is not None:
                rec.subscriber.close()

    def __enter__(self) -> "Supervisor":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
