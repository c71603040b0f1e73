"""Robust straight lines through clock readings: Siegel, Theil–Sen (joint intercept), a lower envelope.

A device counter read against host time (NatNet frame numbers against receive
times, audio block starts against callback times, pulse-box microseconds
against serial arrival times) is a straight line plus jitter and outliers::

    >>> import numpy as np
    >>> k = np.arange(1000)
    >>> t = 5.0 + k / 90 + np.where(k % 10 == 0, 0.05, 0.0)     # every 10th reading 50 ms late
    >>> fit = siegel_fit(k, t)
    >>> round(fit.slope * 90, 9), round(fit.intercept, 9)
    (1.0, 5.0)
    >>> float(fit(90)), fit.n, fit.method
    (6.0, 1000, 'siegel')
    >>> ls = least_squares_fit(k, t)          # the comparison baseline: pulled by the late readings
    >>> round((ls.intercept - 5.0) * 1e3, 1)    # ms
    5.1

Host *receive* times are true time plus a latency that is never negative, so
the honest line is the one under the points, not through their middle:
:func:`lower_envelope_fit` puts it at a low quantile of the residuals and
reports the median latency above it (``bias``). The constant floor of that
latency (wire, driver, scheduler minimum) is not observable from host times
alone; only a hardware reference (pulse, timecode) can measure it::

    >>> rng = np.random.default_rng(1)
    >>> arrival = 5.0 + k / 90 + 0.0004 + rng.exponential(0.001, k.size)   # 0.4 ms floor + queueing
    >>> env = lower_envelope_fit(k, arrival)
    >>> abs(env.intercept - 5.0004) < 5e-5, round(env.bias * 1e3, 1)      # bias: median queueing (ms)
    (True, 0.7)

Numerics: ``x`` and ``y`` are centred before fitting (exactly, in integer
arithmetic for integer inputs) so that frame numbers near 1e5 against
nanoseconds near 1e18 keep float64 precision; the fit keeps the centres
(``x_ref``, ``y_ref``) and evaluates ``y_ref + (intercept_ref + slope · (x − x_ref))``.
Use :meth:`LineFit.delta` for values relative to ``y_ref`` when ``y`` is an epoch
in nanoseconds (float64 cannot hold those to better than 256 ns).

Large inputs: Siegel's repeated medians and Theil–Sen are O(n²) in
``scipy.stats`` (about 0.07 s and 0.2 s at 2 000 points, measured; 100 000 points
would take minutes). Above ``max_points`` the *slope* is computed on a
deterministic stratified subsample (one point, drawn with a fixed seed, from
each of ``max_points`` equal-count strata along ``x``); the intercept, the
residuals and their statistics always use every point. The subsample costs
statistical efficiency only (slope standard error grows by ``√(n/max_points)``),
never robustness: the breakdown point is the estimator's (50 % Siegel, 29 %
Theil–Sen). With 2 000 points over a take the slope error is far below
the jitter the intercept is measured against.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import siegelslopes, theilslopes

__all__ = ["MAD_TO_SIGMA", "LineFit", "least_squares_fit", "lower_envelope_fit", "siegel_fit", "theil_sen_fit"]

log = logging.getLogger(__name__)

MAD_TO_SIGMA = 1.482602218505602  # σ of a normal distribution per median absolute deviation

SIEGEL_MAX_POINTS = 2000
THEIL_SEN_MAX_POINTS = 2000
_SUBSAMPLE_SEED = 0x51E6E1


@dataclass(frozen=True, eq=False)
class LineFit:
    """``y ≈ intercept + slope · x``, with the residuals of every point.

    ``residuals`` are ``y − fit(x)`` in the input order (float64, computed in the
    centred frame). ``mad`` is their median absolute deviation about zero
    (multiply by :data:`MAD_TO_SIGMA` — or use :attr:`sigma` — for a normal-equivalent
    standard deviation). ``n`` counts the points, ``slope_points`` those the slope
    was computed from (fewer than ``n`` when subsampled). ``bias`` is set by
    :func:`lower_envelope_fit` only: the median of the points' height above the line.
    """

    slope: float
    intercept: float  # y at x = 0 (may be imprecise when y is a ns epoch; see delta)
    residuals: np.ndarray = field(repr=False)
    mad: float
    n: int
    method: str
    x_ref: int | float = 0
    y_ref: int | float = 0
    intercept_ref: float = 0.0  # fitted y − y_ref at x = x_ref
    slope_points: int = 0
    slope_se: float = float("nan")  # approximate: least-squares formula with the robust sigma
    bias: float | None = None

    def __call__(self, x: ArrayLike) -> np.ndarray | float:
        """The fitted ``y`` at ``x`` (float64; a float for a scalar)."""
        out = self.y_ref + self.delta(x)
        return float(out) if np.ndim(out) == 0 else out

    def delta(self, x: ArrayLike) -> np.ndarray:
        """The fitted ``y − y_ref`` at ``x``: full float64 precision even when ``y_ref`` is huge."""
        return self.intercept_ref + self.slope * _centred(x, self.x_ref)

    def inverse(self, y: ArrayLike) -> np.ndarray | float:
        """The ``x`` at which the line reaches ``y``."""
        out = self.x_ref + (_centred(y, self.y_ref) - self.intercept_ref) / self.slope
        return float(out) if np.ndim(out) == 0 else out

    @property
    def sigma(self) -> float:
        """Normal-equivalent standard deviation of the residuals (1.4826 · mad)."""
        return MAD_TO_SIGMA * self.mad

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals**2))) if self.n else float("nan")


# ---------------------------------------------------------------------------- helpers


def _as_1d(values: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(values)
    if a.ndim != 1:
        a = a.ravel()
    if a.dtype.kind not in "iuf":
        a = a.astype(np.float64)
    if a.dtype.kind == "u":
        a = a.astype(np.int64)
    if a.dtype.kind == "f":
        a = a.astype(np.float64, copy=False)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} has non-finite values")
    return a


def _reference(a: np.ndarray) -> int | float:
    """A centre for ``a``: its median, as an int for integer arrays (so centring is exact)."""
    mid = a[np.argsort(a, kind="stable")[len(a) // 2]] if a.dtype.kind == "i" else float(np.median(a))
    return int(mid) if a.dtype.kind == "i" else mid


def _centred(values: ArrayLike, ref: float) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype.kind in "iu" and isinstance(ref, int):
        return (a.astype(np.int64) - np.int64(ref)).astype(np.float64)
    return np.asarray(a, dtype=np.float64) - float(ref)


def _prepare(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray, int | float, int | float]:
    xa, ya = _as_1d(x, "x"), _as_1d(y, "y")
    if len(xa) != len(ya):
        raise ValueError(f"x and y differ in length ({len(xa)} vs {len(ya)})")
    if len(xa) < 2:
        raise ValueError(f"a line needs at least 2 points, got {len(xa)}")
    x_ref, y_ref = _reference(xa), _reference(ya)
    dx, dy = _centred(xa, x_ref), _centred(ya, y_ref)
    if np.ptp(dx) == 0:
        raise ValueError("all x are equal: the slope is undefined")
    return dx, dy, x_ref, y_ref


def stratified_subsample(x: np.ndarray, m: int, seed: int = _SUBSAMPLE_SEED) -> np.ndarray:
    """Indices of ``m`` points of ``x``: one drawn (fixed seed) from each of ``m`` equal-count strata along ``x``.

    Deterministic for a given input, so a fit is re-runnable bit for bit; random
    within a stratum, so a periodic pattern in the data cannot alias with the
    choice.
    """
    n = len(x)
    if m >= n:
        return np.arange(n)
    order = np.argsort(x, kind="stable")
    bounds = np.linspace(0, n, m + 1)
    lo = np.floor(bounds[:-1]).astype(np.int64)
    hi = np.maximum(np.floor(bounds[1:]).astype(np.int64), lo + 1)
    rng = np.random.default_rng(seed)
    pick = lo + np.floor(rng.random(m) * (hi - lo)).astype(np.int64)
    return np.sort(order[np.minimum(pick, n - 1)])


def _finish(
    dx: np.ndarray,
    dy: np.ndarray,
    x_ref,
    y_ref,
    slope: float,
    intercept_ref: float,
    method: str,
    slope_points: int,
    sub: np.ndarray | None = None,
    bias: float | None = None,
) -> LineFit:
    residuals = dy - (intercept_ref + slope * dx)
    mad = (
        float(np.median(np.abs(residuals)))
        if bias is None
        else float(np.median(np.abs(residuals - np.median(residuals))))
    )
    xs = dx if sub is None else dx[sub]
    sxx = float(np.sum((xs - xs.mean()) ** 2))
    slope_se = MAD_TO_SIGMA * mad / np.sqrt(sxx) if sxx > 0 else float("nan")
    intercept = float(y_ref) + intercept_ref - slope * float(x_ref)
    return LineFit(
        float(slope),
        intercept,
        residuals,
        mad,
        len(dx),
        method,
        x_ref,
        y_ref,
        float(intercept_ref),
        int(slope_points),
        float(slope_se),
        bias,
    )


def _subset(dx: np.ndarray, max_points: int | None) -> np.ndarray | None:
    if max_points is None or len(dx) <= max_points:
        return None
    if max_points < 3:
        raise ValueError(f"max_points must be at least 3, got {max_points}")
    return stratified_subsample(dx, max_points)


# ---------------------------------------------------------------------------- estimators


def siegel_fit(x: ArrayLike, y: ArrayLike, *, max_points: int | None = SIEGEL_MAX_POINTS) -> LineFit:
    """Siegel's repeated-medians line (``scipy.stats.siegelslopes``), intercept ``median(y − slope·x)``.

    Breakdown point 50 %: up to half the points may be arbitrarily wrong. Above
    ``max_points`` points the slope comes from a stratified subsample (see the
    module docstring; ``None`` = always exact, O(n²)); the intercept and
    residuals use all points.
    """
    dx, dy, x_ref, y_ref = _prepare(x, y)
    sub = _subset(dx, max_points)
    xs, ys = (dx, dy) if sub is None else (dx[sub], dy[sub])
    slope = float(siegelslopes(ys, xs).slope)
    intercept_ref = float(np.median(dy - slope * dx))
    return _finish(dx, dy, x_ref, y_ref, slope, intercept_ref, "siegel", len(xs), sub)


def theil_sen_fit(x: ArrayLike, y: ArrayLike, *, max_points: int | None = THEIL_SEN_MAX_POINTS) -> LineFit:
    """Theil–Sen line: median pairwise slope, and the *joint* intercept ``median(y − slope·x)``.

    Never Theil–Sen's "separate" intercept ``median(y) − slope·median(x)``: with
    one-sided outliers (late packets) it is biased by them. Breakdown point 29 %.
    Subsampling above ``max_points`` as for :func:`siegel_fit`.
    """
    dx, dy, x_ref, y_ref = _prepare(x, y)
    sub = _subset(dx, max_points)
    xs, ys = (dx, dy) if sub is None else (dx[sub], dy[sub])
    slope = float(theilslopes(ys, xs, method="joint").slope)
    intercept_ref = float(np.median(dy - slope * dx))
    return _finish(dx, dy, x_ref, y_ref, slope, intercept_ref, "theil-sen", len(xs), sub)


def least_squares_fit(x: ArrayLike, y: ArrayLike) -> LineFit:
    """Ordinary least squares: the comparison baseline (what XDF/pyxdf-style dejittering does), not for production."""
    dx, dy, x_ref, y_ref = _prepare(x, y)
    xm, ym = dx.mean(), dy.mean()
    slope = float(np.sum((dx - xm) * (dy - ym)) / np.sum((dx - xm) ** 2))
    return _finish(dx, dy, x_ref, y_ref, slope, float(ym - slope * xm), "least-squares", len(dx))


def lower_envelope_fit(
    x: ArrayLike,
    y: ArrayLike,
    quantile: float = 0.02,
    *,
    bins: int = 64,
    iterations: int = 3,
    min_per_bin: int = 25,
    max_points: int | None = SIEGEL_MAX_POINTS,
) -> LineFit:
    """The line under latency-biased timestamps (``y`` = true time + a latency ≥ 0).

    1. A Siegel fit gives a robust starting slope.
    2. The points are cut into up to ``bins`` equal-count strata along ``x`` (at
       least ``min_per_bin`` each); in each, the ``quantile`` of the residuals marks
       the local floor. A Theil–Sen line through those floors is the new slope
       (so a latency that changes over the take — a busier network in the second
       half — does not tilt the line, as long as its floor stays put); the
       intercept puts the line at the ``quantile`` of all residuals. Repeated
       ``iterations`` times (it settles in one or two).
    3. ``bias`` is the median of the points' height above the line: the median
       latency above its floor, i.e. what a median fit would have been off by.
       The floor itself (the smallest latency) is *not observable* from host
       times; the returned line is "true time + floor".

    ``quantile`` trades noise for bias: 0 follows the single earliest point (and
    any clock glitch below the line); a few percent is stable with thousands of
    points and sits within the floor's sharpness. ``residuals`` are ``y − line``
    (mostly ≥ 0); ``mad`` is their spread about their median (the latency
    jitter).
    """
    if not 0.0 <= quantile < 0.5:
        raise ValueError(f"quantile must be in [0, 0.5), got {quantile}")
    dx, dy, x_ref, y_ref = _prepare(x, y)
    start = siegel_fit(dx, dy, max_points=max_points)
    slope = start.slope
    nbins = min(bins, len(dx) // max(min_per_bin, 1))
    if nbins >= 3:
        order = np.argsort(dx, kind="stable")
        strata = np.array_split(order, nbins)
        for _ in range(max(iterations, 1)):
            r = dy - slope * dx
            bx = np.array([np.median(dx[s]) for s in strata])
            by = np.array([np.quantile(r[s], quantile) for s in strata]) + slope * bx
            new = float(theilslopes(by, bx, method="joint").slope)
            if new == slope:
                break
            slope = new
    else:
        log.debug("lower_envelope_fit: %d points, too few for strata; slope from the Siegel fit", len(dx))
    r = dy - slope * dx
    intercept_ref = float(np.quantile(r, quantile))
    bias = float(np.median(r) - intercept_ref)
    return _finish(
        dx,
        dy,
        x_ref,
        y_ref,
        slope,
        intercept_ref,
        f"lower-envelope(q={quantile:g})",
        start.slope_points,
        None if start.slope_points == len(dx) else stratified_subsample(dx, start.slope_points),
        bias,
    )
