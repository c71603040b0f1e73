"""Counting (rig.timebase.counting): exact ratios, pulse indices, the locked phase, integer offsets."""

from __future__ import annotations

import logging
from fractions import Fraction

import numpy as np
import pytest

from rig.timebase.counting import (
    AmbiguityError,
    assign_indices,
    exact_multiple,
    exact_rate,
    fit_phase,
    nominal_ratio,
    resolve_offset,
)

R90 = Fraction(1600, 3)
S90 = float(R90)


# ---------------------------------------------------------------------------- ratios


@pytest.mark.parametrize(
    "fs, fps, ratio",
    [(48_000, 90, Fraction(1600, 3)), (48_000, 90.0, Fraction(1600, 3)), (48_000, 89.91, Fraction(8008, 15)),
     (44_100, 90, Fraction(490)), (48_000, 120, Fraction(400)), (48_000, 59.94, Fraction(4004, 5)),
     (48_000, 29.97, Fraction(8008, 5)), (48_000, 23.976, Fraction(2002)), (96_000, 359.64, Fraction(16016, 60)),
     (48_000, Fraction(90_000, 1001), Fraction(8008, 15)), (48_000, "30000/1001", Fraction(8008, 5)),
     (48_000, 90_000 / 1001, Fraction(8008, 15))],
)  # fmt: skip
def test_nominal_ratio(fs, fps, ratio):
    assert nominal_ratio(fs, fps) == ratio


def test_odd_rates_are_taken_as_given_with_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="rig.timebase.counting"):
        assert exact_rate(100.5) == Fraction(201, 2)
        assert exact_rate(44.96) == Fraction(1124, 25)  # not mistaken for 45 000/1001
    assert "neither whole nor NTSC" in caplog.text


@pytest.mark.parametrize("bad", [0, -90, float("nan"), float("inf")])
def test_bad_rates(bad):
    with pytest.raises(ValueError):
        exact_rate(bad)
    with pytest.raises(ValueError):
        nominal_ratio(48_000.5, 90)  # type: ignore[arg-type]


def test_exact_multiple_is_exact():
    k = np.array([0, 1, 2, 3, 299_999, 10**9, -7], dtype=np.int64)
    got = exact_multiple(Fraction(8008, 15), k)
    want = [float(Fraction(8008, 15) * int(v)) for v in k]
    assert got.tolist() == want
    huge = exact_multiple(Fraction(8008, 15), np.array([2**60]))  # beyond int64 products: Python integers
    assert huge[0] == float(Fraction(8008, 15) * 2**60)


# ---------------------------------------------------------------------------- pulse indices


def _train(n, seed, *, noise=0.03, missing=0.0, extra=0.0, phase=123.4):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    pos = phase + S90 * k + rng.normal(0, noise, n)
    keep = rng.random(n) >= missing
    k, pos = k[keep], pos[keep]
    labels = k.copy()
    if extra:
        x = rng.uniform(pos[0], pos[-1], int(extra * n))
        pos = np.r_[pos, x]
        labels = np.r_[labels, np.full(len(x), -1)]
        order = np.argsort(pos)
        pos, labels = pos[order], labels[order]
    return pos, labels


def _check(a, labels, *, wrong_allowed=0):
    """Indices right up to one common origin; extras rejected, true edges kept (a few coincidences allowed)."""
    got = labels[a.accepted]
    true = got >= 0
    shift = a.indices[true] - got[true]
    assert np.all(shift == shift[0])
    assert int(np.sum(~true)) <= wrong_allowed  # extras that happen to land on the grid of a missing pulse
    assert int(np.sum(labels[~a.accepted] >= 0)) <= wrong_allowed


def test_clean_train():
    pos, _ = _train(5000, 1)
    a = assign_indices(pos, R90)
    assert a.indices.tolist() == list(range(5000))
    assert a.rejected == () and a.slips == () and a.missing == 0
    assert a.noise == pytest.approx(0.03 * np.sqrt(2), rel=0.1)


def test_missing_and_extra_edges():
    for seed in range(3):
        pos, labels = _train(20_000, seed, missing=0.05, extra=0.05)
        a = assign_indices(pos, R90)
        _check(a, labels, wrong_allowed=3)
        assert len(a.rejected) >= 0.05 * 20_000 - 3
        assert a.missing == pytest.approx(0.05 * 20_000, rel=0.15)
        assert np.all(np.diff(a.indices) > 0)


def test_a_glitch_next_to_a_true_edge_is_the_one_dropped():
    pos, labels = _train(200, 2)
    glitches = [pos[100] - 0.4, pos[150] + 0.3]  # double triggers, within the tolerance of the grid
    allp, lab = np.r_[pos, glitches], np.r_[labels, -1, -1]
    order = np.argsort(allp)
    a = assign_indices(allp[order], R90, tolerance=0.5)
    _check(a, lab[order])
    assert len(a.rejected) == 2 and a.slips == ()


def test_first_edges_glitchy():
    pos, labels = _train(300, 4)
    pos = np.r_[pos[0] - 200.0, pos[0] - 77.0, pos]
    labels = np.r_[-1, -1, labels]
    a = assign_indices(pos, R90)
    _check(a, labels)
    assert a.rejected == (0, 1)


def _lose(pos, after_edge, samples):
    """Lose ``samples`` recorded samples starting just after edge ``after_edge``: edges inside vanish, later ones move."""
    at = pos[after_edge] + 10.0
    keep = (pos < at) | (pos >= at + samples)
    out = np.where(pos >= at + samples, pos - samples, pos)
    return out[keep], keep


def test_lost_samples_shorter_than_a_spacing_are_exact():
    pos, _ = _train(3000, 5)
    pos, _ = _lose(pos, 999, 512)  # one 512-sample block lost
    a = assign_indices(pos, R90)
    assert a.indices.tolist() == list(range(3000))
    (slip,) = a.slips
    assert slip.index == 1000 and slip.edge == 1000 and slip.step == pytest.approx(-512, abs=0.2) and not slip.by_clock


def test_lost_samples_longer_than_a_spacing_need_the_clock():
    pos, _ = _train(3000, 6)
    truth = np.arange(3000)
    pos, keep = _lose(pos, 999, 1024)  # two blocks, more than a spacing: pulse 1000 fell in the gap
    truth = truth[keep]
    alone = assign_indices(pos, R90)
    assert alone.indices[1000] == 1000 and truth[1000] == 1001  # the grid alone cannot count the pulse in the gap
    assert alone.slips[0].step == pytest.approx(S90 - 1024, abs=0.3)
    rng = np.random.default_rng(0)
    clock = pos + np.where(truth > 1000, 1024.0, 0.0) + rng.normal(0, 60.0, len(pos))  # ADC time × Fs: ±1.3 ms
    a = assign_indices(pos, R90, clock=clock)
    assert a.indices.tolist() == truth.tolist()
    assert a.slips[0].by_clock and a.slips[0].step == pytest.approx(-1024, abs=0.2)


def test_a_loss_of_whole_spacings_is_invisible_without_the_clock():
    pos, _ = _train(3000, 12)
    truth = np.arange(3000)
    pos, keep = _lose(pos, 1499, 1600)  # exactly three spacings: the grid does not even jump
    truth = truth[keep]
    alone = assign_indices(pos, R90)
    assert alone.slips == () and alone.indices[-1] == truth[-1] - 3
    rng = np.random.default_rng(1)
    clock = pos + np.where(truth >= 1500, 1600.0, 0.0) + rng.normal(0, 60.0, len(pos))
    clock[200] += 5000.0  # one bad clock reading changes nothing
    a = assign_indices(pos, R90, clock=clock)
    assert a.indices.tolist() == truth.tolist()
    (slip,) = a.slips
    assert slip.by_clock and slip.index == truth[slip.edge] and slip.step == pytest.approx(-1600, abs=0.2)


def test_drift_and_a_long_dropout_are_followed():
    """20 ppm (0.0107 sample per pulse) and 300 pulses without edges (an unplugged cable for 3 s)."""
    rng = np.random.default_rng(7)
    k = np.arange(10_000)
    pos = 5.0 + S90 * k * (1 + 20e-6) + rng.normal(0, 0.03, k.size)
    keep = (k < 4000) | (k >= 4300)
    a = assign_indices(pos[keep], R90)
    assert a.indices.tolist() == k[keep].tolist()
    assert a.slips == ()


def test_position_units_other_than_samples():
    """A serial pulse box's microseconds: spacing 11 111.1 µs, jitter 30 µs."""
    rng = np.random.default_rng(9)
    k = np.arange(2000)
    us = 1e6 + k * (1e6 / 90) + rng.normal(0, 30, k.size)
    a = assign_indices(us[k % 7 != 3], 1e6 / 90)
    assert a.indices.tolist() == k[k % 7 != 3].tolist()


def test_assign_indices_input_checks():
    with pytest.raises(ValueError, match="increasing"):
        assign_indices([3.0, 1.0], R90)
    with pytest.raises(ValueError, match="positive"):
        assign_indices([1.0, 2.0], 0.0)
    with pytest.raises(ValueError, match="one value per edge"):
        assign_indices([1.0, 2.0], R90, clock=[1.0])
    empty = assign_indices([], R90)
    assert len(empty.indices) == 0 and empty.missing == 0


# ---------------------------------------------------------------------------- phase


def test_locked_phase_to_a_fraction_of_a_microsecond():
    rng = np.random.default_rng(10)
    k = np.arange(0, 108_000)  # 20 minutes of pulses
    phase = 321.123456
    pos = phase + exact_multiple(R90, k) + rng.normal(0, 0.03, k.size)
    pos[rng.random(k.size) < 0.01] += 3.0  # 1 % bad edges
    fit = fit_phase(k, pos, R90)
    assert abs(fit.phase - phase) < max(4 * fit.phase_se, 1e-3)  # 1e-3 sample = 21 ns
    assert abs(fit.slope_ppm) < 0.01 and fit.slope_ppm_se < 0.01
    assert fit.n == k.size and fit.spacing == R90
    assert fit.sigma == pytest.approx(0.03, rel=0.1)
    assert fit(np.array([0, 3])).tolist() == pytest.approx([fit.phase, fit.phase + 1600])
    assert fit.index_at(fit.phase + 1600) == pytest.approx(3.0)


def test_free_slope_shows_a_drift():
    k = np.arange(0, 9000)
    pos = 10.0 + S90 * k * (1 + 20e-6)
    fit = fit_phase(k, pos, R90)
    assert fit.slope_ppm == pytest.approx(20.0, abs=1e-3)


def test_fit_phase_input_checks():
    with pytest.raises(ValueError, match="whole numbers"):
        fit_phase([0.5, 1.0], [1.0, 2.0], R90)
    with pytest.raises(ValueError, match="at least 2"):
        fit_phase([0], [1.0], R90)


# ---------------------------------------------------------------------------- offsets


def _streams(seed, *, latency_a=3e6, latency_b=0.5e6, drift_ppm=50.0, jitter=2e6):
    """Frame numbers (from 71 234) and pulse indices (from 0) with latency-biased host times over 20 minutes."""
    rng = np.random.default_rng(seed)
    period = 1e9 / 90
    n = 108_000
    host = lambda t: 2e15 + t * (1 + drift_ppm * 1e-6)
    frames = np.arange(n) + 71_234
    keep = rng.random(n) > 0.05
    t_frame = host(np.arange(n) * period)[keep] + latency_a + rng.uniform(0, jitter, keep.sum())
    pulses = np.arange(n - 300)
    t_pulse = host((pulses + 200) * period) + latency_b + rng.uniform(0, jitter / 4, len(pulses))
    return np.rint(t_frame).astype(np.int64), frames[keep], np.rint(t_pulse).astype(np.int64), pulses, period


def test_resolve_offset_frames_to_pulses():
    for seed in range(3):
        ta, fa, tb, pb, period = _streams(seed)
        res = resolve_offset(ta, tb, period, a_counter=fa, b_counter=pb)
        assert res.offset == -71_234 - 200  # pulse = frame − 71 434
        assert res.margin > 0.2 and res.margin_ns == pytest.approx(res.margin * period)
        assert res.agreement > 0.9 and res.n > 90_000


def test_resolve_offset_default_counters():
    period = 1e6
    ta = np.arange(100) * period + 0.2e6
    tb = (np.arange(100) + 5) * period
    assert resolve_offset(ta, tb, period).offset == -5  # B counts 5 fewer at any instant
    assert resolve_offset(ta, tb, period).fraction == pytest.approx(0.2)


def test_resolve_offset_refuses_when_ambiguous():
    """The latency difference is close to half a period: the integer is not clear-cut."""
    ta, fa, tb, pb, period = _streams(1, latency_a=0.5e6 + 0.47 * 1e9 / 90 - 1e6, jitter=2e6)
    with pytest.raises(AmbiguityError) as info:
        resolve_offset(ta, tb, period, a_counter=fa, b_counter=pb)
    assert info.value.resolution is not None and info.value.resolution.margin < 0.1


def test_resolve_offset_refuses_wide_spreads():
    rng = np.random.default_rng(2)
    period = 1e6
    ta = np.arange(2000) * period + rng.uniform(-1.5e6, 1.5e6, 2000)  # jitter wider than a period
    tb = np.arange(2000) * period
    with pytest.raises(AmbiguityError, match="agree"):
        resolve_offset(ta, tb, period, min_margin=0.0, z=0.0)


def test_resolve_offset_without_overlap():
    with pytest.raises(AmbiguityError, match="overlap"):
        resolve_offset([10, 11], [0, 1, 2], 1.0)
