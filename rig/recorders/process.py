"""One recorder process (ARCHITECTURE principle 3, "One process per device").

::

    python -m rig.recorders.process --kind mocap \\
        --device 'natnet://127.0.0.1?command_port=1510&multicast=1&local=127.0.0.1' \\
        --control tcp://127.0.0.1:5710 --status tcp://127.0.0.1:5711

builds the recorder for ``kind`` from the device URL, serves control commands on a
:class:`rig.bus.ControlServer` (``status``, ``start_take`` {directory}, ``stop_take``,
``shutdown``; the mocap kind also ``natnet_command`` {command}, a NatNet string command
such as ``StartRecording`` passed on to Motive, replying its ``result`` code) and publishes
its status at 4 Hz on ``status.<kind>`` with a :class:`rig.bus.StatusPublisher`. It exits
cleanly (an open take is stopped, files closed) on ``shutdown`` or SIGTERM, and when its parent
(the coordinator) dies, unless started with ``--keep-running-orphaned``. It streams while idle
and writes only inside a take.

Kinds:

``mocap``
    ``natnet://HOST?command_port=N&multicast=0|1&local=IP&data_port=N``
``pulse``
    ``serial:///dev/...``
``audio``
    ``sounddevice://DEVICE?channels=...&sync=...&hostapi=...`` (:func:`rig.audio.parse_audio_url`).
    Under JACK the server is the URL's ``jack_server=NAME``, else the one ``JACK_DEFAULT_SERVER``
    names (PortAudio's JACK host API reads it when it initialises), inherited from the parent::

        JACK_DEFAULT_SERVER=rig python -m rig.recorders.process --kind audio \\
            --device 'sounddevice://system?hostapi=JACK&channels=1,2,3&sync=3' \\
            --control tcp://127.0.0.1:5720 --status tcp://127.0.0.1:5721

Every kind's status has ``state`` (``idle``/``recording``/``failed``) and ``error``, plus
``directory`` (the take's, or ``None``) and ``disk_free_bytes`` (free space of the file system
holding it while a take is open, else ``None``). A write error (a full disk) never ends the
process: the take stops writing, ``state`` turns ``failed`` and ``stop_take`` replies with the
summary holding the ``error``. ``start_take`` into a directory that cannot be made or written
replies ``{"ok": false, "error": "...", "directory": ..., "errno": ...}`` and the recorder
stays idle.

Scheduling. Each process first lowers its nice value to :data:`NICENESS` (``--nice`` overrides
it): audio -15, mocap -10, pulse -5, so that on a busy host (the simulated rig on the same two
cores, a lab PC running other software) the recorders run before everything else, the audio
recorder first. The reason is the audio callback: JACK runs it on a real-time thread, but it
needs the GIL, and a GIL held by a thread of this process that the kernel has put aside for
some other program holds the callback up with it; every thread of the process must therefore
be first in line. The audio recorder also shortens the interpreter's switch interval to
:data:`AUDIO_SWITCH_INTERVAL_S`, so that the callback waits at most that long for the GIL. A
system that does not allow a lower nice value (an unprivileged user without ``nice`` in
``/etc/security/limits.conf``; JACK's ``audio`` group usually has ``rtprio`` and ``memlock``
only) is logged once and the recorder runs at its inherited priority.

``--take-directory DIR`` starts recording into ``DIR`` as soon as the device is open, before
the control server answers: the supervisor restarts a crashed recorder so, into the next
segment of the open take, and recording resumes within a second of a ``kill -9``.

Exit codes: 0 clean, 2 the device could not be opened (logged with the URL and, for audio,
the PortAudio input devices there are).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import resource
import shutil
import signal
import sys
import threading
from typing import Any

from rig.bus import ControlServer, RateLimiter, StatusPublisher
from rig.devices.url import NatNetSpec

__all__ = ["run_recorder", "KINDS", "main"]

log = logging.getLogger(__name__)

KINDS = ("mocap", "pulse", "audio")
STATUS_HZ = 4.0
#: The exit code of a recorder whose device went away (``device_lost`` in its status): its supervisor
#: restarts it, as after a crash, into the next segment of an open take.
DEVICE_LOST_EXIT = 3

#: The nice value each recorder kind asks for (see the module docstring).
NICENESS = {"audio": -15, "mocap": -10, "pulse": -5}
#: The nice value a standby waits at (``--standby``): below everything that records.
STANDBY_NICE = 10
#: The audio recorder's ``sys.setswitchinterval`` (CPython's default is 5 ms).
AUDIO_SWITCH_INTERVAL_S = 0.001


class _Mocap:
    def __init__(self, url: str, lsl=None, lsl_fps: float | None = None):
        from rig.natnet.client import NatNetClient
        from rig.recorders.mocap import MocapRecorder

        spec = NatNetSpec.parse(url)
        self.client = NatNetClient(spec.server, **spec.client_options())
        info = self.client.connect()
        self.outlets = None
        if lsl is not None and lsl.enabled and lsl.mocap:
            from rig.lsl import MocapOutlets

            self.outlets = MocapOutlets(lsl, fps=lsl_fps, clock_frequency=getattr(info, "clock_frequency", None))
        self.recorder = MocapRecorder(self.client, on_datagram=self.outlets.feed if self.outlets else None).start()
        if self.outlets is not None:
            self.client.request_model_definitions()  # the outlets learn the skeletons from the stream

    def handlers(self) -> dict:
        return {"natnet_command": self.natnet_command}

    def natnet_command(self, command: str) -> dict:
        """Send a NatNet string command to Motive (``StartRecording``, ``SetRecordTakeName,NAME`` ...).

        Replies ``result`` (the int32 result code, 0 = success, or ``None`` for a non-int
        reply), ``text`` (the reply read as a string) and ``value`` (read as a float32, for
        ``FrameRate`` and the like, ``None`` when not finite); ``ok: false`` if Motive does
        not know the command. A timeout raises (the control server replies ``ok: false``).
        """
        import math

        from rig.natnet.messages import UnrecognizedRequest

        if not isinstance(command, str) or not command:
            raise ValueError(f"natnet_command: command must be a non-empty string, got {command!r}")
        reply = self.client.command(command)
        if isinstance(reply, UnrecognizedRequest):
            return {"ok": False, "error": f"Motive at {self.client.server} does not know the command {command!r}"}
        value = reply.float_value
        # Not reply.text: its surrogate escapes (a result code of -1 is b"\xff\xff\xff\xff") are not JSON.
        text = reply.data.split(b"\0", 1)[0].decode("utf-8", "replace")
        return {
            "command": command,
            "result": reply.int_value,
            "text": text,
            "value": value if value is not None and math.isfinite(value) else None,
        }

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            self.client.close()
            if self.outlets is not None:
                self.outlets.close()


class _Pulse:
    def __init__(self, url: str, lsl=None, lsl_fps: float | None = None):
        from rig.pulse.serial_box import PulseBoxReader
        from rig.recorders.pulse import PulseRecorder

        self.reader = PulseBoxReader(url).start()
        if not self.reader.wait_connected(3.0):
            self.reader.close()
            raise OSError(f"pulse box {url!r} did not open within 3 s")
        self.recorder = PulseRecorder(self.reader).start()

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            self.reader.close()


class _Audio:
    def __init__(self, url: str, lsl=None, lsl_fps: float | None = None):
        from rig.audio import parse_audio_url, use_jack_server

        spec = parse_audio_url(url)
        if spec.jack_server is not None:  # before PortAudio initialises (importing the capture half)
            use_jack_server(spec.jack_server)
        from rig.audio import AudioCapture, AudioCaptureError
        from rig.recorders.audio import AudioRecorder, input_devices_listing

        capture = AudioCapture(spec)
        try:
            capture.open()
        except AudioCaptureError as exc:
            if "input devices:" in str(exc):  # AudioDeviceNotFoundError lists them already
                raise
            raise type(exc)(f"{exc}; PortAudio input devices:\n{input_devices_listing()}") from exc
        self.recorder = AudioRecorder(capture)
        if lsl is not None and lsl.enabled and lsl.audio != "off":
            from rig.lsl import AudioOutlet

            roles = {spec.sync_channel: " (sync)", spec.ltc_channel: " (LTC)"}
            names = [f"input {c}{roles.get(c, '')}" for c in spec.channels]
            capture.on_block = AudioOutlet(lsl, spec.sample_rate, names).feed

    def close(self) -> None:
        # The take is stopped (its files closed) first, without PortAudio. Stopping the stream
        # may then never return: pa_jack's stop waits for a process cycle that a dead JACK
        # server never runs. Give it CLOSE_TIMEOUT_S, then leave it (main() exits hard).
        if self.recorder.recording:
            try:
                self.recorder.stop_take()
            except Exception:
                log.exception("audio recorder: could not stop the take on close")
        closer = threading.Thread(target=self.recorder.close, name="audio-close", daemon=True)
        closer.start()
        closer.join(CLOSE_TIMEOUT_S)
        if closer.is_alive():
            url = self.recorder.capture.spec.url
            log.error(
                "audio recorder: the input stream %s did not stop within %.0f s (JACK server or device gone?); "
                "its files are closed, exiting without it",
                url,
                CLOSE_TIMEOUT_S,
            )
            _ABANDONED.append(self)

    def abandon(self) -> None:
        """Leave the stream to the process's exit, once the take's files are closed (the parent is gone).

        A coordinator that died may have taken the JACK server with it (the simulated rig's
        does), and PortAudio's JACK teardown against a dead server aborts the process
        (``pa_jack.c: CleanUpStream: Assertion 'err == 0'``). A live server notices the
        client's exit by itself, so skipping the teardown costs nothing.
        """
        if self.recorder.recording:
            try:
                self.recorder.stop_take()
            except Exception:
                log.exception("audio recorder: could not stop the take")
        _ABANDONED.append(self)


_DEVICES = {"mocap": _Mocap, "pulse": _Pulse, "audio": _Audio}
CLOSE_TIMEOUT_S = 5.0
# Devices whose close hung; main() then skips the interpreter's exit handlers (sounddevice's
# Pa_Terminate would wait on the same stuck stream) with os._exit.
_ABANDONED: list[Any] = []


def _disk_free(directory: str | None) -> int | None:
    """Free bytes where the take is written (the nearest existing ancestor), ``None`` when idle."""
    if directory is None:
        return None
    path = os.path.abspath(directory)
    while not os.path.exists(path) and os.path.dirname(path) != path:
        path = os.path.dirname(path)
    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def _outside_root(directory: Any, root: str | None) -> str | None:
    """Why ``directory`` is no place for a take of this recorder (None if it is one)."""
    if not isinstance(directory, str) or not directory.strip() or "\0" in directory:
        return f"the take directory must be a path, got {directory!r}"
    if root is None:
        return None
    path, top = os.path.realpath(directory), os.path.realpath(root)
    if os.path.commonpath([path, top]) != top or path == top:
        return f"{directory!r} is not under the storage root {root}: takes are recorded only there"
    return None


class _Session:
    """One open device and the take it records into, as the control commands see them."""

    def __init__(self, kind: str, device_url: str, device: Any, root: str | None):
        self.kind = kind
        self.device_url = device_url
        self.device = device
        self.recorder = device.recorder
        self.root = root
        self.lock = threading.Lock()
        self.directory: str | None = None

    def status(self) -> dict:
        directory = self.directory
        out = {"kind": self.kind, "pid": os.getpid(), "device": self.device_url, "directory": directory}
        out.update(self.recorder.status())
        out["recording"] = directory is not None
        out["disk_free_bytes"] = _disk_free(directory)
        return out

    def start_take(self, directory: str) -> dict:
        kind = self.kind
        refused = _outside_root(directory, self.root)
        if refused is not None:  # anyone on this host can reach the control port: never write elsewhere
            log.error("%s recorder: refused a take in %r: %s", kind, directory, refused)
            return {"ok": False, "error": f"{kind} recorder: {refused}", "directory": str(directory)}
        with self.lock:
            if self.directory is not None and os.path.realpath(self.directory) == os.path.realpath(directory):
                # told again what it does already (a supervisor that resumed it before its status said so)
                log.info("%s recorder: already recording into %s", kind, directory)
                return {"directory": str(directory), "already": True}
            try:
                self.recorder.start_take(directory)
            except OSError as exc:  # unwritable, read-only, a file in the path, full: say so, stay idle
                log.error("%s recorder: cannot start a take in %s: %s", kind, directory, exc)
                return {
                    "ok": False,
                    "error": f"{kind} recorder cannot record into {directory}: {exc}",
                    "directory": str(directory),
                    "errno": exc.errno,
                }
            self.directory = str(directory)
        log.info("%s recorder: take started in %s", kind, directory)
        return {"directory": str(directory)}

    def stop_take(self) -> dict:
        with self.lock:
            summary = self.recorder.stop_take()
            self.directory = None
        if summary.get("error"):
            log.error("%s recorder: take stopped after a write error: %s", self.kind, summary["error"])
        return {"summary": summary}

    def close(self, orphaned: bool) -> None:
        """Stop an open take, then release the device (abandon it, when orphaned and the kind can)."""
        with self.lock:
            if self.directory is not None:
                try:
                    self.recorder.stop_take()
                except Exception:
                    log.exception("%s recorder: could not stop the take on shutdown", self.kind)
                self.directory = None
        if orphaned and hasattr(self.device, "abandon"):
            self.device.abandon()
        else:
            self.device.close()


def _lsl_settings(lsl: dict | None):
    """(LslSettings or None, the mocap rate) from the ``--lsl`` JSON."""
    if not lsl:
        return None, None
    from rig.lsl import LslSettings

    fields = dict(lsl)
    fps = fields.pop("fps", None)
    return LslSettings.from_dict(fields), fps


def run_recorder(
    kind: str,
    device_url: str,
    control_endpoint: str,
    status_endpoint: str,
    *,
    stop: threading.Event | None = None,
    parent_pid: int | None = None,
    take_directory: str | None = None,
    root: str | None = None,
    lsl: dict | None = None,
) -> int:
    """The main of one recorder process; returns the exit code (0: clean shutdown).

    With ``parent_pid`` it also stops (cleanly, as on SIGTERM) once that process is gone,
    i.e. once this one has been re-parented: a coordinator killed with ``kill -9`` leaves no
    recorder writing into a take nobody will stop. With ``take_directory`` it starts
    recording there as soon as the device is open, before it serves control commands: a
    recorder restarted into an open take loses no time waiting to be told. With ``root`` it
    records only into folders under ``root`` (the storage root): a ``start_take`` naming any
    other place is refused. ``lsl`` (``[lsl]`` of rig.toml and ``fps``) starts the kind's live
    LSL outlet (:mod:`rig.lsl`).
    """
    if kind not in _DEVICES:
        raise ValueError(f"recorder kind {kind!r} is not one of {', '.join(KINDS)}")
    stop = stop if stop is not None else threading.Event()
    try:
        settings, fps = _lsl_settings(lsl)
        device = _DEVICES[kind](device_url, settings, fps)
    except Exception as exc:
        log.error("%s recorder: could not open %s: %s: %s", kind, device_url, type(exc).__name__, exc)
        return 2
    # What start-up made (modules, the device) lives as long as the process: out of the collector's
    # sight, a full collection (which holds the GIL the audio callback waits for) has less to walk.
    gc.freeze()
    session = _Session(kind, device_url, device, root)

    def shutdown() -> dict:
        stop.set()
        return {}

    handlers = {
        "status": session.status,
        "start_take": session.start_take,
        "stop_take": session.stop_take,
        "shutdown": shutdown,
    }
    if take_directory is not None:
        reply = session.start_take(take_directory)  # a refusal is logged; the status then shows no directory
        if reply.get("ok", True) is False:
            log.error("%s recorder: did not resume the take: %s", kind, reply["error"])
    handlers.update(getattr(device, "handlers", dict)())  # the kind's own commands (mocap: natnet_command)
    return _serve(session, handlers, control_endpoint, status_endpoint, stop, parent_pid)


def _serve(
    session: _Session,
    handlers: dict,
    control_endpoint: str,
    status_endpoint: str,
    stop: threading.Event,
    parent_pid: int | None,
) -> int:
    """Serve control commands and publish the status until told to stop; then close everything, in order."""
    kind = session.kind
    publisher = server = None
    ending = "stopped"
    try:
        publisher = StatusPublisher(status_endpoint)
        server = ControlServer(control_endpoint, handlers).start()
        limiter = RateLimiter(STATUS_HZ)
        endpoints = (server.endpoint, publisher.endpoint)
        log.info("%s recorder (pid %d) on %s: control %s, status %s", kind, os.getpid(), session.device_url, *endpoints)
        ending = _publish_until_stopped(session, publisher, limiter, stop, parent_pid)
    finally:
        if server is not None:
            server.stop()
        session.close(orphaned=ending == "orphaned")
        if publisher is not None:
            publisher.close()
        log.info("%s recorder (pid %d) stopped", kind, os.getpid())
    return DEVICE_LOST_EXIT if ending == "device_lost" else 0


def _publish_until_stopped(
    session: _Session, publisher: StatusPublisher, limiter: RateLimiter, stop: threading.Event, parent_pid: int | None
) -> str:
    """Publish the status at the limiter's rate until ``stop``; why it ended: stopped, device_lost or orphaned."""
    kind = session.kind
    topic = f"status.{kind}"
    while not stop.is_set():
        if limiter.ready():
            try:
                current = session.status()
                publisher.publish(topic, current)
            except Exception:
                log.exception("%s recorder: could not publish status", kind)
                current = {}
            if current.get("device_lost"):
                # the take's segment is closed by the caller; the supervisor starts a fresh process into the next one
                error = current.get("device_error")
                log.error("%s recorder: %s: exiting so that a fresh process reopens the device", kind, error)
                return "device_lost"
            if parent_pid is not None and os.getppid() != parent_pid:
                gone = "%s recorder: parent process %d is gone; stopping (an open take is closed)"
                log.warning(gone, kind, parent_pid)
                return "orphaned"
        stop.wait(0.02)
    return "stopped"


def raise_priority(nice: int) -> int:
    """Lower this process's nice value to ``nice`` where allowed; the nice value it runs at.

    Call it before any thread starts: on Linux a nice value belongs to a thread, and threads
    created later (ZMQ's, PortAudio's) inherit it from the one that creates them.
    """
    current = os.getpriority(os.PRIO_PROCESS, 0)
    if nice >= current:
        return current
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        limit = 20 - resource.getrlimit(resource.RLIMIT_NICE)[0] if hasattr(resource, "RLIMIT_NICE") else None
        log.warning(
            "cannot run at nice %d (%s; RLIMIT_NICE allows %s): running at nice %d. Allow it with a "
            "'nice' line for the recording user in /etc/security/limits.conf",
            nice,
            exc.strerror,
            limit,
            current,
        )
        return current
    return os.getpriority(os.PRIO_PROCESS, 0)


#: What a standby imports while it waits, per kind: everything its start needs that is safe to load
#: before the device is opened. Not sounddevice: importing it starts PortAudio, which enumerates the
#: audio devices, and a device the running recorder holds would be missing from that list.
PREWARM = {
    "mocap": ("rig.bus", "rig.natnet.client", "rig.recorders.mocap"),
    "pulse": ("rig.bus", "serial", "rig.pulse.serial_box", "rig.recorders.pulse"),
    "audio": ("rig.bus", "rig.audio", "rig.store.audio_file", "rig.store.records", "soundfile"),
}


def wait_as_standby(kind: str, stream: Any = None) -> dict[str, Any] | None:
    """A standby: load :data:`PREWARM` for ``kind``, then wait for one line of orders on ``stream`` (stdin).

    The orders are a JSON object: ``control`` and ``status`` (the endpoints to bind) and,
    optionally, ``take_directory``. ``None`` when the stream ends first (the supervisor is
    gone, or it dismissed the standby): the process then exits without opening anything. A
    recorder restarted from a standby skips the interpreter's start and these imports, most of
    the time a restart takes.
    """
    import importlib
    import json

    for module in PREWARM[kind]:
        importlib.import_module(module)
    gc.collect()
    line = (stream if stream is not None else sys.stdin).readline()
    if not line.strip():
        return None
    orders = json.loads(line)
    endpoints = (orders.get("control"), orders.get("status")) if isinstance(orders, dict) else (None, None)
    if not all(isinstance(endpoint, str) for endpoint in endpoints):
        raise ValueError(f"standby orders must name the control and status endpoints, got {line.strip()[:200]!r}")
    return orders


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rig.recorders.process", description="Run one recorder process.")
    p.add_argument("--kind", required=True, choices=KINDS)
    p.add_argument("--device", required=True, help="device URL (natnet://…, serial://…, sounddevice://…)")
    p.add_argument("--control", help="control endpoint to bind (tcp://127.0.0.1:P)")
    p.add_argument("--status", help="status endpoint to bind (tcp://127.0.0.1:Q)")
    p.add_argument(
        "--standby",
        action="store_true",
        help="load the modules, then wait for a JSON line on stdin with control, status and take_directory",
    )
    p.add_argument("--log-level", default="INFO")
    p.add_argument(
        "--nice",
        type=int,
        help="the nice value to run at (default: by kind, %s)" % ", ".join(f"{k} {v}" for k, v in NICENESS.items()),
    )
    p.add_argument("--root", metavar="DIR", help="the storage root: start_take outside it is refused")
    p.add_argument(
        "--take-directory",
        metavar="DIR",
        help="start recording into DIR as soon as the device is open (a restart into an open take)",
    )
    p.add_argument("--lsl", type=json.loads, help="the live LSL outlet's settings as JSON ([lsl] of rig.toml, fps)")
    p.add_argument(
        "--keep-running-orphaned",
        action="store_true",
        help="keep recording when the parent process (the coordinator) dies; by default stop cleanly",
    )
    args = p.parse_args(argv)
    if not args.standby and (args.control is None or args.status is None):
        p.error("--control and --status are required (or --standby)")
    log_format = f"%(asctime)s {args.kind}[%(process)d] %(levelname)s %(name)s: %(message)s"
    logging.basicConfig(level=args.log_level.upper(), format=log_format)
    if args.standby:
        # Waiting and loading modules it competes with nobody: the recorders it stands beside run first.
        # Its priority is raised when it takes over (what the nice limit allows the recorders, it allows this).
        os.setpriority(os.PRIO_PROCESS, 0, max(os.getpriority(os.PRIO_PROCESS, 0), STANDBY_NICE))
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # an operator's Ctrl-C ends a waiting standby quietly
        orders = wait_as_standby(args.kind)
        if orders is None:
            log.debug("%s standby dismissed", args.kind)
            return 0
        args.control, args.status = orders["control"], orders["status"]
        args.take_directory = orders.get("take_directory") or args.take_directory
        log.info("%s standby (pid %d) takes over", args.kind, os.getpid())
    nice = raise_priority(NICENESS[args.kind] if args.nice is None else args.nice)
    if args.kind == "audio":
        sys.setswitchinterval(AUDIO_SWITCH_INTERVAL_S)
    log.debug("%s recorder runs at nice %d", args.kind, nice)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    parent = None if args.keep_running_orphaned else os.getppid()
    code = run_recorder(
        args.kind,
        args.device,
        args.control,
        args.status,
        stop=stop,
        parent_pid=parent,
        take_directory=args.take_directory,
        root=args.root,
        lsl=args.lsl,
    )
    if _ABANDONED:
        logging.shutdown()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
