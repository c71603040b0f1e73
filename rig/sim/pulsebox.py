"""A simulated serial pulse box: genlock reference pulses as text lines on a real pseudo-terminal.

The box counts the reference pulses of the sync generator (one per exposure by
default, :meth:`Timeline.pulse_time`) and, for each one, writes a line with its
own pulse counter and its own microsecond clock latched at the edge. The host
opens it like any USB serial device, by path::

    >>> from rig.devices.pulsebox import parse_line
    >>> from rig.sim.timeline import Timeline, HostClock
    >>> import serial                                        # pyserial
    >>> with PulseBox(Timeline(fps=90), HostClock(), power_up_delay=0.2) as box:
    ...     port = serial.Serial(box.path, 115200, timeout=0.5)
    ...     parse_line(port.readline())
    VersionInfo(device='SIMPULSE', firmware='1.0.0', protocol=1)

The lines it writes are timed by the simulation's :class:`~rig.sim.timeline.MasterClock`
(whose position, in audio samples, is at ``Timeline.sample_at(T)`` at genlock time ``T``,
as for the simulated Motive): a thread sleeps (``select`` with a timeout, never a busy loop) until the master
reaches the genlock time of the next event and writes the line then. The box
clock in a line is exact (it is latched by the box at the edge); only the host
time at which the line arrives carries the scheduling and serial latency, as on
a real box.

Line protocol (version 1)
=========================

The lines are those of :mod:`rig.devices.pulsebox` (the grammar, :func:`build_line` and
:func:`~rig.devices.pulsebox.parse_line`), which the reader in ``rig.pulse`` parses with; this
box is ``device = "SIMPULSE"``, ``firmware = "1.0.0"``. Examples: ``$PLS,0,5011111*4B\\r\\n``,
``$HBT,6000000,90,OK*49\\r\\n``, ``$VER,SIMPULSE,1.0.0,1*65\\r\\n``.

* ``$VER`` is sent once at every power-up (first thing, before any ``$HBT``/``$PLS``).
  A host that opens the port later has missed it (pyserial flushes pending input
  on open), exactly as with the real hardware; ``power_up_delay`` gives a reader
  time to open the port first.
* ``$HBT`` is sent at power-up and then every ``heartbeat_s`` (1 s) of genlock time.
  Status ``OK``: counting; ``STUCK``: the edge input is stuck, no pulses are counted.
* A reader resynchronises on ``$``: bytes before the last ``$`` of a line are noise.
  Lines with a wrong checksum, a bad shape, or an unknown type are to be skipped
  (unknown types are valid lines; they are reserved for later protocol versions).
* Box clock: ``box_us(T) = base_us + floor((T - epoch) · (1 + drift_ppm·1e-6) · 1e6)``
  for genlock time ``T`` (seconds). At the first power-up ``epoch = 0`` and
  ``base_us = clock_offset_us`` (the box ran before the genlock origin, on its own
  crystal); after a reboot (see faults) ``epoch`` is the reboot time and ``base_us = 0``.

Faults (:class:`PulseBoxFaults`, reproducible by ``seed``)
==========================================================

Random choices are keyed by the seed and by what they concern (the genlock pulse
index, the line), so they depend neither on when the box was started nor on
thread timing. Fault times are genlock seconds, like everything in ``rig.sim``.

* **missing** (``miss_probability`` per reference pulse, ``missing``: explicit genlock
  indices ``j``): the edge is counted (index and clock advance) but its line is never
  sent: the reader sees a gap in the indices.
* **missed edge** (``missed_edge_probability``, ``missed_edges``): the box does not see
  the edge at all: indices stay consecutive, the box clock jumps by two periods.
* **extra** (``extra_probability`` per reference period, ``extra_times``): a spurious
  edge (a glitch) at a uniformly random time within the period after a reference
  pulse. The box counts it like any edge, so its line is well-formed; only its clock
  value, off the pulse grid, gives it away (and the later indices shift by one).
* **serial noise** (``noise_probability`` per line, of kind ``noise_kind``):
  ``"flip"``: one byte of the body replaced by another printable character (never
  ``$ * ,``), so the line keeps its shape and fails its checksum (truth ``corrupt``);
  ``"garbage"``: 1..``garbage_max_len`` random bytes (any value, CR/LF included) written
  just before the line, which stays intact: a reader that resynchronises on ``$``
  recovers it (truth ``garbage``), the fragments before it fail to parse;
  ``"mixed"`` (default): either, half and half.
* **stuck** (``stuck``: ``(T, D)`` windows; ``D`` ``None`` = until stopped), in one of two
  modes, ``stuck_mode``:

  - ``"flagged"``: the edge input is stuck. No ``$PLS`` lines, no counting; ``$HBT``
    keeps coming with status ``STUCK`` and a frozen count. Afterwards counting resumes
    where it stopped (indices continue, the clock shows the gap).
  - ``"silent"``: the firmware hangs; nothing at all is written, the port stays open.
    Afterwards the watchdog reboots the box: ``$VER`` again, index and clock from 0.

* **disconnect** (``disconnect``: ``(T, D)`` windows): at ``T`` the pty master is closed (a
  reader's next read raises ``serial.SerialException``) and the device node and the
  ``link`` symlink vanish; ``D`` seconds later a new pty appears and ``link`` points at
  it again (:attr:`PulseBox.path` is the new ``/dev/pts/N``).
  ``reconnect_resets=False`` (a self-powered box, only the USB link dropped): the box
  kept counting, the pulses while down are lost, indices continue.
  ``reconnect_resets=True`` (a USB-powered box): it was off, and powers up again on
  reconnect: ``$VER``, index and clock from 0.

Windows of one kind must not overlap.

Ground truth
============

``box.truth`` is a list of :class:`PulseTruth`, one per reference pulse from the
first power-up until :meth:`PulseBox.stop`, plus one per spurious edge, in time
order, whatever happened to it. :meth:`PulseBox.write_truth` writes them as CSV
(``.csv``, with a header) or JSON lines (``.jsonl``), with these columns/keys:

====================  =========================================================
``kind``              ``pulse`` (a reference pulse) or ``extra`` (a spurious edge)
``genlock_index``     ``j`` of :meth:`Timeline.pulse_time`; -1 for an extra
``genlock_time``      true genlock time of the edge, seconds (float64, exact repr)
``boot``              0 for the first power-up, +1 per reboot (counter segments)
``box_index``         the index the box gave it; -1 if not counted
``box_us``            the box clock latched at it; -1 if not counted
``due_ns``            host time of the edge by the master clock (``host_ns_at``; for
                      :class:`~rig.sim.timeline.HostClock` that is ``perf_counter_ns``)
``host_ns``           ``time.perf_counter_ns()`` just after its line was written; -1 if not
``fault``             ``""`` sent intact; ``garbage`` sent intact after noise bytes;
                      ``missing``/``down`` counted, not sent;
                      ``corrupt`` sent with a flipped byte; ``overrun`` write failed
                      (nobody draining the port); ``missed_edge``/``stuck``/``hung``/
                      ``off`` not counted (box blind, input stuck, firmware hung, box off)
``line``              the line as written, without CR LF (for ``overrun`` the line it
                      tried to write; empty if none)
====================  =========================================================

``box.events`` (JSON lines via :meth:`PulseBox.write_events`) logs the rest:
``boot``, ``heartbeat``, ``garbage``, ``stuck``, ``unstuck``, ``disconnect``,
``reconnect``, ``stop``, each with ``genlock_time``, ``host_ns`` and ``boot``.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import heapq
import json
import logging
import math
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.devices.pulsebox import PROTOCOL_VERSION, build_line
from rig.sim.records import Records
from rig.sim.timeline import MasterClock, Timeline

log = logging.getLogger(__name__)

FIRMWARE_VERSION = "1.0.0"
DEVICE_NAME = "SIMPULSE"

# Replacement bytes for a corrupted line: printable, never a delimiter.
_NOISE_CHARS = bytes(c for c in range(0x21, 0x7F) if c not in b"$*,\r\n")

STUCK_MODES = ("flagged", "silent")
NOISE_KINDS = ("flip", "garbage", "mixed")


def _windows(name: str, value: Any, open_ended: bool) -> tuple[tuple[float, float | None], ...]:
    out = []
    for w in value:
        try:
            t, d = w
        except (TypeError, ValueError):
            raise ValueError(f"{name} takes (T, D) pairs of genlock seconds, got {w!r}") from None
        if d is None or d == math.inf:
            if not open_ended:
                raise ValueError(f"{name} windows need a finite duration, got {w!r}")
            d = None
        elif d < 0:
            raise ValueError(f"{name} window duration must be >= 0, got {w!r}")
        out.append((float(t), None if d is None else float(d)))
    out.sort()
    for (t0, d0), (t1, _) in zip(out, out[1:]):
        if d0 is None or t0 + d0 > t1:
            raise ValueError(f"{name} windows overlap: {out!r}")
    return tuple(out)


@dataclass(frozen=True)
class PulseBoxFaults:
    """What goes wrong with the box (module docstring, "Faults"). Times are genlock seconds."""

    miss_probability: float = 0.0  # per reference pulse: counted, line not sent (an index gap)
    missing: frozenset[int] = frozenset()  # genlock pulse indices j treated so (any iterable)
    missed_edge_probability: float = 0.0  # per reference pulse: not even counted (a clock gap)
    missed_edges: frozenset[int] = frozenset()
    extra_probability: float = 0.0  # per reference period: a spurious edge within it
    extra_times: tuple[float, ...] = ()
    noise_probability: float = 0.0  # per line
    noise_kind: str = "mixed"  # "flip" (checksum fails), "garbage" (bytes before the line), "mixed"
    garbage_max_len: int = 8
    stuck: tuple[tuple[float, float | None], ...] = ()  # (T, D) windows; D None = until stopped
    stuck_mode: str = "flagged"  # "flagged" (HBT says STUCK) or "silent" (hung, then watchdog reboot)
    disconnect: tuple[tuple[float, float], ...] = ()  # (T, D) windows
    reconnect_resets: bool = False  # True: the box was powered down (index and clock restart)

    def __post_init__(self) -> None:
        for name in ("miss_probability", "missed_edge_probability", "extra_probability", "noise_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be within [0, 1], got {p!r}")
        if self.garbage_max_len < 1:
            raise ValueError(f"garbage_max_len must be >= 1, got {self.garbage_max_len!r}")
        if self.stuck_mode not in STUCK_MODES:
            raise ValueError(f"stuck_mode must be one of {', '.join(STUCK_MODES)}; got {self.stuck_mode!r}")
        if self.noise_kind not in NOISE_KINDS:
            raise ValueError(f"noise_kind must be one of {', '.join(NOISE_KINDS)}; got {self.noise_kind!r}")
        object.__setattr__(self, "missing", frozenset(int(j) for j in self.missing))
        object.__setattr__(self, "missed_edges", frozenset(int(j) for j in self.missed_edges))
        object.__setattr__(self, "extra_times", tuple(sorted(float(t) for t in self.extra_times)))
        object.__setattr__(self, "stuck", _windows("stuck", self.stuck, open_ended=True))
        object.__setattr__(self, "disconnect", _windows("disconnect", self.disconnect, open_ended=False))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PulseBoxFaults:
        """Build from a mapping (a parsed fault spec); unknown keys are an error listing the known ones."""
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ValueError(f"unknown pulse-box fault(s) {', '.join(unknown)}; accepted: {', '.join(known)}")
        return cls(**d)

    def is_stuck(self, T: float) -> bool:
        """Whether genlock time ``T`` falls in a stuck window."""
        return any(t <= T and (d is None or T < t + d) for t, d in self.stuck)


TRUTH_FIELDS = (
    "kind",
    "genlock_index",
    "genlock_time",
    "boot",
    "box_index",
    "box_us",
    "due_ns",
    "host_ns",
    "fault",
    "line",
)


@dataclass(slots=True)
class PulseTruth:
    """What really happened to one edge (module docstring, "Ground truth")."""

    kind: str
    genlock_index: int
    genlock_time: float
    boot: int
    box_index: int = -1
    box_us: int = -1
    due_ns: int = -1
    host_ns: int = -1
    fault: str = ""
    line: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in TRUTH_FIELDS}


def _key(seed: int, *parts: object) -> int:
    """A 64-bit integer determined only by the seed and ``parts`` (not by PYTHONHASHSEED)."""
    h = hashlib.blake2b(repr((seed, *parts)).encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little")


def _u01(seed: int, *parts: object) -> float:
    return _key(seed, *parts) / 2.0**64


# Event priorities at equal genlock time: state changes first, then edges, then the rest.
_BOOT, _TRANSITION, _PULSE, _EXTRA, _HEARTBEAT = range(5)


class PulseBox:
    """The simulated pulse box on a pseudo-terminal (module docstring for protocol, faults and truth).

    ``timeline`` and ``clock`` place the reference pulses; ``link`` is an optional stable
    symlink to the pty (kept across reconnects); ``clock_offset_us`` and ``drift_ppm``
    describe the box's own crystal; ``heartbeat_s`` the heartbeat period; the box
    powers up ``power_up_delay`` seconds after :meth:`start` (the pty exists from the
    start, so a reader can open it and see ``$VER``).
    """

    def __init__(
        self,
        timeline: Timeline,
        clock: MasterClock,
        faults: PulseBoxFaults | None = None,
        seed: int = 0,
        link: str | os.PathLike[str] | None = None,
        *,
        clock_offset_us: int = 0,
        drift_ppm: float = 0.0,
        heartbeat_s: float = 1.0,
        power_up_delay: float = 0.0,
    ):
        if clock_offset_us < 0:
            raise ValueError(f"clock_offset_us must be >= 0 (an unsigned counter), got {clock_offset_us!r}")
        if heartbeat_s <= 0:
            raise ValueError(f"heartbeat_s must be > 0, got {heartbeat_s!r}")
        self.timeline = timeline
        self.clock = clock
        self.faults = faults or PulseBoxFaults()
        self.seed = int(seed)
        self.link = Path(link) if link is not None else None
        self.clock_offset_us = int(clock_offset_us)
        self.drift_ppm = float(drift_ppm)
        self.heartbeat_s = float(heartbeat_s)
        self.power_up_delay = float(power_up_delay)
        self.truth: Records[PulseTruth] = Records(PulseTruth)  # tuples: a GC pass does not walk them
        self.events: list[dict[str, Any]] = []
        self.error: BaseException | None = None
        self._rate = 1.0 + self.drift_ppm * 1e-6
        self._master: int | None = None
        self._slave: int | None = None
        self._path: str | None = None
        self._wake_r, self._wake_w = -1, -1
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._cpu_ns = 0
        self._lock = threading.Lock()  # guards the pty fds and path between the thread and stop()
        # Box state, touched only by the thread.
        self._boot = -1
        self._powered = False
        self._epoch = 0.0
        self._base_us = 0
        self._count = 0
        self._stuck = False
        self._hung = False
        self._down = False
        self._epoch_hb = 0.0  # genlock time of this boot's heartbeat 0

    # ----------------------------------------------------------------- public

    @property
    def path(self) -> str | None:
        """The current slave device (``/dev/pts/N``); ``None`` while disconnected or stopped."""
        return self._path

    @property
    def url(self) -> str | None:
        """The device URL a recorder is given: ``serial://<link or path>``."""
        target = str(self.link) if self.link is not None else self._path
        return None if target is None else f"serial://{target}"

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def cpu_seconds(self) -> float:
        """CPU time used so far by the box thread (user + system)."""
        t = self._thread
        if t is not None and t.is_alive() and t.ident is not None:
            try:
                return time.clock_gettime(time.pthread_getcpuclockid(t.ident))
            except (OSError, AttributeError):  # the thread just ended, or no per-thread clocks here
                pass
        return self._cpu_ns / 1e9

    def start(self) -> PulseBox:
        """Create the pty (``path`` is valid on return) and start the box thread."""
        if self._thread is not None:
            raise RuntimeError("PulseBox already started")
        if self.link is not None and self.link.exists() and not self.link.is_symlink():
            raise FileExistsError(f"link path {self.link} exists and is not a symlink")
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name="sim-pulsebox", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the pty, remove the symlink. Idempotent."""
        self._stopping.set()
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join()
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> PulseBox:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def write_truth(self, path: str | os.PathLike[str]) -> Path:
        """Write :attr:`truth` as CSV (``.csv``) or JSON lines (``.jsonl``); see the module docstring."""
        path = Path(path)
        rows = [t.as_dict() for t in list(self.truth)]
        if path.suffix == ".csv":
            with path.open("w", newline="", encoding="ascii") as f:
                w = csv.DictWriter(f, fieldnames=TRUTH_FIELDS)
                w.writeheader()
                for r in rows:
                    r["genlock_time"] = repr(r["genlock_time"])
                    w.writerow(r)
        elif path.suffix == ".jsonl":
            with path.open("w", encoding="ascii") as f:
                for r in rows:
                    f.write(json.dumps(r) + "\n")
        else:
            raise ValueError(f"truth file must end in .csv or .jsonl, got {path.name!r}")
        return path

    def write_events(self, path: str | os.PathLike[str]) -> Path:
        """Write :attr:`events` as JSON lines."""
        path = Path(path)
        with path.open("w", encoding="ascii") as f:
            for e in list(self.events):
                f.write(json.dumps(e) + "\n")
        return path

    # -------------------------------------------------------------------- pty

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # Raw: no echo, no CR/LF translation, no line buffering (on Linux the master's
        # termios calls act on the slave; set both to be explicit).
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        path = os.ttyname(slave)
        with self._lock:
            # The box keeps the slave open too, so the pty lives (and buffers) while no
            # reader has it open; a full buffer makes writes fail (fault "overrun").
            self._master, self._slave, self._path = master, slave, path
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}.tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(path, tmp)
            os.replace(tmp, self.link)

    def _close_pty(self) -> None:
        with self._lock:
            fds = (self._master, self._slave)
            self._master = self._slave = self._path = None
        if self.link is not None and self.link.is_symlink():
            self.link.unlink(missing_ok=True)
        for fd in fds:
            if fd is not None:
                os.close(fd)

    def _write(self, data: bytes) -> tuple[bool, int]:
        """Write to the master; (complete?, host ns just after)."""
        ok = False
        if self._master is not None:
            try:
                ok = os.write(self._master, data) == len(data)  # a partial line is left cut, as on a real port
            except OSError:  # EAGAIN: the pty buffer is full, nobody drains it
                pass
        return ok, time.perf_counter_ns()

    # ------------------------------------------------------------------ clock
    # The master's position is in audio samples: genlock T is at sample_at(T), as for
    # the simulated Motive (with a drifting word clock the two part ways).

    def _now_T(self) -> float:
        return float(self.timeline.time_at_sample(self.clock.now_samples()))

    def _due_ns(self, T: float) -> int:
        return self.clock.host_ns_at(float(self.timeline.sample_at(T)))

    def _box_us(self, T: float) -> int:
        # The tiny epsilon keeps an exact product (0.1 s × 1e6) from flooring one below.
        return self._base_us + math.floor((T - self._epoch) * self._rate * 1e6 + 1e-6)

    def _wait_until(self, T: float) -> bool:
        """Sleep until the master clock reaches genlock time ``T``; False if stopping."""
        target = float(self.timeline.sample_at(T))
        while not self._stopping.is_set():
            now = self.clock.now_samples()
            if now >= target:
                return True
            fds = [self._wake_r] + ([self._master] if self._master is not None else [])
            readable, _, _ = select.select(fds, [], [], (target - now) / self.clock.sample_rate)
            if self._master is not None and self._master in readable:
                try:  # the box ignores what the host sends; drain it so the host never blocks
                    os.read(self._master, 4096)
                except OSError:
                    pass
        return False

    # ------------------------------------------------------------------ thread

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as e:  # a crash must not pass silently: kept, logged
            self.error = e
            log.exception("simulated pulse box failed")
        finally:
            self._cpu_ns = time.thread_time_ns()

    def _loop(self) -> None:
        f = self.faults
        t_boot = self._now_T() + self.power_up_delay
        q: list[tuple[float, int, int, Any]] = []
        seq = 0

        def push(T: float, prio: int, arg: Any = None) -> None:
            nonlocal seq
            seq += 1
            heapq.heappush(q, (T, prio, seq, arg))

        period = self.timeline.pulse_divider / self.timeline.fps
        j = math.ceil(t_boot / period - 1e-9)
        push(self.timeline.pulse_time(j), _PULSE, j)
        push(t_boot, _BOOT)
        for T in f.extra_times:
            if T >= t_boot:
                push(T, _EXTRA)
        for t, d in f.stuck:
            push(max(t, t_boot), _TRANSITION, "stuck")
            if d is not None:
                push(max(t + d, t_boot), _TRANSITION, "unstuck")
        for t, d in f.disconnect:
            push(max(t, t_boot), _TRANSITION, "disconnect")
            push(max(t + d, t_boot), _TRANSITION, "reconnect")

        while True:
            T, prio, _, arg = q[0]
            if not self._wait_until(T):
                break
            heapq.heappop(q)
            if prio == _PULSE:
                self._edge("pulse", arg, T)
                if f.extra_probability > 0 and _u01(self.seed, "extra", arg) < f.extra_probability:
                    push(T + _u01(self.seed, "extra-at", arg) * period, _EXTRA)
                push(self.timeline.pulse_time(arg + 1), _PULSE, arg + 1)
            elif prio == _EXTRA:
                self._edge("extra", -1, T)
            elif prio == _HEARTBEAT:
                boot, k = arg
                if boot == self._boot:  # heartbeats of an earlier boot are void
                    self._heartbeat(T, k)
                    push(self._epoch_hb + (k + 1) * self.heartbeat_s, _HEARTBEAT, (boot, k + 1))
            elif prio == _BOOT:
                self._power_up(T)  # $VER, then at once the first $HBT
                self._epoch_hb = T
                self._heartbeat(T, 0)
                push(T + self.heartbeat_s, _HEARTBEAT, (self._boot, 1))
            elif self._transition(arg, T):
                push(T, _BOOT)
        self._event("stop", self._now_T())

    def _event(self, name: str, T: float, host_ns: int | None = None, **more: Any) -> None:
        host_ns = time.perf_counter_ns() if host_ns is None else host_ns
        self.events.append({"event": name, "genlock_time": T, "host_ns": host_ns, "boot": self._boot, **more})

    def _send(self, kind: str, *fields: int | str, key: object) -> tuple[str, str, int]:
        """Write one line, maybe with noise; (fault, line text without CR LF, host ns or -1)."""
        f = self.faults
        data = build_line(kind, *fields)
        text = data[:-2].decode("ascii")
        fault, prefix = "", b""
        if f.noise_probability > 0 and _u01(self.seed, "noise", key) < f.noise_probability:  # key's repr is exact
            rng = random.Random(_key(self.seed, "noise-bytes", key))
            flip = f.noise_kind == "flip" or (f.noise_kind == "mixed" and rng.random() < 0.5)
            if flip:
                pos = rng.randrange(1, data.index(b"*"))
                choices = bytes(c for c in _NOISE_CHARS if c != data[pos])
                data = data[:pos] + bytes([rng.choice(choices)]) + data[pos + 1 :]
                text, fault = data[:-2].decode("ascii"), "corrupt"
            else:
                prefix = bytes(rng.randrange(256) for _ in range(rng.randint(1, f.garbage_max_len)))
                fault = "garbage"
        ok, host_ns = self._write(prefix + data)
        if prefix:
            self._event("garbage", self._now_T(), host_ns if ok else -1, bytes=prefix.hex(), before=text)
        if not ok:
            return "overrun", text, -1
        return fault, text, host_ns

    def _power_up(self, T: float) -> None:
        self._boot += 1
        self._powered, self._hung, self._count = True, False, 0
        if self._boot == 0:
            self._epoch, self._base_us = 0.0, self.clock_offset_us
        else:
            self._epoch, self._base_us = T, 0
        # A flagged stuck window that spans the boot still applies: the input is stuck.
        self._stuck = self.faults.stuck_mode == "flagged" and self.faults.is_stuck(T)
        line, host_ns = "", -1
        if not self._down:
            version = (DEVICE_NAME, FIRMWARE_VERSION, PROTOCOL_VERSION)
            _, line, host_ns = self._send("VER", *version, key=("VER", self._boot))
        self._event("boot", T, host_ns, line=line, box_us=self._box_us(T))

    def _transition(self, what: str, T: float) -> bool:
        """Apply a fault state change; True if the box must power up now."""
        f = self.faults
        if what != "reconnect":
            self._event(what, T)
        if what == "stuck":
            if f.stuck_mode == "flagged":
                self._stuck = True
            else:
                self._hung = True
        elif what == "unstuck":
            if self._hung:
                self._hung = False
                return self._powered  # the watchdog reboots the hung firmware
            self._stuck = False
        elif what == "disconnect":
            self._down = True
            self._close_pty()
            if f.reconnect_resets:
                self._powered = False
        elif what == "reconnect":
            self._open_pty()
            self._down = False
            self._event(what, T, path=self._path)
            return not self._powered
        return False

    def _edge(self, kind: str, j: int, T: float) -> None:
        f = self.faults
        rec = PulseTruth(kind, j, T, self._boot, due_ns=self._due_ns(T))
        if not self._powered:
            rec.fault = "off"
        elif self._hung:
            rec.fault = "hung"
        elif self._stuck:
            rec.fault = "stuck"
        elif kind == "pulse" and self._hit(j, f.missed_edges, f.missed_edge_probability, "missed"):
            rec.fault = "missed_edge"
        else:
            rec.box_index, rec.box_us = self._count, self._box_us(T)
            self._count += 1
            if self._down:
                rec.fault = "down"
            elif kind == "pulse" and self._hit(j, f.missing, f.miss_probability, "missing"):
                rec.fault = "missing"
            else:
                rec.fault, rec.line, rec.host_ns = self._send("PLS", rec.box_index, rec.box_us, key=(kind, T))
        self.truth.append(rec)  # complete before it is visible to other threads

    def _hit(self, j: int, explicit: frozenset[int], p: float, tag: str) -> bool:
        return j in explicit or (p > 0 and _u01(self.seed, tag, j) < p)

    def _heartbeat(self, T: float, k: int) -> None:
        if not self._powered or self._hung or self._down:
            return
        status = "STUCK" if self._stuck else "OK"
        box_us = self._box_us(T)
        fault, line, host_ns = self._send("HBT", box_us, self._count, status, key=("HBT", self._boot, k))
        self._event("heartbeat", T, host_ns, box_us=box_us, count=self._count, status=status, fault=fault, line=line)
