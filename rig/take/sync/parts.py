"""The audio between flagged discontinuities: parts of the block log, each with its line to host time.

A *part* is the audio between two flags of the block log (an input overflow, a recorder
restart): no flag inside, though samples may still be lost unflagged. Its line from recorded
sample to host time lies under the callbacks' times; where the audio's clock bends away from
it (a word clock lost), the callbacks' running floor is kept as a curve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.timebase import robust

from .inputs import BOX_UNLOCKED_S, AudioLog

FLOOR_WINDOW_S = 4.0  # the running floor of the audio callbacks' lateness, where it bends off its line


@dataclass
class AudioPart:
    """Audio blocks between two flagged discontinuities: no flag inside (samples may still be lost unflagged)."""

    first_sample: int
    stop_sample: int
    host_fit: robust.LineFit  # recorded sample → host ns, under the callback times
    flagged_start: bool  # a discontinuity flag (overflow, restart) opens this part
    blocks: slice
    # (host ns, sample) under the callbacks where they bend off the line
    curve: tuple[np.ndarray, np.ndarray] | None = None
    # frames of its first and last blocks (next to a flag, those may hold a damaged or repeated buffer)
    first_block: int = 0
    last_block: int = 0

    def inner(self, lo: float, hi: float, at_start: bool, at_end: bool) -> tuple[float, float]:
        """``(lo, hi)`` kept off the blocks next to the flags that bound the part (``at_start``/``at_end``: there
        is one)."""
        if at_start:
            lo = max(lo, float(self.first_sample + self.first_block))
        if at_end:
            hi = min(hi, float(self.stop_sample - self.last_block))
        return lo, hi

    def sample_at(self, host_ns: np.ndarray) -> np.ndarray:
        """The recorded sample captured at host time ``host_ns``: on the line, or on the floor curve where the audio's
        clock bent away from it (a word clock lost: a free crystal against the host's)."""
        if self.curve is None:
            return np.asarray(self.host_fit.inverse(host_ns), dtype=np.float64)
        hosts, samples = self.curve
        out = np.interp(host_ns, hosts, samples)
        slope = 1.0 / self.host_fit.slope
        return (
            out
            + np.where(host_ns < hosts[0], (host_ns - hosts[0]) * slope, 0.0)
            + np.where(host_ns > hosts[-1], (host_ns - hosts[-1]) * slope, 0.0)
        )


def _floor_curve(
    ends: np.ndarray, host: np.ndarray, fit: robust.LineFit, sample_rate: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """The callbacks' floor as a curve (host ns, sample) when it bends off the line by more than :data:`BOX_UNLOCKED_S`.

    Each block's lateness over the line, its running low quantile over :data:`FLOOR_WINDOW_S`
    of blocks: a kink (the audio's clock let go of the genlock, so it runs on a crystal of its
    own against the host's) shows as a floor that walks away; a locked one stays flat and the
    line is kept (it is the better estimate then).
    """
    n = len(ends)
    per_s = n / max((ends[-1] - ends[0]) / sample_rate, 1e-9)
    width = int(FLOOR_WINDOW_S * per_s) | 1
    if n < 3 * width:
        return None
    late = host - np.asarray(fit(ends), dtype=np.float64)
    from scipy.ndimage import percentile_filter

    floor = percentile_filter(late, 5, size=width, mode="nearest")
    if np.ptp(floor) * 1e-9 < BOX_UNLOCKED_S:
        return None
    floor -= np.quantile(late - floor, 0.02)  # back onto the line's own floor
    return np.asarray(fit(ends), dtype=np.float64) + floor, ends.astype(np.float64)


def audio_parts(a: AudioLog, origin_ns: int) -> list[AudioPart]:
    ends = (np.asarray(a.block_first_sample, np.int64) + np.asarray(a.block_frames, np.int64)).astype(np.float64)
    host = a.block_end_host_ns(origin_ns)
    starts = np.flatnonzero(np.asarray(a.block_overflow, bool))
    bounds = np.unique(np.r_[0, starts, len(ends)])
    parts = []
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        if b1 - b0 < 3:
            continue
        fit = robust.lower_envelope_fit(ends[b0:b1], host[b0:b1])
        frames = np.asarray(a.block_frames, np.int64)
        parts.append(
            AudioPart(
                int(a.block_first_sample[b0]),
                int(ends[b1 - 1]),
                fit,
                bool(b0 in set(starts.tolist())),
                slice(int(b0), int(b1)),
                _floor_curve(ends[b0:b1], host[b0:b1], fit, a.sample_rate),
                int(frames[b0]),
                int(frames[b1 - 1]),
            )
        )
    return parts
