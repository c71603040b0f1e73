"""Time by counting: exact nominal ratios, pulse indices, the locked phase, and integer offsets between counters.

With genlock the audio sample clock and the mocap frame clock come from one
master, so audio samples per mocap frame (or per reference pulse) is an exact
rational number::

    >>> nominal_ratio(48_000, 90), nominal_ratio(48_000, 89.91), nominal_ratio(44_100, 90)
    (Fraction(1600, 3), Fraction(8008, 15), Fraction(490, 1))

Pulse edges found on the audio sync channel get integer indices, robust to
missing and extra edges (off-grid edges are rejected and reported; missing
pulses leave gaps in the indices)::

    >>> import numpy as np
    >>> from fractions import Fraction
    >>> r = Fraction(1600, 3)
    >>> edges = 1234.25 + float(r) * np.array([0, 1, 2, 4, 5, 6, 7, 8])     # pulse 3 missing
    >>> edges = np.sort(np.r_[edges, 2000.0])                               # and one glitch
    >>> a = assign_indices(edges, r)
    >>> a.indices.tolist(), a.rejected
    ([0, 1, 2, 4, 5, 6, 7, 8], (2,))

Locked mode keeps the slope at the exact ratio and fits only the phase (the
sample position of pulse 0); the free slope is fitted too, as a lock check::

    >>> fit = fit_phase(a.indices, a.positions, r)
    >>> round(fit.phase, 6), round(fit.slope_ppm, 6), float(fit(3))
    (1234.25, 0.0, 2834.25)

Two counters that tick at the same period (NatNet frame numbers and the pulse
indices of a one-pulse-per-frame train) are paired by the integer that makes
their host times agree; it is refused when it is not clear-cut::

    >>> frames = np.arange(100, 200); t_frames = frames * 11_111_111 + 2_000_000     # 2 ms network latency
    >>> pulses = np.arange(0, 150);   t_pulses = (pulses + 100) * 11_111_111 + 300_000
    >>> res = resolve_offset(t_frames, t_pulses, 11_111_111, a_counter=frames, b_counter=pulses)
    >>> res.offset, round(res.margin, 2)            # pulse = frame - 100
    (-100, 0.35)

Everything is float64 positions and int64 counters; ``spacing · index`` is
computed exactly in integer arithmetic before it meets float64.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from numpy.typing import ArrayLike

from .robust import MAD_TO_SIGMA, LineFit, siegel_fit

__all__ = [
    "AmbiguityError",
    "IndexAssignment",
    "OffsetResolution",
    "PhaseFit",
    "Slip",
    "assign_indices",
    "exact_multiple",
    "exact_rate",
    "fit_phase",
    "nominal_ratio",
    "resolve_offset",
]

log = logging.getLogger(__name__)

_NTSC = Fraction(1000, 1001)


# ---------------------------------------------------------------------------- nominal ratios


def exact_rate(rate: float | Fraction | str) -> Fraction:
    """A frame rate as the exact fraction the sync generator produces.

    Integers stay integers; a float within 0.001 of an NTSC-family rate
    ``N · 1000/1001`` (29.97, 59.94, 89.91, 119.88, 23.976 …, as Motive displays
    them) is taken as that rate — 89.91 fps is 90 000/1001, so 48 kHz gives 8008/15
    samples per frame, not 48 000/89.91. Anything else is the float's nearest
    fraction with a denominator ≤ 10 000 (a warning is logged). A Fraction or a
    string like ``"30000/1001"`` is taken as given.
    """
    if isinstance(rate, Fraction):
        out = rate
    elif isinstance(rate, int) and not isinstance(rate, bool) or isinstance(rate, str) and "/" in rate:
        out = Fraction(rate)
    else:
        f = float(rate)
        if not math.isfinite(f) or f <= 0:
            raise ValueError(f"a frame rate must be positive and finite, got {rate!r}")
        whole = round(f)
        ntsc = round(f / _NTSC)
        if whole > 0 and abs(f - whole) <= 1e-6 * f:
            out = Fraction(whole)
        elif ntsc > 0 and abs(f - ntsc * _NTSC) < 1e-3:
            out = ntsc * _NTSC
        else:
            out = Fraction(f).limit_denominator(10_000)
            log.warning("frame rate %r is neither whole nor NTSC (N·1000/1001): taken as %s", rate, out)
    if out <= 0:
        raise ValueError(f"a frame rate must be positive, got {rate!r}")
    return out


def nominal_ratio(sample_rate: int, fps: float | Fraction | str) -> Fraction:
    """Audio samples per mocap frame under genlock: ``sample_rate / fps`` as an exact Fraction.

    ``nominal_ratio(48_000, 90) == Fraction(1600, 3)``; ``nominal_ratio(48_000, 89.91) ==
    Fraction(8008, 15)`` (see :func:`exact_rate`). Multiply by the pulse divider for
    samples per reference pulse when pulses come every N frames.
    """
    if int(sample_rate) != sample_rate or sample_rate <= 0:
        raise ValueError(f"a sample rate must be a positive integer, got {sample_rate!r}")
    return Fraction(int(sample_rate)) / exact_rate(fps)


def exact_multiple(spacing: Fraction | int, index: ArrayLike) -> np.ndarray:
    """``spacing · index`` as float64, computed exactly in integers first (index: integral values)."""
    k = _as_index(index)
    sp = Fraction(spacing)
    num, den = sp.numerator, sp.denominator
    big = int(np.max(np.abs(k))) if k.size else 0
    if big * abs(num) < 2**62:
        q, r = np.divmod(k * np.int64(num), np.int64(den))
        return q.astype(np.float64) + r.astype(np.float64) / den
    # beyond int64: Python integers (slow, but only for absurd counters)
    return np.array([float(Fraction(int(v) * num, den)) for v in k], dtype=np.float64)


def _as_index(index: ArrayLike) -> np.ndarray:
    a = np.asarray(index)
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    af = a.astype(np.float64)
    k = np.rint(af)
    if not np.all(np.isfinite(af)) or np.any(k != af):
        raise ValueError("indices must be whole numbers")
    return k.astype(np.int64)


def _spacing(spacing: Fraction | float) -> tuple[Fraction | None, float]:
    if isinstance(spacing, Fraction | int) and not isinstance(spacing, bool):
        sp = Fraction(spacing)
        return sp, float(sp)
    s = float(spacing)
    return None, s


# ---------------------------------------------------------------------------- pulse indices


@dataclass(frozen=True)
class Slip:
    """A jump of the pulse grid between two runs of edges: ``step`` = observed − expected position.

    Negative steps are what lost samples look like (an audio overflow): about
    ``-step`` samples are missing before ``edge``. ``by_clock`` says the pulse
    count across it came from the ``clock`` hint rather than from the rule.
    """

    edge: int  # position in IndexAssignment.positions of the first edge after the slip
    index: int  # its pulse index
    step: float
    by_clock: bool = False


@dataclass(frozen=True, eq=False)
class IndexAssignment:
    """Integer pulse indices of the accepted edges (first accepted edge = index 0)."""

    indices: np.ndarray  # int64, strictly increasing
    positions: np.ndarray  # float64, the accepted edges
    accepted: np.ndarray = field(repr=False)  # bool per input edge
    rejected: tuple[int, ...]  # input positions of the edges off the grid
    slips: tuple[Slip, ...]
    tolerance: float  # how far from the grid an edge may be (position units)
    noise: float  # robust σ of the edge-to-edge step residuals

    @property
    def missing(self) -> int:
        """Pulses with no accepted edge between the first and the last one."""
        return int(self.indices[-1] - self.indices[0] + 1 - len(self.indices)) if len(self.indices) else 0


def assign_indices(
    positions: ArrayLike,
    spacing: Fraction | float,
    *,
    tolerance: float | None = None,
    clock: ArrayLike | None = None,
    min_run: int = 4,
) -> IndexAssignment:
    """Integer pulse indices for edge positions on a train of nominal ``spacing``.

    ``positions`` are the edges in increasing order (samples, or any unit
    ``spacing`` is in). Consecutive edges whose distance is a whole number of
    spacings (within ``tolerance``) form *runs*; the indices inside a run follow
    from those numbers, so missing pulses simply leave gaps. Between runs:

    * edges in short runs (fewer than ``min_run`` edges) that fall on the grid
      of a neighbouring run are kept, the rest are *rejected* (extra edges:
      glitches, crosstalk) and reported by their input position;
    * the pulse count across the break comes from the neighbouring runs'
      grids, extrapolated with their local slopes (so a drifting clock is
      followed). If the grid jumped (a :class:`Slip`), the count is chosen so the
      jump is negative — samples can be lost, never gained — which is exact for
      losses shorter than one spacing. Longer losses (more than a spacing of
      samples gone) need ``clock``: an approximate position of every edge on a
      clock that has no gaps (e.g. the block log's ADC time × the sample rate),
      good to better than half a spacing; the count then comes from it. The
      clock also corrects losses of a whole number of spacings, which leave the
      grid intact and are invisible to the edges alone (1600 samples at 1600/3).

    ``tolerance`` defaults to 8 × the robust σ of the step residuals, between
    0.01 % and 12.5 % of a spacing. Indices start at 0 on the first accepted edge.
    """
    p = np.asarray(positions, dtype=np.float64).ravel()
    if not np.all(np.isfinite(p)):
        raise ValueError("edge positions must be finite")
    if np.any(np.diff(p) < 0):
        raise ValueError("edge positions must be in increasing order")
    _, s = _spacing(spacing)
    if not s > 0:
        raise ValueError(f"spacing must be positive, got {spacing!r}")
    c = None if clock is None else np.asarray(clock, dtype=np.float64).ravel()
    if c is not None and len(c) != len(p):
        raise ValueError("clock must give one value per edge")
    n = len(p)
    if n == 0:
        empty = np.zeros(0, np.int64)
        return IndexAssignment(empty, np.zeros(0), np.zeros(0, bool), (), (), float(tolerance or 0.0), float("nan"))
    m, res, noise, tol = _step_tolerance(p, s, tolerance)
    regular = (m >= 1) & (np.abs(res) <= tol)
    grid = _Grid.of(p, s, tol, regular, m)
    runs = _main_runs(grid, min_run)
    index = np.full(n, _UNSET, dtype=np.int64)
    slips = _place_main_runs(grid, c, runs, index)
    accepted = _place_short_runs(grid, runs, index)
    return _assignment(grid, c, noise, index, accepted, slips)


_UNSET = np.iinfo(np.int64).min  # the index of an edge no run has placed (yet)


@dataclass(frozen=True, eq=False)
class _Grid:
    """The edges and their runs: maximal stretches of consecutive edges joined by regular steps."""

    p: np.ndarray  # edge positions
    s: float  # spacing
    tol: float  # how far from the grid an edge may be
    starts: np.ndarray  # first edge of every run
    stops: np.ndarray  # one past its last edge
    local: np.ndarray  # local[i] − local[start] is edge i's index offset within its run

    @classmethod
    def of(cls, p: np.ndarray, s: float, tol: float, regular: np.ndarray, m: np.ndarray) -> _Grid:
        breaks = np.flatnonzero(~regular) + 1
        step = np.r_[0, np.where(regular, m, 0)].astype(np.int64)
        return cls(p, s, tol, np.r_[0, breaks], np.r_[breaks, len(p)], np.cumsum(step))

    def run_slope(self, r0: int, r1: int, at_end: bool) -> tuple[float, float]:
        """Per-pulse drift of the grid near one end of a run (positions − s·index against index), and its weight."""
        lo, hi = (max(r0, r1 - 64), r1) if at_end else (r0, min(r1, r0 + 64))
        if hi - lo < 3:
            return 0.0, 0.0
        k = (self.local[lo:hi] - self.local[lo]).astype(np.float64)
        rr = self.p[lo:hi] - self.s * k
        kc = k - k.mean()
        den = float(np.sum(kc * kc))
        return (float(np.sum(kc * (rr - rr.mean())) / den), den) if den > 0 else (0.0, 0.0)

    def deviation(self, e: int, nb: int, v: float) -> float:
        """How far edge ``e`` is off the grid through its neighbour ``nb`` with a drift of ``v`` per pulse."""
        return abs(self.p[e] - self.p[nb] - (self.s + v) * float(self.local[e] - self.local[nb]))


@dataclass(eq=False)
class _MainRuns:
    """The runs long enough to set the grid, as they are placed: their bounds (trimmed where two meet) and the
    drift of the grid at each end with its weight (Σ(k − k̄)², ∝ 1/variance)."""

    start: np.ndarray
    stop: np.ndarray
    v_first: np.ndarray
    v_last: np.ndarray
    w_first: np.ndarray
    w_last: np.ndarray


def _step_tolerance(p: np.ndarray, s: float, tolerance: float | None) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Whole spacings between consecutive edges, their residuals, the robust σ of the residuals, and the tolerance."""
    d = np.diff(p)
    m = np.rint(d / s)
    res = d - m * s
    plausible = (m >= 1) & (np.abs(res) < s / 4)
    if np.any(plausible):
        rp = res[plausible]
        noise = float(MAD_TO_SIGMA * np.median(np.abs(rp - np.median(rp))))
    else:
        noise = float("nan")
    if tolerance is None:
        tol = float(np.clip(8 * noise, 1e-4 * s, s / 8)) if math.isfinite(noise) else s / 8
        if math.isfinite(noise) and 8 * noise > s / 8:
            log.warning("edge jitter (%.3g) is large for a spacing of %.6g: indices may be unreliable", noise, s)
    else:
        tol = float(tolerance)
    return m, res, noise, tol


def _main_runs(grid: _Grid, min_run: int) -> _MainRuns:
    """The runs of at least ``min_run`` edges (the longest run when there is none)."""
    lengths = grid.stops - grid.starts
    main = np.flatnonzero(lengths >= min_run)
    if len(main) == 0:
        main = np.array([int(np.argmax(lengths))])
        n = len(grid.p)
        log.warning(
            "no run of %d edges on the grid among %d edges: using the longest (%d)", min_run, n, lengths[main[0]]
        )
    zeros = [np.zeros(len(main)) for _ in range(4)]
    return _MainRuns(grid.starts[main].copy(), grid.stops[main].copy(), *zeros)


def _place_main_runs(grid: _Grid, c: np.ndarray | None, runs: _MainRuns, index: np.ndarray) -> list[tuple]:
    """Index the main runs' edges, each run counted on from the one before; returns the slips
    ``(edge, index, step, by_clock)``."""
    slips: list[tuple[int, int, float, bool]] = []
    base = 0
    for i in range(len(runs.start)):
        runs.v_first[i], runs.w_first[i] = grid.run_slope(int(runs.start[i]), int(runs.stop[i]), at_end=False)
        runs.v_last[i], runs.w_last[i] = grid.run_slope(int(runs.start[i]), int(runs.stop[i]), at_end=True)
        if i:
            _drop_double_edges(grid, runs, i, index)
            base, slip = _link_runs(grid, c, runs, i, index)
            if slip is not None:
                slips.append(slip)
        r0, r1 = int(runs.start[i]), int(runs.stop[i])
        index[r0:r1] = base + grid.local[r0:r1]
    return slips


def _drop_double_edges(grid: _Grid, runs: _MainRuns, i: int, index: np.ndarray) -> None:
    """Where main runs ``i − 1`` and ``i`` meet on one pulse, the edge further off its own run's grid is dropped."""
    p, s = grid.p, grid.s
    while True:
        a, r0 = int(runs.stop[i - 1]) - 1, int(runs.start[i])
        if p[r0] - p[a] >= s / 2 or runs.stop[i - 1] - runs.start[i - 1] < 2 or runs.stop[i] - r0 < 2:
            break
        if grid.deviation(a, a - 1, runs.v_last[i - 1]) <= grid.deviation(r0 + 1, r0, runs.v_first[i]):
            runs.start[i] += 1
        else:
            index[a] = _UNSET
            runs.stop[i - 1] -= 1


def _link_runs(
    grid: _Grid, c: np.ndarray | None, runs: _MainRuns, i: int, index: np.ndarray
) -> tuple[int, tuple | None]:
    """The index base of main run ``i``: the pulse count across the break from run ``i − 1``, and the slip there.

    The count comes from the two runs' grids, extrapolated with their weighted drift (or from the clock when
    given); a jump of the grid beyond the link's tolerance is a slip ``(edge, index, step, by_clock)``, else None.
    """
    p, s, tol, local = grid.p, grid.s, grid.tol, grid.local
    r0 = int(runs.start[i])
    a = int(runs.stop[i - 1]) - 1
    ka = int(index[a])
    w = runs.w_last[i - 1] + runs.w_first[i]
    v = (runs.v_last[i - 1] * runs.w_last[i - 1] + runs.v_first[i] * runs.w_first[i]) / w if w > 0 else 0.0
    dist = p[r0] - p[a]
    link_tol = 2 * tol + 1e-6 * dist
    rule = max(math.ceil((dist - link_tol) / (s + v)), 1)
    if c is not None:
        dk = max(int(np.rint((c[r0] - c[a]) / s)), 1)
        if dk != rule:
            log.info("pulse count across edges %d..%d from the clock: %d (the grid alone says %d)", a, r0, dk, rule)
    else:
        dk = rule
    jump = float(dist - (s + v) * dk)
    base = ka + dk - int(local[r0])
    slip = (r0, base + int(local[r0]), jump, c is not None) if abs(jump) > link_tol else None
    return base, slip


def _place_short_runs(grid: _Grid, runs: _MainRuns, index: np.ndarray) -> np.ndarray:
    """Which edges are placed: the main runs', and those of short runs on a neighbouring main run's grid (in order,
    indices strictly increasing)."""
    placed = index != _UNSET
    last_short: tuple[int, int, float] | None = None  # (edge, index, |jump|) of the last short-run edge kept
    for e in np.flatnonzero(~placed):
        e = int(e)
        after = int(np.searchsorted(runs.start, e))  # main runs before e: main[:after]
        prev_main_k = int(index[runs.stop[after - 1] - 1]) if after > 0 else None
        next_main_k = int(index[runs.start[after]]) if after < len(runs.start) else None
        best = _nearest_main_grid(grid, runs, index, e, after)
        if best is None:
            continue
        k, jump = best
        if next_main_k is not None and k >= next_main_k:
            continue
        floor_k = prev_main_k
        if last_short is not None and (floor_k is None or last_short[1] > floor_k):
            if k == last_short[1] and abs(jump) < last_short[2]:  # a better edge for the same pulse
                placed[last_short[0]] = False
                index[last_short[0]] = _UNSET
                index[e], placed[e] = k, True
                last_short = (e, k, abs(jump))
                continue
            floor_k = last_short[1]
        if floor_k is not None and k <= floor_k:
            continue
        index[e], placed[e] = k, True
        last_short = (e, k, abs(jump))
    return placed


def _nearest_main_grid(grid: _Grid, runs: _MainRuns, index: np.ndarray, e: int, after: int) -> tuple[int, float] | None:
    """``(index, jump)`` of edge ``e`` on the grid of the main run before or after it that it fits best, or None."""
    p, s, tol = grid.p, grid.s, grid.tol
    best = None
    for which in (after - 1, after):
        if not 0 <= which < len(runs.start):
            continue
        ref = int(runs.stop[which]) - 1 if which == after - 1 else int(runs.start[which])
        v = runs.v_last[which] if which == after - 1 else runs.v_first[which]
        dk = int(np.rint((p[e] - p[ref]) / (s + v)))
        jump = float(p[e] - p[ref] - (s + v) * dk)
        if abs(jump) <= 2 * tol + 1e-6 * abs(p[e] - p[ref]) and (best is None or abs(jump) < abs(best[1])):
            best = (int(index[ref]) + dk, jump)
    return best


def _assignment(
    grid: _Grid, c: np.ndarray | None, noise: float, index: np.ndarray, accepted: np.ndarray, slips: list[tuple]
) -> IndexAssignment:
    """The accepted edges' indices from 0, the slips (recounted by the clock when given), the rejected edges."""
    p, s, n = grid.p, grid.s, len(grid.p)
    idx = index[accepted]
    if len(idx) and np.any(np.diff(idx) <= 0):  # cannot happen by construction; refuse rather than mislead
        raise RuntimeError("pulse indices not strictly increasing")
    origin = int(idx[0]) if len(idx) else 0
    idx = idx - origin
    kept_at = np.cumsum(accepted) - 1
    slip_map = {int(kept_at[e]): (float(j), bool(bc)) for e, k, j, bc in slips}
    if c is not None and len(idx) > 2:
        idx, recounted = _recount_by_clock(idx, p[accepted], c[accepted], s)
        for e, jump in recounted:
            slip_map[e] = (jump, True)
    slip_list = tuple(Slip(e, int(idx[e]), j, bc) for e, (j, bc) in sorted(slip_map.items()))
    rejected = tuple(int(i) for i in np.flatnonzero(~accepted))
    if rejected:
        log.info("%d of %d edges off the pulse grid rejected", len(rejected), n)
    for sl in slip_list:
        log.info("pulse grid jumped by %.3f at pulse %d (edge %d)", sl.step, sl.index, sl.edge)
    return IndexAssignment(idx, p[accepted], accepted, rejected, slip_list, grid.tol, noise)


def _recount_by_clock(
    idx: np.ndarray, pos: np.ndarray, clock: np.ndarray, s: float, w: int = 8
) -> tuple[np.ndarray, list]:
    """Correct pulse counts the grid cannot see (a loss of a whole number of spacings) with the gap-free clock.

    ``clock / s − index`` is a slowly varying level; it steps by a whole number
    where the count is wrong. Steps are measured between the medians of ``w``
    edges on either side (a single bad clock reading does not count) and
    undone from there on. Returns the indices and [(edge, grid jump)] of the
    places corrected.
    """
    u = clock / s - idx
    du = np.diff(u)
    out = idx.copy()
    fixed = []
    for i in np.flatnonzero(np.abs(du) > 0.5):
        i = int(i)
        step = int(np.rint(np.median(u[i + 1 : i + 1 + w]) - np.median(u[max(0, i - w + 1) : i + 1])))
        if step == 0:
            continue
        trial = out.copy()
        trial[i + 1 :] += step
        if trial[i + 1] <= trial[i]:
            log.warning(
                "the clock says %+d pulses at edge %d, which the edges cannot allow; kept the grid's count", step, i + 1
            )
            continue
        out = trial
        u[i + 1 :] -= step
        jump = float(pos[i + 1] - pos[i] - s * (out[i + 1] - out[i]))
        fixed.append((i + 1, jump))
        log.info("pulse count corrected by %+d at edge %d from the clock (the grid jumped by %.3f)", step, i + 1, jump)
    return out, fixed


# ---------------------------------------------------------------------------- the locked phase


@dataclass(frozen=True, eq=False)
class PhaseFit:
    """Locked mode: ``position = phase + spacing · index`` with the exact ratio, plus the free-slope check.

    ``residuals`` are ``position − (phase + spacing·index)``; ``phase_se`` is the
    standard error of the phase (1.2533 · σ / √n, the median's). ``free`` is a
    robust (Siegel) line through the same points and ``slope_ppm`` its slope's
    deviation from ``spacing`` in parts per million (``slope_ppm_se`` its
    approximate standard error): above ~1 ppm the lock is not holding.
    """

    spacing: Fraction
    phase: float
    residuals: np.ndarray = field(repr=False)
    rms: float
    mad: float
    max_abs: float
    n: int
    phase_se: float
    free: LineFit = field(repr=False)
    slope_ppm: float
    slope_ppm_se: float

    def __call__(self, index: ArrayLike) -> np.ndarray | float:
        """The position of pulse ``index`` (integral indices are exact; fractional ones allowed)."""
        a = np.asarray(index)
        if a.dtype.kind in "iu" or (a.dtype.kind == "f" and np.all(np.rint(a) == a)):
            out = self.phase + exact_multiple(self.spacing, a)
        else:
            out = self.phase + float(self.spacing) * a.astype(np.float64)
        return float(out) if np.ndim(out) == 0 else out

    def index_at(self, position: ArrayLike) -> np.ndarray | float:
        """The fractional pulse index at ``position``."""
        out = (np.asarray(position, dtype=np.float64) - self.phase) / float(self.spacing)
        return float(out) if np.ndim(out) == 0 else out

    @property
    def sigma(self) -> float:
        return MAD_TO_SIGMA * self.mad


def fit_phase(indices: ArrayLike, positions: ArrayLike, spacing: Fraction | int) -> PhaseFit:
    """The phase of a locked pulse train: ``median(positions − spacing · indices)``, slope fixed at ``spacing``.

    ``indices`` are integer pulse indices (e.g. from :func:`assign_indices`) and
    ``positions`` their edges on a gap-free axis (one lock segment; close audio
    overflow gaps first, see :func:`rig.timebase.segments.close_sample_gaps`).
    The median makes the phase robust to the odd bad edge; the free-slope fit
    (Siegel) reports how far the train's own slope is from the nominal one.
    """
    k = _as_index(indices).ravel()
    pos = np.asarray(positions, dtype=np.float64).ravel()
    if len(k) != len(pos):
        raise ValueError(f"indices and positions differ in length ({len(k)} vs {len(pos)})")
    if len(k) < 2:
        raise ValueError(f"a phase fit needs at least 2 pulses, got {len(k)}")
    sp = Fraction(spacing)
    e = pos - exact_multiple(sp, k)
    phase = float(np.median(e))
    res = e - phase
    mad = float(np.median(np.abs(res)))
    sigma = MAD_TO_SIGMA * mad
    free = siegel_fit(k, pos)
    s = float(sp)
    slope_ppm = float((free.slope - s) / s * 1e6)
    rms, max_abs = float(np.sqrt(np.mean(res**2))), float(np.max(np.abs(res)))
    phase_se, slope_ppm_se = float(1.2533 * sigma / math.sqrt(len(k))), float(free.slope_se / s * 1e6)
    return PhaseFit(sp, phase, res, rms, mad, max_abs, len(k), phase_se, free, slope_ppm, slope_ppm_se)


# ---------------------------------------------------------------------------- pairing two counters


@dataclass(frozen=True)
class OffsetResolution:
    """The integer ``offset`` with ``b = a + offset`` at the same instant, and how clear-cut it is.

    ``fraction`` is the median difference minus ``offset`` (in periods, within
    ±0.5); ``margin`` = 0.5 − |fraction| is the distance to the rounding boundary
    (periods; ``margin_ns`` in ns). ``spread`` is the robust σ of the per-event
    differences (periods), ``sem`` the median's standard error, ``agreement`` the
    share of events that round to ``offset`` on their own.
    """

    offset: int
    fraction: float
    margin: float
    margin_ns: float
    spread: float
    sem: float
    agreement: float
    n: int


class AmbiguityError(ValueError):
    """The integer offset between two counters cannot be told from the evidence (``resolution`` says why)."""

    def __init__(self, message: str, resolution: OffsetResolution | None = None):
        super().__init__(message)
        self.resolution = resolution


def resolve_offset(
    a_times_ns: ArrayLike,
    b_times_ns: ArrayLike,
    period_ns: float,
    *,
    a_counter: ArrayLike | None = None,
    b_counter: ArrayLike | None = None,
    min_margin: float = 0.1,
    min_agreement: float = 0.5,
    z: float = 4.0,
) -> OffsetResolution:
    """The integer offset between two counters that tick once per ``period_ns``, from host times of each.

    ``a_times_ns[i]`` is the (approximate) host time of counter A's value
    ``a_counter[i]``, likewise for B; counters default to 0, 1, 2 … For every A
    event, B's (fractional) count at that host time is interpolated from B's
    events (so clock drift over a long take and missing events do not matter),
    and ``d = b(t) − a`` is the event's offset; the result is the median of the
    ``d``, rounded. A events outside B's time span are not used.

    Refused with :class:`AmbiguityError` when the median is within ``min_margin``
    periods of a rounding boundary (or within ``z`` standard errors of it), or
    when fewer than ``min_agreement`` of the events agree with the rounded
    value: a constant latency difference between the two host-time sources
    moves the median, and that is the real risk, so the default margin is a
    tenth of a period (1.1 ms at 90 fps).
    """
    if not period_ns > 0:
        raise ValueError(f"period_ns must be positive, got {period_ns!r}")
    ta = np.asarray(a_times_ns).ravel()
    tb = np.asarray(b_times_ns).ravel()
    ca = np.arange(len(ta), dtype=np.int64) if a_counter is None else _as_index(a_counter).ravel()
    cb = np.arange(len(tb), dtype=np.int64) if b_counter is None else _as_index(b_counter).ravel()
    if len(ca) != len(ta) or len(cb) != len(tb):
        raise ValueError("each counter needs one host time per value")
    if len(ta) == 0 or len(tb) < 2:
        raise AmbiguityError(f"not enough events to pair (A: {len(ta)}, B: {len(tb)})")
    # a common origin in integer ns, so float64 keeps sub-ns resolution even for epoch times
    ref = int(np.asarray(tb).astype(np.int64)[0]) if tb.dtype.kind in "iu" else float(tb[0])
    fa = (
        (ta.astype(np.int64) - ref).astype(np.float64)
        if ta.dtype.kind in "iu" and isinstance(ref, int)
        else ta.astype(np.float64) - float(ref)
    )
    fb = (
        (tb.astype(np.int64) - ref).astype(np.float64)
        if tb.dtype.kind in "iu" and isinstance(ref, int)
        else tb.astype(np.float64) - float(ref)
    )
    order = np.argsort(fb, kind="stable")
    fb, cbs = fb[order], cb[order].astype(np.float64)
    inside = (fa >= fb[0]) & (fa <= fb[-1])
    if not np.any(inside):
        raise AmbiguityError("the two counters' host times do not overlap")
    d = np.interp(fa[inside], fb, cbs) - ca[inside]
    # d is in counts; its median rounded is the offset
    base = int(np.floor(np.median(d)))
    rel = d - base  # keep the subtraction exact-ish for huge counters
    med = float(np.median(rel))
    offset_rel = int(np.rint(med))
    offset = base + offset_rel
    fraction = med - offset_rel
    margin = 0.5 - abs(fraction)
    spread = float(MAD_TO_SIGMA * np.median(np.abs(rel - med)))
    n = int(inside.sum())
    sem = 1.2533 * spread / math.sqrt(n)
    agreement = float(np.mean(np.rint(rel) == offset_rel))
    result = OffsetResolution(
        offset, float(fraction), float(margin), float(margin * period_ns), spread, float(sem), agreement, n
    )
    if margin < max(min_margin, z * sem):
        raise AmbiguityError(
            f"offset {offset} is {margin:.3f} of a period from the rounding boundary "
            f"(needs {max(min_margin, z * sem):.3f}); "
            f"spread {spread:.3f} periods over {n} events",
            result,
        )
    if agreement < min_agreement:
        raise AmbiguityError(
            f"only {agreement:.0%} of {n} events agree on offset {offset} (spread {spread:.3f} periods)", result
        )
    log.debug(
        "resolve_offset: %d (fraction %+.3f, margin %.3f, spread %.3f, n %d)", offset, fraction, margin, spread, n
    )
    return result
