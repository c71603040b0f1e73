"""Control by request/reply: a REP server that dispatches commands, and a REQ client.

Serve handlers (each returns a dict, merged into an ``ok=true`` reply)::

    >>> from rig.bus.control import ControlServer, ControlClient
    >>> handlers = {"status": lambda: {"state": "idle"}, "mark": lambda label="": {"label": label}}
    >>> with ControlServer("tcp://127.0.0.1:5700", handlers) as server:     # doctest: +SKIP
    ...     client = ControlClient(server.endpoint, timeout=2.0)
    ...     client.request("status")
    ...     client.request("mark", label="laugh")
    ...     client.request("nope")
    {'ok': True, 'state': 'idle'}
    {'ok': True, 'label': 'laugh'}
    {'ok': False, 'error': "cmd: unknown command 'nope'; known: mark, status", 'field': 'cmd',
     'known': ['mark', 'status']}

The server never dies from a request: a malformed one (not JSON, not an object, no or
an unknown ``cmd``) is answered ``ok=false`` with the error and the field at fault, and
an exception in a handler becomes ``ok=false`` with its text. The server socket lives
in its own thread and polls with a short timeout, so :meth:`ControlServer.stop` is
prompt.

The client follows ZMQ's lazy-pirate pattern: a request that gets no reply within
``timeout`` raises :class:`~rig.bus.errors.BusTimeout`, and the REQ socket (now stuck
waiting for a reply) is closed and re-created, so the next request works as soon as
the server is back.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Mapping
from typing import Any

import zmq

from .curve import ClientCurve, ServerCurve
from .endpoints import check_bind
from .errors import BusError, BusMessageError, BusTimeout
from .messages import encode_reply, encode_request, error_reply, is_command_name, parse_reply, parse_request
from .sockets import BoundSocket, bind_server, connect_client

__all__ = ["ControlServer", "ControlClient", "Handler"]

log = logging.getLogger(__name__)

#: A command handler: called with the request's arguments as keywords, returns the reply fields.
Handler = Callable[..., Mapping[str, Any] | None]


class ControlServer:
    """A REP server on ``endpoint`` dispatching ``{"cmd": name, **args}`` to ``handlers[name](**args)``.

    ``start()`` (or ``with``) binds and starts serving; bind errors, including
    :class:`~rig.bus.errors.InsecureEndpointError` for a non-loopback endpoint without
    ``curve``, are raised there. Handlers run in the server thread, one at a time.
    """

    def __init__(
        self,
        endpoint: str,
        handlers: Mapping[str, Handler],
        *,
        curve: ServerCurve | None = None,
        poll_interval: float = 0.05,
    ) -> None:
        check_bind(endpoint, curve)  # refuse early, before any socket exists
        for name, handler in handlers.items():
            if not is_command_name(name):
                raise ValueError(f"handler name {name!r} is not a command name (lowercase letters, digits, _)")
            if not callable(handler):
                raise TypeError(f"handler for {name!r} is not callable")
        if poll_interval <= 0:
            raise ValueError("poll_interval must be positive")
        self._requested_endpoint = endpoint
        self.handlers: dict[str, Handler] = dict(handlers)
        self._curve = curve
        self._poll_ms = max(1, int(poll_interval * 1000))
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._bind_error: BaseException | None = None
        self._endpoint: str | None = None
        self.requests_served = 0
        self.handler_errors = 0  # requests that failed past the handlers' own error replies

    @property
    def endpoint(self) -> str:
        """The bound endpoint (with the port the OS chose for ``tcp://127.0.0.1:*``)."""
        if self._endpoint is None:
            raise BusError("the control server is not started")
        return self._endpoint

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> "ControlServer":
        if self._thread is not None:
            raise BusError("the control server was already started")
        self._thread = threading.Thread(
            target=self._run, name=f"rig.bus.control {self._requested_endpoint}", daemon=True
        )
        self._thread.start()
        self._ready.wait()
        if self._bind_error is not None:
            self._thread.join()
            raise self._bind_error
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving and close the socket (within about one poll interval). Safe from a handler."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():
                log.warning(
                    "control server on %s did not stop within %.1f s (a handler is still running?)",
                    self._endpoint,
                    timeout,
                )

    def __enter__(self) -> "ControlServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        # The socket is created, used and closed in this thread only (ZMQ sockets are not thread-safe).
        try:
            bound: BoundSocket = bind_server(zmq.REP, self._requested_endpoint, self._curve)
        except BaseException as exc:
            self._bind_error = exc
            self._ready.set()
            return
        self._endpoint = bound.endpoint
        self._ready.set()
        sock = bound.socket
        try:
            while not self._stop.is_set():
                if not sock.poll(self._poll_ms, zmq.POLLIN):
                    continue
                try:
                    frames = sock.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    continue
                try:
                    reply = self._reply(frames)
                except Exception as exc:  # whatever a request does, the server answers and goes on
                    self.handler_errors += 1
                    log.error(
                        "control request on %s failed: %s: %s", self._endpoint, type(exc).__name__, exc, exc_info=True
                    )
                    reply = error_reply(f"the request failed: {type(exc).__name__}")
                sock.send(reply)
                self.requests_served += 1
        except Exception:
            log.exception("control server on %s failed", self._endpoint)
        finally:
            bound.close()
            log.info("control server on %s stopped", self._endpoint)

    def _reply(self, frames: list[bytes]) -> bytes:
        """The reply to one request; never raises."""
        try:
            if len(frames) != 1:
                raise BusMessageError("body", f"a request is one frame, not {len(frames)}")
            cmd, args = parse_request(frames[0], known=self.handlers)
        except BusMessageError as exc:
            log.warning("malformed control request: %s", exc)
            extra: dict[str, Any] = {"field": exc.field}
            if exc.field == "cmd" and "unknown command" in exc.reason:
                extra["known"] = sorted(self.handlers)
            return error_reply(str(exc), **extra)
        try:
            result = self.handlers[cmd](**args)
        except _REFUSALS as exc:
            # a command refused for what it asked (a bad argument, no take open, a full disk): the reply
            # says why; the traceback is for debugging only, not for every operator's mistyped request
            log.warning("control command %r refused: %s: %s", cmd, type(exc).__name__, exc)
            log.debug("control command %r refused", cmd, exc_info=True)
            return error_reply(f"{cmd}: {type(exc).__name__}: {exc}")
        except Exception as exc:
            log.error("control command %r failed: %s: %s", cmd, type(exc).__name__, exc, exc_info=True)
            return error_reply(f"{cmd}: {type(exc).__name__}: {exc}")
        if result is None:
            result = {}
        if not isinstance(result, Mapping):
            log.error("handler for %r returned %s, not a dict", cmd, type(result).__name__)
            return error_reply(f"{cmd}: handler returned {type(result).__name__}, not a dict")
        fields = dict(result)
        ok = fields.pop("ok", True)
        try:
            return encode_reply(ok, **fields)
        except BusMessageError as exc:
            log.error("handler for %r returned an invalid reply: %s", cmd, exc)
            return error_reply(f"{cmd}: handler returned an invalid reply ({exc})")


#: Exceptions a handler raises to refuse a request (logged without a traceback); anything else is a bug.
_REFUSALS = (ValueError, TypeError, LookupError, RuntimeError, OSError)


class ControlClient:
    """A REQ client of a :class:`ControlServer` (lazy pirate: a timeout re-creates the socket).

    Thread-safe: requests from several threads are sent one at a time.
    """

    def __init__(self, endpoint: str, *, timeout: float = 2.0, curve: ClientCurve | None = None) -> None:
        if timeout <= 0:
            raise ValueError("timeout must be positive")
        self.endpoint = endpoint
        self.timeout = timeout
        self._curve = curve
        self._lock = threading.Lock()
        self._context = zmq.Context()
        self._socket: zmq.Socket | None = connect_client(self._context, zmq.REQ, endpoint, curve)

    def request(self, cmd: str, /, **args: Any) -> dict[str, Any]:
        """Send ``{"cmd": cmd, **args}`` and return the reply (``{"ok": bool, ...}``).

        Raises :class:`~rig.bus.errors.BusTimeout` when no reply arrives within the
        timeout, :class:`~rig.bus.errors.BusMessageError` for arguments that are not JSON
        or a malformed reply. An ``ok=false`` reply is returned, not raised.
        """
        body = encode_request(cmd, **args)
        with self._lock:
            if self._socket is None:
                raise BusError("the control client is closed")
            sock = self._socket
            timeout_ms = max(1, int(self.timeout * 1000))
            try:
                sock.send(body, zmq.NOBLOCK)
                ready = sock.poll(timeout_ms, zmq.POLLIN)
            except zmq.Again:
                ready = 0
            if not ready:
                # A REQ socket that sent and got nothing back can never send again: start over.
                self._reset()
                log.warning("no reply to %r from %s within %.2f s", cmd, self.endpoint, self.timeout)
                raise BusTimeout(f"no reply to {cmd!r} from {self.endpoint} within {self.timeout:g} s")
            frames = sock.recv_multipart()
        if len(frames) != 1:
            raise BusMessageError("body", f"a reply is one frame, not {len(frames)}")
        return parse_reply(frames[0])

    def _reset(self) -> None:
        if self._socket is not None:
            self._socket.close(linger=0)
        self._socket = connect_client(self._context, zmq.REQ, self.endpoint, self._curve)

    def close(self) -> None:
        with self._lock:
            if self._socket is not None:
                self._socket.close(linger=0)
                self._socket = None
                self._context.term()

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
