"""An in-process audio input stream with python-sounddevice's callback contract.

:class:`InProcessInputStream` stands in for :class:`sounddevice.InputStream` in unit
tests: same constructor keywords, same ``callback(indata, frames, time, status)``,
same ``start/stop/abort/close`` and attributes, but the samples come from a
:class:`~rig.sim.headsets.HeadsetSignal` and the callback runs on a thread of
its own, paced by a :class:`~rig.sim.timeline.MasterClock`::

    >>> import queue
    >>> q = queue.Queue()
    >>> def callback(indata, frames, time, status):
    ...     q.put((frames, bool(status.input_overflow), indata.copy()))
    >>> with InProcessInputStream(samplerate=48_000, blocksize=480, channels=3, callback=callback,
    ...                           drop_blocks={1}) as stream:
    ...     first = q.get(timeout=2); second = q.get(timeout=2)
    >>> first[0], first[1], second[1], first[2].shape      # block 1 was lost: block 2 says so
    (480, False, True, (480, 3))
    >>> [t.dropped for t in stream.truth[:3]]
    [False, True, False]

Timing: block ``b`` holds signal samples ``s0 + b·blocksize …`` and is delivered
once the master clock has passed its last sample (plus ``latency`` when that is
a number of seconds). ``time.inputBufferAdcTime`` is the master clock's host
time of the block's first sample and ``time.currentTime`` the host time of the
call, both in seconds of ``time.perf_counter`` — the clock PortAudio's ALSA and
JACK host APIs use on Linux is CLOCK_MONOTONIC too, but treat the origin as
unspecified, as PortAudio's docs say. ``outputBufferDacTime`` is 0 (input only).

Faults: ``drop_blocks`` (a set of block indices or a probability, with ``seed``)
and ``drop_at`` (genlock times; see :class:`~rig.sim.audio_blocks.DropPolicy`) lose whole blocks as an overflow
does: the block is never delivered and the next callback's ``status`` has
``input_overflow`` set. A callback that falls more than ``max_lag`` seconds
behind the clock overflows for real in the same way. Every block — delivered or
not — is recorded in :attr:`truth` (:class:`~rig.sim.audio_blocks.BlockTruth`).
"""

from __future__ import annotations

import logging
import threading
import time as _time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass

import numpy as np
import sounddevice as sd

from rig.sim.audio_blocks import BlockTruth, DropPolicy
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.records import Records
from rig.sim.timeline import HostClock, MasterClock, Timeline

__all__ = ["InProcessInputStream", "CallbackTime"]

log = logging.getLogger(__name__)

DEFAULT_BLOCKSIZE = 512  # what blocksize=0 ("any size") gives here
_SCALE = {"int16": 32768.0, "int32": 2147483648.0}


@dataclass(frozen=True)
class CallbackTime:
    """The callback's ``time`` argument (the fields of PortAudio's PaStreamCallbackTimeInfo)."""

    inputBufferAdcTime: float  # noqa: N815 - PortAudio's names
    currentTime: float  # noqa: N815
    outputBufferDacTime: float = 0.0  # noqa: N815


class InProcessInputStream:
    """A simulated input stream: ``sounddevice.InputStream``'s keywords plus the sim's own.

    ``samplerate`` must equal the signal's (``None`` takes it); ``channels`` takes the
    signal's first channels, and channels beyond the signal's are silent (unused
    inputs). ``dtype`` is ``'float32'`` (default), ``'float64'``, ``'int32'`` or
    ``'int16'``. ``blocksize`` 0/``None`` means :data:`DEFAULT_BLOCKSIZE`.
    ``device``, ``extra_settings`` and the other PortAudio flags are accepted and ignored.

    Sim keywords: ``signal`` (default: a :class:`HeadsetSignal` of
    ``Conversation(seed)`` on ``Timeline(sample_rate=samplerate)``), ``clock`` (default:
    a :class:`HostClock` started at construction), ``drop_blocks``, ``drop_at`` (genlock
    seconds: the block holding each is lost) and ``seed`` (the overflow fault), ``start_sample``
    (the signal sample of the first block; default: the clock's position at :meth:`start`),
    ``max_lag`` (seconds a slow callback may fall behind before blocks are lost).
    """

    def __init__(
        self,
        samplerate: float | None = None,
        blocksize: int | None = None,
        device=None,
        channels: int | None = None,
        dtype: str | None = None,
        latency: float | str | None = None,
        extra_settings=None,
        callback: Callable | None = None,
        finished_callback: Callable[[], None] | None = None,
        clip_off=None,
        dither_off=None,
        never_drop_input=None,
        prime_output_buffers_using_stream_callback=None,
        *,
        signal: HeadsetSignal | None = None,
        clock: MasterClock | None = None,
        drop_blocks: Collection[int] | float | None = None,
        drop_at: Sequence[float] = (),
        seed: int = 0,
        start_sample: int | None = None,
        max_lag: float = 1.0,
    ):
        if callback is None:
            raise TypeError("InProcessInputStream needs a callback (blocking read() is not simulated)")
        if signal is None:
            rate = int(samplerate) if samplerate else 48_000
            signal = HeadsetSignal(Conversation(seed=seed), Timeline(sample_rate=rate), seed=seed)
        if samplerate is not None and float(samplerate) != float(signal.sample_rate):
            raise sd.PortAudioError(
                f"Error opening InProcessInputStream: Invalid sample rate {samplerate} "
                f"(the signal runs at {signal.sample_rate})",
                -9997,  # paInvalidSampleRate
            )
        dtype = "float32" if dtype is None else str(np.dtype(dtype))
        if dtype not in ("float32", "float64", "int32", "int16"):
            raise ValueError(f"dtype {dtype!r} is not simulated; accepted: float32, float64, int32, int16")
        channels = signal.n_channels if channels is None else int(channels)
        if channels < 1:
            raise ValueError("channels must be >= 1")
        if isinstance(latency, int | float) and latency < 0:
            raise ValueError("latency must be >= 0")
        self._signal = signal
        self._samplerate = float(signal.sample_rate)
        self._blocksize_arg = 0 if blocksize is None else int(blocksize)
        self._frames = self._blocksize_arg or DEFAULT_BLOCKSIZE
        self._channels = channels
        self._dtype = dtype
        self._delay = float(latency) if isinstance(latency, int | float) else 0.0
        self._callback = callback
        self._finished_callback = finished_callback
        self._clock = clock if clock is not None else HostClock(signal.sample_rate)
        self._drop = DropPolicy(drop_blocks, seed, [signal.timeline.sample_at(float(t)) for t in drop_at])
        self._start_sample = start_sample
        self._max_lag = float(max_lag)
        self.device = device
        self.truth: Records[BlockTruth] = Records(BlockTruth)
        self.error: BaseException | None = None  # what a failing callback raised
        self._block = 0
        self._next_sample: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._active = False
        self._closed = False

    # ------------------------------------------------------------------ sounddevice's attributes

    @property
    def samplerate(self) -> float:
        return self._samplerate

    @property
    def blocksize(self) -> int:
        return self._blocksize_arg

    @property
    def channels(self) -> int:
        return self._channels

    @property
    def dtype(self) -> str:
        return self._dtype

    @property
    def samplesize(self) -> int:
        return np.dtype(self._dtype).itemsize

    @property
    def latency(self) -> float:
        """Input latency (s): a whole block, plus any requested delay."""
        return self._frames / self._samplerate + self._delay

    @property
    def time(self) -> float:
        """The stream's clock now, in the same seconds as the callback's times."""
        return _time.perf_counter_ns() / 1e9

    @property
    def cpu_load(self) -> float:
        return 0.0

    @property
    def active(self) -> bool:
        return self._active

    @property
    def stopped(self) -> bool:
        return not self._active

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ the sim's attributes

    @property
    def signal(self) -> HeadsetSignal:
        return self._signal

    @property
    def clock(self) -> MasterClock:
        return self._clock

    @property
    def frames_per_block(self) -> int:
        return self._frames

    def drop(self, block: int) -> None:
        """Schedule one more lost block (by index from the stream's first block)."""
        self._drop.add(block)

    # ------------------------------------------------------------------ control

    def start(self) -> None:
        if self._closed:
            raise sd.PortAudioError("Error starting stream: the stream is closed", -9988)
        with self._lock:
            if self._active:
                return
            if self._thread is not None:
                self._thread.join()
            if self._next_sample is None and self._start_sample is not None:
                self._next_sample = int(self._start_sample)
            else:  # first start, or a restart: the stream picks up at "now"
                self._next_sample = int(np.ceil(self._clock.now_samples()))
            self._stop.clear()
            self._active = True
            self._thread = threading.Thread(target=self._run, name="InProcessInputStream", daemon=True)
            self._thread.start()

    def stop(self, ignore_errors: bool = True) -> None:
        self._halt()

    def abort(self, ignore_errors: bool = True) -> None:
        self._halt()

    def close(self, ignore_errors: bool = True) -> None:
        self._halt()
        self._closed = True

    def _halt(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join()

    def __enter__(self) -> InProcessInputStream:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        self.close()

    # ------------------------------------------------------------------ the stream thread

    def _run(self) -> None:
        clock, frames, rate = self._clock, self._frames, self._samplerate
        delay = self._delay * rate
        overflowed = False
        try:
            while not self._stop.is_set():
                s, b = self._next_sample, self._block
                target = s + frames + delay
                if not self._wait_until(target):
                    break
                lag = clock.now_samples() - target
                genlock = float(self._signal.timeline.time_at_sample(float(s)))
                if self._drop(b, s, frames) or lag > self._max_lag * rate:
                    self.truth.append(BlockTruth(b, s, frames, genlock, True, clock.host_ns_at(s)))
                    overflowed = True
                    self._next_sample, self._block = s + frames, b + 1
                    continue
                data = self._convert(self._signal.render(s, frames))
                status = sd.CallbackFlags()
                if overflowed:
                    status.input_overflow = True
                    overflowed = False
                adc_ns = clock.host_ns_at(s)
                info = CallbackTime(adc_ns / 1e9, _time.perf_counter_ns() / 1e9)
                self.truth.append(BlockTruth(b, s, frames, genlock, False, adc_ns))
                self._next_sample, self._block = s + frames, b + 1
                try:
                    self._callback(data, frames, info, status)
                except sd.CallbackStop:
                    break
                except sd.CallbackAbort:
                    break
                except Exception as exc:  # as in PortAudio, a failing callback ends the stream
                    log.exception("InProcessInputStream callback raised; the stream is aborted")
                    self.error = exc
                    break
        finally:
            self._active = False
            if self._finished_callback is not None:
                try:
                    self._finished_callback()
                except Exception:
                    log.exception("finished_callback raised")

    def _wait_until(self, target: float) -> bool:
        """Sleep until the master clock reaches sample ``target``; False when stopped first."""
        clock = self._clock
        while True:
            if clock.now_samples() >= target:
                return True
            remaining = (clock.host_ns_at(target) - _time.perf_counter_ns()) / 1e9
            # Sleep in short slices so that stop() is prompt and a clock that is not the host's
            # (JACK's, say) is re-read often.
            if self._stop.wait(min(max(remaining, 0.0002), 0.05)):
                return False

    def _convert(self, block: np.ndarray) -> np.ndarray:
        have = block.shape[1]
        if self._channels <= have:
            x = block[:, : self._channels]
        else:
            x = np.zeros((block.shape[0], self._channels), np.float32)
            x[:, :have] = block
        if self._dtype == "float32":
            return np.ascontiguousarray(x, np.float32)
        if self._dtype == "float64":
            return x.astype(np.float64)
        scale = _SCALE[self._dtype]
        return np.clip(np.round(x.astype(np.float64) * scale), -scale, scale - 1).astype(self._dtype)
