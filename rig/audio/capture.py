"""Capture from a sounddevice input stream: monitor while idle, write RF64 + a block log while recording.

The pattern of python-sounddevice's ``rec_unlimited.py`` (reference ``sync-and-recording.md``
§3.1), without its allocation: the PortAudio callback only copies the block and its timing
into preallocated memory (:class:`rig.audio.ring.BlockRing`, :data:`RING_SECONDS` of audio)
and wakes the consumer; one consumer thread drains the ring, computes the monitoring levels
and, while recording, writes the blocks to ``input.rf64`` and one record per block to
``blocks.rec``. A ring that fills (the consumer :data:`RING_SECONDS` behind) loses blocks
the way an interface's overflow does, flagged (``INPUT_OVERFLOW | RING_OVERRUN``) on the
next block stored. :meth:`AudioCapture.status` and each recording's summary carry the
callback's timing (:class:`rig.audio.ring.CallbackTimes`: run time, lateness, ring high-water,
time to disk). The stream runs from :meth:`AudioCapture.open` to :meth:`AudioCapture.close`
(so levels are live between takes); files exist only between :meth:`start_recording` and
:meth:`stop_recording`::

    from rig.audio import AudioCapture, parse_audio_url, read_block_log

    spec = parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&hostapi=ASIO")
    with AudioCapture(spec) as cap:                 # opens and starts the stream
        cap.status().peak                           # per channel, last ~0.25 s
        cap.start_recording(take / "audio")         # creates input.rf64 + blocks.rec exclusively
        ...
        summary = cap.stop_recording()              # RecordingSummary(frames, blocks, first_sample, ...)
    log = read_block_log(take / "audio" / "blocks.rec")   # numpy structured array, one row per block

Which blocks a recording holds: exactly those whose callback ran after
``start_recording()`` was called and before ``stop_recording()`` was called (judged by the
callback's ``perf_counter_ns``), so the cut does not depend on how far the consumer lags.

Write errors (a full disk, an I/O error) never stop the stream: the recording stops writing at
the failed block, both files are closed at once (so everything written reads back, the RF64
header included), monitoring goes on, :attr:`AudioStatus.recording_error` says
``"<file>: [Errno 28] No space left on device"``, and :meth:`AudioCapture.stop_recording`
raises :class:`AudioCaptureError` whose ``summary`` holds what was written and the ``error``.

Sample indices: ``first_sample`` counts the frames the stream delivered since it opened
(int64). A lost block (overflow) is not counted, since PortAudio cannot say how much was lost;
it shows as the ``input_overflow`` bit (0x2) in the next block's ``status``, and the
pulse train on the sync channel measures the gap. The file's frame ``i`` is stream sample
``first_recorded_sample + i``.

Block log (:data:`BLOCK_STRUCT`, kind ``"audio-blocks"``), one record per callback, payload
little-endian, 32 bytes::

    0  int64    first_sample   stream sample index of the block's first frame
    8  int32    frames         frames in the block
   12  float64  adc_time       time.inputBufferAdcTime (s, PortAudio stream clock)
   20  float64  current_time   time.currentTime (s, same clock)
   28  uint32   status         PaStreamCallbackFlags (0x1 input underflow, 0x2 input overflow, ...)

The record's ``recv_ns`` is ``time.perf_counter_ns()`` taken first thing in the callback, and
its ``wall_ns`` is that instant on ``time.time_ns()`` (one offset measured when the stream
opened). PortAudio's times are on an unspecified, host-API-dependent clock (under JACK:
frames since the stream started); use sample counting for time, these only as checks.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import sounddevice as sd
import soundfile as sf

from rig.audio.blocklog import (
    BLOCK_DTYPE,
    BLOCK_LOG_KIND,
    BLOCK_STRUCT,
    INPUT_OVERFLOW,
    INPUT_UNDERFLOW,
    BlockLogError,
    read_block_log,
)
from rig.audio.callback_flags import flags_of
from rig.audio.capture_status import AudioStatus, RecordingSummary
from rig.audio.errors import AudioError
from rig.audio.levels import LevelMeter
from rig.audio.os_errors import ERRNO_BY_TEXT, named_os_error
from rig.audio.ring import RING_OVERRUN, BlockRing, CallbackTimes
from rig.audio.url import AudioDeviceSpec
from rig.store import AudioFileWriter, RecordWriter
from rig.store.layout import AUDIO_FILE, BLOCK_LOG

log = logging.getLogger(__name__)

__all__ = [
    "BLOCK_DTYPE",
    "BLOCK_LOG_KIND",
    "BLOCK_STRUCT",
    "INPUT_OVERFLOW",
    "INPUT_UNDERFLOW",
    "RING_OVERRUN",
    "AudioCapture",
    "AudioCaptureError",
    "AudioDeviceNotFoundError",
    "AudioStatus",
    "BlockLogError",
    "RecordingSummary",
    "read_block_log",
    "resolve_device",
]

MONITOR_WINDOW_S = 0.25
#: While recording, the block log is flushed (and a failing disk noticed) at least this often;
#: the audio file itself has no user-space buffer, so its errors show at the write.
LOG_FLUSH_INTERVAL_S = 0.5
#: Audio the callback can store ahead of the consumer (a disk that stalls, a starved process).
RING_SECONDS = 8.0


class AudioCaptureError(AudioError, RuntimeError):
    """The stream could not be opened or run, or a recording could not be written.

    Raised by :meth:`AudioCapture.stop_recording` for a failed recording, ``summary`` is the
    :class:`RecordingSummary` of what did get written (its ``error`` says why it stopped).
    """

    summary: RecordingSummary | None = None


class AudioDeviceNotFoundError(AudioCaptureError, LookupError):
    """No (or more than one) input device matches the spec's device name and host API."""


def _audio_write_error(exc: BaseException, writer: AudioFileWriter) -> BaseException:
    """The OSError behind a failed ``AudioFileWriter.write`` (naming the file), if it can be had.

    libsndfile reports a failed ``write(2)`` only as ``SFE_SYSTEM`` ("System error."); the errno
    text is in ``sf_strerror`` of the handle ("System error : No space left on device."), which
    python-soundfile keeps in private attributes. Without them the libsndfile error stays.
    """
    if isinstance(exc, OSError):
        return named_os_error(exc, writer.path)
    text = None
    try:
        handle = writer._f._file  # noqa: SLF001 -- see above; guarded
        text = sf._ffi.string(sf._snd.sf_strerror(handle)).decode("utf-8", "replace")
    except Exception:
        pass
    m = re.fullmatch(r"System error : (.*?)\.?", text or "")
    if m and m.group(1) in ERRNO_BY_TEXT:
        return OSError(ERRNO_BY_TEXT[m.group(1)], m.group(1), str(writer.path))
    return AudioCaptureError(f"{writer.path}: {text or exc}")


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.errno is not None and exc.filename is not None:
        return f"{exc.filename}: [Errno {exc.errno}] {exc.strerror}"
    return str(exc) if isinstance(exc, (OSError, AudioCaptureError)) else f"{type(exc).__name__}: {exc}"


def resolve_device(
    spec: AudioDeviceSpec,
    devices: Sequence[Mapping[str, Any]] | None = None,
    hostapis: Sequence[Mapping[str, Any]] | None = None,
) -> int | None:
    """The PortAudio device index for ``spec`` (``None``: the default input device).

    A name matches exactly first, then as a case-insensitive substring; ``hostapi`` matches a
    host API name the same way. Only devices with at least ``spec.stream_channels`` inputs
    count. ``devices``/``hostapis`` default to ``sounddevice.query_devices()/query_hostapis()``.
    Raises :class:`AudioDeviceNotFoundError` listing the input devices when nothing (or more
    than one device) matches.
    """
    if spec.device is None and spec.hostapi is None:
        return None
    devices = list(sd.query_devices()) if devices is None else list(devices)
    hostapis = list(sd.query_hostapis()) if hostapis is None else list(hostapis)

    def listing() -> str:
        rows = [
            f"  [{d.get('index', i)}] {d['name']!r} ({hostapis[d['hostapi']]['name']}, {d['max_input_channels']} in)"
            for i, d in enumerate(devices)
            if d["max_input_channels"] > 0
        ]
        return "\n".join(rows) or "  (no input devices)"

    api_ids: set[int] | None = None
    if spec.hostapi is not None:
        want = spec.hostapi.lower()
        exact = {i for i, a in enumerate(hostapis) if a["name"].lower() == want}
        api_ids = exact or {i for i, a in enumerate(hostapis) if want in a["name"].lower()}
        if not api_ids:
            names = ", ".join(repr(a["name"]) for a in hostapis)
            hint = ""
            if "jack" in want:
                server = spec.jack_server or os.environ.get("JACK_DEFAULT_SERVER") or "default"
                hint = (
                    f". PortAudio lists its JACK host API only when it reached a running JACK server as it started: "
                    f"is jackd running, as the same user, with the name {server!r} (`jackd -n {server} ...`; "
                    f"name another with jack_server= in the URL or $JACK_DEFAULT_SERVER)?"
                )
            raise AudioDeviceNotFoundError(
                f"{spec.url or spec}: no host API matches {spec.hostapi!r}; available: {names}{hint}"
            )
    candidates = [
        (i, d)
        for i, d in enumerate(devices)
        if (api_ids is None or d["hostapi"] in api_ids) and d["max_input_channels"] >= spec.stream_channels
    ]
    if isinstance(spec.device, int):
        found = [(i, d) for i, d in candidates if d.get("index", i) == spec.device]
    elif spec.device is None:  # only a host API: its default input device
        found = []
        for a in sorted(api_ids or ()):
            idx = hostapis[a].get("default_input_device", -1)
            found += [(i, d) for i, d in candidates if d.get("index", i) == idx]
    else:
        found = [(i, d) for i, d in candidates if d["name"] == spec.device]
        if not found:
            found = [(i, d) for i, d in candidates if spec.device.lower() in d["name"].lower()]
    if len(found) != 1:
        what = "no input device" if not found else f"{len(found)} input devices"
        need = f" with >= {spec.stream_channels} inputs" + (f" on host API {spec.hostapi!r}" if spec.hostapi else "")
        raise AudioDeviceNotFoundError(
            f"{spec.url or spec}: {what} match {spec.device!r}{need}; input devices:\n{listing()}"
        )
    i, d = found[0]
    index = int(d.get("index", i))
    log.debug("device %r resolved to [%d] %r", spec.device, index, d["name"])
    return index


class _Recording:
    """The writers of one recording (owned by the consumer thread once started)."""

    def __init__(self, directory: Path, sample_rate: int, channels: int, start_ns: int) -> None:
        self.directory = directory
        self.times = CallbackTimes(sample_rate)
        self.start_ns = start_ns
        self.stop_ns: int | None = None
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.blocks = 0
        self.overflows = 0
        self.first_sample: int | None = None
        self.last_log_flush = time.monotonic()
        audio_path, log_path = directory / AUDIO_FILE, directory / BLOCK_LOG
        for p in (audio_path, log_path):  # refuse before creating either, so nothing is left half-made
            if p.exists():
                raise FileExistsError(f"{p} exists; a recording never overwrites")
        self.audio = AudioFileWriter(audio_path, sample_rate, channels, "PCM_24", "RF64")
        try:
            self.log = RecordWriter(log_path, BLOCK_LOG_KIND)
        except BaseException:
            self.audio.close()
            audio_path.unlink(missing_ok=True)
            raise

    def close(self) -> None:
        """Close both files (both, even when one fails); the first OSError, naming its file, is raised."""
        first: BaseException | None = None
        try:
            self.audio.close()
        except BaseException as exc:
            first = _audio_write_error(exc, self.audio)
        try:
            self.log.close()
        except OSError as exc:
            first = first or named_os_error(exc, self.log.path)
        if first is not None:
            raise first

    def fail(self, exc: BaseException) -> None:
        """Stop writing after ``exc``: close both files now, so what is written stays readable."""
        self.error = exc
        try:
            self.close()
        except BaseException as close_exc:
            log.debug("closing the failed recording in %s: %s", self.directory, close_exc)


class AudioCapture:
    """One input stream named by an :class:`AudioDeviceSpec`; see the module docstring.

    ``stream_factory`` is called like :class:`sounddevice.InputStream` (``device``,
    ``channels``, ``samplerate``, ``blocksize``, ``dtype``, ``latency``, ``callback``);
    tests pass :class:`rig.sim.inproc_audio.InProcessInputStream`. ``resolve`` turns the
    spec's device name into a PortAudio index with :func:`resolve_device` (default: only for
    the real ``sounddevice.InputStream``; other factories get the name as it is).
    """

    def __init__(
        self,
        spec: AudioDeviceSpec,
        *,
        stream_factory: Callable[..., Any] = sd.InputStream,
        dtype: str = "float32",
        resolve: bool | None = None,
        monitor_window_s: float = MONITOR_WINDOW_S,
    ) -> None:
        self.spec = spec
        self.dtype = dtype
        self._factory = stream_factory
        self._resolve = (stream_factory is sd.InputStream) if resolve is None else resolve
        columns = [c - 1 for c in spec.channels]
        self._columns = None if columns == list(range(spec.stream_channels)) else columns
        self._inbox = BlockRing(len(columns), RING_SECONDS, spec.sample_rate, dtype=dtype)
        self._wake: queue.SimpleQueue = queue.SimpleQueue()  # one None per stored block
        self._times = CallbackTimes(spec.sample_rate)
        self._lock = threading.Lock()
        self._stream: Any = None
        self._consumer: threading.Thread | None = None
        self._closing = threading.Event()
        self._next_sample = 0  # touched only by the callback
        # monitoring state, touched by the consumer (and read under the lock)
        n = len(spec.channels)
        self._meter = LevelMeter(max(1, int(round(monitor_window_s * spec.sample_rate))), n)
        self._peak = (0.0,) * n
        self._rms = (0.0,) * n
        self._blocks = 0
        self._frames = 0
        self._overflows = 0
        self._rec: _Recording | None = None
        self._pending: list[_Recording] = []  # started, not yet picked up by the consumer
        self._error: BaseException | None = None
        self._wall_offset_ns = 0
        self.device_index: int | str | None = None
        #: ``on_block(block, first_sample, frames, host_ns)`` for every block, on the consumer thread, after it is
        #: written (a live outlet); one that raises is dropped.
        self.on_block: Callable[[np.ndarray, int, int, int], None] | None = None

    # ------------------------------------------------------------------ the audio thread

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        # Real-time thread: a copy into the preallocated ring and a wake-up, nothing else (no
        # allocation, no lock, no I/O, no logging). A block the full ring cannot take is not
        # counted: the stream's sample index runs on the stored samples, as after an overflow.
        host_ns = time.perf_counter_ns()
        if self._inbox.put(
            indata,
            self._columns,
            self._next_sample,
            time_info.inputBufferAdcTime,
            time_info.currentTime,
            host_ns,
            flags_of(status),
        ):
            self._next_sample += frames
            self._wake.put(None)

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> AudioCapture:
        """Open and start the stream and the consumer thread (monitoring starts; nothing is written)."""
        if self._stream is not None:
            return self
        spec = self.spec
        device = resolve_device(spec) if self._resolve else spec.device
        self.device_index = device
        try:
            stream = self._factory(
                device=device,
                channels=spec.stream_channels,
                samplerate=spec.sample_rate,
                blocksize=spec.blocksize,
                dtype=self.dtype,
                latency=spec.latency,
                callback=self._callback,
            )
        except sd.PortAudioError as exc:
            raise AudioCaptureError(
                f"{spec.url or spec}: cannot open the input stream on device {device!r}: {exc}"
            ) from exc
        self._wall_offset_ns = time.time_ns() - time.perf_counter_ns()
        self._closing.clear()
        self._consumer = threading.Thread(target=self._consume, name="audio-consumer", daemon=True)
        self._consumer.start()
        try:
            stream.start()
        except sd.PortAudioError as exc:
            stream.close()
            self._closing.set()
            raise AudioCaptureError(f"{spec.url or spec}: cannot start the input stream: {exc}") from exc
        self._stream = stream
        log.info(
            "audio stream open: %s (device %r, %d Hz, channels %s, blocksize %d)",
            spec.url or spec,
            device,
            spec.sample_rate,
            list(spec.channels),
            spec.blocksize,
        )
        return self

    def close(self) -> None:
        """Stop any recording, then the stream and the consumer; idempotent."""
        if self._stream is None:
            return
        try:
            if self.recording:
                self.stop_recording()
        finally:
            stream, self._stream = self._stream, None
            stream.stop()
            stream.close()
            self._closing.set()
            if self._consumer is not None:
                self._consumer.join(timeout=5.0)
            log.info("audio stream closed after %d blocks, %d overflows", self._blocks, self._overflows)

    def __enter__(self) -> AudioCapture:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def running(self) -> bool:
        """The stream is open and active (blocks are arriving)."""
        return self._running()

    @property
    def recording(self) -> bool:
        with self._lock:
            return bool(self._pending) or self._rec is not None

    @property
    def stream(self) -> Any:
        """The underlying stream object (``None`` when closed)."""
        return self._stream

    # ------------------------------------------------------------------ recording

    def start_recording(self, directory: str | os.PathLike[str]) -> Path:
        """Create ``directory/input.rf64`` and ``directory/blocks.rec`` and record into them.

        ``directory`` must exist. Raises :class:`FileExistsError` (touching nothing) if either
        file exists, :class:`AudioCaptureError` if the stream is not open or already recording.
        """
        if self._stream is None:
            raise AudioCaptureError("start_recording(): the stream is not open")
        if self.recording:
            raise AudioCaptureError("start_recording(): already recording")
        directory = Path(directory)
        if not directory.is_dir():
            raise FileNotFoundError(f"recording directory {directory} does not exist")
        rec = _Recording(directory, self.spec.sample_rate, len(self.spec.channels), time.perf_counter_ns())
        with self._lock:
            self._pending.append(rec)
        log.info("recording to %s", directory)
        return directory

    def stop_recording(self, timeout: float = 5.0) -> RecordingSummary:
        """Write every block captured before this call, close both files and summarise.

        Raises :class:`AudioCaptureError` if not recording, or if writing failed (the files
        then hold everything up to the failure).
        """
        with self._lock:
            rec = self._pending[-1] if self._pending else self._rec
            if rec is None:
                raise AudioCaptureError("stop_recording(): not recording")
            rec.stop_ns = time.perf_counter_ns()
        if not rec.done.wait(timeout):
            raise AudioCaptureError(f"stop_recording(): the writer did not finish within {timeout} s")
        error = None if rec.error is None else _describe(rec.error)
        summary = RecordingSummary(
            rec.directory,
            rec.audio.frames_written,
            rec.blocks,
            rec.first_sample,
            rec.overflows,
            error,
            rec.times.summary(),
        )
        if rec.error is not None:
            exc = AudioCaptureError(f"recording to {rec.directory} failed: {error}")
            exc.summary = summary
            raise exc from rec.error
        log.info(
            "recording stopped: %s: %d frames in %d blocks from sample %s, %d overflows",
            rec.directory,
            summary.frames,
            summary.blocks,
            summary.first_sample,
            summary.overflows,
        )
        return summary

    # ------------------------------------------------------------------ the consumer thread

    def _consume(self) -> None:
        get = self._wake.get
        inbox = self._inbox
        while True:
            try:
                get(timeout=0.05)
            except queue.Empty:
                if self._closing.is_set() and inbox.depth == 0:
                    self._finish_recordings()
                    return
            try:
                handled = False
                for row, block in inbox.drain():
                    handled = True
                    self._times.add(row, inbox.depth + 1, inbox.depth_frames + len(block))
                    item = (
                        block,
                        int(row["first_sample"]),
                        int(row["frames"]),
                        float(row["adc_time"]),
                        float(row["current_time"]),
                        int(row["host_ns"]),
                        int(row["flags"]),
                    )
                    self._monitor(item)
                    self._route(item, row)
                    self._tell(item)
                if not handled:
                    self._route(None)
            except BaseException as exc:  # keep monitoring alive; the recording reports the error
                log.exception("audio consumer failed")
                self._error = exc

    def _tell(self, item: tuple) -> None:
        """The block to :attr:`on_block` (rig.lsl's outlet), after it is written: a listener's failure costs nothing."""
        listener = self.on_block
        if listener is None:
            return
        block, first, frames, _adc, _cur, host_ns, _flags = item
        try:
            listener(block, first, frames, host_ns)
        except Exception:
            self.on_block = None
            log.exception("audio block listener failed: it gets no more blocks")

    def _monitor(self, item: tuple) -> None:
        block, _first, frames, _adc, _cur, _ns, flags = item
        x = np.asarray(block, dtype=np.float64)
        if self.dtype in ("int16", "int32"):
            x = x / (32768.0 if self.dtype == "int16" else 2147483648.0)
        peak, rms = self._meter.add(x)
        with self._lock:
            self._peak, self._rms = peak, rms
            self._blocks += 1
            self._frames += frames
            if flags & INPUT_OVERFLOW:
                self._overflows += 1
        if flags & RING_OVERRUN:
            log.warning(
                "audio ring full (the consumer was %.0f s behind): blocks lost before stream sample %d",
                RING_SECONDS,
                _first,
            )
        elif flags & INPUT_OVERFLOW:
            log.warning("audio input overflow before stream sample %d", _first)

    def _route(self, item: tuple | None, row: np.void | None = None) -> None:
        host_ns = None if item is None else item[5]
        while True:
            with self._lock:
                rec = self._rec
                if rec is None and self._pending:
                    rec = self._rec = self._pending.pop(0)
            if rec is None:
                return
            stopping = rec.stop_ns is not None and (host_ns is None or host_ns > rec.stop_ns)
            if stopping:
                self._close_recording(rec)
                continue  # a next recording may already wait for this block
            if item is not None and host_ns >= rec.start_ns and rec.error is None:
                if row is not None:
                    rec.times.add(row, self._inbox.depth + 1, self._inbox.depth_frames + item[2])
                self._write(rec, item)
                if rec.error is None:
                    self._times.written(host_ns)
                    rec.times.written(host_ns)
            return

    def _write(self, rec: _Recording, item: tuple) -> None:
        block, first, frames, adc, cur, host_ns, flags = item
        try:
            if rec.first_sample is None:
                rec.first_sample = first
                log.info("recording %s: first sample is stream sample %d", rec.directory, first)
            try:
                rec.audio.write(block)
            except BaseException as exc:
                raise _audio_write_error(exc, rec.audio) from exc
            payload = np.array([(first, frames, adc, cur, flags)], BLOCK_STRUCT).tobytes()
            try:
                rec.log.append(payload, recv_ns=host_ns, wall_ns=host_ns + self._wall_offset_ns)
                now = time.monotonic()
                if now - rec.last_log_flush >= LOG_FLUSH_INTERVAL_S:
                    # The record writer's own flusher can only log a failure; this one stops the take.
                    rec.last_log_flush = now
                    rec.log.flush()
            except OSError as exc:
                raise named_os_error(exc, rec.log.path) from exc
            rec.blocks += 1
            if flags & INPUT_OVERFLOW:
                rec.overflows += 1
        except BaseException as exc:  # e.g. a full disk: stop writing, keep the stream and monitoring
            log.error(
                "recording to %s failed at stream sample %d: %s; it stops writing here (%d frames on disk), "
                "the stream goes on",
                rec.directory,
                first,
                _describe(exc),
                rec.audio.frames_written,
            )
            rec.fail(exc)

    def _close_recording(self, rec: _Recording) -> None:
        try:
            rec.close()  # a no-op after a failure (closed then)
        except BaseException as exc:
            if rec.error is None:
                log.error("recording to %s: closing failed: %s", rec.directory, _describe(exc))
                rec.error = exc
        with self._lock:
            if self._rec is rec:
                self._rec = None
        rec.done.set()

    def _finish_recordings(self) -> None:
        with self._lock:
            recs = ([self._rec] if self._rec else []) + self._pending
            self._pending = []
        for rec in recs:
            self._close_recording(rec)

    # ------------------------------------------------------------------ monitoring

    def status(self) -> AudioStatus:
        """Levels and counters as of the last block the consumer handled."""
        with self._lock:
            rec = self._rec
            return AudioStatus(
                running=self._running(),
                recording=rec is not None or bool(self._pending),
                blocks=self._blocks,
                frames=self._frames,
                overflows=self._overflows,
                peak=self._peak,
                rms=self._rms,
                recorded_frames=rec.audio.frames_written if rec is not None else 0,
                first_recorded_sample=rec.first_sample if rec is not None else None,
                queue_depth=self._inbox.depth,
                error=None if self._error is None else repr(self._error),
                recording_error=None if rec is None or rec.error is None else _describe(rec.error),
                ring_overruns=self._inbox.overruns,
                timing=self._times.summary(),
            )

    def _running(self) -> bool:
        return self._stream is not None and bool(getattr(self._stream, "active", True))
