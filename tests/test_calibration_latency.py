"""The clap test: onsets, impacts, offsets against known truth, and the take-level report."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from calibration.clap_audio import clap_offsets, clap_onsets
from calibration.clap_motion import HAND_MARKERS, HEAD_MARKERS, MIC_OFFSET_M, hand_impacts, head_frame, head_mic
from calibration.latency import ClapCheckError, clap_check
from rig.take.syncmap import SyncMap

SR, FPS = 48_000, 90.0
RATIO = SR / FPS  # 1600/3 samples per frame
C = 343.0


def noise_floor(n, rng, dbfs=-70.0):
    return rng.normal(0.0, 10 ** (dbfs / 20) / np.sqrt(2), n)


def add_clap(x, onset, rng, peak=0.5, tau_s=0.004):
    """A decaying white-noise burst beginning at the fractional sample ``onset``."""
    k0 = int(np.ceil(onset))
    k = np.arange(k0, min(len(x), k0 + int(12 * tau_s * SR)))
    x[k] += peak / 3.0 * np.exp(-(k - onset) / (tau_s * SR)) * rng.normal(0.0, 1.0, len(k))


def speech_like(n, rng, start, stop, level=0.05):
    """Voiced bursts (harmonics of 120 Hz, 5 syllables/s, smooth envelopes) between two sample indices."""
    t = np.arange(n) / SR
    voice = sum(np.sin(2 * np.pi * 120 * h * t + rng.uniform(0, 6)) / h for h in range(1, 30))
    env = np.clip(np.sin(2 * np.pi * 2.5 * t), 0, None) ** 2
    out = np.zeros(n)
    out[start:stop] = (level * voice * env)[start:stop]
    return out


# ---------------------------------------------------------------------------- audio onsets


def test_onsets_found_within_a_tenth_of_a_millisecond_and_speech_rejected():
    rng = np.random.default_rng(1)
    n = 6 * SR
    x = noise_floor(n, rng) + speech_like(n, rng, 0, n)  # someone talks through the claps
    truth = np.array([0.7, 1.83, 2.9, 4.05, 5.2]) * SR + rng.uniform(0, 1, 5)
    for s in truth:
        add_clap(x, s, rng)
    got = clap_onsets(x, SR)
    assert len(got.samples) == 5
    assert np.max(np.abs(got.samples - truth)) / SR < 1e-4
    # speech alone: no claps
    y = noise_floor(n, rng) + speech_like(n, rng, 0, n)
    assert len(clap_onsets(y, SR).samples) == 0


def test_the_sims_speech_is_not_a_clap():
    from rig.sim.conversation import Conversation
    from rig.sim.headsets import HeadsetSignal
    from rig.sim.timeline import Timeline

    sig = HeadsetSignal(Conversation(seed=4), Timeline(fps=90, sample_rate=SR), channels=("headset1", "headset2"), seed=4)
    x = sig.render(0, 10 * SR).astype(float)
    for c in range(2):
        assert len(clap_onsets(x[:, c], SR).samples) == 0


def test_clap_offsets_against_truth():
    rng = np.random.default_rng(2)
    n = 5 * SR
    impacts = np.array([0.6, 1.5, 2.45, 3.3, 4.2]) * SR + rng.uniform(0, 1, 5)
    dist = rng.uniform(0.3, 0.6, 5)
    lag = 0.4e-3  # a true audio-path latency
    x = noise_floor(n, rng)
    for s, d in zip(impacts, dist):
        add_clap(x, s + (d / C + lag) * SR, rng)
    got = clap_offsets(x, SR, impacts, dist)
    assert got.found == 5
    assert np.max(np.abs(got.offsets_s - lag)) < 0.1e-3
    np.testing.assert_allclose(got.travel_s, dist / C)


# ---------------------------------------------------------------------------- hand impacts


def contact_point(t, where):
    """The hands' midpoint (it drifts up and down a little)."""
    return np.asarray(where) + 0.01 * np.sin(2 * np.pi * 0.3 * np.asarray(t, float))[..., None] * np.array([0, 1, 0])


def hands(frames, impacts_frame, rng, *, speed=2.5, accel=20.0, level=0.04, dwell_s=0.04, noise=0.00015, where=(0.0, 1.2, 0.3)):
    """Left/right marker positions (n, 2, 3) each: the hands meet at ``impacts_frame`` (fractional frames)."""
    t = np.asarray(frames, float) / FPS
    d = np.full(len(t), 0.5)
    for fc in impacts_frame:
        tc = fc / FPS
        before = (t < tc) & (t > tc - 0.25)
        dtb = tc - t[before]
        d[before] = np.minimum(level + speed * dtb + 0.5 * accel * dtb**2, 0.5)  # closing slows into contact
        rest = (t >= tc) & (t <= tc + dwell_s)
        d[rest] = level
        after = (t > tc + dwell_s) & (t < tc + 0.3)
        d[after] = np.minimum(level + 1.2 * (t[after] - tc - dwell_s), 0.5)
    u = np.array([1.0, 0.0, 0.0])
    centre = contact_point(t, where)
    out = {}
    for side, sign in (("L", 1.0), ("R", -1.0)):
        c = centre + sign * 0.5 * d[:, None] * u
        out[side] = np.stack([c + [0, 0, 0.02], c - [0, 0, 0.02]], axis=1) + rng.normal(0, noise, (len(t), 2, 3))
    return out


def test_hand_impacts_sub_frame():
    rng = np.random.default_rng(3)
    frames = np.arange(1000, 1000 + 6 * 90)
    truth = np.array([1090.37, 1185.81, 1270.05, 1362.52, 1450.99])
    h = hands(frames, truth, rng)
    imp = hand_impacts(frames, h["L"].mean(axis=1), h["R"].mean(axis=1), FPS)
    assert len(imp.frames) == 5
    err_ms = np.abs(imp.frames - truth) / FPS * 1e3
    assert err_ms.max() < 0.15, err_ms
    np.testing.assert_allclose(imp.distance, 0.04, atol=5e-4)


def test_slow_or_distant_hands_are_not_claps():
    rng = np.random.default_rng(4)
    frames = np.arange(0, 4 * 90)
    slow = hands(frames, [100.3, 200.6], rng, speed=0.1, accel=0.0)  # hands brought together slowly
    assert len(hand_impacts(frames, slow["L"].mean(1), slow["R"].mean(1), FPS).frames) == 0
    apart = hands(frames, [100.3], rng, level=0.3)  # they stop 30 cm apart
    assert len(hand_impacts(frames, apart["L"].mean(1), apart["R"].mean(1), FPS).frames) == 0


def test_head_frame_moves_with_the_head():
    rng = np.random.default_rng(5)
    top, front, side = np.array([0, 1.75, -0.01]), np.array([0, 1.70, 0.105]), np.array([0.085, 1.69, -0.01])
    mic0 = head_mic(top, front, side)[0]
    fwd, up, left = MIC_OFFSET_M
    # level head facing +Z, its left at +X (as rig.sim places performer 1)
    np.testing.assert_allclose(mic0 - front, [left, up, fwd], atol=1e-12)
    # the same head turned to face +X: its left is then -Z
    turned = [np.array([p[2], p[1], -p[0]]) for p in (top, front, side)]
    np.testing.assert_allclose(head_mic(*turned)[0] - turned[1], [fwd, up, -left], atol=1e-12)
    from scipy.spatial.transform import Rotation

    rots = [Rotation.from_rotvec(rng.normal(0, 0.4, 3)) for _ in range(5)]
    moves = rng.normal(0, 0.3, (5, 3))
    traj = [np.array([p] + [r.apply(p - top) + top + m for r, m in zip(rots, moves)]) for p in (top, front, side)]
    mics = head_mic(*traj, reference=0)
    for i, (r, m) in enumerate(zip(rots, moves)):  # the mic follows the head rigidly
        np.testing.assert_allclose(mics[i + 1], r.apply(mic0 - top) + top + m, atol=1e-9)
    assert head_frame(top, front, side).shape == (1, 3, 3)


# ---------------------------------------------------------------------------- the take


NAMES = list(HEAD_MARKERS) + [m for pair in HAND_MARKERS for m in pair]


def make_take(tmp_path, *, claps=5, sync_error_s=0.0, swap=False, quiet_p02=False, seed=7):
    """A finalized-looking take: take.json, sync.npz/json, audio/input.rf64; and its markers and truth."""
    rng = np.random.default_rng(seed)
    take = tmp_path / "S01" / "claps"
    (take / "audio").mkdir(parents=True)
    n_frames = 8 * 90
    frames = np.arange(5000, 5000 + n_frames)
    phase = 321.7  # audio sample of frame 5000
    true_sample = phase + (frames - frames[0]) * RATIO
    truth_frames = 5000 + np.array([90.3, 180.71, 270.45, 362.12, 449.88, 540.6, 630.2][:claps])
    where = (0.0, 1.2, -0.45)  # in front of P01's chest
    h = hands(frames, truth_frames, rng, where=where)
    heads = {"P01": (np.array([0, 1.75, -0.76]), +1), "P02": (np.array([0, 1.72, 0.74]), -1)}
    markers, mic_truth = {}, {}
    for p, (top, facing) in heads.items():
        front = top + [0, -0.05, facing * 0.115]
        side = top + [facing * 0.085, -0.06, 0]
        pos = np.full((n_frames, len(NAMES), 3), np.nan)
        sway = 0.005 * np.sin(2 * np.pi * 0.2 * frames / FPS)[:, None] * np.array([1, 0, 0])
        for name, base in zip(HEAD_MARKERS, (top, front, side)):
            pos[:, NAMES.index(name)] = base + sway
        mic_truth[p] = head_mic(pos[:, 0], pos[:, 1], pos[:, 2])
        if p == "P01":
            for side_, (a, b) in zip("LR", HAND_MARKERS):
                pos[:, NAMES.index(a)] = h[side_][:, 0]
                pos[:, NAMES.index(b)] = h[side_][:, 1]
        pos[rng.uniform(size=pos.shape[:2]) < 0.02] = np.nan  # a little occlusion
        markers[p] = (frames, pos, NAMES)
    contact = contact_point(truth_frames / FPS, where)
    impact_samples = phase + (truth_frames - frames[0]) * RATIO
    n = int(true_sample[-1] + SR)
    audio = np.stack([noise_floor(n, rng), noise_floor(n, rng), np.zeros(n)], axis=1)
    travel = {}
    for col, p in enumerate(("P01", "P02")):
        mic_at = np.array([np.interp(truth_frames, frames, mic_truth[p][:, k]) for k in range(3)]).T
        travel[p] = np.linalg.norm(mic_at - contact, axis=1) / C
        peak = 0.5 * 0.4 / np.linalg.norm(mic_at[0] - contact[0])
        for i, s in enumerate(impact_samples):
            if quiet_p02 and p == "P02" and i >= 2:
                continue  # P02's headset hears only the first two
            add_clap(audio[:, col], s + travel[p][i] * SR, rng, peak=peak)
    if swap:
        audio = audio[:, [1, 0, 2]]
    sf.write(take / "audio" / "input.rf64", audio.astype(np.float32), SR, format="RF64", subtype="PCM_24")
    manifest = {"format": 1, "session": "S01", "take": "claps", "participants": ["P01", "P02"], "state": "ready",
                "rates": {"fps": FPS, "sample_rate": SR}}  # fmt: skip
    (take / "take.json").write_text(json.dumps(manifest))
    mapped = true_sample - sync_error_s * SR  # a wrong map puts frames earlier/later in the audio
    SyncMap(frame_number=frames.astype(np.int64), mocap_segment=np.zeros(n_frames, np.int64), genlock_time=(frames - frames[0]) / FPS,
            audio_sample=mapped, audio_segment=np.zeros(n_frames, np.int64), fps=FPS, sample_rate=SR,
            method="sync_channel", verdict="locked").save(take)  # fmt: skip

    def dense(take_dir, asset):
        if asset not in markers:
            raise KeyError(asset)
        return markers[asset]

    return take, dense, {"travel": travel, "impact_samples": impact_samples}


def check(take, dense, **kw):
    return clap_check(take, mic_channels={"P01": 0, "P02": 1}, clappers=["P01"], markers=dense, **kw)


def test_take_level_offsets_within_two_tenths_of_a_millisecond(tmp_path):
    take, dense, truth = make_take(tmp_path)
    report = check(take, dense)
    assert report.claps == 5 and report.ok, report.flags
    for p in ("P01", "P02"):
        assert report.mics[p]["found"] == 5
        np.testing.assert_allclose(np.array(report.mics[p]["travel_ms"]) / 1e3, truth["travel"][p], atol=2e-6)
        assert np.max(np.abs(report.mics[p]["offsets_ms"])) < 0.2
    assert abs(report.mean_offset_ms) < 0.1 and report.spread_ms < 0.2
    assert json.dumps(report.to_json())


def test_short_form_for_one_participant(tmp_path):
    take, dense, _ = make_take(tmp_path)
    manifest = json.loads((take / "take.json").read_text())
    manifest["participants"] = ["P01"]
    (take / "take.json").write_text(json.dumps(manifest))
    report = clap_check(take, asset="P01", channel=0, markers=dense)
    assert report.ok and list(report.mics) == ["P01"] and report.mics["P01"]["found"] == 5


def test_a_wrong_sync_map_is_flagged(tmp_path):
    take, dense, _ = make_take(tmp_path, sync_error_s=0.004)
    report = check(take, dense)
    assert abs(report.mean_offset_ms - 4.0) < 0.2
    assert any(f.startswith("disagrees_with_sync") for f in report.flags) and not report.ok
    assert not any(f.startswith("exceeds_frame") for f in report.flags)
    far = check(*make_take(tmp_path / "far", sync_error_s=0.015)[:2])
    assert abs(far.mean_offset_ms - 15.0) < 0.2
    assert any(f.startswith("exceeds_frame") for f in far.flags)
    with pytest.raises(ClapCheckError) as err:
        far.raise_if_failed()
    assert "genlock" in err.value.what_to_redo


def test_swapped_headsets_make_the_mics_disagree(tmp_path):
    take, dense, _ = make_take(tmp_path, swap=True)
    report = check(take, dense)
    assert any(f.startswith("mics_disagree") for f in report.flags)
    assert any("channel check" in r for r in report.redo)


def test_too_few_claps_asks_to_redo(tmp_path):
    take, dense, _ = make_take(tmp_path, quiet_p02=True)
    report = check(take, dense)
    assert report.mics["P01"]["found"] == 5 and report.mics["P02"]["found"] == 2
    assert any("found 2 of 5 claps in P02's headset" in f for f in report.flags)
    assert report.mean_offset_ms is None and report.spread_ms is None and not report.ok
    assert any("clap louder, hands in view" in r for r in report.redo)
    two, dense2, _ = make_take(tmp_path / "two", claps=2)
    report = check(two, dense2)
    assert any("found 2 of 5 claps in P01's hands" in f for f in report.flags) and report.mean_offset_ms is None


def test_missing_pieces_raise_with_what_to_redo(tmp_path):
    take, dense, _ = make_take(tmp_path)
    with pytest.raises(ClapCheckError, match="no markers of P03"):
        clap_check(take, mic_channels={"P03": 0}, markers=dense)
    (take / "sync.npz").unlink()
    with pytest.raises(ClapCheckError) as err:
        check(take, dense)
    assert "finalize" in err.value.what_to_redo
