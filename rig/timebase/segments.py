"""Where a stream's time is broken: counter resets, frame-number gaps, audio samples lost to overflows.

A counter that goes back by more than a small reorder window started again
(a NatNet server restart); each run between resets is fitted on its own::

    >>> split_at_resets([900, 901, 903, 902, 904, 905, 0, 1, 2])   # 902 is a late packet, 0 a restart
    [slice(0, 6, None), slice(6, 9, None)]

Inside a run, gaps are exact: frame numbers say how many frames are missing
(duplicates and late arrivals are not gaps)::

    >>> [(g.after, g.missing) for g in find_gaps([100, 101, 104, 103, 103, 110])]
    [(101, 1), (104, 5)]

Audio samples lost to an input overflow are not in the file, and PortAudio
does not say how many. The pulse train does: ``position − spacing · index``
steps down by the number of samples lost. :func:`find_sample_gaps` measures
each step from straight lines fitted on both sides (so a drifting, unlocked
clock does not bias it), locates it between two edges — to the sample when the
block log says which block came after the overflow — and
:func:`close_sample_gaps` puts positions back on the gap-free axis::

    >>> import numpy as np
    >>> from fractions import Fraction
    >>> r = Fraction(1600, 3)
    >>> k = np.arange(200)
    >>> pos = 10.5 + float(r) * k
    >>> pos[k >= 120] -= 512          # a 512-sample block lost: block 124 (recorded sample 63 488) came next
    >>> gap, = find_sample_gaps(pos, k, r, block_starts=np.arange(0, 120_000, 512), overflow_blocks=[124])
    >>> gap.missing, gap.at, gap.block, gap.index_before, gap.index_after
    (512, 63488.0, 124, 119, 120)
    >>> float(np.max(np.abs(close_sample_gaps(pos, [gap]) - (10.5 + float(r) * k))))
    0.0
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike

from .counting import exact_multiple
from .robust import MAD_TO_SIGMA

__all__ = [
    "REORDER_WINDOW",
    "Gap",
    "SampleGap",
    "close_sample_gaps",
    "find_gaps",
    "find_sample_gaps",
    "split_at_resets",
]

log = logging.getLogger(__name__)

REORDER_WINDOW = 32  # frames a UDP datagram may arrive late (0.36 s at 90 fps) before a drop back counts as a reset


def _counter(counter: ArrayLike) -> np.ndarray:
    c = np.asarray(counter)
    if c.ndim != 1:
        c = c.ravel()
    if c.size and c.dtype.kind not in "iu":
        cf = c.astype(np.float64)
        if not np.all(np.isfinite(cf)) or np.any(np.rint(cf) != cf):
            raise ValueError("a counter must hold whole numbers")
    return c.astype(np.int64)


# ---------------------------------------------------------------------------- resets


def split_at_resets(counter: ArrayLike, window: int = REORDER_WINDOW, *, max_jump: int | None = None) -> list[slice]:
    """Slices of ``counter`` (in arrival order) between resets.

    A value more than ``window`` below the highest value seen so far in the
    current run starts a new run (a late datagram within the window does not).
    With ``max_jump``, a value more than that *above* the run's highest so far
    starts a new run too (a counter that restarted at a higher value; without
    it, a forward jump is a gap). An empty counter gives ``[]``.

    A straggler of the old run arriving after the new one began is not
    recognised as such (it would start a short run of its own); restarts take
    seconds, so that does not happen with NatNet.
    """
    c = _counter(counter)
    n = len(c)
    if n == 0:
        return []
    if window < 0:
        raise ValueError(f"window must be >= 0, got {window}")
    out: list[slice] = []
    start = 0
    while start < n:
        part = c[start:]
        high = np.maximum.accumulate(part)
        # compare each value with the highest *before* it
        before = np.r_[part[0], high[:-1]]
        bad = part < before - window
        if max_jump is not None:
            bad |= part > before + max_jump
        bad[0] = False
        hits = np.flatnonzero(bad)
        if len(hits) == 0:
            out.append(slice(start, n))
            break
        stop = start + int(hits[0])
        out.append(slice(start, stop))
        log.info("counter reset at position %d: %d after %d", stop, c[stop], high[hits[0] - 1])
        start = stop
    return out


# ---------------------------------------------------------------------------- counter gaps


@dataclass(frozen=True)
class Gap:
    """``missing`` counter values after ``after`` (``after + step … after + missing·step``) in run ``segment``.

    ``position`` is where the gap shows in the input (arrival order): the first
    element whose value lies beyond it.
    """

    after: int
    missing: int
    segment: int = 0
    position: int = 0
    step: int = 1

    @property
    def first(self) -> int:
        """The first missing value."""
        return self.after + self.step

    @property
    def stop(self) -> int:
        """The first value present after the gap."""
        return self.after + (self.missing + 1) * self.step


def find_gaps(counter: ArrayLike, *, window: int = REORDER_WINDOW, step: int = 1) -> list[Gap]:
    """Every run of missing values in ``counter``, exactly, run by run (see :func:`split_at_resets`).

    Values are compared as a set per run: duplicates count once and a late
    arrival fills its place, so neither makes a gap. ``step`` is the counter's
    increment (1 for NatNet frame numbers). Values off the ``step`` grid are
    ignored with a warning.
    """
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    c = _counter(counter)
    gaps: list[Gap] = []
    for number, part in enumerate(split_at_resets(c, window)):
        values = c[part]
        uniq = np.unique(values)
        if step > 1:
            on = (uniq - uniq[0]) % step == 0
            if not np.all(on):
                log.warning("%d counter value(s) off the step-%d grid ignored", int((~on).sum()), step)
                uniq = uniq[on]
        jumps = np.diff(uniq) // step - 1
        at = np.flatnonzero(jumps > 0)
        # where each gap shows: the first arrival at or beyond its far side (the running maximum is sorted)
        where = np.searchsorted(np.maximum.accumulate(values), uniq[at + 1], side="left") + part.start
        gaps.extend(Gap(int(uniq[i]), int(jumps[i]), number, int(w), step) for i, w in zip(at, where))
    return gaps


# ---------------------------------------------------------------------------- audio sample gaps


@dataclass(frozen=True)
class SampleGap:
    """Samples missing from a recording, measured by the pulse train.

    The loss lies between edges ``after_edge`` and ``after_edge + 1`` of the
    inputs (pulse indices ``index_before`` < ``index_after``, positions ``lo`` <
    ``hi``). ``at`` is where in the recorded samples it happened: the first
    sample of the block that followed the overflow when the block log says so
    (``block`` is that block, ``located`` True), else the middle of ``lo..hi``.
    ``missing_estimate`` is the measured size (samples; ``uncertainty`` its
    standard error) and ``missing`` the whole number of samples it rounds to.
    ``plausible`` is False when the measurement is not a positive whole number
    of samples (a step up cannot be a loss: the indices across it are then
    probably one pulse off, see :func:`rig.timebase.counting.assign_indices`'s
    ``clock``), or when a flagged overflow shows no step at all (a loss of a
    whole number of pulse spacings is invisible to the pulse train).
    """

    after_edge: int
    index_before: int
    index_after: int
    lo: float
    hi: float
    at: float
    missing: int
    missing_estimate: float
    uncertainty: float
    block: int | None = None
    located: bool = False
    plausible: bool = True
    note: str = ""


def _line(k: np.ndarray, r: np.ndarray) -> tuple[float, float, float, float, float, int]:
    """Least squares of r on k after clipping outliers: (k̄, intercept at k̄, slope, σ, Sxx, n)."""
    keep = np.ones(len(k), bool)
    for _ in range(3):
        kk, rr = k[keep], r[keep]
        km = kk.mean()
        sxx = float(np.sum((kk - km) ** 2))
        slope = float(np.sum((kk - km) * (rr - rr.mean())) / sxx) if sxx > 0 else 0.0
        mid = float(rr.mean())
        res = r - (mid + slope * (k - km))
        sig = MAD_TO_SIGMA * float(np.median(np.abs(res[keep]))) if keep.sum() > 2 else 0.0
        new = np.abs(res) <= max(5 * sig, 1e-9)
        if new.sum() < max(2, keep.sum() // 2) or np.array_equal(new, keep):
            break
        keep = new
    kk = k[keep]
    res = r[keep] - (mid + slope * (kk - km))
    dof = max(len(kk) - 2, 1)
    sigma = float(np.sqrt(np.sum(res**2) / dof)) if len(kk) > 2 else 0.0
    return km, mid, slope, sigma, sxx, int(keep.sum())


def _predict(line: tuple[float, float, float, float, float, int], x: float) -> tuple[float, float]:
    km, mid, slope, sigma, sxx, n = line
    var = sigma**2 * (1.0 / n + ((x - km) ** 2 / sxx if sxx > 0 else 0.0))
    return mid + slope * (x - km), var


def find_sample_gaps(
    edge_positions: ArrayLike,
    indices: ArrayLike,
    spacing: Fraction | float,
    block_starts: ArrayLike | None = None,
    overflow_blocks: Iterable[int] | None = None,
    *,
    window: int = 64,
    min_step: float = 0.5,
) -> list[SampleGap]:
    """Steps in ``positions − spacing · indices``: samples lost from the recording, sized to a fraction of a sample.

    ``edge_positions`` are the pulse edges in recorded samples and ``indices``
    their pulse indices (strictly increasing; missing pulses are fine), e.g.
    from :func:`rig.timebase.counting.assign_indices`. A candidate is any
    edge-to-edge change of the residual larger than ``min_step`` (and than 6 σ
    of the changes); it is measured by least-squares lines (outliers clipped)
    through up to ``window`` edges on each side, evaluated at the same place,
    and kept when it stands out from their uncertainty. Lost samples show as a
    step *down* of their number.

    ``block_starts`` (first recorded sample of every block, from the block log)
    and ``overflow_blocks`` (the blocks whose callback reported
    ``input_overflow``: the loss is just before each) locate a gap to the sample.
    """
    p = np.asarray(edge_positions, dtype=np.float64).ravel()
    k = np.asarray(indices).astype(np.int64).ravel()
    if len(p) != len(k):
        raise ValueError(f"positions and indices differ in length ({len(p)} vs {len(k)})")
    if len(k) and np.any(np.diff(k) <= 0):
        raise ValueError("indices must be strictly increasing")
    exact = Fraction(spacing) if isinstance(spacing, Fraction | int) else None
    s = float(spacing)
    flagged: list[tuple[int, float]] = []
    if overflow_blocks is not None:
        if block_starts is None:
            raise ValueError("overflow_blocks needs block_starts")
        bs = np.asarray(block_starts, dtype=np.float64).ravel()
        flagged = sorted((int(b), float(bs[int(b)])) for b in overflow_blocks)
    if len(p) < 2:
        return []
    r = p - exact_multiple(exact, k) if exact is not None else p - s * k.astype(np.float64)
    train, candidates = _candidates(p, k, r, s, flagged, min_step)
    gaps: list[SampleGap] = []
    used_blocks: set[int] = set()
    left = 0  # first edge the next before-window may use
    for c_pos, i in enumerate(candidates):
        i = int(i)
        # the after-window runs to the next candidate, skipping those right next to this one (an outlier edge
        # makes two adjacent candidates; the clipped line fits ignore it)
        later = candidates[c_pos + 1 :]
        later = later[later > i + 2]
        right = int(later[0]) + 1 if len(later) else len(p)
        gap = _measure_step(
            train, i, (max(left, i - window + 1), min(right, i + 1 + window)), flagged, used_blocks, min_step
        )
        if gap is None:
            continue
        if gap.block is not None:
            used_blocks.add(gap.block)
        gaps.append(gap)
        left = i + 1
    unmatched = [b for b, _ in flagged if b not in used_blocks]
    if unmatched:
        log.warning(
            "overflow flagged before block(s) %s outside the pulse train: their loss is not measured", unmatched
        )
    return gaps


@dataclass(frozen=True)
class _PulseTrain:
    """The edges (positions ``p``, indices ``k``), their residual ``r`` from the nominal spacing ``s``,
    its typical drift per pulse and the robust spread of its edge-to-edge changes."""

    p: np.ndarray
    k: np.ndarray
    r: np.ndarray
    s: float
    drift: float
    sigma: float


def _candidates(
    p: np.ndarray, k: np.ndarray, r: np.ndarray, s: float, flagged: list[tuple[int, float]], min_step: float
) -> tuple[_PulseTrain, np.ndarray]:
    """The train, and the edges after which the residual changes by more than ``min_step`` and 6 σ, or an overflow
    was flagged."""
    dk = np.diff(k)
    dr = np.diff(r)
    v = float(np.median(dr / dk))
    dev = dr - v * dk
    sig_d = MAD_TO_SIGMA * float(np.median(np.abs(dev - np.median(dev))))
    threshold = max(min_step, 6 * sig_d)
    candidates = np.flatnonzero(np.abs(dev) > threshold)
    # a flagged overflow must be looked at even if it did not stand out
    for _, at in flagged:
        i = int(np.searchsorted(p, at, side="left")) - 1
        if 0 <= i < len(p) - 1 and i not in set(candidates.tolist()):
            candidates = np.sort(np.r_[candidates, i])
    return _PulseTrain(p, k, r, s, v, sig_d), candidates


def _measure_step(
    train: _PulseTrain,
    i: int,
    bounds: tuple[int, int],
    flagged: list[tuple[int, float]],
    used_blocks: set[int],
    min_step: float,
) -> SampleGap | None:
    """The step between edges ``i`` and ``i + 1``, from lines through edges ``bounds[0]..i`` and ``i+1..bounds[1]``
    (exclusive); None when it does not stand out and no overflow was flagged there."""
    p, k, r, s, v, sig_d = train.p, train.k, train.r, train.s, train.drift, train.sigma
    b0, b1 = bounds[0], i + 1
    a0, a1 = i + 1, bounds[1]
    lo, hi = float(p[i]), float(p[i + 1])
    block, at, located = None, 0.5 * (lo + hi), False
    for b, start in flagged:
        if lo < start <= hi and b not in used_blocks:
            block, at, located = b, start, True
            break
    # where, in pulse index, the loss happened (both lines are evaluated there)
    x = float(k[i]) + (at - lo) / s if located else 0.5 * (k[i] + k[i + 1])
    kb, rb = k[b0:b1].astype(np.float64), r[b0:b1]
    ka, ra = k[a0:a1].astype(np.float64), r[a0:a1]
    if len(kb) >= 3 and len(ka) >= 3:
        before, vb = _predict(_line(kb, rb), x)
        after, va = _predict(_line(ka, ra), x)
    else:  # too few edges for lines: the nearest edges, carried along the typical drift
        before, vb = float(rb[-1] + v * (x - kb[-1])), sig_d**2
        after, va = float(ra[0] - v * (ka[0] - x)), sig_d**2
    step = after - before
    unc = float(math.sqrt(vb + va))
    if not located and abs(step) < max(min_step, 5 * unc):
        return None  # an outlier edge or noise, not a step
    missing, plausible, note = _verdict(step, unc, located, block, at, i, min_step)
    return SampleGap(
        i, int(k[i]), int(k[i + 1]), lo, hi, float(at), missing, float(-step), unc, block, located, plausible, note
    )


def _verdict(
    step: float, unc: float, located: bool, block: int | None, at: float, i: int, min_step: float
) -> tuple[int, bool, str]:
    """(missing, plausible, note) of a measured step after edge ``i``; a step that is not a loss is logged."""
    estimate = -step
    missing = int(np.rint(estimate))
    plausible = missing >= 1 and abs(estimate - missing) <= max(0.25, 4 * unc)
    note = ""
    if located and abs(step) < max(min_step, 5 * unc):
        missing, plausible = 0, False
        note = (
            "overflow flagged but no step in the pulse train: nothing lost, or a whole number of pulse spacings "
            "(invisible here; the block log's ADC times must tell)"
        )
        log.warning("overflow before block %s (sample %.0f): %s", block, at, note)
    elif step > 0:
        note = "the residual steps up: not a loss; the pulse count across it is probably one short"
        log.warning("sample gap between edges %d and %d: %s (%.3f)", i, i + 1, note, step)
    elif not plausible:
        note = "not a whole number of samples"
        log.warning("sample gap between edges %d and %d: %.3f samples, %s", i, i + 1, estimate, note)
    return missing, bool(plausible), note


def close_sample_gaps(positions: ArrayLike, gaps: Sequence[SampleGap]) -> np.ndarray:
    """``positions`` (recorded samples) moved onto the gap-free axis: + the samples lost before each.

    Uses each gap's whole ``missing`` when plausible, else its estimate, and
    its ``at`` as the place (exact when located by the block log; for an
    unlocated gap, positions between its two edges are ambiguous).
    """
    out = np.asarray(positions, dtype=np.float64).copy()
    for g in sorted(gaps, key=lambda g: g.at):
        lost = float(g.missing) if g.plausible else g.missing_estimate
        out[np.asarray(positions, dtype=np.float64) >= g.at] += lost
    return out
