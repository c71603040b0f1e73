"""Robust line fits (rig.timebase.robust) on synthetic clock readings with known answers."""

from __future__ import annotations

import doctest
import time

import numpy as np
import pytest
from scipy.stats import theilslopes

import rig.timebase
from rig.timebase import counting, lock, robust, segments
from rig.timebase.robust import LineFit, least_squares_fit, lower_envelope_fit, siegel_fit, theil_sen_fit

PERIOD_NS = 1e9 / 90


@pytest.mark.parametrize("module", [rig.timebase, robust, counting, segments, lock], ids=lambda m: m.__name__)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    assert result.attempted > 0


def _clock(n: int, seed: int, outliers: float, noise_ns: float = 50e3):
    """NatNet-like frame numbers against host ns: 35 ppm drift, Gaussian jitter, one-sided late outliers."""
    rng = np.random.default_rng(seed)
    k = np.arange(n, dtype=np.int64) + 250_000
    slope = PERIOD_NS * (1 + 35e-6)
    truth = 3.0e12 + (k - k[0]) * slope
    late = rng.random(n) < outliers
    y = truth + rng.normal(0, noise_ns, n) + np.where(late, rng.uniform(0.5e6, 5e6, n), 0.0)
    return k, y, truth, slope


@pytest.mark.parametrize("fit", [siegel_fit, theil_sen_fit], ids=["siegel", "theil-sen"])
@pytest.mark.parametrize("outliers", [0.0, 0.1, 0.2, 0.3])
def test_robust_fits_recover_the_line_and_least_squares_does_not(fit, outliers):
    for seed in range(3):
        k, y, truth, slope = _clock(1500, seed, outliers)
        f = fit(k, y)
        err = np.max(np.abs(f(k) - truth))
        # a median with a fraction q of one-sided outliers sits at the 0.5/(1-q) quantile of the jitter
        allowed = 50e3 * (0.6 if outliers == 0.3 else 0.35) + 20e3
        assert err < allowed, (seed, err)
        assert abs(f.slope / slope - 1) < 2e-6
        if outliers:
            ls = least_squares_fit(k, y)
            assert np.max(np.abs(ls(k) - truth)) > 5 * err  # visibly worse


def test_joint_intercept_not_the_separate_one():
    """The reference's case (§4.2): 2 h of offsets every 5 s, 35 ppm, 50 µs noise, 8 % late by 0.5-5 ms.

    scipy's default "separate" intercept, median(y) − slope·median(x), is pulled by the late readings
    (hundreds of µs on some seeds); the joint one, median(y − slope·x), is not.
    """
    worst_separate = 0.0
    for seed in range(4):
        rng = np.random.default_rng(seed)
        x = np.arange(0, 7200, 5.0)
        truth = 35e-6 * x
        y = truth + rng.normal(0, 50e-6, x.size)
        late = rng.random(x.size) < 0.08
        y[late] += rng.uniform(0.5e-3, 5e-3, int(late.sum()))
        ours = theil_sen_fit(x, y)
        separate = theilslopes(y, x, method="separate")
        assert np.max(np.abs(ours(x) - truth)) < 15e-6
        worst_separate = max(worst_separate, np.max(np.abs(separate.intercept + separate.slope * x - truth)))
    assert worst_separate > 200e-6
    assert ours.method == "theil-sen"


def test_exact_on_noiseless_lines_with_huge_offsets():
    """x near 1e5 frames, y near 1.7e18 ns (an epoch): the centred fit keeps sub-ns precision."""
    k = np.arange(100_000, 103_000, dtype=np.int64)
    y = 1_700_000_000_123_456_789 + (k - 100_000) * 11_111_111  # exact integers
    for fit in (siegel_fit, theil_sen_fit, least_squares_fit):
        f = fit(k, y)
        assert f.slope == pytest.approx(11_111_111, rel=1e-12)
        assert np.max(np.abs(f.delta(k) - (y - f.y_ref))) < 1e-3  # ns
        assert isinstance(f.y_ref, int)
        assert f.inverse(f(101_500)) == pytest.approx(101_500, abs=1e-3)


def test_float_inputs_and_scalar_calls():
    x = np.linspace(0.0, 100.0, 101)
    f = siegel_fit(x, 3.0 - 0.5 * x)
    assert isinstance(f(4.0), float)
    assert f(4.0) == pytest.approx(1.0)
    assert f.n == 101 and f.slope_points == 101 and f.mad == pytest.approx(0.0, abs=1e-12)
    assert f.residuals.dtype == np.float64 and f.residuals.shape == (101,)


def test_large_inputs_subsample_the_slope_only():
    k, y, _, slope = _clock(100_000, 11, 0.2)
    f = siegel_fit(k, y)
    assert f.slope_points == robust.SIEGEL_MAX_POINTS and f.n == 100_000
    assert np.median(f.residuals) == pytest.approx(0.0, abs=1e-3)  # ns: the intercept used every point
    assert abs(f.slope / slope - 1) < 1e-7
    again = siegel_fit(k, y)
    assert again.slope == f.slope  # deterministic: re-runnable bit for bit
    exact = theil_sen_fit(k[:1000], y[:1000], max_points=None)
    assert exact.slope_points == 1000


def test_lower_envelope_under_latency_biased_arrivals():
    """Receive time = truth + 0.4 ms floor + queueing: the envelope finds truth + floor, bias ≈ median queueing."""
    rng = np.random.default_rng(5)
    k = np.arange(20_000, dtype=np.int64)
    slope = PERIOD_NS * (1 - 20e-6)
    truth = 5e11 + k * slope
    queue = rng.exponential(1e6, k.size)
    y = truth + 0.4e6 + queue
    env = lower_envelope_fit(k, y)
    med = siegel_fit(k, y)
    floor_err = np.max(np.abs(env(k) - (truth + 0.4e6)))
    assert floor_err < 60e3  # the 2 % quantile of an exponential of 1 ms is 20 µs
    assert env.bias == pytest.approx(np.median(queue), rel=0.05)
    assert np.median(med(k) - (truth + 0.4e6)) > 0.6e6  # a median fit carries the queueing
    assert np.mean(env.residuals >= 0) > 0.97
    assert env.method.startswith("lower-envelope")


def test_lower_envelope_keeps_its_slope_when_the_latency_changes():
    """Busier second half (more queueing, same floor): a median fit tilts, the envelope does not."""
    rng = np.random.default_rng(8)
    k = np.arange(30_000, dtype=np.int64)
    truth = k * PERIOD_NS
    scale = np.where(k < 15_000, 0.2e6, 2e6)
    y = truth + 0.3e6 + rng.exponential(1.0, k.size) * scale
    env = lower_envelope_fit(k, y)
    med = siegel_fit(k, y)
    assert abs(env.slope - PERIOD_NS) * k[-1] < 0.1e6  # < 0.1 ms over the take
    assert abs(med.slope - PERIOD_NS) * k[-1] > 0.5e6
    assert np.max(np.abs(env(k) - (truth + 0.3e6))) < 0.15e6


def test_lower_envelope_small_inputs():
    x = np.arange(10.0)
    env = lower_envelope_fit(x, 2 * x + np.r_[0, 1, 0, 2, 0, 0, 3, 0, 1, 0], quantile=0.0)
    assert env.slope == pytest.approx(2.0)
    assert env.intercept == pytest.approx(0.0)
    assert env.bias == pytest.approx(0.0)


@pytest.mark.parametrize(
    "x, y, message",
    [([1.0, 2.0], [1.0], "differ in length"), ([1.0], [1.0], "at least 2"), ([1.0, 1.0, 1.0], [1.0, 2.0, 3.0], "all x are equal"),
     ([1.0, np.nan], [1.0, 2.0], "non-finite")],
)  # fmt: skip
def test_bad_inputs(x, y, message):
    with pytest.raises(ValueError, match=message):
        siegel_fit(x, y)


def test_lower_envelope_rejects_a_silly_quantile():
    with pytest.raises(ValueError, match="quantile"):
        lower_envelope_fit([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], quantile=0.7)


def test_linefit_is_a_dataclass_with_the_documented_fields():
    f = least_squares_fit([0, 1, 2, 3], [1.0, 3.0, 5.0, 7.0])
    assert isinstance(f, LineFit)
    assert (f.slope, f.intercept, f.n, f.method) == (pytest.approx(2.0), pytest.approx(1.0), 4, "least-squares")
    assert f.rms == pytest.approx(0.0, abs=1e-12) and f.sigma == pytest.approx(0.0, abs=1e-12)


def test_timing_on_100k_points(record_property):
    """Not an assertion of speed: the figures go in the test report (``-rP``/junit properties)."""
    k, y, _, _ = _clock(100_000, 2, 0.1)
    timings = {}
    for fit in (siegel_fit, theil_sen_fit, lower_envelope_fit, least_squares_fit):
        t = time.perf_counter()
        fit(k, y)
        timings[fit.__name__] = time.perf_counter() - t
        record_property(f"{fit.__name__}_100k_s", round(timings[fit.__name__], 4))
    print("fit times on 100k points:", {name: f"{t * 1e3:.0f} ms" for name, t in timings.items()})
