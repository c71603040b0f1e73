"""Pulse edges on an audio sync channel, to a small fraction of a sample.

The genlock reference pulse (an eSync 2 output, one pulse per exposure) is recorded on a
spare channel of the audio interface, through the same converter as the microphones.
Its leading edges, located by linearly interpolated threshold crossings, place the
mocap frames on the audio sample axis (``../shared/reference/sync-and-recording.md``
§3.4): about 0.01 sample on a clean edge a few samples wide.

Batch, over a whole recording::

    >>> import numpy as np
    >>> x = np.zeros(48_000)
    >>> for start in (1000.25, 1533.5833, 2066.9167):          # three 1 ms pulses
    ...     n = np.arange(len(x))
    ...     x += 0.5 * ((n >= start) & (n < start + 48))
    >>> edges = find_edges(x, sample_rate=48_000)
    >>> np.round(edges, 2)                                      # half-way up each step
    array([1000.5, 1533.5, 2066.5])

(A rectangular step has no sub-sample information: the crossing of half its height is
half-way between the last low and the first high sample. A band-limited edge, as a
converter delivers it, spans a few samples and gives its position to ~0.01 sample.)

Streaming, block by block as a recorder reads them (positions in the caller's own
sample count; an edge that straddles two blocks is reported once)::

    >>> det = EdgeDetector(48_000)
    >>> found = [det.feed(x[i:i + 1000], first_sample=i) for i in range(0, len(x), 1000)]
    >>> bool(np.array_equal(np.concatenate(found + [det.flush()]), edges))
    True
    >>> det.stats.count, det.stats.polarity
    (3, 1)

:func:`rig.pulse.train.check_pulse_train` then checks the train against its nominal spacing.

How an edge is found
====================

1. **Coarse levels.** The block is cut into chunks of 32 samples; each chunk gets a
   high and a low envelope from the chunk maxima/minima over ``window`` seconds before
   *and* (separately) after it, each window also covering the neighbouring chunk, and
   the smaller of the two level ranges: ``high = min(max_past, max_future)``,
   ``low = max(min_past, min_future)``. Around a rising edge both windows hold the
   edge's own pulse top and the baseline before it, whatever the pulse rate; across a
   gain step one of the two windows lies wholly on the new level, so the threshold
   follows the step at once instead of ``window`` seconds later. DC offsets and the
   baseline shift of AC coupling (a one-pole high-pass moves the baseline by
   −duty·amplitude and makes the tops droop) drop out because the threshold sits
   between measured levels, never at a fixed value.
2. **Gate.** A chunk whose level range is below ``min_snr`` × the noise rms (the lower
   quartile of the standard deviations within chunks, so the chunks holding edges do not count) or below
   ``min_amplitude`` holds no pulses: no edge is looked for there. An unplugged input
   thus gives no phantom edges.
3. **Comparator with hysteresis.** A sample is *high* above ``mid + h·range`` and *low*
   below ``mid − h·range`` (``h`` = ``hysteresis``, 0.25 by default); an edge candidate
   is a run of low samples followed by a run of high ones. The comparator's state is
   carried from block to block.
4. **Shape.** A candidate that takes longer than ``max_rise`` to go from low to high is
   not a pulse edge (mains hum, a slow drift) and is rejected (counted in
   :attr:`EdgeStats.rejected_slow`).
5. **Step.** The local low level (mean of ``level_samples`` samples just before the edge,
   those below the coarse midpoint) and high level (just after it, above) must differ by
   at least half the level range around the edge: a pulse's step is nearly all of it, an
   excursion of noise a small part (rejected, :attr:`EdgeStats.rejected_shape`).
6. **Fine threshold and crossing.** The local levels give the threshold of that edge,
   half-way between them (or the caller's fixed ``threshold``); the position
   is the last upward crossing of it, linearly interpolated between the two samples
   that straddle it. Its precision is then set by the noise over the edge's slope, not
   by the envelopes.

Everything is vectorised over processing blocks of ``block`` seconds (1 s) laid on a
grid anchored at the stream's first sample, so batch and streaming runs do the very same
arithmetic and give bit-identical positions for any partition of the input into blocks.
A block is processed once ``window`` (+ a few samples) of the next one has arrived, so the
streaming detector lags its input by ``block + window`` at most.

Polarity: ``polarity=+1`` looks for rising edges, ``-1`` for falling ones (an
active-low pulse), ``"auto"`` decides from the first block that holds pulses, assuming
pulses shorter than half the period (the baseline is the level where the signal spends
most of its time). With ``+1`` a signal that is high most of the time is reported
(:attr:`EdgeStats.duty_cycle` > 0.5, and a log warning): its rising edges would be the
trailing ones.
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = [
    "EdgeDetector",
    "EdgeStats",
    "find_edges",
]

log = logging.getLogger(__name__)

_CHUNK = 32  # samples per envelope chunk
_EXTEND = 1  # samples searched beyond the comparator's low/high samples for the crossing
# Lower quartile of the standard deviation (ddof=0) of _CHUNK white Gaussian samples of unit rms,
# sqrt(chi2(_CHUNK - 1).ppf(0.25) / _CHUNK): the noise estimate is then unbiased for white noise.
_CHI_Q25 = 0.8907535312778765
# An edge's step (local high - low level) must be at least this fraction of the level range
# around it: a real pulse's step is nearly all of it, a noise excursion a small part.
_MIN_STEP = 0.5


@dataclass(frozen=True)
class EdgeStats:
    """What an :class:`EdgeDetector` has seen so far (levels in the input's units, e.g. full scale = 1).

    ``count``: edges reported. ``amplitude``: median pulse height (local high − low level at
    the edges; NaN before the first edge), with ``amplitude_min``/``amplitude_max`` the
    extremes of the per-second medians (a gain change shows as a spread). ``noise``: median
    rms noise estimate. ``polarity``: +1 rising edges, −1 falling edges, 0 undecided
    (``"auto"`` before any pulse). ``duty_cycle``: fraction of the time spent above the
    threshold where pulses are present (NaN if none). ``samples``: samples processed;
    ``pulse_samples``: those in stretches holding pulses. ``largest_range``: the largest
    level range seen in a window (peak-to-peak; for an unplugged input, the noise's).
    ``rejected_slow``: low→high transitions too slow for a pulse edge (hum, drift);
    ``rejected_close``: edges dropped by ``min_separation``; ``rejected_shape``: candidates
    without a clean crossing; ``truncated``: edges cut by the start or end of a segment
    (their levels are not all there; never reported). ``gaps``: discontinuities in the fed sample numbers (each
    restarts the comparator).
    """

    count: int = 0
    amplitude: float = math.nan
    amplitude_min: float = math.nan
    amplitude_max: float = math.nan
    noise: float = math.nan
    polarity: int = 0
    duty_cycle: float = math.nan
    samples: int = 0
    pulse_samples: int = 0
    largest_range: float = 0.0
    rejected_slow: int = 0
    rejected_close: int = 0
    rejected_shape: int = 0
    truncated: int = 0
    gaps: int = 0

    @property
    def snr(self) -> float:
        """Pulse amplitude over noise rms (NaN if either is unknown)."""
        if not (self.amplitude > 0 and self.noise > 0):
            return math.nan
        return self.amplitude / self.noise

    @property
    def pulse_fraction(self) -> float:
        """Fraction of the processed samples that lie in stretches holding pulses."""
        return self.pulse_samples / self.samples if self.samples else 0.0


def _seconds_to_samples(value: float, sample_rate: float, what: str, minimum: float = 0.0) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value)):
        raise ValueError(f"{what} must be a finite number of seconds, got {value!r}")
    n = float(value) * sample_rate
    if n < minimum:
        raise ValueError(f"{what} = {value!r} s is less than {minimum:g} samples at {sample_rate:g} Hz")
    return n


class EdgeDetector:
    """Streaming leading-edge detector for a sync pulse channel (module docstring: the method).

    ``sample_rate`` (Hz) converts the time parameters, all in seconds:

    ``threshold``: a fixed crossing level in input units, or ``None`` (default) for the
    adaptive one, half-way between the local low and high levels of each edge.
    ``hysteresis``: half-width of the comparator's dead band as a fraction of the local
    level range, in (0, 0.5); default 0.25 (low below 25 %, high above 75 %). With a fixed
    threshold the band reaches the fraction 2·hysteresis of the way to each level.
    ``min_separation``: an edge closer than this to the previous reported edge is dropped
    (ringing, a bouncing contact); ``None`` (default): no limit beyond the hysteresis.
    ``polarity``: +1, −1 or ``"auto"``. ``window``: envelope window on each side, seconds
    (0.05). ``max_rise``: the slowest low→high transition accepted as an edge (0.5 ms).
    ``level_samples``: samples averaged for each edge's local levels (8). ``min_snr``:
    level range over noise rms below which a stretch holds no pulses (20). ``min_amplitude``:
    the same as an absolute level range (1e-3, −60 dBFS). ``block``: processing block,
    seconds (1.0).

    :meth:`feed` takes blocks in order, each with the sample number of its first sample,
    and returns the edges it could settle (float64 absolute positions, ascending);
    :meth:`flush` returns the rest at the end. A block that does not start where the
    previous one ended (dropped samples) ends the current segment: the detector flushes,
    restarts its comparator at the new position and counts a gap; a block that overlaps
    the previous one raises :class:`ValueError`.
    """

    def __init__(
        self,
        sample_rate: float,
        *,
        threshold: float | None = None,
        hysteresis: float | None = None,
        min_separation: float | None = None,
        polarity: int | str = 1,
        window: float = 0.05,
        max_rise: float = 0.5e-3,
        level_samples: int = 8,
        min_snr: float = 20.0,
        min_amplitude: float = 1e-3,
        block: float = 1.0,
    ):
        if not (isinstance(sample_rate, int | float) and math.isfinite(sample_rate) and sample_rate > 0):
            raise ValueError(f"sample_rate must be a positive number of Hz, got {sample_rate!r}")
        self.sample_rate = float(sample_rate)
        if threshold is not None and not math.isfinite(threshold):
            raise ValueError(f"threshold must be finite or None, got {threshold!r}")
        self.threshold = None if threshold is None else float(threshold)
        h = 0.25 if hysteresis is None else hysteresis
        if not (isinstance(h, int | float) and 0.0 < h < 0.5):
            raise ValueError(f"hysteresis is a fraction of the level range in (0, 0.5), got {hysteresis!r}")
        self.hysteresis = float(h)
        self.min_separation = (
            None if min_separation is None else _seconds_to_samples(min_separation, self.sample_rate, "min_separation")
        )
        if polarity not in (1, -1, "auto"):
            raise ValueError(f"polarity must be +1, -1 or 'auto', got {polarity!r}")
        self.polarity = polarity
        self._sign = 0 if polarity == "auto" else int(polarity)
        self._window = max(1, math.ceil(_seconds_to_samples(window, self.sample_rate, "window", 2 * _CHUNK) / _CHUNK))
        self._max_rise = math.ceil(_seconds_to_samples(max_rise, self.sample_rate, "max_rise", 1.0))
        if not (isinstance(level_samples, int) and 1 <= level_samples <= 1024):
            raise ValueError(f"level_samples must be an int in [1, 1024], got {level_samples!r}")
        self._m = level_samples
        if not (min_snr > 0 and math.isfinite(min_snr)):
            raise ValueError(f"min_snr must be positive, got {min_snr!r}")
        self.min_snr = float(min_snr)
        if not (min_amplitude >= 0 and math.isfinite(min_amplitude)):
            raise ValueError(f"min_amplitude must be >= 0, got {min_amplitude!r}")
        self.min_amplitude = float(min_amplitude)
        self._B = max(1, round(_seconds_to_samples(block, self.sample_rate, "block", 1.0) / _CHUNK)) * _CHUNK
        # Context kept before a block and awaited after it: the envelope windows (K chunks plus
        # the neighbour) and the samples an edge's levels and crossing need.
        reach = self._max_rise + (self._max_rise + 1) // 2 + 2 + self._m + _EXTEND + 2
        self._P = ((self._window + 1) * _CHUNK) + _CHUNK * math.ceil(reach / _CHUNK)
        self._F = self._P
        self._reset_counters()
        self._new_segment(None)

    # ------------------------------------------------------------------ public

    def feed(self, block: np.ndarray, first_sample: int) -> np.ndarray:
        """Take the next ``block`` (1-D samples) starting at absolute sample ``first_sample``; return settled edges."""
        x = np.asarray(block)
        if x.ndim != 1:
            raise ValueError(f"feed takes a 1-D block of samples (one channel), got shape {x.shape}")
        if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
            raise TypeError(f"samples must be real numbers, got dtype {x.dtype}")
        first_sample = int(first_sample)
        out: list[np.ndarray] = []
        if self._seg_start is None:
            self._new_segment(first_sample)
        elif first_sample != self._end:
            if first_sample < self._end:
                raise ValueError(
                    f"block at sample {first_sample} overlaps the previous one (which ended at {self._end}); "
                    "blocks must come in order"
                )
            log.warning(
                "sync channel: %d samples missing before sample %d; edge detection restarts there",
                first_sample - self._end,
                first_sample,
            )
            self._gaps += 1
            out.append(self.flush())
            self._new_segment(first_sample)
        if len(x):
            self._pending.append(x)  # converted to float64 a block at a time, in _take
            self._end += len(x)
        while self._end >= self._done + self._B + self._F:
            out.append(self._step(self._done + self._B))
        return _concat(out)

    def flush(self) -> np.ndarray:
        """Settle and return the edges left in the buffer (the input ended); the next feed starts a new segment."""
        out = []
        while self._done < self._end:
            out.append(self._step(min(self._done + self._B, self._end)))
        self._new_segment(None)
        return _concat(out)

    @property
    def stats(self) -> EdgeStats:
        """A snapshot of what has been seen so far (:class:`EdgeStats`)."""
        amps = np.asarray(self._block_amp)
        noise = np.asarray(self._block_noise)
        return EdgeStats(
            count=self._count,
            amplitude=float(np.median(amps)) if len(amps) else math.nan,
            amplitude_min=float(amps.min()) if len(amps) else math.nan,
            amplitude_max=float(amps.max()) if len(amps) else math.nan,
            noise=float(np.median(noise)) if len(noise) else math.nan,
            polarity=self._sign,
            duty_cycle=self._high_samples / self._pulse_samples if self._pulse_samples else math.nan,
            samples=self._samples,
            pulse_samples=self._pulse_samples,
            largest_range=self._largest_range,
            rejected_slow=self._rejected_slow,
            rejected_close=self._rejected_close,
            rejected_shape=self._rejected_shape,
            truncated=self._truncated,
            gaps=self._gaps,
        )

    # ------------------------------------------------------------------ state

    def _reset_counters(self) -> None:
        self._count = 0
        self._samples = 0
        self._pulse_samples = 0
        self._high_samples = 0
        self._largest_range = 0.0
        self._rejected_slow = self._rejected_close = self._rejected_shape = 0
        self._truncated = 0
        self._gaps = 0
        self._block_amp: list[float] = []
        self._block_noise: list[float] = []
        self._last_edge = -math.inf
        self._warned_duty = False
        self._had_pulses: bool | None = None

    def _new_segment(self, start: int | None) -> None:
        self._seg_start = start
        self._done = start if start is not None else 0  # processed up to here (absolute)
        self._end = self._done  # samples received up to here
        self._tail = np.zeros(0)  # float64 samples [self._tail_start, self._tail_start + len)
        self._tail_start = self._done
        self._pending: collections.deque[np.ndarray] = collections.deque()  # as fed, after the tail
        self._carry: tuple[int, int] | None = None  # (class, absolute end) of the last non-neutral run

    def _take(self, s1: int) -> tuple[np.ndarray, int]:
        """The tail extended with pending samples up to absolute ``s1`` (float64), and its start."""
        need = s1 - (self._tail_start + len(self._tail))
        parts = [self._tail]
        while need > 0:
            arr = self._pending.popleft()
            if len(arr) > need:
                self._pending.appendleft(arr[need:])
                arr = arr[:need]
            parts.append(arr.astype(np.float64, copy=False))
            need -= len(arr)
        if len(parts) > 1:
            self._tail = np.concatenate(parts)
        return self._tail, self._tail_start

    # ------------------------------------------------------------------ the work

    def _step(self, b: int) -> np.ndarray:
        """Process the owned range [self._done, b) and advance."""
        a = self._done
        s0 = max(self._seg_start, a - self._P)
        s1 = min(self._end, b + self._F)
        buf, buf_start = self._take(s1)
        y = buf[s0 - buf_start : s1 - buf_start]
        edges = self._process(y, s0, a, b)
        self._done = b
        keep_from = max(self._seg_start, b - self._P)
        self._tail = buf[keep_from - buf_start :]
        self._tail_start = keep_from
        return edges

    def _process(self, y: np.ndarray, s0: int, a: int, b: int) -> np.ndarray:
        C, K = _CHUNK, self._window
        n = len(y)
        lo_a, hi_a = a - s0, b - s0  # owned range within y
        self._samples += b - a
        # Chunk extrema over all of y (s0 is chunk-aligned with the segment; pad the last chunk).
        nc = -(-n // C)
        yp = y if nc * C == n else np.concatenate([y, np.full(nc * C - n, y[-1])])
        chunks = yp.reshape(nc, C)
        cmax, cmin = chunks.max(axis=1), chunks.min(axis=1)
        # Noise: the lower quartile of the standard deviations within chunks, over the chunks up to
        # the block's end (those holding an edge, even half of them at high pulse rates, do not move
        # it; the past context keeps a short last block's estimate sound). Scaled so that white
        # Gaussian noise gives its rms. Noise below ~1 kHz is underestimated; the rise-time and step
        # checks keep it from making edges.
        full = chunks[: max(1, hi_a // C)]
        noise = float(np.percentile(full.std(axis=1), 25.0)) / _CHI_Q25
        self._block_noise.append(noise)
        # Past window: chunks c-K .. c+1; future: c-1 .. c+K (truncated at the ends of y).
        pad_max = np.concatenate([np.full(K, -np.inf), cmax, np.full(K, -np.inf)])
        pad_min = np.concatenate([np.full(K, np.inf), cmin, np.full(K, np.inf)])
        win_max = sliding_window_view(pad_max, K + 2).max(axis=1)  # window starting at chunk i-K
        win_min = sliding_window_view(pad_min, K + 2).min(axis=1)
        # win_*[i] covers chunks i-K .. i+1 (past window of chunk i); the future window of chunk c
        # is chunks c-1 .. c+K = win_*[c+K-1].
        c_own0, c_own1 = lo_a // C, -(-hi_a // C)
        cs = np.arange(c_own0, c_own1)
        past_max, fut_max = win_max[cs], win_max[np.minimum(cs + K - 1, len(win_max) - 1)]
        past_min, fut_min = win_min[cs], win_min[np.minimum(cs + K - 1, len(win_min) - 1)]
        if self._sign == 0:
            self._decide_polarity(y[lo_a:hi_a], cs, C, lo_a, past_max, fut_max, past_min, fut_min, noise)
        if self._sign < 0:  # falling edges: the same search on the negated signal
            y = -y
            past_max, fut_max, past_min, fut_min = -past_min, -fut_min, -past_max, -fut_max
        high = np.minimum(past_max, fut_max)
        low = np.maximum(past_min, fut_min)
        rng = high - low
        if len(rng):
            self._largest_range = max(self._largest_range, float(rng.max()))
        floor = max(self.min_snr * noise if math.isfinite(noise) else 0.0, self.min_amplitude, 1e-12)
        valid = rng > floor
        if self.threshold is None:
            mid = 0.5 * (high + low)
        else:
            mid = np.full(len(cs), self.threshold * (1.0 if self._sign >= 0 else -1.0))
        # The dead band takes the fraction 2h of the way from the threshold to each level (±h·range
        # for the midpoint); a fixed threshold outside the levels finds nothing there.
        band_hi = mid + 2.0 * self.hysteresis * (high - mid)
        band_lo = mid - 2.0 * self.hysteresis * (mid - low)
        valid &= (mid > low) & (mid < high)
        # Per-sample comparator levels over the owned range.
        first = lo_a - c_own0 * C
        no = hi_a - lo_a
        rep = lambda v: np.repeat(v, C)[first : first + no]
        yo = y[lo_a:hi_a]
        mid_s, valid_s = rep(mid), rep(valid)
        cls = (yo > rep(band_hi)).astype(np.int8) - (yo < rep(band_lo)).astype(np.int8)
        cls[~valid_s] = -2
        pulse_here = int(valid_s.sum())
        self._pulse_samples += pulse_here
        self._high_samples += int(((yo > mid_s) & valid_s).sum())
        self._check_duty()
        # Runs of constant class; drop the neutral ones; rising = a low run followed by a high run.
        ch = np.flatnonzero(cls[1:] != cls[:-1]) + 1
        starts = np.concatenate([[0], ch])
        ends = np.concatenate([ch - 1, [no - 1]])
        vals = cls[starts]
        keep = vals != 0
        starts, ends, vals = starts[keep] + a, ends[keep] + a, vals[keep].astype(np.int64)
        if self._carry is not None:
            starts = np.concatenate([[self._carry[1]], starts])
            ends = np.concatenate([[self._carry[1]], ends])
            vals = np.concatenate([[self._carry[0]], vals])
        if len(vals):
            self._carry = (int(vals[-1]), int(ends[-1]))
        rise = np.flatnonzero((vals[:-1] == -1) & (vals[1:] == 1))
        k = starts[rise + 1]  # first high sample (absolute)
        k0 = ends[rise]  # last low sample (absolute)
        slow = (k - k0) > self._max_rise
        if slow.any():
            self._rejected_slow += int(slow.sum())
            k, k0 = k[~slow], k0[~slow]
        edges, amps = self._refine(y, s0, k, k0, mid_s[k - a], low, high, (k - a + first) // C)
        edges, amps = self._separate(edges, amps)
        self._count += len(edges)
        if len(amps):
            self._block_amp.append(float(np.median(amps)))
        self._note_presence(a, len(edges) > 0 or pulse_here > 0.5 * no)
        return edges

    def _refine(self, y, s0, k, k0, mid_k, low, high, chunk_k):
        """Sub-sample positions and heights of the candidate edges (k: first high, k0: last low; absolute)."""
        if not len(k):
            return np.zeros(0), np.zeros(0)
        n = len(y)
        m = self._m
        g = (k - k0 + 1) // 2 + 2  # guard: past the edge's ramp on either side
        ar = np.arange(m)
        # Local low level: m samples ending g before the last low sample (those below the coarse midpoint).
        il = (k0 - g - m + 1 - s0)[:, None] + ar
        ih = (k + g - s0)[:, None] + ar
        vl, okl = _gather(y, il, n)
        vh, okh = _gather(y, ih, n)
        # An edge cut by the start or end of the segment has no trustworthy levels: never reported.
        whole = okl.all(axis=1) & okh.all(axis=1) & (k0 - _EXTEND - s0 >= 0) & (k + _EXTEND - s0 < n)
        # The step check uses the plain means (a noise excursion then has no step); the threshold
        # the means of the samples on the right side of the coarse midpoint.
        step = vh.mean(axis=1) - vl.mean(axis=1)
        okl &= vl < mid_k[:, None]
        okh &= vh > mid_k[:, None]
        cl, ckh = okl.sum(axis=1), okh.sum(axis=1)
        lvl_lo = np.where(cl > 0, np.where(okl, vl, 0.0).sum(axis=1) / np.maximum(cl, 1), low[chunk_k])
        lvl_hi = np.where(ckh > 0, np.where(okh, vh, 0.0).sum(axis=1) / np.maximum(ckh, 1), high[chunk_k])
        if self.threshold is None:
            thr = 0.5 * (lvl_lo + lvl_hi)
        else:
            thr = np.full(len(k), self.threshold * (1.0 if self._sign >= 0 else -1.0))
        # The last upward crossing of thr between k0 - E and k + E.
        span = int((k - k0).max()) + 2 * _EXTEND + 1
        j0 = k0 - _EXTEND - s0
        ij = j0[:, None] + np.arange(span)
        v, ok = _gather(y, ij, n)
        ok &= ij <= (k + _EXTEND - s0)[:, None]
        t = thr[:, None]
        up = (v[:, :-1] <= t) & (v[:, 1:] > t) & ok[:, :-1] & ok[:, 1:]
        has = up.any(axis=1) & (step >= _MIN_STEP * (high[chunk_k] - low[chunk_k]))
        self._rejected_shape += int((whole & ~has).sum())
        self._truncated += int((~whole).sum())
        has &= whole
        last = span - 2 - np.argmax(up[:, ::-1], axis=1)
        rows = np.arange(len(k))
        v0, v1 = v[rows, last], v[rows, last + 1]
        pos = (j0 + last + s0).astype(np.float64) + (thr - v0) / (v1 - v0)
        return pos[has], (lvl_hi - lvl_lo)[has]

    def _separate(self, edges: np.ndarray, amps: np.ndarray):
        if not len(edges):
            return edges, amps
        if self.min_separation is not None and self.min_separation > 0:
            prev = np.concatenate([[self._last_edge], edges[:-1]])
            if np.any(edges - prev < self.min_separation):
                keep = np.zeros(len(edges), bool)
                last = self._last_edge
                for i, e in enumerate(edges):  # only reached with close edges; keeps the first of a cluster
                    if e - last >= self.min_separation:
                        keep[i] = True
                        last = e
                self._rejected_close += int((~keep).sum())
                edges, amps = edges[keep], amps[keep]
        if len(edges):
            self._last_edge = float(edges[-1])
        return edges, amps

    def _decide_polarity(self, yo, cs, C, lo_a, past_max, fut_max, past_min, fut_min, noise) -> None:
        high = np.minimum(past_max, fut_max)
        low = np.maximum(past_min, fut_min)
        rng = high - low
        floor = max(self.min_snr * noise if math.isfinite(noise) else 0.0, self.min_amplitude, 1e-12)
        valid = rng > floor
        if not valid.any():
            return
        first = lo_a - cs[0] * C
        mid_s = np.repeat(0.5 * (high + low), C)[first : first + len(yo)]
        val_s = np.repeat(valid, C)[first : first + len(yo)]
        duty = float(((yo > mid_s) & val_s).sum()) / max(1, int(val_s.sum()))
        self._sign = -1 if duty > 0.5 else 1
        log.info(
            "sync channel: pulses %s (high %.0f %% of the time); looking for %s edges",
            "active-low" if self._sign < 0 else "active-high",
            100 * duty,
            "falling" if self._sign < 0 else "rising",
        )

    def _check_duty(self) -> None:
        if self._warned_duty or self._pulse_samples < 10 * self._B:
            return
        duty = self._high_samples / self._pulse_samples
        if duty > 0.5:
            self._warned_duty = True
            log.warning(
                "sync channel: the signal is above its threshold %.0f %% of the time: the pulses look inverted, "
                "so these %s edges are probably the trailing ones (use polarity=%d or 'auto')",
                100 * duty,
                "rising" if self._sign >= 0 else "falling",
                -self._sign if self._sign else -1,
            )

    def _note_presence(self, a: int, present: bool) -> None:
        if self._had_pulses is not None and present != self._had_pulses:
            if present:
                log.info("sync channel: pulses again from about sample %d", a)
            else:
                log.warning(
                    "sync channel: no pulses from about sample %d (unplugged? level range below %g × noise)",
                    a,
                    self.min_snr,
                )
        self._had_pulses = present


def _gather(y: np.ndarray, idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    ok = (idx >= 0) & (idx < n)
    return y[np.clip(idx, 0, n - 1)], ok


def _concat(parts: list[np.ndarray]) -> np.ndarray:
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros(0, np.float64)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def find_edges(
    x: np.ndarray,
    *,
    threshold: float | None = None,
    hysteresis: float | None = None,
    min_separation: float | None = None,
    sample_rate: float = 48_000.0,
    **options,
) -> np.ndarray:
    """Leading-edge positions (float64 sample indices, ascending) of the pulses in ``x``.

    The batch form of :class:`EdgeDetector` (same parameters, same results): ``threshold``
    fixed crossing level or ``None`` (adaptive), ``hysteresis`` fraction of the level range,
    ``min_separation`` seconds, ``sample_rate`` Hz (the time parameters are in seconds);
    ``options`` are the other :class:`EdgeDetector` keywords (``polarity``, ``window``,
    ``max_rise``, ``level_samples``, ``min_snr``, ``min_amplitude``, ``block``). Use an
    :class:`EdgeDetector` to get the :class:`EdgeStats` as well.
    """
    x = np.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"find_edges takes one channel (a 1-D array), got shape {x.shape}")
    det = EdgeDetector(
        sample_rate, threshold=threshold, hysteresis=hysteresis, min_separation=min_separation, **options
    )
    return _concat([det.feed(x, 0), det.flush()])
