"""OSC over UDP: cues out to other lab software, and a remote control in from the operator's tablet.

Two small parts, both on python-osc (``udp_client``, ``dispatcher``, ``osc_server``):

* :class:`CueSender` tells the rest of the lab what the session is doing — the video
  playback machine starts the clip of a retelling step, another recorder marks its file —
  by sending one OSC message per cue to every target. A cue is a courtesy, never a
  dependency: a failed send is logged and counted, never raised, so a dead playback PC
  cannot stop a capture.

  >>> with CueSender(["osc.udp://127.0.0.1:9000"]) as cues:          # doctest: +SKIP
  ...     cues.take_started("s01", "t003", "retell", "tell")
  ...     cues.video_play("clip07.mp4", "retell")
  >>> cues.sent, cues.errors, cues.log[-1][1]                         # doctest: +SKIP
  (2, 0, '/rig/video/play')

* :class:`RemoteControl` lets the operator drive the protocol from a tablet (TouchOSC,
  Open Stage Control, ...) with ``/rig/next``, ``/rig/mark [text]``, ``/rig/stop``,
  ``/rig/skip``, ``/rig/redo`` and ``/rig/abort``. Each accepted command calls
  ``on_command(command, args)`` on the server thread; anything else is counted as
  rejected and logged, never raised.

  >>> def on_command(command, args):                                  # doctest: +SKIP
  ...     queue.put((command, args))    # keep it short: hand over to the runner's thread
  >>> with RemoteControl(on_command, port=9100) as remote:            # doctest: +SKIP
  ...     print(remote.address)
  ('127.0.0.1', 9100)

OSC has no authentication and no encryption: anyone who can reach the port can stop a
take. The remote control therefore binds loopback unless told ``allow_remote=True``, and
then should be given ``allowed_senders`` (the tablet's IP addresses): datagrams from any
other address are dropped before they are decoded. A source address on UDP can be forged,
so this is a guard against mistakes and stray traffic on the lab network, not security;
keep the lab network closed.

Targets are written as liblo-style URLs ``osc.udp://HOST:PORT`` (a trailing ``/`` is
allowed) or bare ``HOST:PORT``; IPv6 literals go in brackets (``[::1]:9000``).
See :func:`parse_osc_target`.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any
from urllib.parse import urlsplit

from pythonosc import osc_packet, osc_server, udp_client
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_message_builder import OscMessageBuilder

from .errors import SessionsError

__all__ = ["COMMANDS", "CueSender", "MAX_BUNDLES", "OscError", "RemoteControl", "parse_osc_target"]

#: Bundles per datagram accepted by remote control (a tablet sends single messages or one bundle).
MAX_BUNDLES = 16

log = logging.getLogger(__name__)

_BUNDLE = b"#bundle\0"

COMMANDS = ("next", "mark", "stop", "skip", "redo", "abort")
"""The remote-control commands, as the last part of the address (``/rig/next`` ...)."""

# One OSC address part: no pattern characters (* ? [ ] { } , #), no space or slash.
_PART = r"[A-Za-z0-9_.~:+\-]+"
_ADDRESS = re.compile(rf"^(?:/{_PART})+$")
_EVENT = re.compile(r"^[a-z_]+$")
_URL_SCHEMES = ("osc.udp",)


class OscError(SessionsError, ValueError):
    """A bad OSC address, target URL, event name, argument or bind request.

    The message says what is wrong and names the offending text, e.g.
    ``OscError("OSC target 'osc.udp://host': no port (expected osc.udp://HOST:PORT or HOST:PORT)")``.
    """


def parse_osc_target(text: str) -> tuple[str, int]:
    """``(host, port)`` of an OSC/UDP target written as a URL or ``HOST:PORT``.

    >>> parse_osc_target("osc.udp://127.0.0.1:9000")
    ('127.0.0.1', 9000)
    >>> parse_osc_target("video-pc.lab:7770")
    ('video-pc.lab', 7770)
    >>> parse_osc_target("osc.udp://[::1]:9000/")
    ('::1', 9000)

    The host is not resolved here (:class:`CueSender` does that). Raises :class:`OscError`
    (a ``ValueError``) naming ``text`` for another scheme (``osc.tcp://`` is not supported:
    cues are fire-and-forget datagrams), a missing or out-of-range port (1-65535), a
    missing host, or a path, query or fragment.
    """
    if not isinstance(text, str):
        raise OscError(f"OSC target {text!r}: not a string (expected osc.udp://HOST:PORT or HOST:PORT)")
    raw = text.strip()
    if "://" in raw:
        scheme, _, _ = raw.partition("://")
        if scheme.lower() not in _URL_SCHEMES:
            raise OscError(f"OSC target {text!r}: scheme {scheme!r} is not supported (only osc.udp://HOST:PORT)")
        parts = urlsplit(raw)
    else:
        parts = urlsplit("//" + raw)
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username or parts.password:
        raise OscError(f"OSC target {text!r}: only HOST:PORT is allowed after the scheme (no path, query or user)")
    host = parts.hostname
    try:
        port = parts.port
    except ValueError:
        raise OscError(f"OSC target {text!r}: the port is not a number in 1-65535") from None
    if not host:
        raise OscError(f"OSC target {text!r}: no host (expected osc.udp://HOST:PORT or HOST:PORT)")
    if port is None:
        raise OscError(f"OSC target {text!r}: no port (expected osc.udp://HOST:PORT or HOST:PORT)")
    if not 1 <= port <= 65535:
        raise OscError(f"OSC target {text!r}: port {port} is out of range 1-65535")
    return host, port


def _check_address(address: str) -> None:
    if not isinstance(address, str) or not _ADDRESS.match(address):
        raise OscError(
            f"OSC address {address!r}: expected '/part/part...' with parts of letters, digits and _.~:+- "
            "(no spaces, no pattern characters * ? [ ] {{ }})"
        )


def _check_prefix(prefix: str) -> str:
    _check_address(prefix)
    return prefix


class CueSender:
    """Cues out to other lab software (video playback machine, other recorders) over OSC/UDP.

    >>> cues = CueSender(["osc.udp://10.0.0.7:9000", "127.0.0.1:9001"])   # doctest: +SKIP
    >>> cues.take_started("s01", "t003", "retell", "tell")   # doctest: +SKIP
    >>> cues.close()                                         # doctest: +SKIP

    sends ``/rig/take/start ["s01", "t003", "retell", "tell"]`` to both targets.

    Every cue goes to every target, in call order, as one OSC message (UDP: no delivery
    guarantee and no acknowledgement). ``CueSender()`` with no targets sends nothing but
    still counts and logs each cue, so the session journal looks the same with or without
    the video machine.

    Counters and journal:

    * ``sent`` — cues issued (once per cue, whatever the number of targets);
    * ``errors`` — failed sends to one target (an ``OSError`` from the socket, or a send
      after :meth:`close`); logged as warnings, never raised: a cue must not stop a capture;
    * ``log`` — ``(time.time(), address, args)`` per cue, for the session's ``events.jsonl``.

    Programming errors are raised, as :class:`OscError`, before anything is sent: a malformed
    address, an event name that is not ``[a-z_]+``, an argument OSC cannot carry. The typed
    cue methods pass their arguments through ``str()`` so they cannot hit the last case.

    Targets are resolved once, here; an unresolvable host is an :class:`OscError` at
    construction (a configuration error found before the session, not during it).
    Thread-safe: the runner and a remote-control callback may send concurrently.
    """

    def __init__(self, targets: Sequence[str] = (), *, prefix: str = "/rig") -> None:
        if isinstance(targets, str):  # one URL, not a sequence of one-character targets
            targets = (targets,)
        self.prefix = _check_prefix(prefix)
        self.targets: list[tuple[str, int]] = [parse_osc_target(t) for t in targets]
        self.sent = 0
        self.errors = 0
        self.log: list[tuple[float, str, tuple]] = []
        self._lock = threading.Lock()
        self._closed = False
        #: ``listener(address, args)`` for every cue sent (e.g. the coordinator's live LSL markers)
        self.listeners: list[Callable[[str, tuple], None]] = []
        self._clients: list[udp_client.SimpleUDPClient] = []
        try:
            for text, (host, port) in zip(targets, self.targets):
                try:
                    self._clients.append(udp_client.SimpleUDPClient(host, port))
                except OSError as e:  # socket.gaierror: the host does not resolve
                    raise OscError(f"OSC target {text!r}: cannot resolve host {host!r}: {e}") from e
        except BaseException:
            self.close()
            raise
        if self.targets:
            log.info("OSC cues to %s", ", ".join(f"{h}:{p}" for h, p in self.targets))

    # The cues the session runner sends.

    def take_started(self, session: str, take: str, subsession: str, phase: str) -> None:
        """``{prefix}/take/start [session, take, subsession, phase]`` when a take starts recording."""
        self.send(f"{self.prefix}/take/start", str(session), str(take), str(subsession), str(phase))

    def take_stopped(self, session: str, take: str, state: str) -> None:
        """``{prefix}/take/stop [session, take, state]`` when a take stops (state as in take.json)."""
        self.send(f"{self.prefix}/take/stop", str(session), str(take), str(state))

    def video_play(self, video: str, subsession: str) -> None:
        """``{prefix}/video/play [video, subsession]``: the playback machine starts a clip."""
        self.send(f"{self.prefix}/video/play", str(video), str(subsession))

    def video_stop(self, video: str) -> None:
        """``{prefix}/video/stop [video]``: the playback machine stops the clip."""
        self.send(f"{self.prefix}/video/stop", str(video))

    def session_event(self, event: str, session: str, detail: str = "") -> None:
        """``{prefix}/session/{event} [session, detail]``, e.g. ``session_event("started", "s01")``.

        ``event`` must match ``[a-z_]+`` (it becomes part of the address), else :class:`OscError`.
        """
        if not isinstance(event, str) or not _EVENT.match(event):
            raise OscError(f"OSC session event {event!r}: expected lower-case letters and '_' only ([a-z_]+)")
        self.send(f"{self.prefix}/session/{event}", str(session), str(detail))

    def send(self, address: str, *args: Any) -> None:
        """Send ``address`` with ``args`` (str, int, float, bool, bytes, None) to every target.

        >>> cues.send("/rig/clap", 3, 0.25)   # doctest: +SKIP

        Socket errors are logged and counted in ``errors``, never raised. A malformed address
        or an argument that OSC cannot encode raises :class:`OscError` and nothing is sent.
        """
        _check_address(address)
        builder = OscMessageBuilder(address=address)
        try:
            for arg in args:
                builder.add_arg(arg)
            message = builder.build()
        except (ValueError, TypeError) as e:
            raise OscError(f"OSC message {address} {args!r}: cannot encode the arguments: {e}") from e
        with self._lock:
            self.sent += 1
            self.log.append((time.time(), address, tuple(args)))
            if self._closed:
                self.errors += len(self.targets)
                log.warning("OSC cue %s %r not sent: the cue sender is closed", address, args)
                return
            for (host, port), client in zip(self.targets, self._clients):
                try:
                    client.send(message)
                except OSError as e:  # unreachable network, full buffer (non-blocking socket), ...
                    self.errors += 1
                    log.warning("OSC cue %s %r to %s:%d failed: %s", address, args, host, port, e)
        log.debug("OSC cue %s %r", address, args)
        for listener in list(self.listeners):
            try:
                listener(address, tuple(args))
            except Exception:
                log.exception("cue listener failed on %s", address)

    def close(self) -> None:
        """Close the sockets; idempotent. Cues sent afterwards are logged and counted as errors."""
        with self._lock:
            self._closed = True
            clients, self._clients = self._clients, []
        for client in clients:
            try:
                client.close()
            except OSError:  # pragma: no cover - closing a UDP socket does not fail in practice
                pass

    def __enter__(self) -> CueSender:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"CueSender(targets={self.targets!r}, prefix={self.prefix!r}, sent={self.sent}, errors={self.errors})"


def _is_loopback_host(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback address."""
    if not host:
        return False  # "" binds every interface
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)
    except OSError as e:
        raise OscError(f"OSC remote control host {host!r}: cannot resolve: {e}") from e
    return bool(infos) and all(ipaddress.ip_address(info[4][0].split("%")[0]).is_loopback for info in infos)


def _normal_ip(text: str) -> str:
    """The canonical text of an IP address; IPv4-mapped IPv6 (``::ffff:a.b.c.d``) as plain IPv4."""
    ip = ipaddress.ip_address(text.split("%")[0])
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return str(ip)


class _Server(osc_server.BlockingOSCUDPServer):
    """python-osc's blocking UDP server with a sender check and errors logged (not printed)."""

    def __init__(self, address: tuple[str, int], dispatcher: Dispatcher, remote: RemoteControl) -> None:
        self._remote = remote
        super().__init__(address, dispatcher)

    def verify_request(self, request: Any, client_address: Any) -> bool:
        # Runs before decoding: a datagram from a sender not allowed is dropped unread. socketserver calls
        # this outside its error handling: an exception here would end serve_forever, so none gets out.
        try:
            return self._remote._verify(request, client_address, super().verify_request(request, client_address))
        except Exception:
            self._remote.rejected += 1
            log.exception("OSC remote control: error checking a datagram from %s", client_address)
            return False

    def handle_error(self, request: Any, client_address: Any) -> None:
        # socketserver prints the traceback to stderr; library code logs instead.
        self._remote.rejected += 1
        log.exception("OSC remote control: error handling a datagram from %s", client_address)


class RemoteControl:
    """OSC remote control in, from an operator's tablet (e.g. TouchOSC).

    The addresses: /rig/next, /rig/mark [text], /rig/stop, /rig/skip, /rig/redo, /rig/abort.

    >>> def on_command(command: str, args: tuple) -> None:       # doctest: +SKIP
    ...     runner_queue.put((command, args))
    >>> remote = RemoteControl(on_command, port=9100).start()    # doctest: +SKIP
    >>> remote.address                                           # doctest: +SKIP
    ('127.0.0.1', 9100)
    >>> remote.close()                                           # doctest: +SKIP

    The socket is bound at construction (``address`` is the bound ``(host, port)``; port 0
    gives the kernel's pick) and served by :meth:`start` on a daemon thread. One thread
    handles the datagrams one after another, so commands reach ``on_command`` in the order
    they arrived (a threading server could run "next" and "stop" out of order); keep
    ``on_command`` short — hand the command to the runner's own thread.

    Accepted messages (``prefix`` is ``/rig`` by default); ``on_command`` gets:

    * ``{prefix}/mark`` with no argument or one string → ``("mark", (text,))`` (``""`` when
      none); any other argument is rejected;
    * ``{prefix}/next|stop|skip|redo|abort`` with no argument → ``(command, ())``. A single
      number is accepted too, because that is what tablet buttons send: non-zero is the
      press (the command), ``0`` is the release and is ignored (counted in ``ignored``,
      so a button never fires twice). Anything else is rejected.

    Everything else — unknown addresses under the prefix, addresses outside it, OSC
    address patterns (``/rig/*`` must not fire every command), wrong arguments, datagrams
    that are not OSC, senders not in ``allowed_senders`` — is counted in ``rejected`` and
    logged, never raised. An exception from ``on_command`` is logged with its traceback;
    the command still counts in ``received`` and the server keeps serving.

    Binding anything but loopback needs ``allow_remote=True`` (:class:`OscError` otherwise:
    OSC has no authentication, so anyone who can reach the port can stop a take). Then pass
    ``allowed_senders``, the tablets' IP addresses; without it every sender is accepted and
    a warning says so. ``allowed_senders`` also applies on loopback when given. A failure to
    bind (port in use, no such interface) is the socket's ``OSError``.
    """

    def __init__(
        self,
        on_command: Callable[[str, tuple], None],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        prefix: str = "/rig",
        allow_remote: bool = False,
        allowed_senders: Sequence[str] = (),
    ) -> None:
        if not callable(on_command):
            raise TypeError(f"on_command must be callable, not {type(on_command).__name__}")
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise OscError(f"OSC remote control port {port!r}: expected an integer in 0-65535 (0: any free port)")
        if isinstance(allowed_senders, str):
            allowed_senders = (allowed_senders,)
        allowed: set[str] = set()
        for sender in allowed_senders:
            try:
                allowed.add(_normal_ip(sender))
            except (ValueError, AttributeError):
                raise OscError(f"OSC allowed sender {sender!r}: not an IP address (give the tablet's IP)") from None
        self.prefix = _check_prefix(prefix)
        if not _is_loopback_host(host) and not allow_remote:
            raise OscError(
                f"OSC remote control host {host!r} is not loopback: OSC has no authentication, so anyone who "
                "can reach the port could stop or abort a take; pass allow_remote=True (and allowed_senders, "
                "the tablet's IP addresses) to listen on the lab network"
            )
        if allow_remote and not allowed and not _is_loopback_host(host):
            log.warning("OSC remote control on %s accepts commands from any sender (no allowed_senders given)", host)
        self.on_command = on_command
        self.allowed_senders: frozenset[str] = frozenset(allowed)
        self.received = 0
        self.rejected = 0
        self.ignored = 0
        self._commands = {f"{self.prefix}/{command}": command for command in COMMANDS}
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._closed = False

        dispatcher = _dispatcher()
        # Only the default handler: every message comes to _handle, which matches exact
        # addresses itself (python-osc would treat an incoming "/rig/*" as a pattern).
        dispatcher.set_default_handler(self._handle, needs_reply_address=True)
        self._server = _Server((host, port), dispatcher, self)
        self.address: tuple[str, int] = tuple(self._server.server_address[:2])  # type: ignore[assignment]
        log.info(
            "OSC remote control bound to %s:%d (%s/%s)%s",
            *self.address,
            self.prefix,
            "|".join(COMMANDS),
            f", senders {sorted(self.allowed_senders)}" if self.allowed_senders else "",
        )

    def start(self) -> RemoteControl:
        """Serve on a daemon thread; returns ``self``. Calling it again does nothing."""
        with self._lock:
            if self._closed:
                raise OscError(f"OSC remote control on {self.address[0]}:{self.address[1]} is closed")
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._server.serve_forever,
                    kwargs={"poll_interval": 0.1},  # how long close() may wait for the loop to notice
                    name=f"osc-remote-{self.address[1]}",
                    daemon=True,
                )
                self._thread.start()
        return self

    @property
    def running(self) -> bool:
        """True while the server thread is serving."""
        return self._thread is not None and self._thread.is_alive() and not self._closed

    def close(self) -> None:
        """Stop serving and close the socket; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            thread = self._thread
        if thread is threading.current_thread():
            # close() from inside on_command: shutdown() waits for serve_forever to return,
            # which cannot happen while this handler runs, so a helper thread finishes the job.
            threading.Thread(target=self._shut_down, name=f"osc-remote-close-{self.address[1]}", daemon=True).start()
            return
        if thread is not None:  # shutdown() without a running loop would wait forever
            self._server.shutdown()
            thread.join(timeout=5.0)
        self._server.server_close()
        log.info(
            "OSC remote control on %s:%d closed (received %d, rejected %d)", *self.address, self.received, self.rejected
        )

    def _shut_down(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        log.info(
            "OSC remote control on %s:%d closed (received %d, rejected %d)", *self.address, self.received, self.rejected
        )

    def __enter__(self) -> RemoteControl:
        """``with RemoteControl(...) as remote:`` starts serving and closes on exit."""
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"RemoteControl(address={self.address!r}, prefix={self.prefix!r}, received={self.received}, "
            f"rejected={self.rejected})"
        )

    # Server side (on the server thread).

    def _reject(self, sender: Any, why: str, level: int = logging.WARNING) -> None:
        self.rejected += 1
        log.log(level, "OSC remote control: rejected %s from %s", why, _sender_text(sender))

    def _verify(self, request: Any, client_address: Any, is_osc: bool) -> bool:
        if self.allowed_senders:
            try:
                ip = _normal_ip(str(client_address[0]))
            except (ValueError, IndexError, TypeError):
                ip = None
            if ip not in self.allowed_senders:
                self._reject(client_address, "a datagram (sender not in allowed_senders)")
                return False
        if is_osc and request[0].count(b"#bundle\0") > MAX_BUNDLES:
            # python-osc parses nested bundles by recursion: a datagram of bundles in bundles would end
            # the server thread with a RecursionError, before any handler runs
            self._reject(client_address, f"a datagram with more than {MAX_BUNDLES} bundles")
            return False
        if is_osc:
            problem = _bundle_problem(request[0])
            if problem is not None:
                self._reject(client_address, f"a datagram that is not a well-formed OSC bundle: {problem}")
                return False
            try:  # python-osc's dispatcher drops a packet it cannot parse silently; count it here
                packet = osc_packet.OscPacket(request[0])
                for timed in packet.messages:  # python-osc skips type tags it does not know, and their values
                    tags = _unknown_type_tags(timed.message.dgram)
                    if tags:
                        self._reject(client_address, f"an OSC message with unknown type tags {tags!r}")
                        return False
            except (osc_packet.ParseError, RecursionError, ValueError, IndexError, TypeError) as e:
                is_osc = False
                log.debug("OSC remote control: cannot parse a datagram: %s", e)
        if not is_osc:
            self._reject(client_address, "a datagram that is not a well-formed OSC message or bundle")
            return False
        return True

    def _handle(self, client_address: tuple[str, int], address: str, *args: Any) -> None:
        command = self._commands.get(address)
        if command is None:
            if address == self.prefix or address.startswith(self.prefix + "/"):
                self._reject(client_address, f"unknown command {address} {args!r} (known: {', '.join(COMMANDS)})")
            else:
                self._reject(client_address, f"{address} {args!r} (not under {self.prefix})", logging.INFO)
            return
        if command == "mark":
            if args == ():
                args = ("",)
            elif len(args) != 1 or not isinstance(args[0], str):
                self._reject(client_address, f"{address} {args!r} (mark takes one text argument)")
                return
        elif args:
            value = args[0]
            if (
                len(args) != 1
                or isinstance(value, (str, bool))
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
            ):
                self._reject(client_address, f"{address} {args!r} ({command} takes no argument, or a button value)")
                return
            if value == 0:  # a tablet button's release; the press already sent the command
                self.ignored += 1
                log.debug("OSC remote control: %s release from %s ignored", address, _sender_text(client_address))
                return
            args = ()
        self.received += 1
        log.info("OSC remote control: %s %r from %s", command, args, _sender_text(client_address))
        try:
            self.on_command(command, tuple(args))
        except Exception:
            log.exception("OSC remote control: on_command(%r, %r) failed", command, args)


# OSC 1.0 and 1.1 type tags, and the ones python-osc reads (it drops any other without a word).
_TYPE_TAGS = frozenset("ifsbhdtcrmTFNIS[]")


def _unknown_type_tags(dgram: bytes) -> str:
    """The type tags of one OSC message that are not OSC's, in order ("" when all are known)."""
    end = dgram.find(b"\0")
    start = end + 4 - end % 4 if end >= 0 else len(dgram)
    if dgram[start : start + 1] != b",":
        return ""
    tags = dgram[start + 1 : dgram.find(b"\0", start) if dgram.find(b"\0", start) >= 0 else len(dgram)]
    return "".join(t for t in tags.decode("latin-1") if t not in _TYPE_TAGS)


def _bundle_problem(dgram: bytes) -> str | None:
    """Why a bundle's element sizes do not frame its bytes, or ``None`` (a plain message: ``None``).

    python-osc walks a bundle by its int32 element sizes without checking them: a negative size
    steps back onto itself, so one 20-byte datagram would hold the server thread in a loop for
    ever; a size beyond the datagram is cut short silently. Each element must hold 4 to the bytes
    that are left, a multiple of 4 (OSC 1.0), and so must the elements of the bundles inside.
    """
    stack = [dgram] if dgram.startswith(_BUNDLE) else []
    while stack:
        bundle = stack.pop()
        if len(bundle) < 16:
            return f"a bundle of {len(bundle)} bytes (its header and time tag need 16)"
        index = 16
        while index < len(bundle):
            if len(bundle) - index < 4:
                return f"{len(bundle) - index} stray bytes at byte {index} of a bundle"
            size = int.from_bytes(bundle[index : index + 4], "big", signed=True)
            left = len(bundle) - index - 4
            if not 4 <= size <= left or size % 4:
                return f"a bundle element of {size} bytes at byte {index} ({left} bytes left; sizes are multiples of 4)"
            element = bundle[index + 4 : index + 4 + size]
            if element.startswith(_BUNDLE):
                stack.append(element)
            index += 4 + size
    return None


def _dispatcher() -> Dispatcher:
    # strict_timing=False: a bundle time-tagged in the future must not make the server
    # thread sleep (and hold every later command back); commands act on arrival.
    try:
        return Dispatcher(strict_timing=False)
    except TypeError:  # python-osc without the option
        return Dispatcher()


def _sender_text(sender: Any) -> str:
    try:
        return f"{sender[0]}:{sender[1]}"
    except (IndexError, TypeError, KeyError):
        return repr(sender)
