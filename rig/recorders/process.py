"""One recorder process (ARCHITECTURE principle 3, "One process per device").

::

    python -m rig.recorders.process --kind mocap \\
        --device 'natnet://127.0.0.1?command_port=1510&multicast=1&local=127.0.0.1' \\
        --control tcp://127.0.0.1:5710 --status tcp://127.0.0.1:5711

builds the recorder for ``kind`` from the device URL, serves control commands on a
:class:`rig.bus.ControlServer` (``status``, ``start_take`` {directory}, ``stop_take``,
``shutdown``) and publishes its status at 4 Hz on ``status.<kind>`` with a
:class:`rig.bus.StatusPublisher`. It exits cleanly (an open take is stopped, files closed)
on ``shutdown`` or SIGTERM. It streams while idle and writes only inside a take.

Kinds: ``mocap`` (``natnet://HOST?command_port=N&multicast=0|1&local=IP&data_port=N``) and
``pulse`` (``serial:///dev/...``). ``audio`` is not wired yet.

Exit codes: 0 clean, 2 the device could not be opened.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from typing import Any
from urllib.parse import parse_qs, urlsplit

from rig.bus import ControlServer, RateLimiter, StatusPublisher

__all__ = ["run_recorder", "parse_natnet_url", "KINDS", "main"]

log = logging.getLogger(__name__)

KINDS = ("mocap", "pulse")
STATUS_HZ = 4.0

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def parse_natnet_url(url: str) -> dict[str, Any]:
    """``natnet://HOST?command_port=N&multicast=0|1&local=IP&data_port=N`` → NatNetClient keywords (+ ``server``)."""
    parts = urlsplit(url)
    if parts.scheme != "natnet":
        raise ValueError(f"{url!r} is not a natnet:// URL")
    query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
    out: dict[str, Any] = {"server": parts.hostname or "127.0.0.1"}
    for key in ("command_port", "data_port"):
        if key in query:
            out[key] = int(query.pop(key))
    if parts.port is not None and "command_port" not in out:
        out["command_port"] = parts.port
    if "multicast" in query:
        value = query.pop("multicast").lower()
        if value not in _TRUE | _FALSE:
            raise ValueError(f"multicast={value!r} in {url!r} is not 0 or 1")
        out["multicast"] = value in _TRUE
    for key in ("local", "iface"):
        if key in query:
            out["local"] = query.pop(key)
    if query:
        raise ValueError(f"unknown option(s) {', '.join(sorted(query))} in {url!r}; accepted: command_port, data_port, multicast, local")
    return out


class _Mocap:
    def __init__(self, url: str):
        from rig.natnet.client import NatNetClient
        from rig.recorders.mocap import MocapRecorder

        opts = parse_natnet_url(url)
        server = opts.pop("server")
        self.client = NatNetClient(server, **opts)
        self.client.connect()
        self.recorder = MocapRecorder(self.client).start()

    def close(self) -> None:
        try:
            self.recorder.close()
        finally:
            self.client.close()


class _Pulse:
    def __init__(self, url: str):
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


_DEVICES = {"mocap": _Mocap, "pulse": _Pulse}


def run_recorder(kind: str, device_url: str, control_endpoint: str, status_endpoint: str,
                 *, stop: threading.Event | None = None) -> int:  # fmt: skip
    """The main of one recorder process; returns the exit code (0: clean shutdown)."""
    if kind not in _DEVICES:
        raise ValueError(f"recorder kind {kind!r} is not one of {', '.join(KINDS)}")
    stop = stop if stop is not None else threading.Event()
    topic = f"status.{kind}"
    try:
        device = _DEVICES[kind](device_url)
    except Exception as exc:
        log.error("%s recorder: could not open %s: %s: %s", kind, device_url, type(exc).__name__, exc)
        return 2
    recorder = device.recorder
    lock = threading.Lock()
    state: dict[str, Any] = {"directory": None}

    def status() -> dict:
        out = {"kind": kind, "pid": os.getpid(), "device": device_url, "directory": state["directory"]}
        out.update(recorder.status())
        out["recording"] = state["directory"] is not None
        return out

    def start_take(directory: str) -> dict:
        with lock:
            recorder.start_take(directory)
            state["directory"] = str(directory)
        log.info("%s recorder: take started in %s", kind, directory)
        return {"directory": str(directory)}

    def stop_take() -> dict:
        with lock:
            summary = recorder.stop_take()
            state["directory"] = None
        return {"summary": summary}

    def shutdown() -> dict:
        stop.set()
        return {}

    publisher = server = None
    try:
        publisher = StatusPublisher(status_endpoint)
        server = ControlServer(control_endpoint, {"status": status, "start_take": start_take,
                                                  "stop_take": stop_take, "shutdown": shutdown}).start()  # fmt: skip
        limiter = RateLimiter(STATUS_HZ)
        log.info("%s recorder (pid %d) on %s: control %s, status %s", kind, os.getpid(), device_url, server.endpoint, publisher.endpoint)
        while not stop.is_set():
            if limiter.ready():
                try:
                    publisher.publish(topic, status())
                except Exception:
                    log.exception("%s recorder: could not publish status", kind)
            stop.wait(0.02)
    finally:
        if server is not None:
            server.stop()
        with lock:
            if state["directory"] is not None:
                try:
                    recorder.stop_take()
                except Exception:
                    log.exception("%s recorder: could not stop the take on shutdown", kind)
                state["directory"] = None
        device.close()
        if publisher is not None:
            publisher.close()
        log.info("%s recorder (pid %d) stopped", kind, os.getpid())
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rig.recorders.process", description="Run one recorder process.")
    p.add_argument("--kind", required=True, choices=KINDS)
    p.add_argument("--device", required=True, help="device URL (natnet://…, serial://…)")
    p.add_argument("--control", required=True, help="control endpoint to bind (tcp://127.0.0.1:P)")
    p.add_argument("--status", required=True, help="status endpoint to bind (tcp://127.0.0.1:Q)")
    p.add_argument("--log-level", default="INFO")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format=f"%(asctime)s {args.kind}[%(process)d] %(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return run_recorder(args.kind, args.device, args.control, args.status, stop=stop)


if __name__ == "__main__":
    sys.exit(main())
