"""Crash-safe multichannel audio files: RF64 (or WAV/W64), PCM_24, header kept valid while writing.

libsndfile writes an RF64/WAV header with data size 0 and fixes it only on close, so after
``kill -9`` an RF64 file reads back as 0 frames (reference ``sync-and-recording.md`` §3.2).
:class:`AudioFileWriter` therefore turns on libsndfile's ``SFC_SET_UPDATE_HEADER_AUTO``
(0x1061) through python-soundfile's cffi handle (``soundfile._snd.sf_command(f._file, ...)``),
which rewrites the header at the end of every ``sf_write*`` call. libsndfile has no user-space
write buffer, so after ``kill -9`` every completed :meth:`AudioFileWriter.write` is in the
file with a valid header; against power loss it also calls ``flush()`` (``sf_write_sync``,
i.e. fsync) every ``flush_interval`` seconds, so at most that much is lost.

If the handle cannot be reached (a future python-soundfile that hides ``_file``/``_snd``),
the writer raises :class:`AudioFileError` unless ``require_header_auto=False``, in which case
it falls back to ``SFC_UPDATE_HEADER_NOW`` (0x1060) + fsync every ``flush_interval`` and logs it
(``header_auto`` tells which mode is on).

Use::

    from rig.store.audio_file import AudioFileWriter

    with AudioFileWriter(take / "audio" / "input.rf64", 48000, 3) as w:   # PCM_24, RF64
        w.write(block)             # (frames, channels) float32/float64/int32/int16 array
    w.frames_written
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from types import TracebackType

import numpy as np
import soundfile as sf

from .errors import StoreError

log = logging.getLogger(__name__)

__all__ = ["SFC_SET_UPDATE_HEADER_AUTO", "SFC_UPDATE_HEADER_NOW", "AudioFileError", "AudioFileWriter"]

SFC_UPDATE_HEADER_NOW = 0x1060
SFC_SET_UPDATE_HEADER_AUTO = 0x1061


class AudioFileError(StoreError):
    """The audio file could not be opened or written as asked."""


def _sf_command(f: sf.SoundFile, cmd: int, value: int) -> int:
    snd = getattr(sf, "_snd", None)
    ffi = getattr(sf, "_ffi", None)
    handle = getattr(f, "_file", None)
    if snd is None or ffi is None or handle is None:
        raise AttributeError("python-soundfile does not expose its libsndfile handle (_snd/_ffi/_file)")
    return int(snd.sf_command(handle, cmd, ffi.NULL, value))


class AudioFileWriter:
    """Writes blocks to a new audio file that stays readable after ``kill -9`` (see module doc).

    The file is created exclusively: :class:`FileExistsError` if ``path`` exists. Thread-safe
    (one lock around writes and flushes), but meant for a single writer thread that drains the
    sounddevice callback's queue.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        sample_rate: int,
        channels: int,
        subtype: str = "PCM_24",
        format: str = "RF64",
        *,
        flush_interval: float = 1.0,
        require_header_auto: bool = True,
    ) -> None:
        if not flush_interval > 0:
            raise ValueError(f"flush_interval must be > 0 s, got {flush_interval!r}")
        if int(sample_rate) != sample_rate or sample_rate <= 0:
            raise ValueError(f"sample_rate must be a positive integer, got {sample_rate!r}")
        if int(channels) != channels or channels <= 0:
            raise ValueError(f"channels must be a positive integer, got {channels!r}")
        if not sf.check_format(format, subtype):
            raise AudioFileError(f"libsndfile cannot write subtype {subtype!r} in format {format!r}")
        self.path = Path(path)
        self.sample_rate = int(sample_rate)
        self.channels = int(channels)
        self.subtype = subtype
        self.format = format
        self.flush_interval = float(flush_interval)
        self._lock = threading.Lock()
        self._frames = 0
        self._closed = False
        # O_EXCL gives the never-overwrite guarantee; libsndfile then works on our descriptor.
        flags = os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        fd = os.open(self.path, flags, 0o644)
        try:
            self._f = sf.SoundFile(
                fd,
                mode="w",
                samplerate=self.sample_rate,
                channels=self.channels,
                subtype=subtype,
                format=format,
                closefd=True,
            )
        except BaseException:
            os.close(fd)
            self.path.unlink(missing_ok=True)
            raise
        try:
            self.header_auto = _sf_command(self._f, SFC_SET_UPDATE_HEADER_AUTO, 1) == 1
        except AttributeError as exc:
            if require_header_auto:
                self._f.close()
                self.path.unlink(missing_ok=True)
                raise AudioFileError(f"cannot enable SFC_SET_UPDATE_HEADER_AUTO: {exc}") from exc
            self.header_auto = False
        if not self.header_auto:
            log.warning(
                "%s: SFC_SET_UPDATE_HEADER_AUTO unavailable; header updated and fsync'ed every %.2f s instead",
                self.path,
                self.flush_interval,
            )
        self._f.flush()
        self._last_flush = time.monotonic()
        log.debug("audio file %s: %s/%s, %d Hz, %d ch", self.path, format, subtype, self.sample_rate, self.channels)

    @property
    def frames_written(self) -> int:
        return self._frames

    def write(self, block: np.ndarray) -> None:
        """Append ``block`` of shape (frames, channels) (or (frames,) for mono)."""
        block = np.asarray(block)
        if block.ndim == 1 and self.channels == 1:
            block = block[:, None]
        if block.ndim != 2 or block.shape[1] != self.channels:
            raise ValueError(f"block of shape {block.shape} does not match {self.channels} channel(s)")
        with self._lock:
            if self._closed:
                raise ValueError(f"audio file {self.path} is closed")
            self._f.write(block)
            self._frames += block.shape[0]
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval:
                self._flush_locked(now)

    def _flush_locked(self, now: float) -> None:
        if not self.header_auto:
            try:
                _sf_command(self._f, SFC_UPDATE_HEADER_NOW, 0)
            except AttributeError:
                pass  # flush() below still syncs the data; the header is fixed on close
        self._f.flush()  # sf_write_sync: fsync
        self._last_flush = now

    def flush(self) -> None:
        """Make everything written so far durable (header update + fsync)."""
        with self._lock:
            if not self._closed:
                self._flush_locked(time.monotonic())

    def close(self) -> None:
        """Finish the header, fsync and close; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._f.close()
        log.debug("audio file %s closed: %d frames", self.path, self._frames)

    def __enter__(self) -> AudioFileWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
