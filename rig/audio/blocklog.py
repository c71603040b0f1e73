"""The audio recorder's block log: its record layout and a reader (no PortAudio here).

One record per PortAudio callback in ``audio/blocks.rec`` (an :mod:`rig.store` record file
of kind ``"audio-blocks"``), written by :mod:`rig.audio.capture` and read at finalize, in
processes that never open a stream (importing ``sounddevice`` starts PortAudio, and under
JACK a PortAudio client that outlives its server aborts the process at exit)::

    blocks = read_block_log(take / "audio" / "blocks.rec")
    lost = (blocks["status"] & INPUT_OVERFLOW) != 0

Payload (:data:`BLOCK_STRUCT`), little-endian, 32 bytes::

    0  int64    first_sample   stream sample index of the block's first frame
    8  int32    frames         frames in the block
   12  float64  adc_time       time.inputBufferAdcTime (s, PortAudio stream clock)
   20  float64  current_time   time.currentTime (s, same clock)
   28  uint32   status         PaStreamCallbackFlags (0x1 input underflow, 0x2 input overflow, ...)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rig.store import RecordReader, read_index
from rig.store.records import RECORD_HEADER_SIZE

from rig.audio.errors import AudioError

__all__ = [
    "BLOCK_DTYPE",
    "BLOCK_LOG_KIND",
    "BLOCK_STRUCT",
    "INPUT_OVERFLOW",
    "INPUT_UNDERFLOW",
    "BlockLogError",
    "read_block_log",
]

BLOCK_LOG_KIND = "audio-blocks"
INPUT_UNDERFLOW = 0x1
INPUT_OVERFLOW = 0x2

#: The block log payload (see the module docstring); packed, little-endian.
BLOCK_STRUCT = np.dtype(
    [("first_sample", "<i8"), ("frames", "<i4"), ("adc_time", "<f8"), ("current_time", "<f8"), ("status", "<u4")]
)
assert BLOCK_STRUCT.itemsize == 32
#: What :func:`read_block_log` returns: the payload fields plus the record's host times.
BLOCK_DTYPE = np.dtype(BLOCK_STRUCT.descr + [("recv_ns", "<i8"), ("wall_ns", "<i8")])


class BlockLogError(AudioError, ValueError):
    """A file is not a readable audio block log."""


def read_block_log(path: str | os.PathLike[str]) -> np.ndarray:
    """All complete records of a block log as a :data:`BLOCK_DTYPE` structured array.

    Works on a log still being written or left by ``kill -9`` (a torn tail is ignored, as
    :func:`rig.store.read_index` does; every record's CRC is checked and a corrupt one skipped,
    logged). Raises :class:`BlockLogError` if the file is not an
    ``audio-blocks`` record file or a payload is not :data:`BLOCK_STRUCT`-sized.
    """
    path = Path(path)
    with RecordReader(path) as reader:
        kind = reader.kind
    if kind != BLOCK_LOG_KIND:
        raise BlockLogError(f"{path}: record kind is {kind!r}, not {BLOCK_LOG_KIND!r}")
    idx = read_index(path, verify_crc=True, resync=True)  # a bad record (flipped bit) costs itself, never a wrong value
    n = len(idx.offset)
    out = np.zeros(n, BLOCK_DTYPE)
    if n == 0:
        return out
    bad = np.flatnonzero(idx.length != BLOCK_STRUCT.itemsize)
    if len(bad):
        raise BlockLogError(
            f"{path}: record at byte {int(idx.offset[bad[0]])} has a {int(idx.length[bad[0]])}-byte payload, "
            f"expected {BLOCK_STRUCT.itemsize}"
        )
    raw = np.fromfile(path, dtype=np.uint8)
    starts = idx.offset + RECORD_HEADER_SIZE
    gathered = raw[starts[:, None] + np.arange(BLOCK_STRUCT.itemsize)]
    payload = np.ascontiguousarray(gathered).view(BLOCK_STRUCT).reshape(n)
    for name in BLOCK_STRUCT.names:
        out[name] = payload[name]
    out["recv_ns"] = idx.recv_ns
    out["wall_ns"] = idx.wall_ns
    return out
