"""SMPTE LTC end to end: the simulator's encoder (rig.sim.ltc), libltc's decoder through ctypes (rig.pulse.ltc),
the simulated rig's LTC input and Motive timecode, finalize, and one recording through PortAudio's JACK host API.

Precision of ``LtcFrames.start`` against the encoder's true frame starts (−10 dBFS, −70 dBFS
noise, 40 µs rise): asserted here rms < 0.01 and max < 0.02 sample at every rate, 48 and
44.1 kHz, with and without word-clock drift, and through PortAudio/JACK/PCM_24; measured
over 10 s on every sub-sample phase rms ≤ 0.0024, max ≤ 0.004 (see :mod:`rig.pulse.ltc`).
libltc's own integer ``off_start`` lies −1.8..+3.2 samples off (asserted −3..+4).
"""

from __future__ import annotations

import csv
import ctypes
import ctypes.util
import json
import math
import os
import shutil
import time
from fractions import Fraction

import numpy as np
import pytest

from rig.devices.url import LTC_RATES
from rig.pulse import ltc as pulse_ltc
from rig.pulse.ltc import LtcDecoder, LtcFrames, LtcLibraryError, decode_ltc, ltc_rate
from rig.pulse.timecode import frames_per_day, frames_to_timecode, timecode_to_frames, unwrap_counter
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.ltc import LtcRate, LtcSignal, natnet_timecode
from rig.sim.motive import MotiveConfig, SimMotive
from rig.sim.timeline import HostClock, Timeline

FS = 48_000
NOISE_RMS = 10 ** (-70 / 20) / np.sqrt(2)
jack_needed = pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")


def recorded(ltc: LtcSignal, first: int, frames: int, seed: int = 1) -> np.ndarray:
    """The LTC as an interface records it: the encoder's samples plus a −70 dBFS noise floor."""
    x = ltc.render(first, frames).astype(np.float64)
    return x + NOISE_RMS * np.random.default_rng(seed).standard_normal(len(x))


def true_starts(ltc: LtcSignal, frames: LtcFrames) -> np.ndarray:
    count = unwrap_counter(frames.count, frames_per_day(frames.nominal, frames.drop_frame))
    if count[0] < ltc.start_count - 10:  # the decoded labels wrapped past midnight before the encoder's origin
        count = count + frames_per_day(frames.nominal, frames.drop_frame)
    return ltc.frame_start_sample(count)


# ---------------------------------------------------------------------------- the frame


def _libltc_frame_bytes(hh, mm, ss, ff, nominal, drop_frame) -> bytes:
    """The 10 bytes libltc's ltc_time_to_frame makes of a label (with its parity bit), for comparison."""
    lib = pulse_ltc.load_libltc()
    lib.ltc_frame_reset.argtypes = [ctypes.POINTER(pulse_ltc._LTCFrame)]
    lib.ltc_time_to_frame.argtypes = [ctypes.POINTER(pulse_ltc._LTCFrame), ctypes.POINTER(pulse_ltc._SMPTETimecode),
                                      ctypes.c_int, ctypes.c_int]  # fmt: skip
    frame, tc = pulse_ltc._LTCFrame(), pulse_ltc._SMPTETimecode()
    lib.ltc_frame_reset(ctypes.byref(frame))
    frame.dfbit = int(drop_frame)  # the encoder sets it at 29.97 fps; ltc_time_to_frame leaves it (ltc.c)
    tc.hours, tc.mins, tc.secs, tc.frame = hh, mm, ss, ff
    standard = {30: 0, 25: 1, 24: 3}[nominal]  # LTC_TV_525_60, LTC_TV_625_50, LTC_TV_FILM_24
    lib.ltc_time_to_frame(ctypes.byref(frame), ctypes.byref(tc), standard, 0)
    return bytes(frame)[:10]


@pytest.mark.parametrize("rate", LTC_RATES)
def test_frame_bits_are_libltcs(rate):
    ltc = LtcSignal(Timeline(fps=90, sample_rate=FS), rate)
    r = ltc.rate
    counts = np.array([0, 1, 9, 10, r.nominal - 1, r.nominal * 60 - 1, r.nominal * 3600 + 7, r.frames_per_day - 1,
                       ltc.start_count, ltc.start_count + 12345])  # fmt: skip
    for count in counts:
        bits = ltc.frame_bits(int(count))
        mine = np.packbits(bits, bitorder="little").tobytes()
        hh, mm, ss, ff = (int(v) for v in r.labels(int(count)))
        assert mine == _libltc_frame_bytes(hh, mm, ss, ff, r.nominal, r.drop_frame), (rate, ltc.label(int(count)))
        assert bits.sum() % 2 == 0 and bits[10] == r.drop_frame  # polarity correction; drop-frame flag (bit 10)
        assert bits[64:].tolist() == [0, 0] + [1] * 12 + [0, 1]  # the sync word, in the order sent
    assert ltc.rate.parity_bit == (59 if rate == "25" else 27)


def test_labels_are_rig_pulse_timecodes():
    """The simulator's own label arithmetic against production's (rig.sim may not import rig.pulse)."""
    for name in LTC_RATES:
        r = LtcRate.parse(name)
        counts = np.r_[np.arange(0, 40_000, 7), np.arange(r.frames_per_day - 3000, r.frames_per_day)]
        hh, mm, ss, ff = r.labels(counts)
        for i in range(0, len(counts), 13):
            tc = frames_to_timecode(int(counts[i]), r.nominal, r.drop_frame)
            assert (tc.hours, tc.minutes, tc.seconds, tc.frames) == (hh[i], mm[i], ss[i], ff[i])
            assert r.count_of(tc.format(r.drop_frame)) == timecode_to_frames(tc, r.nominal, r.drop_frame) == counts[i]
    assert LtcRate.parse("29.97df").fps == Fraction(30_000, 1001) == ltc_rate("29.97df")[2]
    with pytest.raises(ValueError, match="29.97df"):
        LtcRate.parse("29.97")
    with pytest.raises(ValueError, match="does not exist in drop-frame"):
        LtcRate.parse("29.97df").count_of("10:01:00;00")


# ---------------------------------------------------------------------------- encoder ↔ libltc


@pytest.mark.parametrize("rate, start", [("24", "10:00:59:12"), ("25", "10:00:59:13"), ("30", "10:00:59:15"),
                                         ("29.97df", "10:00:59;15"), ("29.97df", "10:09:59;15"),
                                         ("30", "23:59:59:15")])  # fmt: skip
def test_round_trip_through_libltc(rate, start):
    ltc = LtcSignal(Timeline(fps=90, sample_rate=FS), rate, start)
    frames = decode_ltc(recorded(ltc, 0, 2 * FS), FS, rate)
    nominal, drop, real = ltc_rate(rate)
    assert frames.rate == real and frames.nominal == nominal and frames.drop_frame is drop
    assert len(frames) >= 2 * nominal - 1 and frames.jumps == 0 and not frames.reverse.any()
    # Labels: the encoder's, one after another across the minute (drop-frame skips ;00 ;01 but at minute 10).
    assert frames.labels()[0] == start
    expected = [ltc.label(ltc.start_count + i) for i in range(len(frames))]
    assert frames.labels() == expected
    if rate == "29.97df":
        assert ("10:01:00;02" in expected and "10:01:00;00" not in expected) or "10:10:00;00" in expected
    # Positions: sub-sample from the fit through the bit boundaries; libltc's own within a few samples.
    err = frames.start - true_starts(ltc, frames)
    rms, worst = float(np.sqrt(np.mean(err**2))), float(np.abs(err).max())
    assert rms < 0.01 and worst < 0.02, (rms, worst)
    off = frames.off_start - true_starts(ltc, frames)
    assert np.all((off >= -3) & (off <= 4)), off
    assert np.allclose(frames.end[:-1], frames.start[1:], atol=0.03)  # a frame ends where the next begins
    assert frames.volume_dbfs.max() < -6 and frames.volume_dbfs.min() > -20  # libltc's level (8-bit) of −10 dBFS


@pytest.mark.parametrize("rate", LTC_RATES)
def test_rate_is_detected_from_the_frames(rate):
    ltc = LtcSignal(Timeline(fps=90, sample_rate=44_100), rate)
    frames = decode_ltc(recorded(ltc, 10_000, 44_100), 44_100, first_position=10_000)
    assert frames.rate == ltc.rate.fps and frames.drop_frame is ltc.rate.drop_frame and frames.jumps == 0
    assert np.abs(frames.start - true_starts(ltc, frames)).max() < 0.02


def test_random_access_renders_are_bit_identical():
    tl = Timeline(fps=90, sample_rate=FS, drift_ppm=30, drift_onset=0.3)
    ltc = LtcSignal(tl, "29.97df")
    whole = ltc.render(1000, 3 * FS)
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.choice(np.arange(1, len(whole)), 60, replace=False))
    pieces = list(zip(np.r_[0, cuts], np.r_[cuts, len(whole)]))
    out = np.full_like(whole, np.nan)
    for i in rng.permutation(len(pieces)):  # in any order
        a, b = pieces[i]
        out[a:b] = LtcSignal(tl, "29.97df").render(1000 + a, b - a) if i % 2 else ltc.render(1000 + a, b - a)
    assert np.array_equal(out, whole)
    # Through the headsets: the "ltc" input is the same signal plus the noise floor, any block size.
    sig = HeadsetSignal(Conversation(seed=2), tl, channels=("headset1", "sync", "ltc"), ltc=ltc)
    block = sig.render(5000, 4000)
    assert np.array_equal(block, np.concatenate([sig.render(5000, 1234), sig.render(6234, 2766)]))
    assert np.abs(block[:, 2] - ltc.render(5000, 4000)).max() < 1e-3
    assert LtcSignal(tl, "30").render(0, 0).shape == (0,)


def test_word_clock_drift_leaves_the_ltc_on_genlock():
    """From the onset the interface's samples run 200 ppm fast; the LTC keeps the genlock's time."""
    locked = LtcSignal(Timeline(fps=90, sample_rate=FS), "30")
    drifting = LtcSignal(Timeline(fps=90, sample_rate=FS, drift_ppm=200, drift_onset=0.5), "30")
    a = decode_ltc(recorded(locked, 0, 3 * FS), FS, "30")
    b = decode_ltc(recorded(drifting, 0, 3 * FS), FS, "30")
    assert np.array_equal(a.count, b.count) and b.jumps == 0
    assert np.abs(b.start - true_starts(drifting, b)).max() < 0.02
    T = (a.count - locked.start_count) / 30.0
    extra = np.maximum(T - 0.5, 0.0) * FS * 200e-6  # samples gained by the fast word clock
    assert np.allclose(b.start - a.start, extra, atol=0.03)
    assert extra.max() > 10  # 2.4 s × 48 kHz × 200 ppm = 23 samples: the LTC did not follow the samples


# ---------------------------------------------------------------------------- the decoder's stream


def test_chunked_decoding_equals_one_shot_and_gaps_restart():
    ltc = LtcSignal(Timeline(fps=90, sample_rate=FS), "25")
    x = recorded(ltc, 0, 3 * FS)
    whole = decode_ltc(x, FS, "25", first_position=777)
    rng = np.random.default_rng(3)
    sizes = np.r_[1, 1, 2, 1919, 1, rng.integers(1, 6000, 200)]  # cuts anywhere, also in the sync words
    dec = LtcDecoder(FS, "25")
    parts, i = [], 0
    for n in sizes:
        if i >= len(x):
            break
        parts.append(dec.feed(x[i : i + n], 777 + i))
        i += n
    if i < len(x):
        parts.append(dec.feed(x[i:], 777 + i))
    chunked = LtcFrames.concatenate(parts + [dec.flush()])
    for name in ("start", "end", "count", "reverse"):
        assert np.array_equal(getattr(chunked, name), getattr(whole, name)), name
    # (libltc's own off_start of the first frame is its guess from where the first write began)
    assert np.array_equal(chunked.off_start[1:], whole.off_start[1:])
    assert dec.stats.frames == len(whole) and dec.stats.unrefined == 0 and dec.stats.gaps == 0
    # Samples lost inside a contiguous count (an overflow): the frames after the seam are kept, counted as a jump.
    dec = LtcDecoder(FS, "25")
    first = dec.feed(x[:FS], 0)
    second = dec.feed(x[FS + 5000 :], FS)  # 5000 samples (2.6 frames) never arrived
    both = LtcFrames.concatenate([first, second])
    assert dec.stats.gaps == 0 and dec.stats.jumps == 1 and both.jumps == 1
    step = np.diff(both.count)
    assert np.count_nonzero(step != 1) == 1 and step.max() >= 3
    after = both.start >= FS
    assert np.abs(both.start[after] + 5000 - true_starts(ltc, both)[after]).max() < 0.02
    # A gap in the fed positions: libltc restarts there (the frame in progress is lost), positions stay true.
    dec = LtcDecoder(FS, "25")
    first = dec.feed(x[:FS], 0)
    second = dec.feed(x[FS + 5000 :], FS + 5000)
    assert dec.stats.gaps == 1 and dec.stats.jumps == 0  # the restarted decoder has no predecessor to compare
    assert np.abs(second.start - true_starts(ltc, second)).max() < 0.02 and second.count[0] - first.count[-1] >= 3


def test_frames_out_of_sequence_are_kept_and_counted():
    tl = Timeline(fps=90, sample_rate=FS)
    a, b = LtcSignal(tl, "30", "01:00:00:00"), LtcSignal(tl, "30", "02:00:00:00")
    x = np.r_[recorded(a, 0, 16_000), recorded(b, 16_000, 16_000)]  # a splice at a frame boundary
    frames = decode_ltc(x, FS, "30")
    assert frames.jumps == 1 and len(frames) >= 18
    labels = frames.labels()
    assert labels[0] == "01:00:00:00" and "01:00:00:09" in labels and "02:00:00:10" in labels
    assert frames.index_at(frames.start[3] + 10) == 3 and frames.index_at(-5.0) == -1
    assert frames.timecodes()[0].pack() == 0x01000000
    empty = LtcFrames.concatenate([LtcFrames.empty(), LtcFrames.empty(Fraction(30))])
    assert len(empty) == 0 and empty.rate == 30 and empty.jumps == 0 and empty.index_at(100.0) == -1
    with pytest.raises(ValueError, match="different rates"):
        LtcFrames.concatenate([frames, decode_ltc(recorded(LtcSignal(tl, "25"), 0, 8000), FS, "25")])


def test_no_ltc_gives_no_frames():
    silence = NOISE_RMS * np.random.default_rng(0).standard_normal(FS)
    frames = decode_ltc(silence, FS, "30")
    assert len(frames) == 0 and frames.rate == 30
    with pytest.raises(ValueError, match="LTC rate"):
        LtcDecoder(FS, "31")


def test_missing_libltc_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(pulse_ltc, "_lib", None)
    monkeypatch.setattr(pulse_ltc, "_LIBRARY_NAMES", ("libltc-not-here.so.0",))
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    with pytest.raises(LtcLibraryError, match="Debian package libltc11") as info:
        LtcDecoder(FS, "30")
    assert isinstance(info.value, OSError) and "apt-get install libltc11" in str(info.value)


def test_struct_layouts_are_libltcs():
    """ltc.h 1.3.2's layouts (sizeof/offsetof from the C compiler, noted in rig.pulse.ltc)."""
    ext = pulse_ltc._LTCFrameExt
    assert ctypes.sizeof(pulse_ltc._LTCFrame) == 12 and ctypes.sizeof(ext) == 368
    assert (ext.off_start.offset, ext.off_end.offset, ext.reverse.offset, ext.biphase_tics.offset) == (16, 24, 32, 36)
    assert (ext.sample_min.offset, ext.sample_max.offset, ext.volume.offset) == (356, 357, 360)
    tc = pulse_ltc._SMPTETimecode
    assert ctypes.sizeof(tc) == 13 and (tc.years.offset, tc.hours.offset, tc.frame.offset) == (6, 9, 12)


# ---------------------------------------------------------------------------- the simulated Motive


@pytest.mark.parametrize("fps, rate", [(90, "30"), (89.91, "29.97df"), (120, "24"), (90, "25"), (100, "25")])
def test_motive_timecode_is_the_ltc_frame_at_mid_exposure(fps, rate):
    tl = Timeline(fps=fps, sample_rate=FS)
    motive = SimMotive(MotiveConfig(fps=fps, ltc_rate=rate, command_port=0), scene=None, clock=HostClock(FS), timeline=tl)
    ltc = LtcSignal(tl, rate)
    nominal, drop, real = ltc_rate(rate)
    mocap_fps = Fraction(tl.fps).limit_denominator(1001)  # 89.91 is 90000/1001
    for k in range(0, 40_000, 7):
        packed, sub = motive._timecode(k, tl.frame_time(k))
        count = ltc.frame_at(tl.frame_time(k))
        assert frames_to_timecode(count, nominal, drop).pack() == packed
        first = math.ceil((count - ltc.start_count) * mocap_fps / real)  # the first exposure in that LTC frame
        assert sub == k - first
    thirty = LtcRate.parse("30")
    assert natnet_timecode(0.0, 90.0, thirty, thirty.count_of("10:00:00:00")) == (0x0A000000, 0)


# ---------------------------------------------------------------------------- options and URLs


def test_sim_config_ltc_options():
    from rig.cli.simdevices import sim_audio_url
    from rig.sim.rig import SimConfig

    assert SimConfig().audio_channels == ("headset1", "headset2", "sync")
    assert SimConfig(ltc=30).ltc == "30" and SimConfig(ltc="30").audio_channels == ("headset1", "headset2", "sync", "ltc")
    assert SimConfig(ltc="25", ltc_channel=3, sync_channel=False).audio_channels == ("headset1", "headset2", "ltc")
    assert SimConfig(sync_channel=False).audio_channels == ("headset1", "headset2", "silence")
    with pytest.raises(ValueError, match="sync_channel=False"):
        SimConfig(ltc="30", ltc_channel=3)
    with pytest.raises(ValueError, match="not one of"):
        SimConfig(ltc="60")
    with pytest.raises(ValueError, match="ltc_channel"):
        SimConfig(ltc="30", ltc_channel=5)
    jack = {"sample_rate": FS, "channels": list(SimConfig(ltc="29.97df").audio_channels)}
    assert sim_audio_url(jack, {"rate": "29.97df"}) == \
        "sounddevice://system?hostapi=JACK&channels=1,2,3,4&sync=3&ltc=4&ltc_rate=29.97df&rate=48000"  # fmt: skip


def test_rig_toml_sim_ltc_keys(tmp_path):
    from rig.coordinator.config import ConfigError, parse_config

    cfg = parse_config('[devices]\naudio = "sim://"\n[sim]\nltc = "29.97df"\nltc_channel = 4\n', base_dir=tmp_path)
    assert cfg.sim_options()["ltc"] == "29.97df" and cfg.sim_options()["ltc_channel"] == 4
    for bad, needle in (('ltc = "29.97"', "not an LTC rate"), ("ltc = 30", "expected a string"), ("ltc_channel = 2", "input 3")):
        with pytest.raises(ConfigError, match=needle):
            parse_config(f'[devices]\naudio = "sim://"\n[sim]\n{bad}\n', base_dir=tmp_path)


def test_rig_sim_rejects_a_bad_ltc_rate():
    import subprocess
    import sys

    command = [sys.executable, "-m", "rig.cli", "sim", "--ltc", "31", "--audio", "none"]
    bad = subprocess.run(command, capture_output=True, text=True)
    assert bad.returncode == 2 and "--ltc" in bad.stderr


# ---------------------------------------------------------------------------- finalize


@pytest.mark.network
def test_finalize_decodes_the_ltc_column(tmp_path):
    """A real take (UDP mocap + in-process audio) with LTC on input 4: the manifest's column, the AudioLog's frames."""
    from rig.audio import AudioCapture, parse_audio_url
    from rig.natnet.client import NatNetClient
    from rig.recorders.mocap import MocapRecorder
    from rig.sim.rig import SimConfig, SimRig
    from rig.take.logs import read_audio_log
    from rig.take import create_take, finalize, read_manifest

    from natnet_server import free_udp_port

    url = "sounddevice://OctaMic?channels=1,2,3,4&sync=3&ltc=4&rate=48000&blocksize=480"
    group = f"239.255.{60 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    sim = SimRig(SimConfig(audio="inproc", ltc="30", pulse_box=False, command_port=0, data_port=free_udp_port(),
                           multicast_group=group)).start()  # fmt: skip
    client = NatNetClient("127.0.0.1", command_port=sim.motive.command_port)
    try:
        client.connect()
        sim.signal.prepare(10 * FS)
        capture = AudioCapture(parse_audio_url(url), stream_factory=sim.audio_stream_factory)
        with MocapRecorder(client).start() as recorder, capture as cap:
            take = create_take(tmp_path, "S01", "T001", devices={"mocap": "natnet://127.0.0.1", "audio": url},
                               rates={"sample_rate": FS, "fps": 90})  # fmt: skip
            recorder.start_take(take.path / "mocap")
            cap.start_recording(take.path / "audio")
            time.sleep(1.2)
            cap.stop_recording()
            recorder.stop_take()
            take.stop()
            take.close()
    finally:
        client.close()
        sim.stop()
    m = read_manifest(take.path)
    assert m["audio"] == {"sync_column": 2, "ltc_column": 3, "ltc_rate": None}
    manifest = finalize(take.path)
    assert 30 <= manifest["audio_summary"]["ltc_frames"] <= 40, manifest["audio_summary"]
    assert not [w for w in manifest["warnings"] if "LTC" in w], manifest["warnings"]
    audio_log, summary = read_audio_log(take.path, manifest, [])
    frames = audio_log.ltc
    assert isinstance(frames, LtcFrames) and len(frames) == summary["ltc_frames"] and frames.rate == 30
    assert frames.jumps == 0 and frames.labels()[0].startswith("10:00:")


# ---------------------------------------------------------------------------- through JACK


@jack_needed
@pytest.mark.network
def test_ltc_recorded_through_portaudio_jack_agrees_with_motives_timecode(tmp_path):
    """The simulated rig with LTC on input 4, recorded by rig.audio through PortAudio's JACK host API and decoded:
    at every NatNet frame's position (from the truth) the LTC's label is the timecode that frame carried."""
    from jack_helpers import portaudio_on

    from rig.audio import AudioCapture, parse_audio_url
    from rig.cli.simdevices import sim_audio_url
    from rig.natnet.client import NatNetClient
    from rig.sim.rig import SimConfig, SimRig

    from natnet_server import free_udp_port

    for attempt in range(3):  # a JACK xrun is the loaded machine's fault: retry (as tests/test_audio_jack.py)
        truth, take = tmp_path / f"truth{attempt}", tmp_path / f"take{attempt}"
        take.mkdir()
        config = SimConfig(audio="jack", ltc="30", truth=str(truth), pulse_box=False, multicast=False, command_port=0,
                           data_port=free_udp_port(), jack_server=f"rig-ltc-{os.getpid()}-{attempt}",
                           jack_period=1024)  # fmt: skip
        with SimRig(config) as sim:
            endpoints = sim.endpoints()
            spec = parse_audio_url(sim_audio_url(endpoints["jack"], endpoints["ltc"]))
            assert (spec.channels, spec.sync_channel, spec.ltc_channel, spec.ltc_rate) == ((1, 2, 3, 4), 3, 4, "30")
            received = []
            with portaudio_on(endpoints["jack"]["server"]), AudioCapture(spec) as cap:
                sim.headsets.wait_connected(timeout=5.0, client="PortAudio*")
                with NatNetClient("127.0.0.1", command_port=endpoints["natnet"]["command_port"]) as client:
                    time.sleep(0.1)  # blocks from before the connection carry silence
                    cap.start_recording(take)
                    deadline = time.monotonic() + 1.5
                    for _, frame in client.frames(timeout=2.0):
                        received.append((frame.frame_number, frame.timecode, frame.timecode_subframe))
                        if time.monotonic() > deadline:
                            break
                    cap.stop_recording()
            xruns = sim.headsets.xruns
        if xruns == 0:
            break
    else:
        pytest.fail("JACK reported xruns in each of 3 recordings (machine overloaded?)")

    import soundfile as sf

    audio, rate = sf.read(take / "input.rf64", dtype="float64")
    assert rate == FS and audio.shape[1] == 4
    ltc = decode_ltc(audio[:, spec.ltc_column], FS)  # the rate detected
    assert ltc.rate == 30 and not ltc.drop_frame and ltc.jumps == 0 and len(ltc) >= 40
    # Where the recording sits on the signal: every decoded frame start is the encoder's true start − D, D whole.
    meta = json.loads((truth / "meta.json").read_text())
    assert meta["ltc"]["rate"] == "30" and meta["ltc"]["channel"] == 4 and meta["audio_channels"][3] == "ltc"
    true = (ltc.count - meta["ltc"]["start_count"]) / 30 * FS  # LTC frame n begins at genlock n / 30, no drift here
    offset = true - ltc.start
    D = round(float(np.median(offset)))
    assert np.abs(offset - D).max() < 0.02  # the decoded starts, through PortAudio and PCM_24, to 0.02 sample
    with open(truth / "audio_blocks.csv") as f:
        block_starts = {int(r["first_sample"]) for r in csv.DictReader(f)}
    assert D in block_starts  # the recording began with a block the headsets played
    # Every NatNet frame inside the recording: the LTC label at its mid-exposure is its timecode.
    with open(truth / "frames.csv") as f:
        at = {int(r["frame_number"]): float(r["audio_sample"]) for r in csv.DictReader(f)}
    compared = 0
    for number, timecode, subframe in received:
        # (every third exposure falls on an LTC frame's start, which it begins: looked up a little after,
        # beyond the decoded starts' error)
        p = at[number] - D + 0.05
        i = ltc.index_at(p)
        if i < 0 or i == len(ltc) - 1:  # the last frame decoded: its end is libltc's estimate, the next one was cut off
            continue
        assert ltc.timecodes()[i].pack() == timecode, (number, ltc.labels()[i])
        assert subframe == math.floor((p - ltc.start[i]) / (1600 / 3))  # 3 exposures per LTC frame
        compared += 1
    assert compared >= 100, (compared, len(received))
