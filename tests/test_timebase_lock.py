"""The lock monitor (rig.timebase.lock): word-clock loss detected fast, never on a locked take.

The issue's requirement: the sample clock drifting 20 ppm from minute 10 on (90 pulses/s, 48 kHz, edge noise
~0.03 sample rms) detected within 2 s of its onset and the segment after it flagged; no false alarm on a
20-minute locked take with the same noise; the same with 5 % of the pulses missing.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from rig.timebase.counting import assign_indices, exact_multiple, fit_phase
from rig.timebase.lock import LockMonitor, detect_lock_loss
from rig.timebase.segments import close_sample_gaps, find_sample_gaps

R90 = Fraction(1600, 3)
S90 = float(R90)
RATE = 90.0
TAKE = int(20 * 60 * RATE)  # 108 000 pulses
ONSET = int(10 * 60 * RATE)


def _take(seed, *, drift_ppm=0.0, onset=ONSET, missing=0.0, noise=0.03, n=TAKE, until=None):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    ramp = np.clip(k - onset, 0, None if until is None else until - onset)
    pos = 321.5 + exact_multiple(R90, k) + ramp * S90 * drift_ppm * 1e-6 + rng.normal(0, noise, n)
    keep = rng.random(n) >= missing
    return k[keep], pos[keep]


@pytest.mark.parametrize("missing", [0.0, 0.05])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_false_alarm_on_a_locked_20_minute_take(seed, missing):
    k, pos = _take(100 + seed, missing=missing)
    rep = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    assert rep.locked and rep.onset_index is None and rep.events == ()
    assert len(rep.segments) == 1 and rep.segments[0].locked and rep.segments[0].n == len(k)
    assert np.nanmax(np.abs(rep.window_ppm)) < 0.8 * rep.threshold_ppm
    assert abs(rep.slope_ppm) < 0.01
    assert rep.sigma == pytest.approx(0.03, rel=0.15)


@pytest.mark.parametrize("missing", [0.0, 0.05])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("sign", [1, -1])
def test_20_ppm_from_minute_10_detected_within_2_s(seed, missing, sign):
    k, pos = _take(seed, drift_ppm=sign * 20.0, missing=missing)
    rep = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    assert not rep.locked
    delay_from_true_onset = (rep.detected_index - ONSET) / RATE
    assert 0 < delay_from_true_onset < 2.0
    assert abs(rep.onset_index - ONSET) <= 0.2 * RATE  # onset to 0.2 s
    assert rep.detection_delay_s == pytest.approx((rep.detected_index - rep.onset_index) / RATE)
    locked, unlocked = rep.segments
    assert locked.locked and not unlocked.locked
    assert unlocked.start == rep.onset_index and unlocked.stop == TAKE  # flagged to the end of the take
    assert unlocked.ppm == pytest.approx(sign * 20.0, abs=0.05) and rep.slope_ppm == unlocked.ppm
    assert [e.kind for e in rep.events] == ["drift"] and rep.events[0].ppm == pytest.approx(sign * 20, abs=2)


def test_just_above_the_threshold_is_flagged_by_the_slope():
    k, pos = _take(3, drift_ppm=1.5, onset=9000, n=27_000)
    rep = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    assert not rep.locked and (rep.detected_index - 9000) / RATE < 10.0
    assert rep.segments[-1].ppm == pytest.approx(1.5, abs=0.05)


def test_slow_drift_below_the_threshold_is_caught_by_residual_growth():
    k, pos = _take(4, drift_ppm=0.5, onset=9000, n=27_000)
    rep = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    assert not rep.locked and rep.events[0].by == "cusum"
    assert (rep.detected_index - 9000) / RATE < 10.0  # 0.5 ppm walks 0.27 µs a second
    assert abs(rep.onset_index - 9000) < 5 * RATE


def test_relock_gets_a_new_locked_segment():
    k, pos = _take(5, drift_ppm=20.0, onset=9000, until=18_000, n=27_000)
    rep = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    assert [e.kind for e in rep.events] == ["drift", "relock"]
    a, b, c = rep.segments
    assert (a.locked, b.locked, c.locked) == (True, False, True)
    assert abs(b.start - 9000) < 20 and abs(c.start - 18_000) < 2 * rep.window
    shift = 9000 * S90 * 20e-6  # the phase moved by 0.96 samples while unlocked
    assert c.phase - a.phase == pytest.approx(shift, abs=0.05)


def test_unclosed_sample_gap_reads_as_a_step_not_a_lock_loss():
    k, pos = _take(6, n=27_000)
    pos = np.where(k >= 12_000, pos - 512.0, pos)
    rep = detect_lock_loss(k, pos, R90)
    assert rep.locked
    assert [(e.kind, e.onset_index) for e in rep.events] == [("step", 12_000)]
    assert rep.events[0].step == pytest.approx(-512, abs=0.05)
    assert [s.start for s in rep.segments] == [0, 12_000] and all(s.locked for s in rep.segments)


def test_outlier_edges_are_no_alarm():
    k, pos = _take(7, n=54_000)
    rng = np.random.default_rng(0)
    bad = rng.random(len(k)) < 0.005
    pos[bad] += rng.choice([-2.0, 2.0], int(bad.sum()))
    assert detect_lock_loss(k, pos, R90).locked


def test_online_monitor_agrees_with_the_batch():
    k, pos = _take(8, drift_ppm=20.0, onset=9000, until=18_000, n=27_000, missing=0.05)
    batch = detect_lock_loss(k, pos, R90, pulse_rate=RATE)
    mon = LockMonitor(R90, pulse_rate=RATE)
    seen, states = [], {}
    for c in range(0, len(k), 45):  # half a second at a time, as a live status would
        seen += mon.feed(k[c : c + 45], pos[c : c + 45])
        states[int(k[min(c + 44, len(k) - 1)])] = mon.state
    assert {s for last, s in states.items() if 1500 < last < 8900} == {"locked"}
    assert {s for last, s in states.items() if 9300 < last < 18_000} == {"lost"}  # live: lost within 3.3 s
    seen += mon.finish()
    assert [(e.kind, e.onset_index, e.detected_index) for e in seen] == [
        (e.kind, e.onset_index, e.detected_index) for e in batch.events
    ]
    assert mon.state == "locked" and mon.locked
    assert len(mon._e) < len(k)  # the buffer is trimmed
    idx, ppm, se = mon.history()
    assert len(idx) == len(ppm) == len(se) and np.all(np.diff(idx) > 0)


def test_monitor_input_checks():
    mon = LockMonitor(R90, window=64)
    mon.feed([0, 1, 2], [0.0, S90, 2 * S90])
    with pytest.raises(ValueError, match="strictly increasing"):
        mon.feed([2, 3], [0.0, 1.0])
    with pytest.raises(ValueError, match="at least 8"):
        LockMonitor(R90, window=4)
    with pytest.raises(ValueError, match="at least 8 edges"):
        detect_lock_loss([0, 1], [0.0, 1.0], R90)


def test_the_whole_sync_channel_chain():
    """Edges with 5 % missing, 2 % extra, an overflow of one block (block log known) and a 20 ppm loss of lock."""
    rng = np.random.default_rng(9)
    n = 40_000
    k = np.arange(n)
    true = 55.5 + exact_multiple(R90, k) + np.maximum(k - 30_000, 0) * S90 * 20e-6 + rng.normal(0, 0.03, n)
    keep = rng.random(n) >= 0.05
    k, true = k[keep], true[keep]
    loss_at = 20_000.3 * S90  # the overflow: 512 samples gone here
    gone = (true >= loss_at) & (true < loss_at + 512)
    k, true = k[~gone], true[~gone]
    rec = np.where(true >= loss_at + 512, true - 512, true)
    extra = rng.uniform(rec[0], rec[-1], int(0.02 * n))
    edges = np.sort(np.r_[rec, extra])
    starts = np.r_[np.arange(0, loss_at, 512), np.arange(0, rec[-1] + 1024 - loss_at, 512) + loss_at]
    flagged = [int(np.searchsorted(starts, loss_at))]

    a = assign_indices(edges, R90)
    assert len(a.rejected) >= len(extra) - 3
    gaps = find_sample_gaps(a.positions, a.indices, R90, starts, flagged)
    assert [(g.missing, g.located) for g in gaps] == [(512, True)]
    closed = close_sample_gaps(a.positions, gaps)
    rep = detect_lock_loss(a.indices, closed, R90, pulse_rate=RATE)
    onset = 30_000 - int(k[0])
    assert not rep.locked and 0 < (rep.detected_index - onset) / RATE < 2.0
    locked = rep.segments[0]
    inside = a.indices < locked.stop
    phase = fit_phase(a.indices[inside], closed[inside], R90)
    assert abs(phase.phase - (55.5 + exact_multiple(R90, np.array([k[0]]))[0])) < 0.01  # 0.2 µs
    assert abs(phase.slope_ppm) < 0.05
