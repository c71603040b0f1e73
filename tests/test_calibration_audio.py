"""Headset levels, gain, bleed, the channel check, and the errors that tell the operator what to redo."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.audio import AudioCalibrationError, audio_levels, bleed, check_channels, rms_dbfs

SR = 48_000
SECONDS = 12


def voice(n, rng, f0):
    """Speech-like: harmonics of f0 under a syllabic (4 Hz) envelope, crest ~3."""
    t = np.arange(n) / SR
    v = sum(np.sin(2 * np.pi * f0 * h * t + rng.uniform(0, 6)) / h for h in range(1, 25))
    env = np.clip(np.sin(2 * np.pi * 2.0 * t + rng.uniform(0, 6)), 0, None) ** 1.5
    x = v * env
    return x / np.sqrt(np.mean(x[env > 0.2] ** 2))  # rms 1 over the voiced part


def two_headsets(rng, *, speech_dbfs=(-24.0, -26.0), noise_dbfs=(-70.0, -66.0), bleed_gain=0.05, p01_gain=1.0):
    """Columns: P01's headset, P02's headset. P01 talks 2-6 s, P02 7-11 s; each hears the other at ``bleed_gain``."""
    n = SECONDS * SR
    out = np.zeros((n, 2))
    voices = []
    for i, (a, b) in enumerate(((2, 6), (7, 11))):
        v = np.zeros(n)
        v[a * SR : b * SR] = voice((b - a) * SR, rng, 120 + 80 * i) * 10 ** (speech_dbfs[i] / 20) / np.sqrt(2)
        voices.append(v)
    for c in range(2):
        out[:, c] = voices[c] + bleed_gain * voices[1 - c] + rng.normal(0, 10 ** (noise_dbfs[c] / 20) / np.sqrt(2), n)
    out[:, 0] *= p01_gain
    return out, {0: [(2.0, 6.0)], 1: [(7.0, 11.0)]}


def test_levels_floor_speech_peak_and_gain():
    rng = np.random.default_rng(1)
    x, segs = two_headsets(rng)
    levels = audio_levels(x, SR, speaker_segments=segs, labels={0: "P01", 1: "P02"})
    for c, (speech, floor) in enumerate(((-24.0, -70.0), (-26.0, -66.0))):
        lv = levels[c]
        assert abs(lv.noise_floor_dbfs - floor) < 0.5
        assert abs(lv.speech_dbfs - speech) < 1.5  # the test voice is normalised over env > 0.2, P.56 counts a little more
        assert lv.clipped_samples == 0 and lv.problems == []
        assert abs(lv.snr_db - (speech - floor)) < 1.5
        assert lv.peak_dbfs < 0
        # to the −20 dBFS target, unless the peaks would pass −3 dBFS
        assert lv.gain_db == pytest.approx(min(-20.0 - lv.speech_dbfs, -3.0 - lv.peak_dbfs), abs=0.26)
        assert lv.gain_db % 0.5 == 0
    assert json.dumps([lv.to_json() for lv in levels])
    # without segments the own speech still dominates (the bleed sits 26 dB down, below P.56's margin)
    plain = audio_levels(x, SR)
    assert abs(plain[0].speech_dbfs - levels[0].speech_dbfs) < 1.0


def test_gain_is_limited_by_the_peaks():
    rng = np.random.default_rng(2)
    x, segs = two_headsets(rng, speech_dbfs=(-30.0, -26.0))
    x[3 * SR, 0] = 0.8  # one loud transient: −1.9 dBFS
    lv = audio_levels(x, SR, speaker_segments=segs)[0]
    assert lv.gain_db == pytest.approx(-3.0 - lv.peak_dbfs, abs=0.26) and lv.gain_db < 0


def test_sync_column_can_be_left_out():
    rng = np.random.default_rng(3)
    x, segs = two_headsets(rng)
    x = np.column_stack([x, np.where((np.arange(len(x)) % 16000) < 48, 0.5, 0.0)])
    levels = audio_levels(x, SR, speaker_segments=segs, channels=[0, 1])
    assert levels[2] is None and levels[0] is not None


def test_bleed_matrix():
    rng = np.random.default_rng(4)
    x, segs = two_headsets(rng, bleed_gain=0.05)
    m = bleed(x, SR, segs)
    assert m.channels == [0, 1]
    # 5 % bleed: −26 dB, plus the speech level difference between the two mics' own talkers cancels
    assert abs(m[0, 1] - 20 * np.log10(0.05)) < 0.5 and abs(m[1, 0] - 20 * np.log10(0.05)) < 0.5
    assert m[0, 0] == 0 and np.asarray(m).shape == (2, 2)
    assert json.dumps(m.to_json())


def test_the_simulated_headsets_bleed_five_percent():
    from rig.sim.conversation import Conversation
    from rig.sim.headsets import HeadsetSignal
    from rig.sim.timeline import Timeline

    conv = Conversation(seed=1)
    sig = HeadsetSignal(conv, Timeline(fps=90, sample_rate=SR), channels=("headset1", "headset2"))
    x = sig.render(0, 20 * SR)
    t = np.arange(0, 20, 0.01)
    segs = {}
    for s in (0, 1):
        on = np.diff(np.concatenate(([0], conv.speaking(s, t).astype(int), [0])))
        segs[s] = [(t[a], t[b - 1]) for a, b in zip(np.flatnonzero(on == 1), np.flatnonzero(on == -1))]
    m = bleed(x, SR, segs)
    assert abs(m[0, 1] + 26.0) < 1.5 and abs(m[1, 0] + 26.0) < 1.5, m
    levels = audio_levels(x, SR, speaker_segments=segs)
    assert all(abs(lv.noise_floor_dbfs + 70.0) < 0.5 for lv in levels)
    check = check_channels(x, SR, {"P01": 0, "P02": 1}, "P01", segs[0])
    assert check.found == 0 and not check.swapped


def test_dead_microphone_says_what_to_redo():
    rng = np.random.default_rng(5)
    x, segs = two_headsets(rng)
    x[:, 1] = 0.0  # unplugged: digital silence
    with pytest.raises(AudioCalibrationError) as err:
        audio_levels(x, SR, speaker_segments=segs, labels={0: "P01", 1: "P02"})
    assert "headset of P02 (input 2) carries no signal" in str(err.value)
    assert "plugged in and switched on" in err.value.what_to_redo and "redo the audio step" in err.value.what_to_redo
    assert "P01" not in str(err.value)
    # switched on but not picking up the talker: only noise (and no speech above it)
    y, _ = two_headsets(rng)
    y[:, 0] = rng.normal(0, 1e-3, len(y))
    with pytest.raises(AudioCalibrationError, match=r"input 1\) carries no speech"):
        audio_levels(y, SR, speaker_segments=segs, labels={0: "P01"})
    # check=False: the numbers, with the problem listed, for live monitoring
    lv = audio_levels(x, SR, speaker_segments=segs, check=False)[1]
    assert lv.problems and lv.speech_dbfs is None and lv.gain_db is None


def test_clipping_beyond_the_limit():
    rng = np.random.default_rng(6)
    x, segs = two_headsets(rng, p01_gain=40.0)  # +32 dB: hard against full scale
    x = np.clip(x, -1.0, 1.0)
    with pytest.raises(AudioCalibrationError) as err:
        audio_levels(x, SR, speaker_segments=segs, labels={0: "P01"})
    assert "headset of P01 (input 1) clips" in str(err.value) and "lower the input gain" in err.value.what_to_redo
    lv = audio_levels(x, SR, speaker_segments=segs, check=False)[0]
    assert lv.clipped_samples > 0 and lv.peak_dbfs > -0.01 and lv.gain_db <= -6.0
    # a single honest peak at 0.999 is not clipping
    y, _ = two_headsets(rng)
    y[5 * SR, 0] = 0.9995
    assert audio_levels(y, SR, speaker_segments=segs)[0].clipped_samples == 0


def test_swapped_channels_are_detected():
    rng = np.random.default_rng(7)
    x, segs = two_headsets(rng)
    ok = check_channels(x, SR, expected={"P01": 0, "P02": 1}, speaking="P01", segments=segs[0])
    assert ok.found == 0 and not ok.swapped and ok.margin_db > 20
    swapped = check_channels(x[:, ::-1], SR, expected={"P01": 0, "P02": 1}, speaking="P01", segments=segs[0])
    assert swapped.swapped and swapped.found == 1 and swapped.suggested == {"P01": 1, "P02": 0}
    assert "swapped" in swapped.message
    pulses = np.where((np.arange(len(x)) % 1600) < 48, 0.5, 0.0)  # the sync column: loud, but not following
    with_sync = check_channels(np.column_stack([x, pulses]), SR, {"P01": 0, "P02": 1}, "P01", segs[0])
    assert with_sync.found == 0 and with_sync.margin_db > 20
    assert json.dumps(swapped.to_json())


def test_channel_check_fails_clearly():
    rng = np.random.default_rng(8)
    x, segs = two_headsets(rng)
    dead = x.copy()
    dead[:, 0] = rng.normal(0, 1e-4, len(x))
    dead[:, 1] = rng.normal(0, 1e-4, len(x))
    with pytest.raises(AudioCalibrationError, match="no input follows P01") as err:
        check_channels(dead, SR, {"P01": 0, "P02": 1}, "P01", segs[0])
    assert "redo the audio step" in err.value.what_to_redo
    both = np.column_stack([x[:, 0], x[:, 0] * 0.9 + rng.normal(0, 1e-4, len(x))])  # both headsets at one mouth
    with pytest.raises(AudioCalibrationError, match="similar levels"):
        check_channels(both, SR, {"P01": 0, "P02": 1}, "P01", segs[0])


def test_rms_convention_is_aes17():
    assert rms_dbfs(1 / np.sqrt(2)) == pytest.approx(0.0)
    assert rms_dbfs(10 ** (-70 / 20) / np.sqrt(2)) == pytest.approx(-70.0)
