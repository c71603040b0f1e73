"""The serial pulse box's reader: a thread that survives everything the box does.

The box counts the genlock reference pulses and, for each, sends its pulse counter and
its own microsecond clock latched at the edge, one NMEA-style text line per message; the
lines are built and parsed by :mod:`rig.devices.pulsebox` (the protocol's one home)::

    >>> parse_line(b"$PLS,0,5011111*4B\\r\\n")
    Pulse(index=0, box_us=5011111)

Reading a box (a device path, or a URL: ``serial:///dev/ttyACM0``, or any of pyserial's
own, ``loop://``, ``socket://host:port``, ``rfc2217://…``)::

    with PulseBoxReader("serial:///dev/ttyACM0") as reader:       # doctest: +SKIP
        for ev in reader:                                          # PulseEvent
            store(ev.index, ev.box_us, ev.host_ns, ev.wall_ns)
        ...
        reader.box_events       # [BoxEvent(kind='gap', host_ns=..., detail='...'), ...]
        reader.stats            # ReaderStats(lines=..., bad_lines=..., ...)

The reader runs a thread that reads the port, splits lines, stamps each with
``time.perf_counter_ns()`` and ``time.time_ns()`` as it arrives (all the lines of one
read get the stamps of that read), parses it and queues a :class:`PulseEvent` per pulse.
Nothing the box sends is fatal. What goes wrong is appended to :attr:`PulseBoxReader.box_events`
as a :class:`BoxEvent` (and logged), so that the take can record it:

====================  =====================================================================
``connected``         the port was opened (first time)
``version``           a ``$VER`` line: device, firmware, protocol (a protocol ≠ 1 is said so)
``restart``           the box restarted: ``$VER`` after other traffic, or its pulse index,
                      pulse count or clock went back, *and what followed agreed* (last paragraph);
                      :attr:`PulseEvent.boot` counts restarts
``gap``               pulse lines missing: the index jumped (lines lost, or the box counted
                      while the link was down)
``stuck``             heartbeats say ``STUCK``, or heartbeats with an ``OK`` status come while
                      the pulse count stays frozen although pulses were flowing
``unstuck``           pulses again after ``stuck``
``status``            a heartbeat status this reader does not know (reported once per change)
``silent``            nothing at all arrived for ``silence_timeout`` seconds (firmware hung?)
``resumed``           data again after ``silent``
``bad_line``          a line that does not parse (checksum, shape, field, framing…), with the
                      reason; counted always, recorded as an event up to ``max_bad_line_events``;
                      reason ``sequence``: a valid line that contradicted the box's sequence and
                      was not followed by a new one (an out-of-sequence line: last paragraph)
``disconnect``        the device went away (``SerialException``/``OSError``/EOF)
``reconnect``         the same path opened again (``reconnect=True``, with backoff)
``open_failed``       the first open failed (and ``reconnect`` is off: the reader stops)
====================  =====================================================================

Whether an extra (spurious) edge or a missed edge happened cannot be told from the
index: only the box clock, off the pulse grid or a period too far, shows it; run
:func:`rig.pulse.train.check_pulse_train` on the ``box_us`` values for that.

A line that contradicts the box's sequence is held as a candidate restart until what follows
confirms or refutes it (:mod:`rig.pulse.box_sequence` says how); one line never makes a restart.
"""

from __future__ import annotations

import logging
import math
import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import serial  # pyserial

from rig.devices.pulsebox import (
    MAX_LINE,
    PROTOCOL_VERSION,
    Heartbeat,
    Message,
    Pulse,
    PulseLineError,
    Unknown,
    VersionInfo,
    parse_framed,
    parse_line,
)
from rig.devices.url import SerialSpec
from rig.pulse.box_sequence import (
    MAX_CANDIDATES,
    MAX_HELD,
    PERIOD_WINDOW,
    BoxSequence,
    HeldLine,
    RestartCandidate,
    describe,
)

__all__ = [
    "PulseEvent",
    "BoxEvent",
    "ReaderStats",
    "PulseBoxReader",
    # the protocol, from its home (rig.devices.pulsebox)
    "Pulse",
    "Heartbeat",
    "VersionInfo",
    "Unknown",
    "Message",
    "PulseLineError",
    "parse_line",
    "PROTOCOL_VERSION",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the reader


@dataclass(frozen=True, slots=True)
class PulseEvent:
    """One pulse as received: the box's ``index`` and ``box_us``, and the host's arrival stamps.

    ``host_ns`` is ``time.perf_counter_ns()`` when the line arrived (the read that completed
    it returned), ``wall_ns`` ``time.time_ns()`` then; ``boot`` counts the box restarts the
    reader has seen (0 until the first), so (boot, index) is unique.
    """

    index: int
    box_us: int
    host_ns: int
    wall_ns: int
    boot: int = 0


@dataclass(frozen=True, slots=True)
class BoxEvent:
    """Something that happened to the box or the link (module docstring: the kinds)."""

    kind: str
    host_ns: int
    detail: str
    wall_ns: int = 0


@dataclass
class ReaderStats:
    """Counters of a :class:`PulseBoxReader` (a snapshot; see :attr:`PulseBoxReader.stats`)."""

    lines: int = 0
    pulses: int = 0  # pulses, heartbeats, versions: lines taken into the box's sequence
    heartbeats: int = 0  # (an out-of-sequence line is counted in bad_lines instead)
    versions: int = 0
    unknown: int = 0
    bad_lines: int = 0
    bad_by_reason: dict[str, int] = field(default_factory=dict)
    resynced: int = 0  # good lines that came after noise bytes
    missing: int = 0  # pulse lines missing (index gaps)
    out_of_sequence: int = 0  # valid lines that contradicted the sequence, unconfirmed (also in bad_lines)
    restarts: int = 0
    stuck: int = 0
    disconnects: int = 0
    reconnects: int = 0
    bytes: int = 0


class PulseBoxReader:
    """Read a pulse box on a serial device in a thread; queue its pulses, record what went wrong.

    ``url_or_port``: a device path or URL (:func:`rig.devices.url.device_path`; ``serial:///dev/x?baudrate=9600``
    sets the baud rate too). ``reconnect``: reopen the same path after a disconnect, waiting
    ``backoff[0]`` s and doubling up to ``backoff[1]`` s between attempts (with it off, a
    disconnect ends the reader); a failed open of a missing device costs microseconds, and
    every pulse line written before the port is open again is lost, so the cap is short.
    ``silence_timeout``: seconds without a byte that make a
    ``silent`` event (default: 2.5 heartbeat periods of 1 s). ``read_timeout``: how long one
    read waits (bounds the latency of :meth:`close`). ``max_bad_line_events``: bad lines recorded
    as events (all are counted). ``restart_confirm``: pulses that must follow a line contradicting
    the sequence, agreeing with it, before it is a restart; ``restart_timeout``: seconds after
    which a candidate restart nothing contradicted is decided anyway (:mod:`rig.pulse.box_sequence`).

    :meth:`start` opens the port and starts the thread (done by ``with``); :meth:`get`,
    iteration and :meth:`drain` take the :class:`PulseEvent` s; :attr:`box_events` lists the
    :class:`BoxEvent` s; :meth:`close` stops.
    """

    def __init__(
        self,
        url_or_port: str,
        *,
        baudrate: int = 115200,
        reconnect: bool = True,
        silence_timeout: float = 2.5,
        read_timeout: float = 0.05,
        backoff: tuple[float, float] = (0.05, 0.25),
        max_bad_line_events: int = 200,
        restart_confirm: int = 2,
        restart_timeout: float = 1.5,
    ):
        self.url = url_or_port
        spec = SerialSpec.parse(url_or_port)
        self.path = spec.path
        if spec.baudrate is not None:
            baudrate = spec.baudrate
        if baudrate <= 0:
            raise ValueError(f"baudrate must be positive, got {baudrate!r}")
        if not (silence_timeout > 0 and read_timeout > 0):
            raise ValueError("silence_timeout and read_timeout must be positive")
        if restart_confirm < 1 or not restart_timeout > 0:
            raise ValueError(
                f"restart_confirm must be >= 1 and restart_timeout > 0, got {restart_confirm!r}, {restart_timeout!r}"
            )
        if not (0 < backoff[0] <= backoff[1]):
            raise ValueError(f"backoff must be (first, max) with 0 < first <= max, got {backoff!r}")
        self.baudrate = int(baudrate)
        self.reconnect = bool(reconnect)
        self.silence_timeout = float(silence_timeout)
        self.read_timeout = float(read_timeout)
        self.backoff = (float(backoff[0]), float(backoff[1]))
        self.max_bad_line_events = int(max_bad_line_events)
        self.restart_confirm = int(restart_confirm)
        self.restart_timeout = float(restart_timeout)
        self.version: VersionInfo | None = None
        self.last_heartbeat: Heartbeat | None = None
        self.error: BaseException | None = None  # an unexpected failure of the thread (logged)
        self._queue: queue.SimpleQueue[PulseEvent] = queue.SimpleQueue()
        self._events: list[BoxEvent] = []
        self._lock = threading.Lock()
        self._stats = ReaderStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._connected = threading.Event()
        # Box state, touched by the thread only.
        self._boot = 0
        self._seen_traffic = False
        self._seq = BoxSequence()  # the established sequence: this boot's last pulse and heartbeat
        self._candidates: list[RestartCandidate] = []  # possible restarts, oldest first (rig.pulse.box_sequence)
        self._steps: deque[int] = deque(maxlen=PERIOD_WINDOW)  # box µs between consecutive indices
        self._pulses_since_hbt = 0
        self._pulses_this_boot = 0
        self._stuck = False
        self._status = "OK"
        self._silent = False

    # ------------------------------------------------------------------ public

    def start(self) -> PulseBoxReader:
        """Start the reader thread (it opens the port; see :meth:`wait_connected`)."""
        if self._thread is not None:
            raise RuntimeError("PulseBoxReader already started")
        self._thread = threading.Thread(target=self._run, name=f"pulsebox-reader {self.path}", daemon=True)
        self._thread.start()
        return self

    def wait_connected(self, timeout: float | None = None) -> bool:
        """Block until the port is open (True) or ``timeout`` passes (False)."""
        return self._connected.wait(timeout)

    def close(self) -> None:
        """Stop the thread and close the port. Idempotent; the queued events stay readable."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._close_port()

    def __enter__(self) -> PulseBoxReader:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def get(self, timeout: float | None = None) -> PulseEvent | None:
        """The next pulse, waiting up to ``timeout`` seconds (``None``: until one comes or the reader stops)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
            try:
                return self._queue.get(timeout=max(0.0, wait))
            except queue.Empty:
                if (deadline is not None and time.monotonic() >= deadline) or not self.running:
                    try:
                        return self._queue.get_nowait()
                    except queue.Empty:
                        return None

    def drain(self) -> list[PulseEvent]:
        """Every pulse queued so far, without waiting."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def __iter__(self) -> Iterator[PulseEvent]:
        """Pulses as they come, until the reader is closed (or stops) and the queue is empty."""
        while True:
            ev = self.get(timeout=0.1)
            if ev is not None:
                yield ev
            elif not self.running:
                rest = self.drain()
                yield from rest
                if not rest:
                    return

    @property
    def box_events(self) -> list[BoxEvent]:
        """A copy of the box events so far, in order."""
        with self._lock:
            return list(self._events)

    @property
    def stats(self) -> ReaderStats:
        """A snapshot of the counters."""
        with self._lock:
            s = self._stats
            return ReaderStats(**{**s.__dict__, "bad_by_reason": dict(s.bad_by_reason)})

    # ------------------------------------------------------------------ events

    def _event(self, kind: str, detail: str, host_ns: int | None = None, level: int = logging.WARNING) -> None:
        ev = BoxEvent(kind, time.perf_counter_ns() if host_ns is None else host_ns, detail, time.time_ns())
        with self._lock:
            self._events.append(ev)
        log.log(level, "pulse box %s: %s: %s", self.path, kind, detail)

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self._stats, name, getattr(self._stats, name) + n)

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        try:
            self._loop()
            # A candidate restart left pending has no more evidence coming: decide it now, so
            # that a restart just before the end still delivers its pulses.
            self._resolve(time.perf_counter_ns(), force=True, how="the reader stopped before more came")
        except BaseException as e:  # never silent: kept and logged
            self.error = e
            log.exception("pulse box reader %s failed", self.path)
            self._event("disconnect", f"reader failed: {e!r}")
        finally:
            self._close_port()

    def _open(self) -> serial.SerialBase:
        return serial.serial_for_url(self.path, baudrate=self.baudrate, timeout=self.read_timeout)

    def _close_port(self) -> None:
        port, self._port = self._port, None
        self._connected.clear()
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _loop(self) -> None:
        delay = self.backoff[0]
        ever_open = False
        down_since: int | None = None
        buf = bytearray()
        last_data = time.perf_counter_ns()
        while not self._stop.is_set():
            if self._port is None:
                try:
                    self._port = self._open()
                except (serial.SerialException, OSError, ValueError) as e:
                    if not ever_open and not self.reconnect:
                        self._event("open_failed", f"cannot open {self.path}: {e}", level=logging.ERROR)
                        return
                    if not ever_open and delay == self.backoff[0]:
                        self._event("open_failed", f"cannot open {self.path} (retrying): {e}")
                    self._stop.wait(delay)
                    delay = min(2 * delay, self.backoff[1])
                    continue
                now = time.perf_counter_ns()
                if ever_open:
                    self._count("reconnects")
                    down = (now - down_since) / 1e9 if down_since is not None else math.nan
                    self._event("reconnect", f"{self.path} open again after {down:.2f} s", now, logging.INFO)
                else:
                    self._event("connected", f"{self.path} open at {self.baudrate} Bd", now, logging.INFO)
                ever_open, delay, last_data = True, self.backoff[0], now
                self._connected.set()
                buf.clear()
            try:
                data = self._port.read(1)
                if data:
                    waiting = self._port.in_waiting
                    if waiting:
                        data += self._port.read(waiting)
            except (serial.SerialException, OSError) as e:
                now = time.perf_counter_ns()
                self._count("disconnects")
                if buf:
                    self._bad(bytes(buf), "framing", "line cut by the disconnect", now)
                    buf.clear()
                self._event("disconnect", f"{self.path}: {e}", now)
                self._close_port()
                down_since = now
                if not self.reconnect:
                    return
                continue
            host_ns, wall_ns = time.perf_counter_ns(), time.time_ns()
            if not data:
                if not self._silent and host_ns - last_data > self.silence_timeout * 1e9:
                    self._silent = True
                    # Nothing more is coming for a while, from the old sequence either: decide now.
                    self._resolve(host_ns, force=True, how="nothing came after it (silence)")
                    quiet = (host_ns - last_data) / 1e9
                    self._event("silent", f"nothing received for {quiet:.1f} s (box hung?)", host_ns)
                elif self._candidates:
                    self._resolve(host_ns, force=False, how=f"nothing contradicted it for {self.restart_timeout:g} s")
                continue
            if self._silent:
                self._silent = False
                quiet = (host_ns - last_data) / 1e9
                self._event("resumed", f"data again after {quiet:.1f} s of silence", host_ns, logging.INFO)
            last_data = host_ns
            self._count("bytes", len(data))
            buf += data
            start = 0
            while (nl := buf.find(b"\n", start)) >= 0:  # one pass; the buffer is cut once per read
                self._line(bytes(buf[start : nl + 1]), host_ns, wall_ns)
                start = nl + 1
            if start:
                del buf[:start]
            if len(buf) > MAX_LINE:
                # Bytes before the last '$' are noise whatever follows (the parser resynchronises
                # there), so a line that has just begun after a long run of garbage is kept.
                cut = buf.rfind(b"$")
                keep = 0 < cut and len(buf) - cut <= MAX_LINE
                shown = bytes(buf[: min(cut if keep else len(buf), 81)])
                self._bad(shown, "framing", f"more than {MAX_LINE} bytes without a line end", host_ns)
                del buf[: cut if keep else len(buf)]
            if self._candidates:
                self._resolve(host_ns, force=False, how=f"nothing contradicted it for {self.restart_timeout:g} s")

    def _bad(self, line: bytes, reason: str, message: str, host_ns: int) -> None:
        with self._lock:
            self._stats.bad_lines += 1
            self._stats.bad_by_reason[reason] = self._stats.bad_by_reason.get(reason, 0) + 1
            n = self._stats.bad_lines
        if n <= self.max_bad_line_events:
            shown = line if len(line) <= 80 else line[:77] + b"..."
            self._event("bad_line", f"{reason}: {message}: {shown!r}", host_ns, logging.DEBUG)
        elif n == self.max_bad_line_events + 1:
            limit = self.max_bad_line_events
            self._event("bad_line", f"more than {limit} bad lines; counting them only from now on", host_ns)

    def _line(self, line: bytes, host_ns: int, wall_ns: int) -> None:
        self._count("lines")
        try:
            msg, skipped = parse_framed(line)
        except PulseLineError as e:
            self._bad(line, e.reason, e.detail, host_ns)
            return
        if skipped:
            self._count("resynced")
        if isinstance(msg, Unknown):
            self._count("unknown")
            log.debug("pulse box %s: message of unknown type %s ignored", self.path, msg.type)
        else:
            self._message(HeldLine(msg, line, host_ns, wall_ns))

    # ------------------------------------------------------------------ the sequence

    def _period(self) -> float | None:
        """The pulse period by the box clock (the median step between consecutive indices), if known."""
        return statistics.median_low(self._steps) if self._steps else None

    def _message(self, h: HeldLine) -> None:
        """Accept a message that continues the sequence; hold one that contradicts it (rig.pulse.box_sequence)."""
        msg = h.msg
        if isinstance(msg, VersionInfo):
            if not self._seen_traffic:
                self._accept(h)
            else:  # a $VER says "power-up": a new sequence that nothing before it constrains
                self._hold(RestartCandidate("the box announced itself again ($VER): it powered up anew"), h)
            return
        conflict = self._seq.conflict(msg, None, strict=False)
        if conflict is None:
            if self._candidates:  # the old sequence goes on: whatever contradicted it was not the box
                for c in self._candidates:
                    self._drop(c, f"the old sequence went on ({describe(msg)})")
                self._candidates.clear()
            self._accept(h)
            return
        period = self._period()
        fits = [
            c for c in self._candidates if len(c.held) < MAX_HELD and c.seq.conflict(msg, period, strict=True) is None
        ]
        if not fits:
            self._hold(RestartCandidate(conflict), h)
            return
        # To the candidate with the most pulses (then the newest): a pulse continuing pulses is better
        # evidence than a bare $VER, which any small index fits (a forged $VER inside a real restart's
        # first pulses must not take them over).
        c = max(fits, key=lambda x: (x.pulses, x.host_ns))
        c.add(h)
        if c.followers >= self.restart_confirm:
            self._confirm(c, f"confirmed by the {c.followers} pulses that followed")

    def _hold(self, c: RestartCandidate, h: HeldLine) -> None:
        c.add(h)
        if len(self._candidates) >= MAX_CANDIDATES:
            # The weakest goes (fewest pulses and lines, then the oldest): lone forged lines landing
            # inside a real restart's first pulses must not push the restart out.
            weakest = min(self._candidates, key=lambda x: (x.pulses, len(x.held), x.host_ns))
            self._candidates.remove(weakest)
            self._drop(weakest, "too many lines out of sequence at once")
        self._candidates.append(c)
        log.debug("pulse box %s: held as a possible restart (%s): %r", self.path, c.why, h.line)

    def _drop(self, c: RestartCandidate, why: str) -> None:
        """The candidate was not a restart: its lines are out-of-sequence lines (the caller unlists it)."""
        self._count("out_of_sequence", len(c.held))
        log.debug("pulse box %s: %d line(s) out of sequence (%s): %s", self.path, len(c.held), c.why, why)
        for i, h in enumerate(c.held):
            first = c.why if i == 0 else "it followed a line out of sequence"
            self._bad(h.line, "sequence", f"{first}; not a restart: {why}", h.host_ns)

    def _confirm(self, c: RestartCandidate, how: str) -> None:
        """The box restarted at ``c``'s first line: drop the other candidates, then replay ``c`` as the new boot."""
        for other in self._candidates:
            if other is not c:
                self._drop(other, "another restart was confirmed")
        self._candidates.clear()
        held = c.held
        if isinstance(held[0].msg, VersionInfo):  # announced: "version", then "restart", as the box sent them
            self._accept(held[0])
            held = held[1:]
        self._restart(f"{c.why}; {how}", c.host_ns)
        for h in held:
            self._accept(h)

    def _resolve(self, now_ns: int, *, force: bool, how: str) -> None:
        """Decide the candidates pending for ``restart_timeout`` (all of them if ``force``).

        A candidate of two or more agreeing lines becomes a restart (the one with the most pulses
        if several); lone lines are out of sequence. A live old sequence would have contradicted
        it by now (a heartbeat a second at least); waiting longer only delays the new boot's pulses.
        """
        due = [c for c in self._candidates if force or now_ns - c.host_ns >= self.restart_timeout * 1e9]
        if not due:
            return
        viable = [c for c in due if len(c.held) >= 2]
        if viable:
            self._confirm(max(viable, key=lambda c: (c.pulses, len(c.held), c.host_ns)), how)
            return
        for c in due:
            self._candidates.remove(c)
            self._drop(c, f"{how}, and nothing agreed with it")

    def _restart(self, why: str, host_ns: int) -> None:
        self._boot += 1
        self._count("restarts")
        self._seq = BoxSequence()
        self._pulses_since_hbt = self._pulses_this_boot = 0
        self._event("restart", f"{why} (boot {self._boot})", host_ns)

    def _accept(self, h: HeldLine) -> None:
        """Take a message into the established sequence, with its events (it fits: checked before)."""
        msg = h.msg
        if isinstance(msg, Pulse):
            self._pulse(msg, h.host_ns, h.wall_ns)
        elif isinstance(msg, Heartbeat):
            self._heartbeat(msg, h.host_ns)
        else:
            self._version(msg, h.host_ns)
        self._seen_traffic = True

    def _pulse(self, msg: Pulse, host_ns: int, wall_ns: int) -> None:
        self._count("pulses")
        last = self._seq.index
        if last is not None:
            if msg.index == last + 1:
                self._steps.append(msg.box_us - self._seq.us)
            elif msg.index > last + 1:
                n = msg.index - last - 1
                self._count("missing", n)
                span = f"{last + 1}" if n == 1 else f"{last + 1}..{msg.index - 1}"
                self._event("gap", f"{n} pulse line{'s' if n > 1 else ''} missing (index {span})", host_ns)
        self._seq.advance(msg)
        self._pulses_since_hbt += 1
        self._pulses_this_boot += 1
        if self._stuck:
            self._stuck = False
            self._event("unstuck", f"pulses again (index {msg.index})", host_ns, logging.INFO)
        self._queue.put(PulseEvent(msg.index, msg.box_us, host_ns, wall_ns, self._boot))

    def _heartbeat(self, msg: Heartbeat, host_ns: int) -> None:
        self._count("heartbeats")
        prev = self._seq.hbt
        if msg.status != self._status and msg.status not in ("OK", "STUCK"):
            self._event("status", f"unknown heartbeat status {msg.status!r}", host_ns)
        self._status = msg.status
        if msg.status == "STUCK":
            if not self._stuck:
                self._stuck = True
                self._count("stuck")
                self._event("stuck", f"the box reports its edge input stuck (count frozen at {msg.count})", host_ns)
        elif msg.status == "OK" and prev is not None and msg.count == prev.count and self._pulses_this_boot:
            if not self._stuck:
                self._stuck = True
                self._count("stuck")
                dt = (msg.box_us - prev.box_us) / 1e6
                self._event(
                    "stuck",
                    f"no pulses counted for {dt:.1f} s although the box reports OK (count frozen at {msg.count})",
                    host_ns,
                )
        elif self._stuck and prev is not None and msg.count > prev.count:
            self._stuck = False
            self._event("unstuck", f"the box counts again (count {msg.count})", host_ns, logging.INFO)
        self._seq.advance(msg)
        self.last_heartbeat = msg
        self._pulses_since_hbt = 0

    def _version(self, msg: VersionInfo, host_ns: int) -> None:
        self._count("versions")
        self.version = msg
        note = "" if msg.protocol == PROTOCOL_VERSION else f"; this reader speaks protocol {PROTOCOL_VERSION}"
        self._event(
            "version",
            f"{msg.device} firmware {msg.firmware}, protocol {msg.protocol}{note}",
            host_ns,
            logging.INFO if not note else logging.WARNING,
        )
