"""The audio callback's only work: copy the block into preallocated memory (:class:`BlockRing`).

PortAudio (and under it JACK, whose process thread runs the callback at real-time priority)
gives the callback one period to return. A Python callback cannot be made free of the GIL,
but it can be made free of everything else: no allocation, no lock another thread holds
while it does slow work, no I/O, no logging. The ring is written by the callback only and
read by one consumer thread only; the counters that pass between them are Python ints whose
reads and writes are atomic under the GIL, and the producer publishes a block (``written``)
only after its samples and its row are in place::

    ring = BlockRing(channels=3, seconds=8.0, sample_rate=48_000)
    # in the callback:
    if not ring.put(indata, columns, first, adc, current, host_ns, flags):
        ...                                    # full: the block is lost (and counted, see below)
    # in the consumer:
    for row, block in ring.drain():           # block: a copy (float32, frames × channels)
        ...

A full ring (the consumer has fallen ``seconds`` behind: a disk that stalls, a starved
process) loses the block the way an interface's own overflow does: the block is not stored,
its samples are not counted, and the next stored block carries ``INPUT_OVERFLOW`` and
:data:`RING_OVERRUN` in its flags, so the sync map treats it as the flagged gap it is.

:class:`CallbackTimes` keeps what the consumer learns about the callback from the rows: how
long each callback ran (a log2 histogram), how late it started against the sample clock,
how deep the ring got, and how long a block waited until it was on disk.
"""

from __future__ import annotations

import collections
import time

import numpy as np

from rig.audio.blocklog import INPUT_OVERFLOW

__all__ = ["BlockRing", "CallbackTimes", "RING_OVERRUN", "ROW_DTYPE"]

#: Set (with INPUT_OVERFLOW) on the first block stored after blocks were lost to a full ring;
#: outside PortAudio's flag bits (``paInputUnderflow`` … ``paPrimingOutput`` are 0x1–0x10).
RING_OVERRUN = 0x100

ROW_DTYPE = np.dtype(
    [
        ("first_sample", "<i8"),
        ("frames", "<i4"),
        ("offset", "<i8"),
        ("adc_time", "<f8"),
        ("current_time", "<f8"),
        ("host_ns", "<i8"),
        ("callback_ns", "<i8"),
        ("flags", "<u4"),
    ]
)


class BlockRing:
    """Samples of ``seconds`` and up to ``max_blocks`` block rows, preallocated; one producer, one consumer."""

    def __init__(
        self, channels: int, seconds: float, sample_rate: int, *, max_blocks: int = 4096, dtype: str = "float32"
    ) -> None:
        self.capacity = max(1, int(round(seconds * sample_rate)))
        self.samples = np.zeros((self.capacity, channels), dtype)
        self.rows = np.zeros(max_blocks, ROW_DTYPE)
        self.max_blocks = max_blocks
        # Producer-owned counters (the consumer only reads them) ...
        self.written_blocks = 0
        self.written_frames = 0
        self.overruns = 0  # blocks lost because the ring was full
        self._pending_flags = 0
        # ... and consumer-owned ones (the producer only reads them).
        self.read_blocks = 0
        self.read_frames = 0

    @property
    def depth(self) -> int:
        """Blocks stored and not yet drained."""
        return self.written_blocks - self.read_blocks

    @property
    def depth_frames(self) -> int:
        return self.written_frames - self.read_frames

    def put(
        self,
        indata: np.ndarray,
        columns: np.ndarray | None,
        first_sample: int,
        adc_time: float,
        current_time: float,
        host_ns: int,
        flags: int,
    ) -> bool:
        """Store one block (the callback's side); False when the ring is full and the block is lost.

        ``columns``: the stream columns to keep (``None``: all of them, in order).
        """
        frames = len(indata)
        if (
            self.written_frames - self.read_frames + frames > self.capacity
            or self.written_blocks - self.read_blocks >= self.max_blocks
        ):
            self.overruns += 1
            self._pending_flags = INPUT_OVERFLOW | RING_OVERRUN
            return False
        offset = self.written_frames % self.capacity
        head = min(frames, self.capacity - offset)
        if columns is None:
            self.samples[offset : offset + head] = indata[:head]
            if head < frames:
                self.samples[: frames - head] = indata[head:]
        else:
            for k, c in enumerate(columns):  # column by column: basic slices, no fancy-index copy
                self.samples[offset : offset + head, k] = indata[:head, c]
                if head < frames:
                    self.samples[: frames - head, k] = indata[head:, c]
        row = self.rows[self.written_blocks % self.max_blocks]
        row["first_sample"] = first_sample
        row["frames"] = frames
        row["offset"] = offset
        row["adc_time"] = adc_time
        row["current_time"] = current_time
        row["host_ns"] = host_ns
        row["flags"] = flags | self._pending_flags
        self._pending_flags = 0
        row["callback_ns"] = time.perf_counter_ns() - host_ns
        self.written_frames += frames
        self.written_blocks += 1  # last: the block is published
        return True

    def drain(self, limit: int | None = None):
        """Yield ``(row, block)`` for the stored blocks, oldest first (the consumer's side).

        ``row`` is a copy of the block's :data:`ROW_DTYPE` record, ``block`` a copy of its samples;
        each block's space is given back as soon as it is copied.
        """
        end = self.written_blocks
        if limit is not None:
            end = min(end, self.read_blocks + limit)
        while self.read_blocks < end:
            row = self.rows[self.read_blocks % self.max_blocks].copy()
            frames, offset = int(row["frames"]), int(row["offset"])
            head = min(frames, self.capacity - offset)
            if head == frames:
                block = self.samples[offset : offset + frames].copy()
            else:
                block = np.concatenate([self.samples[offset:], self.samples[: frames - head]])
            self.read_frames += frames
            self.read_blocks += 1
            yield row, block


#: Histogram edges of the callback's run time, µs (log2 from 8 µs to ~0.5 s).
CALLBACK_US_EDGES = tuple(2**k for k in range(3, 20))
LATENESS_WINDOW_S = 10.0


class CallbackTimes:
    """What the rows say about the callback: run time, lateness, ring depth, time to disk.

    Lateness: a callback starts one period after its block's first sample was captured, plus
    whatever delayed it (the host API, a GIL held elsewhere, a starved core). Against the
    sample clock, ``host_ns - first_sample / rate`` is constant but for that delay; its minimum
    over the last :data:`LATENESS_WINDOW_S` (so that the interface's drift against the host's
    clock does not count) is the undelayed start, and each block's excess over it its lateness.
    A block flagged ``INPUT_OVERFLOW`` starts the window again (the lost samples moved the offset).
    """

    def __init__(self, sample_rate: int) -> None:
        self.sample_rate = sample_rate
        self.reset()

    def reset(self) -> None:
        self.blocks = 0
        self.callback_counts = [0] * (len(CALLBACK_US_EDGES) + 1)
        self.callback_max_ns = 0
        self.lateness_max_ns = 0
        self.depth_max = 0
        self.depth_max_frames = 0
        self.to_disk_max_ns = 0
        self._min: collections.deque[tuple[int, int]] = collections.deque()  # monotonic deque of (host_ns, offset)

    def add(self, row: np.void, depth: int, depth_frames: int) -> int:
        """Account for one drained row; its lateness (ns)."""
        self.blocks += 1
        cb = int(row["callback_ns"])
        self.callback_max_ns = max(self.callback_max_ns, cb)
        us = cb / 1000.0
        i = 0
        while i < len(CALLBACK_US_EDGES) and us >= CALLBACK_US_EDGES[i]:
            i += 1
        self.callback_counts[i] += 1
        self.depth_max = max(self.depth_max, depth)
        self.depth_max_frames = max(self.depth_max_frames, depth_frames)
        host_ns = int(row["host_ns"])
        offset = host_ns - int(int(row["first_sample"]) * 1_000_000_000 // self.sample_rate)
        if int(row["flags"]) & INPUT_OVERFLOW:  # samples were lost before it: the sample clock starts again
            self._min.clear()
        while self._min and self._min[-1][1] >= offset:
            self._min.pop()
        self._min.append((host_ns, offset))
        while self._min[0][0] < host_ns - LATENESS_WINDOW_S * 1e9:
            self._min.popleft()
        late = offset - self._min[0][1]
        self.lateness_max_ns = max(self.lateness_max_ns, late)
        return late

    def written(self, host_ns: int) -> None:
        """A block that the callback stored at ``host_ns`` is on disk now."""
        self.to_disk_max_ns = max(self.to_disk_max_ns, time.perf_counter_ns() - host_ns)

    def summary(self) -> dict:
        """JSON-ready figures: ``callback_max_us``, ``callback_us_histogram`` ({"<8": n, "8-16": n, …}), …"""
        labels = [f"<{CALLBACK_US_EDGES[0]}"]
        labels += [f"{a}-{b}" for a, b in zip(CALLBACK_US_EDGES, CALLBACK_US_EDGES[1:])]
        labels += [f">={CALLBACK_US_EDGES[-1]}"]
        return {
            "blocks": self.blocks,
            "callback_max_us": round(self.callback_max_ns / 1000.0, 1),
            "callback_us_histogram": {lab: n for lab, n in zip(labels, self.callback_counts) if n},
            "lateness_max_ms": round(self.lateness_max_ns / 1e6, 3),
            "ring_high_water_blocks": self.depth_max,
            "ring_high_water_s": round(self.depth_max_frames / self.sample_rate, 4),
            "to_disk_max_ms": round(self.to_disk_max_ns / 1e6, 3),
        }
