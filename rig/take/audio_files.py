"""A take's audio as one sequence of positions over its recorder segments' files.

When the audio recorder restarts during a take (:mod:`rig.coordinator.supervisor`), the new
process records into ``audio/segment-1/``, then ``segment-2/`` ..., each with its own
``input.rf64`` and ``blocks.rec``, and its PortAudio sample counter starting again. Audio
*positions* of a take (the sync map's ``audio_sample``, the manifest's
``audio_summary.files``) index the **concatenation** of the segment files in take order,
segment 0 (``audio/input.rf64``) first::

    >>> from rig.take.audio_files import audio_segments, read_audio     # doctest: +SKIP
    >>> [(s.relative_path, s.first_position, s.frames) for s in audio_segments(take)]
    [('audio/input.rf64', 0, 2880000), ('audio/segment-1/input.rf64', 2880000, 960000)]
    >>> x = read_audio(take, 2879000, 2881000)      # (2000, channels) float32, across the seam
    >>> sm = SyncMap.load(take); a, b = sm.audio_range(row0, row1); read_audio(take, a, b)

The samples that played while no recorder ran are in no file: the seam joins the two files
directly, as an overflow does inside one (the sync map measures the gap from the pulse train).

Which files are in the concatenation: every segment's ``input.rf64`` that libsndfile can
open and whose sample rate and channel count match the first such file; the others are left
out (logged, and finalize warns), so positions stay a function of the files on disk.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.store.layout import AUDIO_DIR, AUDIO_FILE, segment_dirs

log = logging.getLogger(__name__)

__all__ = ["AudioSegment", "audio_segments", "read_audio", "read_column", "scan_audio"]


@dataclass(frozen=True)
class AudioSegment:
    """One segment's audio file: where its frames start in the take's concatenation."""

    path: Path  # the file (absolute, or as the take path was given)
    first_position: int  # its frame 0 in the concatenation
    frames: int
    sample_rate: int
    channels: int
    relative_path: str = ""  # e.g. "audio/segment-1/input.rf64"

    @property
    def stop_position(self) -> int:
        """One past its last frame in the concatenation."""
        return self.first_position + self.frames


def scan_audio(take_dir: Path) -> tuple[list[AudioSegment], list[str]]:
    """The concatenation, and why files were left out of it (for finalize's warnings)."""
    import soundfile as sf

    out: list[AudioSegment] = []
    problems: list[str] = []
    position = 0
    for directory in segment_dirs(take_dir / AUDIO_DIR):
        path = directory / AUDIO_FILE
        if not path.exists():
            continue
        rel = path.relative_to(take_dir).as_posix()
        try:
            info = sf.info(str(path))
        except Exception as exc:  # libsndfile's errors are RuntimeError subclasses, but any failure means unreadable
            problems.append(f"{rel} is unreadable ({exc}): left out of the audio positions")
            continue
        if out and (info.samplerate != out[0].sample_rate or info.channels != out[0].channels):
            problems.append(
                f"{rel} is {info.samplerate} Hz, {info.channels} ch, {out[0].relative_path} "
                f"{out[0].sample_rate} Hz, {out[0].channels} ch: left out of the audio positions"
            )
            continue
        out.append(AudioSegment(path, position, int(info.frames), int(info.samplerate), int(info.channels), rel))
        position += int(info.frames)
    return out, problems


def audio_segments(take_dir: str | os.PathLike[str]) -> list[AudioSegment]:
    """The take's audio files in take order, each with its first position in the concatenation.

    ``[]`` if the take has no readable audio file. Files left out (unreadable, another sample
    rate or channel count) are logged as warnings.
    """
    segments, problems = scan_audio(Path(take_dir))
    for problem in problems:
        log.warning("%s: %s", take_dir, problem)
    return segments


def read_audio(
    take_dir: str | os.PathLike[str], start: int, stop: int, *, segments: list[AudioSegment] | None = None
) -> np.ndarray:
    """Positions ``start`` (inclusive) to ``stop`` (exclusive) of the take's audio: (frames, channels) float32.

    Reads across segment files as needed. ``segments`` (from :func:`audio_segments`) saves
    scanning the take again. Raises :class:`ValueError` naming the range and the take's total
    if the range is not within ``0..total``, :class:`FileNotFoundError` if the take has no
    audio file.
    """
    import soundfile as sf

    if segments is None:
        segments = audio_segments(take_dir)
    if not segments:
        raise FileNotFoundError(f"{take_dir}: no readable audio/{AUDIO_FILE} in any segment")
    start, stop = int(start), int(stop)
    total = segments[-1].stop_position
    if not 0 <= start <= stop <= total:
        raise ValueError(
            f"audio positions {start}..{stop} are outside the take {take_dir}: it has positions 0..{total}"
        )
    out = np.empty((stop - start, segments[0].channels), dtype=np.float32)
    for seg in segments:
        lo, hi = max(start, seg.first_position), min(stop, seg.stop_position)
        if lo >= hi:
            continue
        with sf.SoundFile(str(seg.path)) as f:
            f.seek(lo - seg.first_position)
            block = f.read(hi - lo, dtype="float32", always_2d=True)
        if len(block) != hi - lo:  # the header promised more than the file holds
            raise OSError(f"{seg.path}: read {len(block)} frames at {lo - seg.first_position}, expected {hi - lo}")
        out[lo - start : hi - start] = block
    return out


def _data_offset(path: Path) -> int | None:
    """Byte offset of the sample data of a RIFF/RF64 WAVE file (its ``data`` chunk), or None."""
    import struct

    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] not in (b"RIFF", b"RF64") or head[8:12] != b"WAVE":
            return None
        pos = 12
        for _ in range(64):  # a few chunks precede the data: ds64, fmt, maybe JUNK/fact/bext
            f.seek(pos)
            chunk = f.read(8)
            if len(chunk) < 8:
                return None
            cid, size = struct.unpack("<4sI", chunk)
            if cid == b"data":
                return pos + 8
            pos += 8 + size + (size & 1)
    return None


def read_column(path: str | os.PathLike[str], column: int, chunk_frames: int):
    """Yield one channel of an audio file as float32 chunks of ``chunk_frames`` (the last shorter).

    The very values ``soundfile`` gives (``read(dtype="float32")[:, column]``). A PCM_24
    little-endian WAVE/RF64 file is read straight from its data chunk, only the bytes of that
    column converted (libsndfile's own rule: the 24-bit value in the top of an int32, times
    2**-31, exact in float32); any other file through soundfile.
    """
    import soundfile as sf

    path = Path(path)
    info = sf.info(str(path))
    offset = (
        _data_offset(path)
        if info.subtype == "PCM_24" and info.endian in ("FILE", "LITTLE") and info.format in ("WAV", "RF64", "WAVEX")
        else None
    )
    frame_bytes = 3 * info.channels
    if offset is not None and offset + info.frames * frame_bytes <= path.stat().st_size:
        import mmap

        with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            # int32 words ending with the sample's 3 bytes (the byte before it is the previous
            # channel's, or the data chunk's size for column 0): masked, the value << 8 that libsndfile makes
            words = np.ndarray((info.frames,), "<i4", buffer=mm, offset=offset + 3 * column - 1, strides=(frame_bytes,))
            scale = np.float32(1.0 / 2147483648.0)
            try:
                for a in range(0, info.frames, chunk_frames):
                    yield (words[a : a + chunk_frames] & np.int32(-256)).astype(np.float32) * scale
            finally:
                del words
        return
    with sf.SoundFile(str(path)) as f:
        while True:
            chunk = f.read(chunk_frames, dtype="float32", always_2d=True)
            if not len(chunk):
                return
            yield chunk[:, column]
