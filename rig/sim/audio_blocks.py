"""What the simulated audio backends did with each block: ground truth and the dropped-block fault.

Both backends (:class:`rig.sim.inproc_audio.InProcessInputStream`, in-process, and
:class:`rig.sim.jack_backend.JackHeadsets`, a real JACK client) record a :class:`BlockTruth`
per block of the timeline and decide which blocks an emulated overflow loses with one
:class:`DropPolicy`::

    >>> drop = DropPolicy({3})
    >>> [drop(b) for b in range(5)]
    [False, False, False, True, False]
"""

from __future__ import annotations

import collections
import math
from collections.abc import Collection, Iterable
from dataclasses import dataclass

import numpy as np

from rig.sim.counter_random import stream_key, uniform

__all__ = ["BlockTruth", "DropPolicy", "FINGERPRINT_SAMPLES", "fingerprint"]


@dataclass(frozen=True, slots=True)
class BlockTruth:
    """What really happened to one block of the audio timeline (ground truth).

    ``block`` counts blocks of the timeline from the stream's start; ``first_sample``
    is the signal's (ADC's) sample index of the block's first sample and
    ``genlock_time`` its genlock time; ``dropped`` blocks never reached the
    recorder. ``device_frame`` is the device's own frame counter where the block
    was (or would have been) delivered (JACK's frame time; ``None`` in-process) and
    ``host_ns`` the master clock's host time (``time.perf_counter_ns`` domain) of
    the first sample. ``fingerprint`` is the first :data:`FINGERPRINT_SAMPLES` samples of
    the first channel as played (``None`` for a dropped block): a judge finds every block
    in a recording by its content, without the recorder's own logs.
    """

    block: int
    first_sample: int
    frames: int
    genlock_time: float
    dropped: bool
    host_ns: int | None = None
    device_frame: int | None = None
    fingerprint: tuple[float, ...] | None = None


#: How many samples of a played block its :class:`BlockTruth` keeps to be found again by content.
FINGERPRINT_SAMPLES = 16


def fingerprint(data: np.ndarray) -> tuple[float, ...]:
    """The fingerprint of a played block ``(frames, channels)``: its first samples of channel 0."""
    return tuple(float(v) for v in data[:FINGERPRINT_SAMPLES, 0])


class DropPolicy:
    """Which blocks an emulated overflow loses: block indices, a probability, or the blocks holding given samples.

    ``DropPolicy({3, 10})`` drops blocks 3 and 10; ``DropPolicy(0.01, seed=5)`` drops each
    block with probability 1 %, decided by a hash of (seed, block) so the choice does not
    depend on timing or on the order of questions; ``at_samples`` drops the block that
    holds each of those (signal) sample indices — what ``drop_at`` (genlock seconds)
    of the backends becomes. ``add(b)`` schedules one more block.
    """

    def __init__(
        self, drop_blocks: Collection[int] | float | None = None, seed: int = 0, at_samples: Iterable[float] = ()
    ):
        self._blocks: set[int] = set()
        self._p = 0.0
        if drop_blocks is None:
            pass
        elif isinstance(drop_blocks, float | int) and not isinstance(drop_blocks, bool):
            if not 0.0 <= float(drop_blocks) <= 1.0:
                raise ValueError(f"a drop probability must be in [0, 1], got {drop_blocks!r}")
            self._p = float(drop_blocks)
        else:
            self._blocks = {int(b) for b in drop_blocks}
        self._at = collections.deque(sorted(int(math.floor(s)) for s in at_samples))
        self._key = stream_key(0xD40B, seed)

    def add(self, block: int) -> None:
        self._blocks.add(int(block))

    def __call__(self, block: int, first_sample: int | None = None, frames: int = 0) -> bool:
        """Whether ``block`` (holding samples ``first_sample …`` + ``frames``) is lost.

        Call once per block, in order.
        """
        hit = block in self._blocks
        if self._at and first_sample is not None:
            end = first_sample + frames
            while self._at and self._at[0] < end:  # times already past when the stream started are skipped
                hit |= self._at.popleft() >= first_sample
        if hit or self._p <= 0.0:
            return hit
        return bool(uniform(self._key, np.array([block]))[0] < self._p)

    def __repr__(self) -> str:
        return f"DropPolicy(blocks={sorted(self._blocks)}, p={self._p}, at_samples={list(self._at)})"
