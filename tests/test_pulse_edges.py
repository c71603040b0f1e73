"""Edges of the reference pulse on an audio sync channel (rig.pulse.edges).

Two kinds of data: synthetic pulse trains built here with known edge positions (raised-
cosine steps whose half-amplitude points are the truth), and the simulated headsets'
``sync`` channel (:class:`rig.sim.headsets.HeadsetSignal`), whose ground truth is
``pulse_sample_positions(j)``. Accuracy is measured in µs at 48 kHz.
"""

from __future__ import annotations

import doctest
import logging
import math
import time

import numpy as np
import pytest
from scipy.signal import lfilter

import rig.pulse.edges as edges_module
import rig.pulse.train as train_module
from rig.pulse.edges import EdgeDetector, EdgeStats, find_edges
from rig.pulse.train import check_pulse_train
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.timeline import Timeline

FS = 48_000
FPS = 90
SPACING = FS / FPS  # 533.33 samples
US = 1e6 / FS  # µs per sample


def _step(u: np.ndarray, width: float) -> np.ndarray:
    """A unit raised-cosine step centred at u = 0, ``width`` samples wide."""
    h = width / 2
    return np.where(u <= -h, 0.0, np.where(u >= h, 1.0, 0.5 + 0.5 * np.sin(np.pi * np.clip(u, -h, h) / width)))


def pulse_train(n: int, rises, *, width: float = 48.0, edge: float = 4.0, amplitude=0.5) -> np.ndarray:
    """Pulses ``width`` samples long rising at the fractional positions ``rises`` (their half-amplitude points)."""
    rises = np.asarray(rises, dtype=np.float64)
    amp = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), rises.shape)
    t = np.arange(n, dtype=np.float64)
    latest = np.searchsorted(rises, t + edge, side="right") - 1
    ok = latest >= 0
    r = rises[np.maximum(latest, 0)]
    x = amp[np.maximum(latest, 0)] * (_step(t - r, edge) - _step(t - r - width, edge))
    return np.where(ok, x, 0.0)


def grid(n: int, phase: float = 100.37, spacing: float = SPACING) -> np.ndarray:
    k = np.arange(int((n - phase - 60) // spacing) + 1)
    return phase + k * spacing


def _errors_us(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Match every true edge to the nearest found one; their differences in µs (all must be found)."""
    assert len(found) == len(truth), f"{len(found)} edges found, {len(truth)} true"
    return (found - truth) * US


def _sync(seconds: float, **kw) -> tuple[np.ndarray, HeadsetSignal]:
    sig = HeadsetSignal(Conversation(seed=1), Timeline(fps=FPS, sample_rate=FS), channels=("sync",), **kw)
    return sig.render(0, int(seconds * FS))[:, 0], sig


def _truth_in(sig: HeadsetSignal, n: int, margin: float = 16.0) -> np.ndarray:
    """True edges of the sim's sync channel that lie wholly inside [0, n)."""
    j = sig.pulse_indices(0, n)
    pos = sig.pulse_sample_positions(j)
    return pos[(pos > margin) & (pos < n - margin)]


def _stream(x: np.ndarray, sizes, first: int = 0, **kw) -> tuple[np.ndarray, EdgeStats]:
    det = EdgeDetector(FS, **kw)
    out, i = [], 0
    for s in sizes:
        if i >= len(x):
            break
        out.append(det.feed(x[i : i + s], first + i))
        i += s
    assert i >= len(x)
    out.append(det.flush())
    return np.concatenate(out), det.stats


# --------------------------------------------------------------------------- synthetic, known answers


def test_docstrings_run():
    for module in (edges_module, train_module):
        assert doctest.testmod(module, raise_on_error=False).failed == 0


def test_synthetic_positions_to_a_hundredth_of_a_sample():
    n = 5 * FS
    truth = grid(n, phase=250.123)
    x = pulse_train(n, truth)
    e = find_edges(x, sample_rate=FS)
    err = e - truth
    assert np.abs(err).max() < 0.02  # samples: linear interpolation of a 4-sample raised cosine
    assert abs(err.mean()) < 0.005


def test_every_fraction_of_a_sample():
    n = 3 * FS
    truth = 300.0 + np.arange(200) * 533.0 + np.linspace(0, 1, 200, endpoint=False)  # all sub-sample phases
    e = find_edges(pulse_train(n, truth), sample_rate=FS)
    assert np.abs(e - truth).max() < 0.02


def test_dc_offset_and_negative_levels():
    n = 2 * FS
    truth = grid(n)
    for offset in (-0.7, 0.0, 0.33):
        e = find_edges(pulse_train(n, truth) + offset, sample_rate=FS)
        assert np.abs(e - truth).max() < 0.02, offset


def test_gain_steps_follow_at_once():
    n = 6 * FS
    truth = grid(n)
    # Pulse heights change between pulses: 0.5 → 0.05 (−20 dB) → 0.9 → 0.2.
    amp = np.select([truth < 90_000, truth < 150_000, truth < 230_000], [0.5, 0.05, 0.9], 0.2)
    x = pulse_train(n, truth, amplitude=amp) + np.random.default_rng(3).normal(0, 2e-4, n)
    det = EdgeDetector(FS)
    e = np.concatenate([det.feed(x, 0), det.flush()])
    assert np.abs(e - truth).max() < 0.05, "no edge lost or moved at a gain step"
    st = det.stats
    assert st.count == len(truth) and 0.04 < st.amplitude_min < 0.06 and 0.85 < st.amplitude_max < 0.95


def test_fixed_threshold_is_honoured():
    n = FS
    truth = grid(n)
    x = pulse_train(n, truth)  # 0 .. 0.5
    e_mid = find_edges(x, sample_rate=FS)
    e_low = find_edges(x, threshold=0.1, sample_rate=FS)
    # The 20 % point of a raised cosine 4 samples wide is (4/π)·asin(-0.6) = 0.82 samples before its
    # middle; the curve bends there, so linear interpolation is good to ~0.1 sample only.
    assert np.abs(e_mid - truth).max() < 0.02
    assert np.abs(e_low - (truth + 4 / np.pi * np.arcsin(-0.6))).max() < 0.1


def test_falling_edges_and_auto_polarity(caplog):
    n = 12 * FS
    truth = grid(n)
    inverted = 0.5 - pulse_train(n, truth)  # active-low: leading edges fall
    e_neg = find_edges(inverted, polarity=-1, sample_rate=FS)
    assert np.abs(e_neg - truth).max() < 0.02
    det = EdgeDetector(FS, polarity="auto")
    e_auto = np.concatenate([det.feed(inverted, 0), det.flush()])
    assert np.array_equal(e_auto, e_neg) and det.stats.polarity == -1
    # Looking for rising edges on an inverted train finds the trailing edges; it is said, loudly.
    with caplog.at_level(logging.WARNING, logger="rig.pulse.edges"):
        det = EdgeDetector(FS)
        e_pos = np.concatenate([det.feed(inverted, 0), det.flush()])
    assert np.abs(e_pos - (truth + 48)).max() < 0.02
    assert det.stats.duty_cycle > 0.8 and any("inverted" in r.message for r in caplog.records)
    report = check_pulse_train(e_pos, SPACING, stats=det.stats)
    assert not report.ok and any("inverted" in m for m in report.messages)


def test_ringing_is_not_a_second_edge():
    n = 2 * FS
    truth = grid(n)
    x = pulse_train(n, truth)
    # A bounce: 3 samples after each edge the level dips below the low threshold for one sample.
    idx = np.round(truth).astype(int) + 3
    bounced = x.copy()
    bounced[idx] = 0.0
    assert len(find_edges(bounced, sample_rate=FS)) > len(truth), "the bounce alone makes double edges"
    e = find_edges(bounced, min_separation=0.5e-3, sample_rate=FS)
    assert len(e) == len(truth) and np.abs(e - truth).max() < 0.05
    det = EdgeDetector(FS, min_separation=0.5e-3)
    det.feed(bounced, 0)
    det.flush()
    assert det.stats.rejected_close == len(truth)


# --------------------------------------------------------------------------- the simulated headsets


def test_sim_sync_channel_clean_accuracy():
    x, sig = _sync(30.0)
    det = EdgeDetector(FS)
    e = np.concatenate([det.feed(x, 0), det.flush()])
    err = _errors_us(e, _truth_in(sig, len(x)))
    rms, worst = float(np.sqrt(np.mean(err**2))), float(np.abs(err).max())
    print(f"\nsim sync channel, clean, 30 s: {len(e)} edges, rms {rms:.3f} µs, max {worst:.3f} µs")
    assert rms < 1.0 and worst < 5.0
    st = det.stats
    assert st.count == len(e) and st.polarity == 1 and abs(st.amplitude - 0.5) < 1e-3
    assert 1e-4 < st.noise < 5e-4  # the sim's −70 dBFS floor: 2.2e-4 rms
    assert 0.08 < st.duty_cycle < 0.1  # 1 ms in 11.1 ms
    assert check_pulse_train(e, SPACING, stats=st, span=(0, len(x))).ok


def test_sim_sync_channel_ac_coupled_5hz_with_gain_steps_and_noise():
    x, sig = _sync(12.0, ac_coupling_hz=5.0)
    x = x.astype(np.float64)
    n = len(x)
    truth = _truth_in(sig, n)
    # Gain steps between pulses (never through an edge), and a DC offset.
    cut1, cut2 = int(truth[300] + 200), int(truth[700] + 200)
    gain = np.where(np.arange(n) < cut1, 1.0, np.where(np.arange(n) < cut2, 0.25, 1.6))
    rng = np.random.default_rng(7)
    for sigma, rms_max, max_max in ((0.0, 1.0, 5.0), (2e-3, 2.0, 10.0)):
        y = x * gain + 0.05 + rng.normal(0.0, sigma, n)
        det = EdgeDetector(FS)
        e = np.concatenate([det.feed(y, 0), det.flush()])
        err = _errors_us(e, truth)
        rms, worst = float(np.sqrt(np.mean(err**2))), float(np.abs(err).max())
        print(
            f"\nsim sync, 5 Hz AC coupling, gain 1/0.25/1.6, noise {sigma}: rms {rms:.3f} µs, max {worst:.3f} µs, "
            f"bias {err.mean():+.3f} µs"
        )
        assert rms < rms_max and worst < max_max
        assert check_pulse_train(e, SPACING, stats=det.stats, span=(0, n)).ok


def test_sim_sync_channel_strong_ac_coupling():
    x, sig = _sync(4.0, ac_coupling_hz=50.0)  # τ = 153 samples: the 1 ms tops droop by 27 %
    e = find_edges(x, sample_rate=FS)
    err = _errors_us(e, _truth_in(sig, len(x)))
    assert np.sqrt(np.mean(err**2)) < 2.0 and np.abs(err).max() < 5.0


def test_discrete_high_pass_and_heavy_noise():
    n = 10 * FS
    truth = grid(n)
    x = pulse_train(n, truth)
    tau = FS / (2 * np.pi * 5.0)
    a = tau / (tau + 1)
    y = lfilter([a, -a], [1, -a], x)  # a one-pole high-pass, as an AC-coupled input
    y = y + np.random.default_rng(1).normal(0, 0.01, n)  # SNR 50
    e = find_edges(y, sample_rate=FS)
    err = _errors_us(e, truth)
    # The noise over the edge's slope (0.2/sample) gives ~0.05 sample of jitter.
    assert np.sqrt(np.mean(err**2)) < 3.0 and np.abs(err).max() < 15.0


# --------------------------------------------------------------------------- streaming


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_streaming_equals_batch_for_any_blocks(seed):
    x, _ = _sync(7.3, ac_coupling_hz=5.0)
    x = x + np.random.default_rng(seed).normal(0, 1e-3, len(x)).astype(np.float32)
    batch = find_edges(x, sample_rate=FS)
    rng = np.random.default_rng(100 + seed)
    # Random block sizes from 1 sample to 3 s, with a burst of tiny blocks around an edge.
    sizes = list(rng.integers(1, 3 * FS, 6)) + list(rng.integers(1, 40, 200)) + list(rng.integers(1, 4096, 400))
    sizes += [len(x)]
    streamed, _ = _stream(x, sizes)
    assert np.array_equal(streamed, batch), "bit-identical positions, each edge exactly once"
    assert np.all(np.diff(streamed) > 0)
    # The caller's sample count is honoured.
    shifted, _ = _stream(x, sizes, first=10_000_000_019)
    assert np.allclose(shifted - 10_000_000_019, batch, atol=1e-5)


def test_streaming_edge_straddling_a_block_boundary_is_found_once():
    n = FS
    truth = grid(n)
    x = pulse_train(n, truth)
    k = int(truth[10])  # cut right inside the 11th edge, then 1-sample blocks through it
    sizes = [k - 1] + [1] * 6 + [n]
    e, _ = _stream(x, sizes)
    assert len(e) == len(truth) and np.abs(e - truth).max() < 0.02


def test_gap_in_the_fed_samples_restarts_the_detector(caplog):
    n = 4 * FS
    truth = grid(n)
    x = pulse_train(n, truth)
    det = EdgeDetector(FS)
    with caplog.at_level(logging.WARNING, logger="rig.pulse.edges"):
        a = det.feed(x[: 2 * FS], 0)
        b = det.feed(x[2 * FS + 700 :], 2 * FS + 700)  # 700 samples never arrived
    e = np.concatenate([a, b, det.flush()])
    expect = truth[(truth < 2 * FS - 60) | (truth > 2 * FS + 700 + 20)]
    assert np.abs(e - expect).max() < 0.02 and det.stats.gaps == 1
    assert any("missing" in r.message for r in caplog.records)
    det.feed(x[:1000], 0)
    with pytest.raises(ValueError, match="overlaps"):
        det.feed(x[:10], 995)


def test_bad_arguments():
    with pytest.raises(ValueError, match="sample_rate"):
        EdgeDetector(0)
    with pytest.raises(ValueError, match="hysteresis"):
        EdgeDetector(FS, hysteresis=0.7)
    with pytest.raises(ValueError, match="polarity"):
        EdgeDetector(FS, polarity=2)
    with pytest.raises(ValueError, match="1-D"):
        EdgeDetector(FS).feed(np.zeros((10, 2)), 0)
    with pytest.raises(TypeError, match="real"):
        EdgeDetector(FS).feed(np.zeros(10, complex), 0)
    with pytest.raises(ValueError, match="one channel"):
        find_edges(np.zeros((10, 2)))
    assert len(find_edges(np.zeros(0))) == 0 and len(find_edges(np.zeros(5))) == 0


# --------------------------------------------------------------------------- the train


def test_missing_and_extra_edges_are_reported():
    n = 10 * FS
    truth = grid(n)
    drop = {50, 51, 52, 400}  # three in a row, and one
    kept = np.array([t for i, t in enumerate(truth) if i not in drop])
    glitches = np.array([truth[100] + 0.4 * SPACING, truth[600] + 0.7 * SPACING])
    rises = np.sort(np.concatenate([kept, glitches]))
    x = pulse_train(n, rises, width=30.0)
    e = find_edges(x, sample_rate=FS)
    assert len(e) == len(rises) and np.abs(e - rises).max() < 0.02
    rep = check_pulse_train(e, SPACING, span=(0, n))
    assert not rep.ok and not rep.no_pulses and not rep.jumps
    assert [(m.count, round(m.after, 1)) for m in rep.missing] == [(3, round(truth[49], 1)), (1, round(truth[399], 1))]
    assert rep.n_missing == 4
    assert np.allclose(rep.extra, glitches, atol=0.05)
    text = str(rep)
    assert "4 edges missing in 2 gaps" in text and "2 extra edges off the pulse grid" in text


def test_first_edge_a_glitch_and_dropped_audio_samples():
    truth = grid(20 * FS)
    # A glitch before the train: the walk must not take it as the grid.
    e = np.concatenate([[truth[0] - 0.3 * SPACING], truth])
    rep = check_pulse_train(e, SPACING)
    assert np.allclose(rep.extra, [truth[0] - 0.3 * SPACING]) and not rep.jumps and not rep.missing
    # 100 samples lost in an overflow: the train shifts by -100 and stays shifted.
    lost = np.where(truth > 5 * FS, truth - 100.0, truth)
    lost = lost[(lost < 5 * FS - 100) | (lost > 5 * FS)]
    rep = check_pulse_train(lost, SPACING)
    assert len(rep.jumps) == 1 and rep.jumps[0].offset == pytest.approx(-100.0, abs=1e-6)
    assert not len(rep.extra) and "moves by -100.00 samples" in str(rep)


def test_drifting_rate_is_not_an_error():
    truth = np.cumsum(np.full(20 * FPS, SPACING * (1 + 100e-6))) + 50.0  # 100 ppm fast clock
    truth = np.delete(truth, [500, 501])
    rep = check_pulse_train(truth, SPACING)
    assert [m.count for m in rep.missing] == [2] and not len(rep.extra) and not rep.jumps


def test_train_that_stops_early_is_reported():
    n = 10 * FS
    truth = grid(n)
    x = pulse_train(n, truth[truth < 6 * FS])  # unplugged at 6 s
    det = EdgeDetector(FS)
    e = np.concatenate([det.feed(x, 0), det.flush()])
    rep = check_pulse_train(e, SPACING, stats=det.stats, span=(0, n))
    assert not rep.ok and any("stop" in m and "before the end" in m for m in rep.messages)


@pytest.mark.parametrize("kind", ["white-70dBFS", "white-30dBFS", "lowpass", "hum", "silence"])
def test_unplugged_gives_no_phantom_edges_and_a_clear_report(kind):
    n = 60 * FS
    rng = np.random.default_rng(11)
    t = np.arange(n) / FS
    if kind == "white-70dBFS":
        x = rng.normal(0, 2.2e-4, n)
    elif kind == "white-30dBFS":
        x = rng.normal(0, 2.2e-2, n)
    elif kind == "lowpass":  # noise with most of its power below 1 kHz
        x = lfilter([0.1], [1, -0.9], rng.normal(0, 1e-3, n))
    elif kind == "hum":  # an unplugged, unbalanced cable: mains hum and its third harmonic
        x = 0.02 * np.sin(2 * np.pi * 50 * t) + 0.006 * np.sin(2 * np.pi * 150 * t + 1) + rng.normal(0, 1e-4, n)
    else:
        x = np.zeros(n)
    det = EdgeDetector(FS)
    e = np.concatenate([det.feed(x.astype(np.float32), 0), det.flush()])
    assert len(e) == 0, f"{len(e)} phantom edges"
    st = det.stats
    assert st.count == 0 and math.isnan(st.amplitude)
    rep = check_pulse_train(e, SPACING, stats=st, span=(0, n))
    assert rep.no_pulses and not rep.ok and rep.expected == int(n // SPACING)
    assert "no pulses" in rep.messages[0] and "unplugged" in rep.messages[0]
    if kind == "hum":
        assert st.rejected_slow > 0 and "hum" in rep.messages[0]


def test_the_sims_unplugged_sync_input():
    sig = HeadsetSignal(Conversation(seed=1), Timeline(fps=FPS), channels=("silence",))
    x = sig.render(0, 20 * FS)[:, 0]
    det = EdgeDetector(FS)
    e = np.concatenate([det.feed(x, 0), det.flush()])
    assert len(e) == 0
    rep = check_pulse_train(e, SPACING, stats=det.stats, span=(0, len(x)))
    assert rep.no_pulses
    assert "-70 dBFS" in rep.messages[0] or "−70" in rep.messages[0] or "(-70 dBFS)" in rep.messages[0]


def test_a_few_glitches_on_an_unplugged_input_are_not_a_pulse_train():
    n = 60 * FS
    x = np.random.default_rng(2).normal(0, 2.2e-4, n)
    for at in (123_456.0, 1_234_567.0):
        x += pulse_train(n, [at], amplitude=0.3)
    e = find_edges(x, sample_rate=FS)
    rep = check_pulse_train(e, SPACING, span=(0, n))
    assert len(e) == 2 and rep.no_pulses and "almost no pulses" in rep.messages[0]


# --------------------------------------------------------------------------- speed


def test_speed_ten_minutes(record_property):
    """Ten minutes of the sim's sync channel at 48 kHz (timed and reported; no timing is asserted)."""
    x1, sig = _sync(1.0)  # 48000 samples = 90 pulses exactly: the train repeats every second
    x = np.tile(x1, 600)
    t0 = time.perf_counter()
    e = find_edges(x, sample_rate=FS)
    dt = time.perf_counter() - t0
    rate = len(x) / dt / FS
    record_property("edges_10min_seconds", dt)
    print(f"\nfind_edges: 10 min of 48 kHz ({len(x) / 1e6:.1f} M samples) in {dt:.2f} s = {rate:.0f}× real time")
    assert len(e) == 600 * FPS - 1  # the last edge sits at the very end (cut, so not reported)
    j = np.round(e / SPACING)
    assert np.abs(e - sig.pulse_sample_positions(j)).max() < 0.25 / US  # < 0.25 µs
