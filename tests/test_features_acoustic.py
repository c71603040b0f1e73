"""features.acoustic: eGeMAPS LLDs at the mocap frames, numpy vs openSMILE, on synthetic and simulated audio.

Speech-like audio is one simulated headset (:class:`rig.sim.headsets.HeadsetSignal`), rendered
offline; the real take is recorded once for the module on the simulated rig (NatNet multicast,
JACK through PortAudio, the pulse box's pty), ~6 s.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from features import acoustic
from features.acoustic import LLD_NAMES, NUMPY_LLDS, AcousticFeatures, FeatureError, acoustic_features, frame_features
from rig.cli.common import running_rig, wait_ready
from rig.coordinator.config import load_config
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.timeline import Timeline
from rig.take.aligned import AlignedTake, open_aligned
from rig.take import create_take
from rig.take.syncmap import SyncMap

from rig_config import sim_rig_toml

SR, FPS = 48_000, 90.0
PHASE = 100.25  # a sync map's phase is fractional
needs_opensmile = pytest.mark.skipif(not acoustic.opensmile_available(), reason="opensmile is not installed")


def frame_positions(n: int, first: int = 0) -> np.ndarray:
    return PHASE + np.arange(first, first + n) * (SR / FPS)


def pearson(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    ok = mask & np.isfinite(a) & np.isfinite(b)
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


@pytest.fixture(scope="module")
def speech():
    """20 s of speaker 0's headset, its frame positions at 90 fps, where speaker 0 speaks, openSMILE's LLD table."""
    conversation = Conversation(seed=1)
    x = HeadsetSignal(conversation, Timeline(fps=FPS, sample_rate=SR), channels=("headset1",)).render(0, 20 * SR)[:, 0]
    pos = frame_positions(int((len(x) - PHASE) * FPS / SR))
    table = acoustic.opensmile_lld_table(x, SR) if acoustic.opensmile_available() else None
    return x, pos, conversation.speaking(0, pos / SR), table


# ---------------------------------------------------------------------------------------- numpy vs openSMILE


@needs_opensmile
def test_numpy_reproduces_opensmile_on_its_own_frames(speech):
    x, _, _, table = speech
    grid = np.arange(len(table)) * 480 + 479.5  # the centres of openSMILE's 20 ms frames
    ours = frame_features(x, SR, grid, backend="numpy")
    every = np.ones(len(grid), bool)
    for name in ("loudness", "alpha_ratio", "hammarberg"):
        assert pearson(ours[name], table[acoustic.OPENSMILE_COLUMNS[name]].to_numpy(), every) > 0.9999, name


@needs_opensmile
def test_numpy_and_opensmile_agree_at_the_mocap_frames(speech):
    x, pos, talking, table = speech
    ours = frame_features(x, SR, pos, backend="numpy")
    theirs = AcousticFeatures(LLD_NAMES, acoustic.opensmile_at(table, SR, pos), np.arange(len(pos)), "opensmile", SR, FPS)
    for name in ("loudness", "alpha_ratio", "hammarberg"):
        assert pearson(ours[name], theirs[name], talking) >= 0.99, name
    f0, g0 = ours["f0_semitone"], theirs["f0_semitone"]
    both = talking & (f0 > 0) & (g0 > 0)
    assert both.sum() > 500
    assert np.median(np.abs(f0[both] - g0[both])) < 0.1
    assert np.mean((f0[talking] > 0) == (g0[talking] > 0)) > 0.9


@needs_opensmile
def test_without_the_left_alignment_shift_agreement_drops(speech):
    """openSMILE's rows describe start + 10 ms (20 ms group) and start + 30 ms (60 ms group), not their start."""
    x, pos, talking, table = speech
    ours = frame_features(x, SR, pos, backend="numpy")
    aligned, trap = acoustic.opensmile_at(table, SR, pos), acoustic.opensmile_at(table, SR, pos, align=False)
    for j, name in enumerate(LLD_NAMES[:2]):  # loudness, alpha_ratio
        right, wrong = pearson(ours[name], aligned[:, j], talking), pearson(ours[name], trap[:, j], talking)
        assert right >= 0.99 and wrong < 0.985 and right - wrong > 0.01, (name, right, wrong)
    f0, good, bad = ours["f0_semitone"], aligned[:, 3], trap[:, 3]
    assert np.mean((f0 > 0) == (good > 0)) > np.mean((f0 > 0) == (bad > 0)) + 0.05


# ---------------------------------------------------------------------------------------- definitions


def tone(hz: float, seconds: float = 2.0, amplitude: float = 0.1) -> np.ndarray:
    return amplitude * np.sin(2 * np.pi * hz * np.arange(int(seconds * SR)) / SR)


BACKENDS = ["numpy", pytest.param("opensmile", marks=needs_opensmile)]


@pytest.mark.parametrize("backend", BACKENDS)
def test_alpha_ratio_is_high_over_low_band(backend):
    pos = frame_positions(140, first=20)
    low, high = (frame_features(tone(hz), SR, pos, backend=backend) for hz in (500.0, 3000.0))
    assert np.all(low["alpha_ratio"] < -20) and np.all(high["alpha_ratio"] > 20)  # 10·log10(E[1-5k]/E[0-1k])
    assert np.all(low["hammarberg"] > 20) and np.all(high["hammarberg"] < -20)  # max below 2 kHz over max above


@pytest.mark.parametrize("backend", BACKENDS)
def test_f0_of_a_200_hz_harmonic_tone(backend):
    t = np.arange(2 * SR) / SR
    x = sum(0.1 / k * np.sin(2 * np.pi * 200.0 * k * t + k) for k in range(1, 11))
    f = frame_features(x, SR, frame_positions(140, first=20), backend=backend)
    assert np.all(np.abs(f["f0_semitone"] - 12 * np.log2(200 / 27.5)) < 0.2)
    assert np.all(f["voiced"] == 1.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_silence_is_unvoiced_and_quiet(backend):
    f = frame_features(np.zeros(2 * SR, np.float32), SR, frame_positions(140, first=20), backend=backend)
    assert np.all(f["f0_semitone"] == 0) and np.all(f["voiced"] == 0)
    assert np.all(f["loudness"] < 0.01)  # the mel floor only: 0.001
    assert np.all(f["alpha_ratio"] == 0) and np.all(f["hammarberg"] == 0)  # openSMILE's 0 for an empty band


def test_numpy_backend_has_nan_for_the_openSMILE_only_columns():
    f = frame_features(tone(200.0), SR, frame_positions(10, first=20), backend="numpy")
    assert f.names == LLD_NAMES and f.backend == "numpy" and f.values.dtype == np.float64
    for name in LLD_NAMES:
        assert np.all(np.isfinite(f[name])) == (name in NUMPY_LLDS), name
    with pytest.raises(KeyError, match="no LLD 'pitch'"):
        f["pitch"]
    with pytest.raises(FeatureError, match="backend 'praat'"):
        frame_features(tone(200.0), SR, frame_positions(10), backend="praat")


def test_positions_without_audio_give_nan_rows():
    x = tone(200.0, seconds=1.0)
    f = frame_features(x, SR, np.array([np.nan, -5.0, 24_000.0, len(x) + 10.0]))
    assert np.isnan(f.values[[0, 1, 3]]).all() and np.isfinite(f.values[2, : len(NUMPY_LLDS)]).all()


@pytest.mark.parametrize("backend", BACKENDS)
def test_frames_are_centred_on_the_sync_map_positions_not_a_rounded_hop(backend):
    """At 48 kHz / 90 fps a frame is 533.33 samples: frame 10,000 is 3,333 samples past 10,000 rounded hops.

    A time-symmetric burst (σ = 10 ms) centred exactly on frame 10,000's position: that frame is the
    loudest, and its neighbours either side are equally loud (every window and the smoothing are
    symmetric; openSMILE's 10 ms rows, interpolated, to within a few %). Taking openSMILE's rows at
    their start instead (the left-alignment trap) makes the neighbours differ by more than the peak
    stands out (> 100 %); a rounded hop misses the burst altogether (6 frames away).
    """
    centre = frame_positions(1, first=10_000)[0]  # 5,333,433.58
    n = np.arange(int(centre) + SR)
    x = np.exp(-0.5 * ((n - centre) / 480.0) ** 2) * np.cos(2 * np.pi * 1000.0 * (n - centre)) * 0.5
    pos = frame_positions(11, first=9_995)
    f = frame_features(x, SR, pos, backend=backend)
    assert np.array_equal(f.positions, pos)
    loud = f["loudness"]
    assert int(np.argmax(loud)) == 5  # frame 10,000
    assert abs(loud[4] - loud[6]) < 0.05 * (loud[5] - loud[4]), loud[3:8]


# ---------------------------------------------------------------------------------------- takes


def test_a_take_without_audio_is_a_feature_error(tmp_path):
    with create_take(tmp_path, "S01", "T003", participants=("P01",), cast={"P01": {"asset": "Performer1", "channel": 1}}) as t:
        path = t.path
    n = 90
    sync = SyncMap(frame_number=np.arange(n), mocap_segment=np.zeros(n, np.int64), genlock_time=np.arange(n) / FPS,
                   audio_sample=np.full(n, np.nan), audio_segment=np.full(n, -1), fps=FPS, sample_rate=SR,
                   method="host_clock", verdict="unlocked")  # fmt: skip
    take = AlignedTake(Path(path), {"session": "S01", "take": "T003"}, sync, {}, {"P01": {"asset": "Performer1", "channel": 1}})
    assert not take.has_audio
    with pytest.raises(FeatureError, match=r"take S01/T003 .* has no audio: no acoustic features for 'P01'"):
        acoustic_features(take, "P01", backend="numpy")


def _record(tmp: Path) -> Path:
    cast = {"P01": {"asset": "Performer1", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}}
    with running_rig(load_config(sim_rig_toml(tmp, tmp / "takes", "feat"))) as coordinator:
        wait_ready(coordinator)
        take = coordinator.start_take("T001", participants=tuple(cast), cast=cast)
        time.sleep(6.0)
        manifest = coordinator.stop_take(wait=True)
    assert manifest["state"] == "ready", manifest
    return Path(take.path)


@pytest.fixture(scope="module")
def real_take(tmp_path_factory):
    return open_aligned(_record(tmp_path_factory.mktemp("features")))


@pytest.mark.network
def test_features_of_a_real_take_at_its_sync_map(real_take):
    take = real_take
    assert take.audio_length <= 15 * take.sample_rate
    f = acoustic_features(take, "P01", backend="numpy")
    n = len(take.sync.frame_number)
    assert f.who == "P01" and f.fps == take.fps == FPS and f.sample_rate == take.sample_rate and f.backend == "numpy"
    assert np.array_equal(f.rows, np.arange(n)) and f.values.shape == (n, len(LLD_NAMES))
    assert np.array_equal(f.positions, take.sync.audio_sample, equal_nan=True)  # the sync map's positions, as they are
    no_audio = np.isnan(take.sync.audio_sample)
    assert np.isnan(f.values[no_audio]).all() and np.isfinite(f.values[~no_audio, : len(NUMPY_LLDS)]).all()
    assert f["voiced"][~no_audio].mean() > 0.05  # the simulated P01 speaks in 6 s
    alice = take.motion("P01")
    mine = f.values[alice.rows[alice.rows >= 0]]  # P01's own frames
    assert mine.shape[1] == len(LLD_NAMES) and len(mine) > 400


@pytest.mark.network
@needs_opensmile
def test_opensmile_on_a_real_take_agrees_with_numpy(real_take):
    ours = acoustic_features(real_take, "P02", backend="numpy")
    theirs = acoustic_features(real_take, "P02")  # auto: opensmile is installed
    assert theirs.backend == "opensmile"
    every = np.ones(len(ours), bool)
    assert pearson(ours["loudness"], theirs["loudness"], every) >= 0.99
    assert pearson(ours["alpha_ratio"], theirs["alpha_ratio"], every) >= 0.99
    voiced = theirs["voiced"] == 1
    assert voiced.sum() > 20 and np.isfinite(theirs["hnr_db"][voiced]).all() and np.isfinite(theirs["jitter"][voiced]).all()


@pytest.mark.network
def test_an_unknown_participant_is_a_feature_error(real_take):
    with pytest.raises(FeatureError, match=r"take S01/T001: no headset for participant 'P09'"):
        acoustic_features(real_take, "P09", backend="numpy")


def test_backend_version_names_what_computes_the_features():
    from importlib.metadata import version

    from features.acoustic import backend_version

    assert backend_version("numpy") == np.__version__
    assert backend_version("opensmile") == version("opensmile")
    assert backend_version("auto") is None  # a request, not a backend


#: eGeMAPSv02's low-level descriptors compared, with the length of the frame each describes (openSMILE's rows are
#: labelled by their start: the frame's centre is half a frame later). The voiced-only ones are compared where both
#: runs found voice.
INDEPENDENT = {"Loudness_sma3": ("loudness", 0.020), "alphaRatio_sma3": ("alpha_ratio", 0.020),
               "hammarbergIndex_sma3": ("hammarberg", 0.020), "F0semitoneFrom27.5Hz_sma3nz": ("f0_semitone", 0.060)}


def _independent_opensmile(x: np.ndarray, sr: int, at: np.ndarray) -> dict[str, np.ndarray]:
    """openSMILE run here (not through features.acoustic), each LLD read at sample positions ``at`` by linear
    interpolation between the centres of its frames; NaN beyond them, and for F0 where either neighbour is unvoiced."""
    import opensmile

    smile = opensmile.Smile(feature_set=opensmile.FeatureSet.eGeMAPSv02, feature_level=opensmile.FeatureLevel.LowLevelDescriptors)
    table = smile.process_signal(np.asarray(x, np.float32), sr)
    starts = np.round(table.index.get_level_values("start").total_seconds().to_numpy() * sr)
    out = {}
    for column, (name, frame_s) in INDEPENDENT.items():
        centre = starts + (np.floor(frame_s * sr + 0.5) - 1) / 2
        values = table[column].to_numpy(np.float64)
        if name == "f0_semitone":
            values = np.where(values > 0, values, np.nan)  # unvoiced: no value to interpolate
        got = np.interp(at, centre, values, left=np.nan, right=np.nan)
        out[name] = got
    return out


@pytest.mark.network
@needs_opensmile
def test_an_independent_opensmile_run_reproduces_the_features_on_the_raw_audio_and_the_24_bit_export(real_take, tmp_path):
    from rig.export import export_take

    take, sr = real_take, real_take.sample_rate
    ours = acoustic_features(take, "P01", backend="opensmile")
    pos = take.sync.audio_sample
    raw = _independent_opensmile(take.audio("P01"), sr, pos)
    exported = export_take(take.path, tmp_path, formats=("wav",))  # PCM_24, the recording's own
    wav, wav_sr = sf.read(Path(exported["directory"]) / "P01.wav", dtype="float64")
    assert wav_sr == sr and sf.info(str(Path(exported["directory"]) / "P01.wav")).subtype == "PCM_24"
    start = json.loads(Path(exported["metadata"]).read_text())["participants"]["P01"]["wav_start_genlock_s"]
    wav_pos = (take.sync.genlock_time - start) * sr  # where each frame is in the WAV (genlock and audio are locked)
    export = _independent_opensmile(wav, sr, wav_pos)
    # the same run on the raw samples the WAV starts at: openSMILE frames the two alike, so they must agree exactly
    first = int(np.round(np.nanmedian(pos - wav_pos)))
    x = take.audio("P01")
    cut = np.zeros(len(wav))
    cut[max(0, -first) : max(0, min(len(wav), len(x) - first))] = x[max(0, first) : first + len(wav)]
    raw_cut = _independent_opensmile(cut, sr, wav_pos)
    for name in raw:
        # the project's features are openSMILE's on the raw audio; the export holds the raw audio's samples
        pairs = [(ours[name], raw[name], "project vs raw audio", 0.999), (raw_cut[name], export[name], "raw vs 24-bit export", 0.999)]
        if name != "f0_semitone":  # a pitch tracker on frames shifted by a fraction of its hop: not the same numbers
            # openSMILE frames the WAV from its own first sample, a fraction of a hop from the raw audio's frames:
            # the same audio, analysed in windows shifted by up to 10 ms (r 0.9989-0.99999 measured)
            pairs.append((ours[name], export[name], "project vs 24-bit export", 0.99))
        for a, b, what, least in pairs:
            ok = np.isfinite(a) & np.isfinite(b)
            assert ok.sum() > (50 if name == "f0_semitone" else 400), (name, what, ok.sum())
            r = float(np.corrcoef(a[ok], b[ok])[0, 1])
            print(f"{name:12s} {what:26s} r = {r:.6f} over {ok.sum()} frames")
            assert r >= least, (name, what, r)
