"""Is the word clock still locked? The pulse train's slope against the exact ratio, and its residuals' growth.

With genlock, pulse edges sit at ``phase + spacing · index`` with ``spacing``
the exact nominal ratio (1600/3 samples per pulse at 48 kHz and 90 fps). When
the audio interface loses its external clock it falls back to its own crystal
without a word, and the edges start to walk away from that line at the
crystal's error (tens of ppm: 20 ppm is 0.01 sample per pulse, a sample every
second). Two detectors watch for it, pulse by pulse:

* the slope of ``position − spacing · index`` over a sliding window of
  ``window`` edges, in ppm of the spacing: above ``threshold_ppm`` (and
  significant) the slope is off;
* a two-sided CUSUM of the residuals against the locked phase (in units of
  the edge noise σ, allowance ``cusum_k`` σ, alarm at ``cusum_h`` σ): growing
  residuals, even below the slope threshold, accumulate to an alarm.

An alarm is then explained by the better of two models on the residuals
around it: a *ramp* from some pulse on (the lock was lost: kind ``"drift"``)
or a *step* (the phase jumped: samples lost from the recording, kind
``"step"``; close those first with :func:`rig.timebase.segments.close_sample_gaps`).
The ramp's start is the onset estimate. After a drift the monitor waits for
the slope to come back within half the threshold for ``relock_windows``
window lengths; it then measures a new phase (a relock never resumes the old
phase) and watches again::

    >>> import numpy as np
    >>> from fractions import Fraction
    >>> r = Fraction(1600, 3)
    >>> k = np.arange(90 * 60)                                  # one minute of pulses at 90 Hz
    >>> rng = np.random.default_rng(0)
    >>> pos = 7.25 + float(r) * k + rng.normal(0, 0.03, k.size)
    >>> pos += np.maximum(k - 2700, 0) * float(r) * 20e-6      # 20 ppm from 30 s on
    >>> rep = detect_lock_loss(k, pos, r, pulse_rate=90)
    >>> rep.locked, abs(rep.onset_index - 2700) < 20, rep.detection_delay_s < 0.5
    (False, True, True)
    >>> [s.locked for s in rep.segments], round(rep.slope_ppm), rep.events[0].kind
    ([True, False], 20, 'drift')

:class:`LockMonitor` is the same thing fed incrementally (live status), and
:func:`detect_lock_loss` runs it over a whole take (finalize).

Noise and window: σ is measured from the first 1024 edges (``window`` if given) (robustly, from
edge-to-edge differences, so a drift does not inflate it). ``window=None``
picks the shortest window whose slope standard error is an eighth of the
threshold: at σ = 0.03 sample and 1 ppm that is 134 edges (1.5 s at 90 Hz), and
a 20 ppm drift is caught about 0.2 s after it starts.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import median_filter

from .counting import exact_multiple
from .robust import MAD_TO_SIGMA, siegel_fit
from .segments import SampleGap, close_sample_gaps

__all__ = ["LockEvent", "LockMonitor", "LockReport", "LockSegment", "detect_lock_loss"]

log = logging.getLogger(__name__)

_LOOKAHEAD = 4  # edges of look-ahead for the outlier filter (a running median of 9)


@dataclass(frozen=True)
class LockEvent:
    """Something the monitor saw: ``kind`` is ``"drift"`` (lock lost), ``"step"`` (phase jump) or ``"relock"``.

    ``onset_index`` is the pulse index where it began (estimated), ``detected_index``
    where the monitor noticed (``delay`` = the difference, in pulses;
    ``delay_s`` in seconds when the pulse rate is known). ``ppm`` is the
    slope of the drift's ramp (drift), ``step`` the size of the jump (step), in
    position units. ``by`` names the detector: ``"slope"`` or ``"cusum"``.
    """

    kind: str
    onset_index: int
    detected_index: int
    delay: int
    delay_s: float | None = None
    ppm: float = 0.0
    step: float = 0.0
    by: str = ""


@dataclass(frozen=True)
class LockSegment:
    """Pulses ``start`` ≤ index < ``stop`` in one lock state.

    ``locked`` segments have a ``phase`` (median of ``position − spacing·index``)
    and residual statistics against it; every segment has ``ppm``, its free
    (Siegel) slope's deviation from the spacing, and ``n`` edges.
    """

    start: int
    stop: int
    locked: bool
    n: int
    phase: float = float("nan")
    rms: float = float("nan")
    max_abs: float = float("nan")
    ppm: float = float("nan")
    reason: str = ""


@dataclass(frozen=True, eq=False)
class LockReport:
    """What :func:`detect_lock_loss` found.

    ``onset_index`` / ``detected_index`` / ``detection_delay`` (pulses; ``_s`` in
    seconds) describe the first loss of lock (``None`` when ``locked``);
    ``slope_ppm`` is the free slope's deviation over the first unlocked segment
    (over everything when locked). ``window_index``/``window_ppm``/``window_se_ppm``
    are the sliding-window slopes (one per window, at its last pulse).
    """

    locked: bool
    onset_index: int | None
    detected_index: int | None
    detection_delay: int | None
    detection_delay_s: float | None
    slope_ppm: float
    events: tuple[LockEvent, ...]
    segments: tuple[LockSegment, ...]
    window: int
    sigma: float
    threshold_ppm: float
    window_index: np.ndarray = field(repr=False)
    window_ppm: np.ndarray = field(repr=False)
    window_se_ppm: np.ndarray = field(repr=False)

    @property
    def unlocked_segments(self) -> list[LockSegment]:
        return [s for s in self.segments if not s.locked]


def _window_slopes(
    k: np.ndarray, e: np.ndarray, good: np.ndarray, ends: np.ndarray, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares slope of ``e`` on ``k`` (weights ``good``) and Σw(k−k̄)² for the windows ending at ``ends``.

    Running sums, in chunks re-centred on their first point so the differences
    of sums keep float64 precision (a chunk spans at most ~10⁴ pulses).
    """
    out_b = np.full(len(ends), np.nan)
    out_s = np.zeros(len(ends))
    chunk = 8192
    for c0 in range(0, len(ends), chunk):
        sel = ends[c0 : c0 + chunk]
        lo, hi = int(sel[0]) - window + 1, int(sel[-1]) + 1
        w = good[lo:hi].astype(np.float64)
        kk = (k[lo:hi] - k[lo]).astype(np.float64)
        ee = e[lo:hi] - e[lo]
        sums = [np.r_[0.0, np.cumsum(v)] for v in (w, w * kk, w * ee, w * kk * kk, w * kk * ee)]
        stop = sel - lo + 1
        start = stop - window
        sw, sk, se_, skk, ske = (c[stop] - c[start] for c in sums)
        with np.errstate(invalid="ignore", divide="ignore"):
            sxx = skk - sk * sk / sw
            sxy = ske - sk * se_ / sw
            out_b[c0 : c0 + chunk] = np.where((sw > 2) & (sxx > 0), sxy / sxx, np.nan)
        out_s[c0 : c0 + chunk] = np.where(sw > 2, sxx, 0.0)
    return out_b, out_s


def _cusum(x: np.ndarray, s0: float) -> np.ndarray:
    """One-sided CUSUM ``S_j = max(0, S_{j−1} + x_j)`` from ``S_{-1} = s0``, vectorised."""
    c = np.cumsum(x)
    floor = np.minimum.accumulate(np.r_[-s0, c])[1:]
    return c - floor


def _noise(k: np.ndarray, e: np.ndarray) -> float:
    """Robust σ of single-edge noise from edge-to-edge differences (a slow drift does not inflate it)."""
    if len(e) < 3:
        return float("nan")
    d = np.diff(e)
    dk = np.diff(k)
    one = dk == 1
    if one.sum() >= 8:
        d = d[one]
    else:
        d = d / np.sqrt(np.maximum(dk, 1))  # noise only; drift over a few pulses is negligible
    return float(MAD_TO_SIGMA * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


class LockMonitor:
    """The lock monitor, fed edges as they come (see the module docstring).

    ``spacing`` is the exact nominal ratio (position units per pulse).
    :meth:`feed` takes ``(indices, positions)`` — strictly increasing integer
    pulse indices and their edge positions on a gap-free axis — and returns
    the events it could settle; :meth:`finish` settles the rest at the end.
    ``state`` is ``"reference"`` (measuring a phase), ``"locked"`` or ``"lost"``.
    A decision waits for half a window of edges after an alarm (to tell a ramp
    from a step) and for four edges of look-ahead (outlier filter).
    """

    def __init__(
        self,
        spacing: Fraction | float,
        window: int | None = None,
        threshold_ppm: float = 1.0,
        *,
        cusum_k: float = 3.0,
        cusum_h: float = 10.0,
        z: float = 5.0,
        relock_windows: float = 2.0,
        pulse_rate: float | None = None,
        min_sigma: float | None = None,
    ):
        self._sp = Fraction(spacing) if isinstance(spacing, Fraction | int) else None
        self._s = float(spacing)
        if not self._s > 0:
            raise ValueError(f"spacing must be positive, got {spacing!r}")
        if threshold_ppm <= 0:
            raise ValueError(f"threshold_ppm must be positive, got {threshold_ppm}")
        if window is not None and window < 8:
            raise ValueError(f"window must be at least 8 edges, got {window}")
        self.threshold_ppm = float(threshold_ppm)
        self.window: int | None = None if window is None else int(window)
        self.cusum_k, self.cusum_h, self.z = float(cusum_k), float(cusum_h), float(z)
        self.relock_windows = float(relock_windows)
        self.pulse_rate = pulse_rate
        self.min_sigma = 1e-7 * self._s if min_sigma is None else float(min_sigma)
        self.sigma = float("nan")
        self.phase = float("nan")
        self.state = "reference"
        self.events: list[LockEvent] = []
        self.ppm = float("nan")  # the latest window's slope deviation
        # buffer (trimmed from the front): pulse index, residual (steps corrected), outlier flag, CUSUM+ and CUSUM−
        self._k = np.zeros(0, np.int64)
        self._e = np.zeros(0)
        self._raw = np.zeros(0)  # filled-in positions − spacing·index, as given
        self._bad = np.zeros(0, bool)
        self._up = np.zeros(0)
        self._dn = np.zeros(0)
        self._flagged = 0  # buffer positions below this have their outlier flag settled
        self._next = 0  # first buffer position not yet processed
        self._seg = 0  # buffer position where the current segment starts (clamped at 0 when trimmed)
        self._lost_at = 0
        self._good_run = 0
        self._pending: tuple[int, str] | None = None
        self._hist: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._boundaries: list[tuple[int, bool, str]] = []  # (pulse index, locked, reason) where a segment starts

    # ------------------------------------------------------------------ public

    @property
    def locked(self) -> bool:
        return self.state != "lost"

    def feed(self, indices: ArrayLike, positions: ArrayLike) -> list[LockEvent]:
        """Add edges; return the events settled by them."""
        k = np.asarray(indices).astype(np.int64).ravel()
        p = np.asarray(positions, dtype=np.float64).ravel()
        if len(k) != len(p):
            raise ValueError(f"indices and positions differ in length ({len(k)} vs {len(p)})")
        if len(k) == 0:
            return []
        if np.any(np.diff(k) <= 0) or (len(self._k) and k[0] <= self._k[-1]):
            raise ValueError("pulse indices must be strictly increasing")
        e = p - (exact_multiple(self._sp, k) if self._sp is not None else self._s * k)
        if not self._boundaries:
            self._boundaries.append((int(k[0]), True, "start"))
        shift = 0.0 if not len(self._e) else float(self._e[-1] - self._raw[-1])  # step corrections so far
        self._k = np.r_[self._k, k]
        self._raw = np.r_[self._raw, e]
        self._e = np.r_[self._e, e + shift]
        self._bad = np.r_[self._bad, np.zeros(len(k), bool)]
        self._up = np.r_[self._up, np.zeros(len(k))]
        self._dn = np.r_[self._dn, np.zeros(len(k))]
        before = len(self.events)
        self._process(final=False)
        self._trim()
        return self.events[before:]

    def finish(self) -> list[LockEvent]:
        """Settle what is pending (end of the take)."""
        before = len(self.events)
        self._process(final=True)
        return self.events[before:]

    def history(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pulse index at each window's end, slope deviation ppm, its standard error ppm) so far."""
        if not self._hist:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
        return tuple(np.concatenate(parts) for parts in zip(*self._hist))  # type: ignore[return-value]

    def boundaries(self) -> list[tuple[int, bool, str]]:
        """Where segments start: (pulse index, locked, reason)."""
        return list(self._boundaries)

    # ------------------------------------------------------------------ internals

    def _seconds(self, pulses: int) -> float | None:
        return pulses / self.pulse_rate if self.pulse_rate else None

    def _ensure_flags(self, final: bool) -> int:
        """Settle outlier flags as far as the look-ahead allows; returns how far."""
        n = len(self._e)
        limit = n if final else max(n - _LOOKAHEAD, 0)
        if limit > self._flagged and math.isfinite(self.sigma):
            lo = max(self._flagged - _LOOKAHEAD, 0)
            hi = min(limit + _LOOKAHEAD, n)
            seg = self._e[lo:hi]
            med = median_filter(seg, size=2 * _LOOKAHEAD + 1, mode="nearest")
            bad = np.abs(seg - med) > max(8 * self.sigma, 1e-12)
            self._bad[self._flagged : limit] = bad[self._flagged - lo : limit - lo]
            self._flagged = limit
        return self._flagged if math.isfinite(self.sigma) else limit

    def _trim(self) -> None:
        w = self.window or 64
        keep = max(24 * w, 4096)
        n = len(self._e)
        if n <= 2 * keep:
            return
        cut = min(n - keep, self._next - 8 * w, self._flagged - 8)
        if self._pending is not None:
            cut = min(cut, self._pending[0] - 6 * w)
        if self.state == "reference":
            cut = min(cut, self._seg)
        if cut <= 0:
            return
        for name in ("_k", "_e", "_raw", "_bad", "_up", "_dn"):
            setattr(self, name, getattr(self, name)[cut:])
        self._flagged -= cut
        self._next -= cut
        self._seg = max(self._seg - cut, 0)
        self._lost_at = max(self._lost_at - cut, 0)
        if self._pending is not None:
            self._pending = (self._pending[0] - cut, self._pending[1])

    def _start_reference(self, final: bool) -> bool:
        """Measure σ (first time), the window (if automatic) and the segment's phase; False if not enough edges yet."""
        n = len(self._e)
        need = self.window or 1024
        avail = n - self._seg
        if avail < need and not final:
            return False
        if avail < 8:
            self._next = n
            return False
        part = slice(self._seg, self._seg + min(avail, need))
        if not math.isfinite(self.sigma):
            self.sigma = max(_noise(self._k[part], self._e[part]), self.min_sigma)
            if self.window is None:
                w = (self.sigma * math.sqrt(12.0) * 8.0 / (self._s * self.threshold_ppm * 1e-6)) ** (2.0 / 3.0)
                self.window = int(min(max(math.ceil(w), 16), 8192))
            log.debug("lock monitor: σ = %.4g, window = %d edges", self.sigma, self.window)
            part = slice(self._seg, self._seg + min(avail, self.window))
        self._ensure_flags(final)
        ok = ~self._bad[part] if part.stop <= self._flagged else np.ones(part.stop - part.start, bool)
        vals = self._e[part][ok] if ok.any() else self._e[part]
        self.phase = float(np.median(vals))
        self.state = "locked"
        self._next = self._seg
        return True

    def _truncate_history(self, k_from: int) -> None:
        while self._hist and len(self._hist[-1][0]) and self._hist[-1][0][-1] >= k_from:
            ks, pp, se = self._hist.pop()
            keep = ks < k_from
            if keep.any():
                self._hist.append((ks[keep], pp[keep], se[keep]))
                break

    def _process(self, final: bool) -> None:
        while True:
            n = len(self._e)
            if self._pending is not None:
                j, by = self._pending
                half = max((self.window or 16) // 2, 8)
                if j + half > n and not final:
                    return
                self._pending = None
                self._resolve(j, by)
                continue
            if self.state == "reference":
                if not self._start_reference(final):
                    return
                continue
            limit = self._ensure_flags(final)
            if self._next >= limit:
                return
            w = int(self.window)
            lo = self._next
            floor = self._seg if self.state == "locked" else self._lost_at
            first_end = max(lo, floor + w - 1)
            ends = np.arange(first_end, limit)
            slopes, sxx = _window_slopes(self._k, self._e, ~self._bad, ends, w)
            ppm = slopes / self._s * 1e6
            se = np.where(sxx > 0, self.sigma / np.sqrt(np.where(sxx > 0, sxx, 1.0)), np.inf) / self._s * 1e6
            if self.state == "locked":
                x = (self._e[lo:limit] - self.phase) / self.sigma
                x = np.where(self._bad[lo:limit], 0.0, np.clip(x, -2 * self.cusum_k, 2 * self.cusum_k))
                s_up0 = self._up[lo - 1] if lo > self._seg else 0.0
                s_dn0 = self._dn[lo - 1] if lo > self._seg else 0.0
                up = _cusum(x - self.cusum_k, s_up0)
                dn = _cusum(-x - self.cusum_k, s_dn0)
                self._up[lo:limit], self._dn[lo:limit] = up, dn
                hit_c = np.flatnonzero((up > self.cusum_h) | (dn > self.cusum_h))
                off = np.abs(ppm) > self.threshold_ppm
                off &= np.abs(ppm) > self.z * se
                hit_s = np.flatnonzero(off)
                a_c = lo + int(hit_c[0]) if len(hit_c) else None
                a_s = int(ends[hit_s[0]]) if len(hit_s) else None
                alarm = min((a for a in (a_c, a_s) if a is not None), default=None)
                stop = limit if alarm is None else alarm + 1
                upto = ends < stop
                self._record(ends[upto], ppm[upto], se[upto])
                if alarm is None:
                    self._next = limit
                    return
                self._pending = (alarm, "slope" if alarm == a_s and (a_c is None or a_s <= a_c) else "cusum")
                self._next = alarm + 1
                continue
            # lost: wait for the slope to come back, for relock_windows window lengths of window ends in a row
            self._record(ends, ppm, se)
            good = np.abs(ppm) <= self.threshold_ppm / 2
            need = max(int(self.relock_windows * w), 1)
            run = self._good_run
            relock_at = None
            for i, g in enumerate(good):  # runs are long; this is rarely more than a few thousand steps
                run = run + 1 if g else 0
                if run >= need:
                    relock_at = int(ends[i]) - need - w + 2
                    break
            if relock_at is None:
                self._good_run = run
                self._next = limit
                return
            relock_at = max(relock_at, self._lost_at)
            self._good_run = 0
            k_at = int(self._k[relock_at])
            self.events.append(
                LockEvent(
                    "relock",
                    k_at,
                    int(self._k[ends[i]]),
                    int(self._k[ends[i]]) - k_at,
                    self._seconds(int(self._k[ends[i]]) - k_at),
                    by="slope",
                )
            )
            self._boundaries.append((k_at, True, "relock"))
            log.info("lock monitor: slope back to nominal from pulse %d: new phase", k_at)
            self._seg = relock_at
            self.state = "reference"

    def _record(self, ends: np.ndarray, ppm: np.ndarray, se: np.ndarray) -> None:
        """Keep the window slopes; windows computed again (after a step or a relock) replace the old ones."""
        if len(ends):
            self._truncate_history(int(self._k[ends[0]]))
            self._hist.append((self._k[ends].copy(), ppm.copy(), se.copy()))
            self.ppm = float(ppm[-1])

    def _resolve(self, j: int, by: str) -> None:
        """Explain the alarm at buffer position ``j``: a ramp (lock lost) or a step (phase jump)."""
        n = len(self._e)
        w = int(self.window)
        half = max(w // 2, 8)
        lo = max(self._seg, j - 4 * w)
        if by == "cusum":  # a slow drift began well before the CUSUM fired: look back to where it last rested
            side = self._up if self._up[j] > self.cusum_h else self._dn
            rest = np.flatnonzero(side[self._seg : j] == 0)
            if len(rest):
                lo = max(self._seg, j - 20_000, min(lo, self._seg + int(rest[-1]) - w))
        hi = min(n, j + half)
        ok = ~self._bad[lo:hi]
        kk = (self._k[lo:hi][ok] - self._k[lo]).astype(np.float64)
        y = self._e[lo:hi][ok] - self.phase
        cand = np.flatnonzero(self._k[lo:hi][ok] <= self._k[j])
        total = float(np.sum(y * y))
        # suffix sums for every candidate start c: Σy, Σyk, Σk, Σk², count over points ≥ c
        sy = np.cumsum(y[::-1])[::-1]
        syk = np.cumsum((y * kk)[::-1])[::-1]
        sk = np.cumsum(kk[::-1])[::-1]
        skk = np.cumsum((kk * kk)[::-1])[::-1]
        cnt = np.arange(len(y), 0, -1, dtype=np.float64)
        kc = kk[cand]
        syh = syk[cand] - kc * sy[cand]
        shh = skk[cand] - 2 * kc * sk[cand] + kc * kc * cnt[cand]
        with np.errstate(invalid="ignore", divide="ignore"):
            sse_ramp = np.where(shh > 0, total - syh * syh / shh, total)
            sse_step = total - sy[cand] ** 2 / cnt[cand]
        ir, is_ = int(np.argmin(sse_ramp)), int(np.argmin(sse_step))
        ramp = bool(sse_ramp[ir] <= sse_step[is_])
        c = int(cand[ir] if ramp else cand[is_])
        at = lo + int(np.flatnonzero(ok)[c])  # buffer position of the onset
        k_on, k_det = int(self._k[at]), int(self._k[j])
        if ramp:
            slope = float(syh[ir] / shh[ir]) if shh[ir] > 0 else 0.0
            ev = LockEvent(
                "drift", k_on, k_det, k_det - k_on, self._seconds(k_det - k_on), ppm=slope / self._s * 1e6, by=by
            )
            log.warning(
                "lock lost from pulse %d (%+.2f ppm; detected at pulse %d by the %s detector)", k_on, ev.ppm, k_det, by
            )
            self.events.append(ev)
            self._boundaries.append((k_on, False, "drift"))
            self.state = "lost"
            self._lost_at = at
            self._good_run = 0
            self._next = at
        else:
            size = float(sy[is_] / cnt[is_])
            ev = LockEvent("step", k_on, k_det, k_det - k_on, self._seconds(k_det - k_on), step=size, by=by)
            log.warning("pulse train phase jumped by %+.3f at pulse %d (samples lost?)", size, k_on)
            self.events.append(ev)
            self._boundaries.append((k_on, True, "step"))
            self._e[at:] -= size
            self._next = at


# ---------------------------------------------------------------------------- batch


def detect_lock_loss(
    indices: ArrayLike,
    positions: ArrayLike,
    spacing: Fraction | float,
    threshold_ppm: float = 1.0,
    *,
    window: int | None = None,
    sample_gaps: Sequence[SampleGap] | None = None,
    pulse_rate: float | None = None,
    **monitor_options,
) -> LockReport:
    """Run the lock monitor over a whole pulse train and report segments, events and window slopes.

    ``indices``/``positions`` as for :func:`rig.timebase.counting.fit_phase`;
    ``sample_gaps`` (from :func:`rig.timebase.segments.find_sample_gaps`) are
    closed first so lost samples do not read as phase steps. ``pulse_rate``
    (pulses per second) adds seconds to the delays. Other keywords go to
    :class:`LockMonitor`.
    """
    k = np.asarray(indices).astype(np.int64).ravel()
    p = np.asarray(positions, dtype=np.float64).ravel()
    if len(k) != len(p):
        raise ValueError(f"indices and positions differ in length ({len(k)} vs {len(p)})")
    if len(k) < 8:
        raise ValueError(f"the lock monitor needs at least 8 edges, got {len(k)}")
    if sample_gaps:
        p = close_sample_gaps(p, sample_gaps)
    mon = LockMonitor(spacing, window, threshold_ppm, pulse_rate=pulse_rate, **monitor_options)
    mon.feed(k, p)
    mon.finish()
    sp = Fraction(spacing) if isinstance(spacing, Fraction | int) else None
    s = float(spacing)
    e = p - (exact_multiple(sp, k) if sp is not None else s * k)

    bounds = mon.boundaries()
    segs: list[LockSegment] = []
    for number, (start, locked, reason) in enumerate(bounds):
        stop = bounds[number + 1][0] if number + 1 < len(bounds) else int(k[-1]) + 1
        inside = (k >= start) & (k < stop)
        m = int(inside.sum())
        if m == 0:
            continue
        ks, es = k[inside], e[inside]
        ppm = float("nan")
        if m >= 3:
            ppm = float(siegel_fit(ks, es, max_points=1000).slope / s * 1e6)
        if locked:
            ph = float(np.median(es))
            res = es - ph
            segs.append(
                LockSegment(
                    int(start),
                    int(stop),
                    True,
                    m,
                    ph,
                    float(np.sqrt(np.mean(res**2))),
                    float(np.max(np.abs(res))),
                    ppm,
                    reason,
                )
            )
        else:
            segs.append(LockSegment(int(start), int(stop), False, m, ppm=ppm, reason=reason))
    drifts = [ev for ev in mon.events if ev.kind == "drift"]
    first = drifts[0] if drifts else None
    if first is not None:
        unlocked = next((sg for sg in segs if not sg.locked), None)
        slope_ppm = unlocked.ppm if unlocked is not None else first.ppm
    else:
        slope_ppm = float(siegel_fit(k, e, max_points=1000).slope / s * 1e6)
    wi, wp, ws = mon.history()
    return LockReport(
        locked=first is None,
        onset_index=None if first is None else first.onset_index,
        detected_index=None if first is None else first.detected_index,
        detection_delay=None if first is None else first.delay,
        detection_delay_s=None if first is None else first.delay_s,
        slope_ppm=float(slope_ppm),
        events=tuple(mon.events),
        segments=tuple(segs),
        window=int(mon.window or 0),
        sigma=float(mon.sigma),
        threshold_ppm=float(threshold_ppm),
        window_index=wi,
        window_ppm=wp,
        window_se_ppm=ws,
    )
