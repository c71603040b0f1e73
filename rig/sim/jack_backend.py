"""Real audio for the simulated headsets: a JACK server (dummy driver) and a JACK client that plays them.

The recorder captures through PortAudio exactly as it would from the OctaMic;
only the device is different::

    >>> with JackServer(sample_rate=48_000, period=256) as server:          # doctest: +SKIP
    ...     with JackHeadsets(signal, server.name) as headsets:
    ...         os.environ["JACK_DEFAULT_SERVER"] = server.name              # before PortAudio scans
    ...         # sounddevice.InputStream(device=<'system' on the JACK host API>, channels=3, ...)
    ...         headsets.wait_connected(timeout=5)

:class:`~rig.sim.jack_server.JackServer` (:mod:`rig.sim.jack_server`) runs ``jackd`` with the
dummy driver: no audio hardware, the period paced by the host's clock; PortAudio's JACK
host API shows its capture ports as one device ``system``.

:class:`JackHeadsets` is a JACK client ``rig-sim-headsets`` with one output
port per signal channel (``rig-sim-headsets:headset1``, ``:headset2``,
``:sync``). Its process callback plays ``signal.render(position, frames)``,
``position`` being JACK's own frame counter (``last_frame_time``, unwrapped to
64 bits) counted from the first cycle, so **JACK's sample clock is the sim's
master**: :attr:`JackHeadsets.clock` (a :class:`~rig.sim.timeline.MasterClock`)
reads it, and the simulated Motive paced by that clock is genlocked to the audio
for real. Whenever a client whose name matches ``connect_to`` (default
``"PortAudio*|rig*"``, ``|``-separated globs) registers input ports, output ``k``
is connected to its ``k``-th input (natural order: PortAudio names them
``PortAudio:in_0``, ``in_1``, …) and the physical capture ports
(``system:capture_*``, which PortAudio connects when its stream starts) are
disconnected from those inputs, so they carry only the sim.

Clocks. JACK times (``jack_get_time``, ``jack_frames_to_time``) are µs of
CLOCK_MONOTONIC_RAW on Linux (jack2 1.9.21, checked), while ``time.perf_counter_ns``
is CLOCK_MONOTONIC: the two differ by an offset that moves with NTP's slewing
(0.25 s, and ~1 ppm, on the machine this was written on). The dummy driver
sleeps by that clock, and against ``perf_counter`` its "48 kHz" measured 14 ppm
slow there — like a free-running audio interface, not like a genlocked one.
:meth:`JackClock.host_ns_at` converts to the ``perf_counter_ns`` domain by
reading both clocks at every call (measured: ``host_ns_at(now_samples())`` is
within ~30 µs of ``perf_counter_ns()``); :attr:`JackClock.jack_clock` says which
clock libjack was found to read.

PortAudio's view (pa_jack, PortAudio V19.6.0 as Debian's libportaudio2 ships it): its client is ``PortAudio``
(made unique by JACK if taken), opened when PortAudio initialises — so
``JACK_DEFAULT_SERVER`` must name the server before ``sounddevice`` is imported
or re-initialised (``sd._terminate(); sd._initialize()``). Its input ports are
registered when a stream opens, ``in_0``, ``in_1``, … numbered on across the
streams of one process (the second three-channel stream gets ``in_3..in_5``),
and connected to ``system:capture_*`` when it starts. The callback's times are
JACK frame counts, not host time: ``currentTime`` is ``jack_frame_time`` (the
DLL's estimate of "now", in frames) in seconds since the stream's first cycle, and
``inputBufferAdcTime`` one period before it; ``Stream.latency`` is 0. A JACK xrun
reaches the callback as ``input_overflow | output_underflow``.

Faults. ``drop_blocks`` (indices of period-sized blocks of the timeline from the
first cycle, or a probability) and ``drop_at`` (genlock seconds; see
:class:`~rig.sim.audio_blocks.DropPolicy`)
emulates an input overflow by skipping a block of the timeline: the ports carry
block ``b + 1`` where block ``b`` should be, so the recorder loses ``period``
samples. PortAudio cannot know this and reports **no** ``input_overflow`` flag:
only the pulse train shows the gap (the edges jump early by the lost samples).
Every block played or skipped is recorded in :attr:`JackHeadsets.truth`.
"""

from __future__ import annotations

import bisect
import ctypes
import ctypes.util
import fnmatch
import logging
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Collection, Sequence

import jack
import numpy as np

from rig.sim.audio_blocks import BlockTruth, DropPolicy, fingerprint
from rig.sim.headsets import HeadsetSignal
from rig.sim.jack_server import JackServer, JackServerError, quiet_jack_errors
from rig.sim.records import Records

# The server and the client that plays into it go together: both are importable from here.
__all__ = ["JackServer", "JackHeadsets", "JackClock", "JackServerError"]

log = logging.getLogger(__name__)

PREFETCH_INTERVAL_S = 0.5  # how often the helper thread generates the script ahead
PREFETCH_AHEAD_S = 30.0  # and how far
RENDER_AHEAD_BLOCKS = 3  # blocks the render thread keeps ready, so the process callback only copies


# ---------------------------------------------------------------------- libjack calls JACK-Client lacks


class _LibJack:
    """``jack_get_time``, ``jack_frames_to_time`` and ``jack_get_cycle_times`` through ctypes.

    JACK-Client's cffi bindings do not declare them; dlopen returns the same libjack the
    bindings use, so the client pointer is valid here.
    """

    def __init__(self):
        lib = ctypes.CDLL(ctypes.util.find_library("jack") or "libjack.so.0")
        lib.jack_get_time.restype = ctypes.c_uint64
        lib.jack_get_time.argtypes = []
        lib.jack_frames_to_time.restype = ctypes.c_uint64
        lib.jack_frames_to_time.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
        lib.jack_get_cycle_times.restype = ctypes.c_int
        lib.jack_get_cycle_times.argtypes = [
            ctypes.c_void_p,
            ctypes.POINTER(ctypes.c_uint32),
            ctypes.POINTER(ctypes.c_uint64),
            ctypes.POINTER(ctypes.c_uint64),
            ctypes.POINTER(ctypes.c_float),
        ]
        self.lib = lib

    @staticmethod
    def pointer(client: jack.Client) -> int:
        return int(jack._ffi.cast("uintptr_t", client._ptr))


def _raw_to_perf_offset_ns() -> int:
    """CLOCK_MONOTONIC − CLOCK_MONOTONIC_RAW now (ns): maps JACK's clock to ``perf_counter_ns``."""
    a = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    r = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW)
    b = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    return (a + b) // 2 - r


class JackClock:
    """JACK's sample clock as the sim's :class:`~rig.sim.timeline.MasterClock`.

    ``now_samples()`` is the signal sample being captured now (fractional, from
    JACK's cycle times); ``host_ns_at(n)`` is the ``time.perf_counter_ns`` time of
    signal sample ``n`` (µs resolution from JACK, interpolated). Both account for
    the samples skipped by the overflow fault. Valid from the first process cycle on.

    The block a JACK cycle delivers to the recorder's capture ports is the one the
    headsets render in that same cycle; for it to behave like an interface's ADC (a
    block arrives only after its last sample was sampled) the signal runs one period
    ahead of the cycle's frame time: at the start of the cycle with frame time ``F``
    the sample being captured is the one after the block, ``signal(F) + period``. The
    mocap frames and the pulse box, timed by this clock, then meet the audio at the
    host times a real genlocked rig would show.
    """

    def __init__(self, headsets: JackHeadsets):
        self._h = headsets
        self.sample_rate = headsets.signal.sample_rate
        self._libjack = headsets._libjack
        self._ptr = _LibJack.pointer(headsets.client)
        self.jack_clock = self._which_clock()

    def _which_clock(self) -> str:
        """Which host clock libjack reads: "raw" (jack2 on Linux), "monotonic", or "other" (measured per call)."""
        lib = self._libjack.lib
        raw = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW)
        mono = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        jack_ns = lib.jack_get_time() * 1000
        if abs(jack_ns - raw) < 1_000_000:
            return "raw"
        if abs(jack_ns - mono) < 1_000_000:
            return "monotonic"
        log.warning(
            "libjack's clock is neither CLOCK_MONOTONIC_RAW nor CLOCK_MONOTONIC; "
            "host times are measured per call (±1 µs)"
        )
        return "other"

    def _jack_to_perf_offset_ns(self) -> int:
        if self.jack_clock == "raw":
            return _raw_to_perf_offset_ns()
        if self.jack_clock == "monotonic":
            return 0  # time.perf_counter_ns is CLOCK_MONOTONIC on Linux
        a = time.perf_counter_ns()
        j = self._libjack.lib.jack_get_time() * 1000
        b = time.perf_counter_ns()
        return (a + b) // 2 - j

    def _jack_now_frames(self) -> float:
        """JACK's frame counter now (unwrapped, fractional)."""
        lib = self._libjack.lib
        cf, cu, nu, pu = ctypes.c_uint32(), ctypes.c_uint64(), ctypes.c_uint64(), ctypes.c_float()
        if (
            lib.jack_get_cycle_times(self._ptr, ctypes.byref(cf), ctypes.byref(cu), ctypes.byref(nu), ctypes.byref(pu))
            != 0
        ):
            raise RuntimeError("JACK cycle times are not available (is the client active?)")
        now = lib.jack_get_time()
        span = max(nu.value - cu.value, 1)
        frames = self._h._unwrap(cf.value)
        return frames + (int(now) - int(cu.value)) * self._h.client.blocksize / span

    def now_samples(self) -> float:
        h = self._h
        if h._origin is None:
            raise RuntimeError("the JACK clock starts with the first process cycle (call JackHeadsets.start())")
        return h._captured_at(self._jack_now_frames())

    def host_ns_at(self, samples: float) -> int:
        h = self._h
        if h._origin is None:
            raise RuntimeError("the JACK clock starts with the first process cycle (call JackHeadsets.start())")
        frame = h._capture_frame(samples)
        whole = int(frame // 1)
        us = self._libjack.lib.jack_frames_to_time(self._ptr, whole & 0xFFFFFFFF)
        ns = int(us) * 1000 + int(round((frame - whole) * 1e9 / self.sample_rate))
        return ns + self._jack_to_perf_offset_ns()


# ---------------------------------------------------------------------- the client


def _natural_key(port_name: str):
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", port_name)]


class JackHeadsets:
    """A JACK client that plays a :class:`HeadsetSignal` at JACK's own sample position.

    ``server_name`` is the JACK server (``None``: ``$JACK_DEFAULT_SERVER`` or
    ``default``); the server's sample rate must be the signal's. ``connect_to`` are
    the clients to feed automatically (``None``: none); ``input_ports`` optionally
    says which input (0-based, in natural order) each signal channel goes to.
    ``drop_blocks``/``drop_at`` (genlock seconds)/``seed``: the overflow fault; ``stall_at`` (genlock
    seconds): the xrun fault (the callback sleeps 1.5 periods, so JACK reports an xrun).
    ``start_sample``/``first_block``: a client on a server started again mid-run continues the
    signal where the genlock is (``start_sample()`` at its first cycle) and the block count.
    ``origin`` is the JACK frame that is signal sample 0 (default: the first cycle's first frame).

    A context manager: ``start()`` on entry (activates, connects, waits for the
    first cycle), ``close()`` on exit.
    """

    def __init__(
        self,
        signal: HeadsetSignal,
        server_name: str | None = None,
        client_name: str = "rig-sim-headsets",
        connect_to: str | None = "PortAudio*|rig*",
        *,
        drop_blocks: Collection[int] | float | None = None,
        drop_at: Sequence[float] = (),
        seed: int = 0,
        input_ports: Sequence[int] | None = None,
        origin: int | None = None,
        stall_at: Sequence[float] = (),
        start_sample: Callable[[], float] | None = None,
        first_block: int = 0,
    ):
        self.signal = signal
        self.server_name = server_name
        self._patterns = [p.strip() for p in connect_to.split("|") if p.strip()] if connect_to else []
        if input_ports is not None and len(input_ports) != signal.n_channels:
            raise ValueError(f"input_ports needs one entry per channel ({signal.n_channels})")
        self._input_ports = list(input_ports) if input_ports is not None else list(range(signal.n_channels))
        self._drop = DropPolicy(drop_blocks, seed, [signal.timeline.sample_at(float(t)) for t in drop_at])
        # xrun faults: the process callback stalls 1.5 periods once the block holding each of these samples is due
        self._stalls = sorted(signal.timeline.sample_at(float(t)) for t in stall_at)
        self._libjack = _LibJack()
        self._ptr = 0
        quiet_jack_errors()
        try:
            self.client = jack.Client(client_name, servername=server_name, no_start_server=True)
        except jack.JackOpenError as exc:
            raise JackServerError(
                f"cannot connect to JACK server {server_name or os.environ.get('JACK_DEFAULT_SERVER', 'default')!r}"
            ) from exc
        if self.client.samplerate != signal.sample_rate:
            rate = self.client.samplerate
            self.client.close()
            raise ValueError(f"the JACK server runs at {rate} Hz but the signal at {signal.sample_rate} Hz")
        self.name = self.client.name
        self._ptr = _LibJack.pointer(self.client)
        self.ports = [self.client.outports.register(ch) for ch in signal.channels]
        self.port_names = [p.name for p in self.ports]
        self.truth: Records[BlockTruth] = Records(BlockTruth)  # tuples: a GC pass does not walk them
        self.xruns = 0
        self.xrun_log: list[tuple[int, float]] = []  # (perf_counter_ns, JACK's delay in µs) per xrun
        self.late_max_ns = 0  # the latest start of the process callback after its cycle began
        self.callback_max_ns = 0  # the longest process callback
        self.error: BaseException | None = None
        self._origin = None if origin is None else int(origin)
        self._fixed_origin = origin is not None
        self._last = (0, 0)  # (unwrapped frame, raw uint32 frame) of the latest cycle
        self._block = int(first_block)  # next timeline block
        # A server started again mid-run (the jack-restart fault): its first cycle plays the block whose
        # last sample is captured at the position the genlock has reached then (start_sample()).
        self._start_sample = start_sample
        # Where each stretch between skipped blocks begins: signal sample ↔ JACK frame.
        self._seg_signal: list[int] = []
        self._seg_jack: list[int] = []
        self._first_cycle = threading.Event()
        self._events: queue.Queue = queue.Queue()
        self._worker: threading.Thread | None = None
        # Blocks rendered ahead by a thread of their own: the process callback copies one, so the
        # recorder's client (which JACK runs after this one) gets its block ~0.1 ms after the cycle
        # starts, as from an interface, instead of after a render of several ms that varies.
        self._ahead: dict[int, np.ndarray] = {}
        self._next_position: int | None = None
        self._advanced = threading.Event()
        self._renderer: threading.Thread | None = None
        self.render_misses = 0  # blocks the callback had to render itself (the render thread was behind)
        self._active = False
        self._closed = False
        self.client.set_process_callback(self._process)
        self.client.set_xrun_callback(self._on_xrun)
        self.client.set_shutdown_callback(self._on_shutdown)
        self.client.set_port_registration_callback(self._on_port_registration)
        self.client.set_port_connect_callback(self._on_port_connect)
        self.clock = JackClock(self)

    # ------------------------------------------------------------------ lifecycle

    def start(self, timeout: float = 2.0) -> JackHeadsets:
        if self._closed:
            raise RuntimeError("JackHeadsets is closed")
        if self._active:
            return self
        self.client.activate()
        self._active = True
        self.client.get_ports()  # so that unregistration callbacks get Port objects (see JACK-Client)
        self._worker = threading.Thread(target=self._work, name=f"{self.name}-connect", daemon=True)
        self._worker.start()
        self._renderer = threading.Thread(target=self._render_ahead, name=f"{self.name}-render", daemon=True)
        self._renderer.start()
        self._events.put("scan")
        if not self._first_cycle.wait(timeout):
            raise JackServerError(f"no JACK process cycle within {timeout} s")
        return self

    def stop(self) -> None:
        if self._active:
            self._active = False
            self._events.put(None)
            self._advanced.set()
            if self._worker is not None:
                self._worker.join(2.0)
            if self._renderer is not None:
                self._renderer.join(2.0)
            try:
                self.client.deactivate()
            except jack.JackError:
                pass

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        try:
            self.client.close()
        except jack.JackError:
            pass

    def __enter__(self) -> JackHeadsets:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def active(self) -> bool:
        return self._active

    @property
    def client_name(self) -> str:
        """The JACK client's actual name (JACK may have made it unique)."""
        return self.name

    @property
    def next_block(self) -> int:
        """The index of the next timeline block to be played (for scheduling a drop)."""
        return self._block

    def drop(self, block: int) -> None:
        """Schedule the loss of timeline block ``block`` (see the module docstring)."""
        self._drop.add(block)

    # ------------------------------------------------------------------ the process callback

    def _unwrap(self, raw: int) -> int:
        last, last_raw = self._last
        diff = (raw - last_raw) & 0xFFFFFFFF
        if diff >= 0x80000000:
            diff -= 0x100000000
        return last + diff

    def _process(self, frames: int) -> None:
        entered_ns = time.perf_counter_ns()
        try:
            raw = self.client.last_frame_time
            if not self._first_cycle.is_set():
                self._last = (raw, raw)
                if self._origin is None:
                    self._origin = raw
            jf = self._unwrap(raw)
            self._last = (jf, raw)
            host_ns = (
                self._libjack.lib.jack_frames_to_time(self._ptr, raw) * 1000 + self.clock._jack_to_perf_offset_ns()
            )
            if not self._seg_signal:
                first = jf - self._origin if self._start_sample is None else int(round(self._start_sample())) - frames
                self._add_segment(first, jf)
                self._plan(first - frames, jf - frames, frames, host_ns)  # the first block's drops
            position = self._jack_to_signal(jf)
            data = self._ahead.pop(position, None)
            if data is None or data.shape[0] != frames:
                data = self.signal.render(position, frames)
                self.render_misses += 1
            if self._stalls and self._stalls[0] < position + frames:
                self._stalls.pop(0)
                time.sleep(1.5 * frames / self.signal.sample_rate)  # late for the graph: JACK reports an xrun
            for k, port in enumerate(self.ports):
                port.get_array()[:] = data[:, k]
            self.truth.append(
                BlockTruth(
                    self._block, position, frames, self._genlock(position), False, host_ns, jf, fingerprint(data)
                )
            )
            self._block += 1
            self._next_position = self._plan(position, jf, frames, host_ns)
            self._advanced.set()
            # How late this cycle's callback started (the GIL, a starved core) and how long it ran.
            self.late_max_ns = max(self.late_max_ns, entered_ns - host_ns)
            self.callback_max_ns = max(self.callback_max_ns, time.perf_counter_ns() - entered_ns)
        except Exception as exc:  # never let an exception kill JACK's thread: play silence, keep the error
            if self.error is None:
                log.exception("JackHeadsets process callback failed; playing silence")
            self.error = exc
            for port in self.ports:
                port.get_array().fill(0.0)
        finally:
            self._first_cycle.set()

    def _plan(self, position: int, jf: int, frames: int, host_ns: int) -> int:
        """Decide the drops of the block after ``position`` one cycle ahead; the position the next cycle plays.

        A block's samples are captured over the period before the cycle that plays it, so the
        clock (:meth:`_capture_frame`, which times the mocap frames and the pulse box) must know
        of a skip before that period begins: the decision for the next cycle is made in this one.
        """
        nxt = position + frames
        while self._drop(self._block, nxt, frames):
            self.truth.append(BlockTruth(self._block, nxt, frames, self._genlock(nxt), True, host_ns, jf + frames))
            nxt += frames
            self._block += 1
        if nxt != position + frames:
            self._add_segment(nxt, jf + frames)
        return nxt

    def _render_ahead(self) -> None:
        """Keep the next :data:`RENDER_AHEAD_BLOCKS` blocks rendered (a block lost to a drop is simply not used)."""
        frames = self.client.blocksize
        while self._active:
            self._advanced.wait(0.5)
            self._advanced.clear()
            start = self._next_position
            if start is None or not self._active:
                continue
            for stale in [p for p in list(self._ahead) if p < start]:
                self._ahead.pop(stale, None)
            for k in range(RENDER_AHEAD_BLOCKS):
                position = start + k * frames
                if position in self._ahead:
                    continue
                try:
                    self._ahead[position] = self.signal.render(position, frames)
                except Exception:  # the callback renders it itself and reports the error there
                    log.exception("rendering ahead failed")
                    break

    def _genlock(self, sample: int) -> float:
        return float(self.signal.timeline.time_at_sample(float(sample)))

    def _add_segment(self, signal_sample: int, jack_frame: int) -> None:
        # Appends are atomic under the GIL; readers take the shorter length of the two lists.
        self._seg_jack.append(jack_frame)
        self._seg_signal.append(signal_sample)

    def _jack_to_signal(self, frame: float) -> float:
        n = min(len(self._seg_signal), len(self._seg_jack))
        i = max(bisect.bisect_right(self._seg_jack, frame, 0, n) - 1, 0)
        return self._seg_signal[i] + (frame - self._seg_jack[i])

    def _captured_at(self, frame: float) -> float:
        """The signal sample captured at JACK frame ``frame`` (the inverse of :meth:`_capture_frame`)."""
        ahead = frame + self.client.blocksize  # what is captured now is played by the cycle one period on
        n = min(len(self._seg_signal), len(self._seg_jack))
        i = max(bisect.bisect_right(self._seg_jack, ahead, 0, n) - 1, 0)
        return self._seg_signal[i] + (ahead - self._seg_jack[i])

    def _capture_frame(self, sample: float) -> float:
        """The JACK frame at which signal sample ``sample`` is captured (the ADC view of :class:`JackClock`).

        The block a cycle at frame ``F`` plays holds signal ``S0 .. S0 + period``, captured over
        the period before ``F``: sample ``s`` at ``F − period + (s − S0)``, with ``S0``/``F`` those
        of the stretch between skipped blocks that holds ``s``. A sample of a skipped block was never
        captured; its instant is placed where the skip happened (the end of the block before), so
        that time never runs back for the mocap frames and pulses timed by this clock.
        """
        period = self.client.blocksize
        n = min(len(self._seg_signal), len(self._seg_jack))
        if n == 0:
            return self._origin + sample - period
        i = max(bisect.bisect_right(self._seg_signal, sample, 0, n) - 1, 0)
        frame = self._seg_jack[i] + (sample - self._seg_signal[i]) - period
        if i + 1 < n:
            frame = min(frame, self._seg_jack[i + 1] - period)
        return frame

    def _on_xrun(self, delay_usecs: float) -> None:
        self.xruns += 1
        self.xrun_log.append((time.perf_counter_ns(), float(delay_usecs)))

    def _on_shutdown(self, status, reason) -> None:
        log.warning("JACK server shut %s down: %s", self.name, reason)
        self._active = False

    # ------------------------------------------------------------------ auto-connection

    def _matches(self, client_name: str) -> bool:
        return client_name != self.name and any(fnmatch.fnmatchcase(client_name, p) for p in self._patterns)

    def _on_port_registration(self, port, register: bool) -> None:
        # A notification thread: JACK must not be called from here, so hand over to the worker.
        if register and port is not None and port.is_input:
            self._events.put("scan")

    def _on_port_connect(self, a, b, connect: bool) -> None:
        if connect:
            self._events.put("scan")

    def _work(self) -> None:
        """The helper thread: connects ports on JACK's notifications, and generates the script ahead."""
        while True:
            try:
                event = self._events.get(timeout=PREFETCH_INTERVAL_S)
            except queue.Empty:
                event = "tick"
            if event is None:
                return
            scan = event == "scan"
            while True:  # coalesce a burst of notifications into one pass
                try:
                    more = self._events.get_nowait()
                except queue.Empty:
                    break
                if more is None:
                    return
                scan = scan or more == "scan"
            if scan:  # before the prefetch: a fresh stream is recording already
                try:
                    self._connect_pass()
                except jack.JackError as exc:  # ports come and go while we look; the next event retries
                    log.debug("connect pass: %s", exc)
            self._prefetch()

    def _prefetch(self) -> None:
        if self._origin is None or not self._seg_jack:
            return
        ahead = self._jack_to_signal(self._last[0]) + PREFETCH_AHEAD_S * self.signal.sample_rate
        try:
            self.signal.prepare(int(ahead))
        except Exception:  # the process callback would meet the same error and report it
            log.exception("preparing the signal ahead failed")

    def _targets(self) -> dict[str, list[str]]:
        """Matching clients → their audio input ports in natural order."""
        out: dict[str, list[str]] = {}
        for port in self.client.get_ports(is_input=True, is_audio=True):
            client_name = port.name.split(":", 1)[0]
            if self._matches(client_name):
                out.setdefault(client_name, []).append(port.name)
        return {c: sorted(p, key=_natural_key) for c, p in out.items()}

    def _connect_pass(self) -> None:
        """Feed every matching input, then take the physical capture ports off them.

        A fresh stream is recording within a period or two of registering its ports, and
        asking jackd for a port's connections takes it a period (~43 ms at 2048 frames): all
        of ours are made first, without asking, looking again for ports registered meanwhile,
        so that the stream's channels come up together as a real interface's do. The physical
        ports (which PortAudio connects as the stream starts) carry silence, so they can wait.
        """
        if not self._patterns or not self._active:
            return
        fed: set[str] = set()
        while True:
            wanted = [
                (out_name, inputs[index])
                for inputs in self._targets().values()
                for out_name, index in zip(self.port_names, self._input_ports, strict=True)
                if index < len(inputs) and inputs[index] not in fed
            ]
            if not wanted:
                break
            for out_name, dest in wanted:
                fed.add(dest)
                try:  # no look at the connections first: jackd answers that query a period later
                    self.client.connect(out_name, dest)
                    log.info("connected %s -> %s", out_name, dest)
                except jack.JackErrorCode as exc:  # already connected, or the port went
                    log.debug("connect %s -> %s: %s", out_name, dest, exc)
        for dest in sorted(fed, key=_natural_key):
            for src in self.client.get_all_connections(dest):
                if src.is_physical and src.is_output:
                    self.client.disconnect(src.name, dest)
                    log.info("disconnected %s -> %s (the input carries only the sim)", src.name, dest)

    def connections(self) -> dict[str, list[str]]:
        """Our output ports → the input ports each feeds."""
        return {name: [p.name for p in self.client.get_all_connections(name)] for name in self.port_names}

    def wait_connected(self, timeout: float = 5.0, client: str | None = None) -> list[str]:
        """Wait until a matching client's inputs are fed by all our outputs and by no physical port.

        ``client`` narrows to one client-name glob. Returns the fed input port names (in
        channel order); raises :class:`TimeoutError` when that does not happen in time.
        """
        deadline = time.monotonic() + timeout
        while True:
            for client_name, inputs in self._targets().items():
                if client is not None and not fnmatch.fnmatchcase(client_name, client):
                    continue
                fed = []
                for out_name, index in zip(self.port_names, self._input_ports, strict=True):
                    if index >= len(inputs):
                        break
                    sources = {p.name for p in self.client.get_all_connections(inputs[index])}
                    physical = [s for s in sources if self.client.get_port_by_name(s).is_physical]
                    if out_name not in sources or physical:
                        break
                    fed.append(inputs[index])
                else:
                    if fed:
                        return fed
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"no client matching {client or '|'.join(self._patterns)!r} got connected within {timeout} s"
                )
            self._events.put("scan")
            time.sleep(0.02)
