"""A NatNet client on real sockets: unicast or multicast, commands, clock sync.

::

    >>> from rig.natnet.client import NatNetClient
    >>> with NatNetClient("10.0.0.5", local="10.0.0.9") as client:      # doctest: +SKIP
    ...     print(client.server_info.natnet_version, client.frame_rate())
    ...     for packet in client.datagrams():          # every datagram, in order, lossless
    ...         frame = packet.decode()
    ...     client.latest()                            # or: the newest frame, for monitoring

Sockets, as Motive expects them (``../shared/reference/natnet-protocol.md`` §1, §3):

* the *command socket* is bound to an ephemeral port on the local interface;
  requests go to ``server:1510`` and every reply comes back to it. In unicast
  Motive also sends the frames there (to the endpoint that connected), and the
  client sends a keep-alive every second so that Motive keeps streaming;
* in multicast a *data socket* is bound to the data port and joins the group on
  the given local interface: joining on ``INADDR_ANY`` on a host with several
  networks is the classic "connected but no data";
* optionally (``unicast_data_port``) a data socket receives unicast frames sent
  to ``local:data_port``, which some servers do.

A background thread owns the sockets. It answers the protocol by itself: model
definitions at connect and whenever a frame says the models changed; echo
exchanges for :attr:`clock`; keep-alives; and reconnection when the server
restarts (its frame numbers start again, its server info changes, or in
unicast it falls silent). Malformed datagrams are counted in :attr:`stats`,
logged, queued like every other datagram (the recorder keeps them raw), and
never stop the client.

What it counts is :class:`~rig.natnet.stats.ClientStats`; which frame numbers continue
the stream is :class:`~rig.natnet.sequence.FrameSequence`'s rule; finding servers is
:func:`rig.natnet.discovery.discover`.
"""

from __future__ import annotations

import logging
import queue
import selectors
import socket
import threading
import time
from collections import deque
from typing import Iterator

from .clock import ServerClock
from .datagram import Datagram
from .decode import HEADER_SIZE, decode, decode_header, frame_params_of
from .encode import encode
from .errors import NatNetDecodeError, NatNetError, NatNetTimeout
from .frames import FrameOfData
from .layout import as_version, layout_for, tick_offsets
from .messages import (
    Connect,
    ConnectForm,
    EchoRequest,
    EchoResponse,
    FrameParams,
    KeepAlive,
    MessageId,
    ModelDefinitions,
    Request,
    RequestModelDef,
    Response,
    ServerInfo,
    UnrecognizedRequest,
)
from .sequence import CONFIRM_FRAMES
from .sockets import kernel_time_ns, multicast_socket, tune_socket
from .stats import ClientStats, FrameTracker
from .version import Version

log = logging.getLogger(__name__)

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
MAX_DATAGRAM = 65_535 + 8
CLIENT_NAME = "talking-hands-rig"
CLIENT_VERSION = Version(0, 1)
CLIENT_NATNET_VERSION = Version(4, 2)


def _resolve(host: str) -> str:
    """The IPv4 address datagrams from ``host`` come from (a name is looked up once)."""
    try:
        return socket.gethostbyname(host)
    except (OSError, UnicodeError):
        return host  # connect() then says it cannot reach it


class NatNetClient:
    """A connection to one NatNet server (Motive, or the simulated Motive of :mod:`rig.sim`).

    Parameters
    ----------
    server:
        The server's IP address (the address its command port listens on).
    local:
        The local interface to use: the command socket binds to it and the
        multicast group is joined on it. Loopback by default.
    multicast:
        ``True`` or ``False`` to insist on a mode; ``None`` follows the
        server's own setting from its server info (multicast for 2.x servers,
        which do not say).
    bitstream:
        Ask a unicast NatNet >= 4 server for this bitstream version instead of
        its native one.
    queue_datagrams:
        Keep every datagram for :meth:`datagrams` (the lossless path). Turn it
        off for monitoring only (:meth:`latest`), so nothing accumulates.
    check_source:
        Take datagrams only from the server: its address, replies from its command port,
        frames from the data port its server info names (Motive sends both multicast and
        unicast frames from it). Anything else is counted (``stats.foreign``), logged and
        dropped before it reaches :meth:`datagrams`. Off only for a server behind NAT.
    """

    def __init__(
        self,
        server: str = "127.0.0.1",
        *,
        local: str = "127.0.0.1",
        multicast: bool | None = None,
        command_port: int = COMMAND_PORT,
        data_port: int | None = None,
        multicast_group: str | None = None,
        unicast_data_port: int | None = None,
        bitstream: "Version | str | None" = None,
        queue_datagrams: bool = True,
        max_queue: int = 2_000_000,
        keepalive_interval: float = 1.0,
        echo_interval: float = 1.0,
        silence_timeout: float = 2.0,
        check_source: bool = True,
    ):
        self.server = server
        self.check_source = check_source
        self._server_ip = _resolve(server)
        self._frame_source_port: int | None = None  # the server's data port, once its server info names it
        self.local = local
        self.command_port = command_port
        self._want_multicast = multicast
        self._data_port = data_port
        self._group = multicast_group
        self._unicast_data_port = unicast_data_port
        self._bitstream = as_version(bitstream) if bitstream is not None else None
        self._queue: queue.Queue[Datagram | None] | None = queue.Queue(max_queue) if queue_datagrams else None
        self.keepalive_interval = keepalive_interval
        self.echo_interval = echo_interval
        self.silence_timeout = silence_timeout

        self.stats = ClientStats()
        self.server_info: ServerInfo | None = None
        self.model_definitions: ModelDefinitions | None = None
        self.version: Version | None = None
        self.multicast: bool | None = None
        self.clock: ServerClock | None = None

        self._tracker = FrameTracker(self.stats)
        self._tick_bytes: tuple[int, ...] = ()  # per version: see _set_version
        self._tick_tail = 0
        self._selector = selectors.DefaultSelector()
        self._command = self._open_command_socket()
        self._data: socket.socket | None = None
        self._extra_data: socket.socket | None = None
        self._responses: queue.Queue[Response | UnrecognizedRequest] = queue.Queue()
        self._command_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._server_info_event = threading.Event()
        self._model_event = threading.Event()
        self._latest: Datagram | None = None
        self._latest_cache: tuple[Datagram, FrameOfData] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._model_requested_at = 0.0
        self._model_answered = True
        self._model_answered_at = 0.0
        self._last_models_flag_at = 0.0
        self._last_frame_at = 0.0
        self._last_connect_at = 0.0
        self._last_keepalive_at = 0.0
        self._last_echo_at = 0.0
        self._echo_outstanding: deque[int] = deque(maxlen=64)  # send times (ns) = request payloads
        self._fps_window: deque[float] = deque()

    # ------------------------------------------------------------------ lifecycle

    def connect(self, timeout: float = 2.0) -> ServerInfo:
        """Say hello, learn the server and its version, open the data path, fetch models.

        Raises :class:`NatNetTimeout` when no server info arrives in ``timeout``.
        """
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"natnet-client-{self.server}", daemon=True)
            self._thread.start()
        self._server_info_event.clear()
        deadline = time.monotonic() + timeout
        while not self._server_info_event.wait(0.1):
            if time.monotonic() > deadline:
                raise NatNetTimeout(f"no server info from {self.server}:{self.command_port} within {timeout:.1f} s")
            if time.monotonic() - self._last_connect_at > 0.5:
                self._send_connect()
        if self._bitstream is not None and self.multicast is False and self.server_info.natnet_version >= (4, 0):
            if self.set_bitstream(self._bitstream) != 0:
                log.warning("%s refused bitstream %s; streaming %s", self.server, self._bitstream, self.version)
        self._model_event.clear()
        self.request_model_definitions()
        if not self._model_event.wait(max(0.1, deadline - time.monotonic())):
            log.warning("no model definitions from %s yet; frames decode without them", self.server)
        return self.server_info

    def close(self) -> None:
        """Stop the thread, tell a unicast server to stop streaming, close sockets."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.multicast is False:
            self._send(encode(Request("Disconnect")))
        for sock in (self._command, self._data, self._extra_data):
            if sock is not None:
                sock.close()
        self._selector.close()
        if self._queue is not None:
            try:
                self._queue.put_nowait(None)
            except queue.Full:
                pass

    def __enter__(self) -> "NatNetClient":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ reading frames

    def datagrams(self, timeout: float | None = None) -> Iterator[Datagram]:
        """Every datagram received, in arrival order, until :meth:`close` (or ``timeout`` of silence)."""
        if self._queue is None:
            raise NatNetError("this client was made with queue_datagrams=False; use latest()")
        while True:
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                return
            if item is None:
                return
            yield item

    def frames(self, timeout: float | None = None) -> Iterator[tuple[Datagram, FrameOfData]]:
        """The frames among :meth:`datagrams`, decoded (malformed ones are skipped, already counted)."""
        for packet in self.datagrams(timeout):
            if packet.message_id == MessageId.FRAME_OF_DATA:
                try:
                    yield packet, packet.decode()
                except NatNetDecodeError:
                    continue

    def latest(self) -> tuple[Datagram, FrameOfData] | None:
        """The newest frame received (decoded on demand, once), or ``None``."""
        packet = self._latest
        if packet is None:
            return None
        cached = self._latest_cache
        if cached is not None and cached[0] is packet:
            return cached
        try:
            result = (packet, packet.decode())
        except NatNetDecodeError:
            return None
        self._latest_cache = result
        return result

    # ------------------------------------------------------------------ commands

    def command(self, text: str, timeout: float = 0.5, retries: int = 3) -> Response | UnrecognizedRequest:
        """Send a string command and wait for its reply.

        Motive's replies carry no request id, so commands run one at a time and
        stale replies are discarded first. Raises :class:`NatNetTimeout`.
        """
        packet = encode(Request(text))
        with self._command_lock:
            while True:
                try:
                    self._responses.get_nowait()
                except queue.Empty:
                    break
            for _ in range(retries):
                self._send(packet)
                try:
                    return self._responses.get(timeout=timeout)
                except queue.Empty:
                    continue
        raise NatNetTimeout(f"no reply to {text!r} from {self.server} after {retries} tries")

    def _int_command(self, text: str) -> int:
        reply = self.command(text)
        if isinstance(reply, UnrecognizedRequest):
            raise NatNetError(f"the server does not know the command {text!r}")
        return reply.int_value if reply.int_value is not None else 0

    def _text_command(self, text: str) -> str:
        reply = self.command(text)
        if isinstance(reply, UnrecognizedRequest):
            raise NatNetError(f"the server does not know the command {text!r}")
        return reply.text

    def frame_rate(self) -> float:
        """Motive's camera frame rate (fps)."""
        reply = self.command("FrameRate")
        if not isinstance(reply, Response) or reply.float_value is None:
            raise NatNetError(f"unexpected reply to FrameRate: {reply!r}")
        return reply.float_value

    def current_mode(self) -> int:
        return self._int_command("CurrentMode")

    def start_recording(self) -> int:
        return self._int_command("StartRecording")

    def stop_recording(self) -> int:
        return self._int_command("StopRecording")

    def set_record_take_name(self, name: str) -> int:
        return self._int_command(f"SetRecordTakeName,{name}")

    def live_mode(self) -> int:
        return self._int_command("LiveMode")

    def edit_mode(self) -> int:
        return self._int_command("EditMode")

    def bitstream(self) -> Version:
        """The bitstream version the server streams to this client (``Bitstream`` query)."""
        version = Version.parse(self._text_command("Bitstream"))
        self._set_version(version)
        return version

    def set_bitstream(self, version: "Version | str") -> int:
        """Ask a unicast NatNet >= 4 server to stream in ``version``."""
        version = as_version(version)
        result = self._int_command(f"Bitstream,{version.major}.{version.minor}")
        if result == 0:
            self._set_version(version)
        return result

    def get_property(self, node: str, name: str) -> str:
        return self._text_command(f"GetProperty,{node},{name}")

    def set_property(self, node: str, name: str, value) -> int:
        return self._int_command(f"SetProperty,{node},{name},{value}")

    def subscribe_to_data(self, data_type: str = "AllTypes", name: str = "All") -> int:
        """Unicast data subscription, e.g. ``subscribe_to_data("Skeleton", "All")``."""
        return self._int_command(f"SubscribeToData,{data_type},{name}")

    def request_model_definitions(self) -> None:
        self._model_requested_at = time.monotonic()
        self._model_answered = False
        self._send(encode(RequestModelDef()))

    def _model_request_pending(self, now: float) -> bool:
        # Motive flags several frames after a change: one request answers them all,
        # unless its reply was lost.
        return not self._model_answered and now - self._model_requested_at < 0.5

    # ------------------------------------------------------------------ sockets

    def _open_command_socket(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        tune_socket(sock)
        sock.bind((self.local, 0))
        sock.setblocking(False)
        self._selector.register(sock, selectors.EVENT_READ)
        return sock

    def _open_data_path(self, info: ServerInfo) -> None:
        """Open (or reopen) the data sockets the server's mode needs."""
        multicast = self._want_multicast
        if multicast is None:
            multicast = True if info.multicast is None else info.multicast
        port = self._data_port or info.data_port or DATA_PORT
        group = self._group or info.multicast_group or MULTICAST_GROUP
        self.multicast = multicast
        if multicast and self._data is None:
            self._data = multicast_socket(group, port, self.local)
            self._selector.register(self._data, selectors.EVENT_READ)
            log.info("joined %s:%d on %s", group, port, self.local)
        if not multicast and self._unicast_data_port is not None and self._extra_data is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            tune_socket(sock)
            sock.bind((self.local, self._unicast_data_port))
            sock.setblocking(False)
            self._selector.register(sock, selectors.EVENT_READ)
            self._extra_data = sock

    def _send(self, packet: bytes) -> None:
        try:
            self._command.sendto(packet, (self.server, self.command_port))
        except OSError as exc:
            log.warning("cannot send to %s:%d: %s", self.server, self.command_port, exc)

    def _send_connect(self) -> None:
        self._last_connect_at = time.monotonic()
        bitstream = self._bitstream or Version(0)
        self._send(
            encode(
                Connect(
                    CLIENT_NAME, CLIENT_VERSION, CLIENT_NATNET_VERSION, ConnectForm.SENDER_OPTIONS, False, bitstream
                )
            )
        )

    def _set_version(self, version: Version) -> None:
        with self._state_lock:
            self.version = version
        # Where the tick counters' top bytes are, counted back from the frame payload's end.
        L = layout_for(version)
        tail = L.suffix.size + 4  # the suffix, then EndOfData
        self._tick_bytes = tuple(tail - off - 7 for off in tick_offsets(L))
        self._tick_tail = tail

    # ------------------------------------------------------------------ the receive thread

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                events = self._selector.select(0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                raise
            for key, _ in events:
                self._drain(key.fileobj)
            self._housekeeping(time.monotonic())

    def _drain(self, sock: socket.socket) -> None:
        while True:
            try:
                data, ancillary, _flags, source = sock.recvmsg(MAX_DATAGRAM, 64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if not self._stop.is_set():
                    log.warning("receive error: %s", exc)
                return
            recv_ns = time.perf_counter_ns()
            wall_ns = kernel_time_ns(ancillary) or time.time_ns()
            self._handle(Datagram(data, recv_ns, wall_ns, source, self.version))

    def _is_foreign(self, packet: Datagram) -> bool:
        """Not from the server: another address, or a port the server does not send that message from.

        Motive answers from its command port and streams frames (multicast and unicast) from its
        data port, which its server info names from NatNet 3.0 on (natnet-protocol.md §1).
        """
        host, port = packet.source[0], packet.source[1]
        if host != self._server_ip:
            return True
        if packet.message_id == MessageId.FRAME_OF_DATA:
            return self._frame_source_port is not None and port != self._frame_source_port
        return port != self.command_port

    def _foreign(self, packet: Datagram) -> None:
        self.stats.foreign += 1
        if self.stats.foreign <= 10 or self.stats.foreign % 1000 == 0:
            log.warning(
                "datagram #%d of %d bytes from %s:%d, not from the server %s (commands :%d, frames :%s): dropped",
                self.stats.foreign,
                len(packet.data),
                packet.source[0],
                packet.source[1],
                self.server,
                self.command_port,
                self._frame_source_port or "any",
            )

    def _handle(self, packet: Datagram) -> None:
        if self.check_source and self._is_foreign(packet):
            self._foreign(packet)
            return
        self.stats.datagrams += 1
        data = packet.data
        message_id = packet.message_id
        try:
            if message_id == MessageId.FRAME_OF_DATA:
                self._on_frame(packet)
            elif message_id in (MessageId.RESPONSE, MessageId.UNRECOGNIZED_REQUEST):
                self._responses.put(decode(data))
            elif message_id == MessageId.ECHO_RESPONSE:
                self._on_echo(decode(data), packet.recv_ns)
            elif message_id == MessageId.SERVER_INFO:
                self._on_server_info(decode(data))
            elif message_id == MessageId.MODEL_DEF:
                self._on_model_definitions(packet)
            elif message_id == MessageId.MESSAGE_STRING:
                log.info("message from %s: %s", self.server, decode(data).text)
            elif message_id == MessageId.DISCONNECT_BY_TIMEOUT:
                log.warning("%s dropped this client after a keep-alive timeout; reconnecting", self.server)
                self._send_connect()
            else:
                decode(data, self.version)  # counts unknown ids as malformed
        except NatNetDecodeError as exc:
            self._malformed(packet, exc)
        if self._queue is not None:
            try:
                self._queue.put_nowait(packet)
            except queue.Full:
                self.stats.queue_overflows += 1
                if self.stats.queue_overflows == 1:
                    log.error("datagram queue full (%d): nobody is reading datagrams(); dropping", self._queue.maxsize)

    def _malformed(self, packet: Datagram, exc: Exception) -> None:
        self.stats.malformed += 1
        message = f"datagram of {len(packet.data)} bytes from {packet.source[0]}:{packet.source[1]}: {exc}"
        self.stats.errors = (self.stats.errors + [message])[-10:]
        if self.stats.malformed <= 10 or self.stats.malformed % 1000 == 0:
            log.warning("malformed datagram #%d: %s", self.stats.malformed, message)

    def _on_frame(self, packet: Datagram) -> None:
        data = packet.data
        length = decode_header(data)[1]  # a truncated datagram is malformed: its header announces more
        number = packet.frame_number
        if number is None or len(packet.data) < 8 + 4:
            raise NatNetDecodeError("frame", "frame_number", 4, "frame datagram too short")
        if self.version is None:
            log.debug("frame %d before any server info: kept raw, not counted", number)
            return
        if self._tick_bytes and length >= self._tick_tail:
            end = HEADER_SIZE + length  # decode_header vouched that the datagram holds it
            for at in self._tick_bytes:  # the top byte of each uint64 tick counter: >= 2**63 is forged
                if data[end - at] & 0x80:
                    raise NatNetDecodeError("frame", "ticks", end - at, "a tick counter is out of range (>= 2**63)")
        tracker = self._tracker
        accepted = tracker.add(number, packet.recv_ns)
        if not accepted:
            return  # held: the next frames say whether it starts a new sequence (FrameSequence)
        if tracker.restarted:
            tracker.restarted = False
            log.warning(
                "frame numbers started again at %d (confirmed by the next %d frames): the server restarted",
                tracker.sequence.confirmed[0],
                CONFIRM_FRAMES,
            )
            self._on_restart(reset_tracker=False)
        now = time.monotonic()
        self.stats.frames += accepted
        self._last_frame_at = now
        window = self._fps_window
        window.append(now)
        while now - window[0] > 1.0:
            window.popleft()
        self._latest = packet
        params = frame_params_of(packet.data) if self.version >= (2, 6) else None
        if params and params & FrameParams.MODELS_CHANGED:
            self._on_models_changed_flag(number, now)

    def _on_models_changed_flag(self, number: int, now: float) -> None:
        # Motive flags a run of frames after a change. The first flagged frame of
        # a run always asks (even right after connect); while the run lasts, ask
        # again only once the last answer is older than the flag's persistence.
        new_run = now - self._last_models_flag_at > 0.5
        self._last_models_flag_at = now
        if new_run:
            self.stats.model_changes += 1
            log.info("frame %d: models changed; requesting model definitions", number)
            self.request_model_definitions()
        elif not self._model_request_pending(now) and now - self._model_answered_at > 0.25:
            self.request_model_definitions()

    def _on_echo(self, reply: EchoResponse, recv_ns: int) -> None:
        sent = reply.request_timestamp
        if sent in self._echo_outstanding and self.clock is not None:
            self._echo_outstanding.remove(sent)
            self.clock.add(sent, recv_ns, reply.received_ticks)

    def _on_server_info(self, info: ServerInfo) -> None:
        previous = self.server_info
        if previous is not None and not previous.same_server(info):
            log.warning(
                "server info changed (%s %s → %s %s): the server restarted",
                previous.app_name,
                previous.natnet_version,
                info.app_name,
                info.natnet_version,
            )
            self._on_restart(ask_server_info=False)
        self.server_info = info
        self._frame_source_port = info.data_port  # None before NatNet 3.0: any port of the server
        if previous is None or not previous.same_server(info):
            # The native version until a unicast bitstream request says otherwise (connect()).
            self._set_version(info.natnet_version)
            self.clock = ServerClock(info.clock_frequency) if info.clock_frequency else None
            self._open_data_path(info)
        self._server_info_event.set()

    def _on_model_definitions(self, packet: Datagram) -> None:
        self.model_definitions = decode(packet.data, self.version)
        self._model_answered = True
        self._model_answered_at = time.monotonic()
        self._model_event.set()

    def _on_restart(self, ask_server_info: bool = True, reset_tracker: bool = True) -> None:
        self.stats.restarts += 1
        if reset_tracker:
            self._tracker.reset()
        if self.clock is not None:
            self.clock.reset()
        self._echo_outstanding.clear()
        if ask_server_info:
            self._send_connect()  # its version, clock or mode may have changed too
        self.request_model_definitions()

    def _housekeeping(self, now: float) -> None:
        if self.server_info is None:
            return
        if self.multicast is False and now - self._last_keepalive_at >= self.keepalive_interval:
            self._last_keepalive_at = now
            self._send(encode(KeepAlive()))
        if self.clock is not None:
            estimate = self.clock.estimate()
            interval = self.echo_interval if estimate and estimate.samples_seen >= 8 else min(0.1, self.echo_interval)
            if now - self._last_echo_at >= interval:
                self._last_echo_at = now
                stamp = time.perf_counter_ns()
                self._echo_outstanding.append(stamp)
                self._send(encode(EchoRequest(stamp)))
        silent = now - max(self._last_frame_at, self._last_connect_at)
        if self._last_frame_at and silent > self.silence_timeout:
            # A unicast server that restarted has forgotten us; a multicast one
            # may have changed. Asking again is cheap and answers both.
            self.stats.reconnects += 1
            log.info("no frames from %s for %.1f s; sending connect again", self.server, silent)
            self._send_connect()
        window = self._fps_window
        self.stats.fps = (
            0.0 if len(window) < 2 or now - window[-1] > 1.0 else (len(window) - 1) / max(window[-1] - window[0], 1e-9)
        )
