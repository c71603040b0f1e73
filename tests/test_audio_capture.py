"""AudioCapture with the in-process simulated stream: RF64 + block log, overflows, monitoring, refusals."""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest
import soundfile as sf

from rig.audio import (
    BLOCK_DTYPE,
    INPUT_OVERFLOW,
    AudioCapture,
    AudioCaptureError,
    BlockLogError,
    parse_audio_url,
    read_block_log,
)
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.inproc_audio import InProcessInputStream
from rig.sim.timeline import HostClock, Timeline
from rig.store import RecordWriter

FS = 48_000
PCM24_STEP = 2.0**-23
URL = "sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&blocksize=480"


def make_signal(seed: int = 5) -> HeadsetSignal:
    return HeadsetSignal(Conversation(seed=seed, mean_turn_s=1.0), Timeline(fps=90, sample_rate=FS))


def sim_capture(url: str = URL, **stream_kwargs) -> tuple[AudioCapture, HeadsetSignal]:
    sig = make_signal()
    sig.prepare(30 * FS)  # generate the script ahead: the stream thread only renders
    factory = functools.partial(InProcessInputStream, signal=sig, clock=HostClock(FS), **stream_kwargs)
    return AudioCapture(parse_audio_url(url), stream_factory=factory), sig


def rising_edges(x: np.ndarray, threshold: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    i = np.flatnonzero((x[:-1] < threshold) & (x[1:] >= threshold))
    return i + (threshold - x[i]) / (x[i + 1] - x[i])


def wait_blocks(cap: AudioCapture, n: int, timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while cap.status().blocks < n:
        assert time.monotonic() < deadline, f"fewer than {n} blocks within {timeout} s"
        time.sleep(0.01)


def test_recording_matches_the_signal_and_the_block_log(tmp_path):
    cap, _ = sim_capture()
    twin = make_signal()  # renders the truth without touching the stream's signal
    with cap:
        wait_blocks(cap, 30)  # ~0.3 s of idle monitoring first
        assert not list(tmp_path.iterdir())
        status = cap.status()
        assert status.running and not status.recording and status.overflows == 0
        cap.start_recording(tmp_path)
        time.sleep(1.5)
        live = cap.status()
        summary = cap.stop_recording()
        assert not cap.recording
        blocks_after_stop = cap.status().blocks
        time.sleep(0.1)
        assert cap.status().blocks > blocks_after_stop  # still streaming (monitoring) after the take
        truth = list(cap.stream.truth)
    assert not cap.running
    assert live.recording and live.recorded_frames > 0 and live.first_recorded_sample == summary.first_sample
    log = read_block_log(tmp_path / "blocks.rec")
    assert log.dtype == BLOCK_DTYPE
    assert len(log) == summary.blocks and 1.3 * FS < summary.frames < 1.8 * FS
    # the block log: contiguous sample counter, fixed blocks, no flags, sane times
    assert log["first_sample"][0] == summary.first_sample > 0  # idle blocks came before
    assert np.array_equal(log["first_sample"][1:], log["first_sample"][:-1] + log["frames"][:-1])
    assert np.all(log["frames"] == 480) and np.all(log["status"] == 0)
    assert np.all(np.diff(log["adc_time"]) > 0) and np.all(log["current_time"] >= log["adc_time"])
    assert np.allclose(np.diff(log["adc_time"]), 480 / FS, atol=1e-5)
    assert np.all(np.diff(log["recv_ns"]) > 0)
    assert abs(int(log["wall_ns"][0]) - time.time_ns()) < 60e9
    # the RF64 file: exactly the log's frames, and the signal's samples at those indices
    info = sf.info(tmp_path / "input.rf64")
    assert (info.format, info.subtype, info.samplerate, info.channels) == ("RF64", "PCM_24", FS, 3)
    audio, rate = sf.read(tmp_path / "input.rf64", dtype="float64")
    assert len(audio) == int(log["frames"].sum()) == summary.frames
    s0 = truth[0].first_sample  # stream sample 0 is this signal sample (no block was lost)
    expected = twin.render(s0 + int(log["first_sample"][0]), len(audio)).astype(np.float64)
    assert np.abs(audio - expected).max() <= PCM24_STEP
    # per block, too: the log's index says where each block's samples came from
    by_sample = {t.first_sample - s0: t for t in truth}
    assert all(not by_sample[int(f)].dropped for f in log["first_sample"])
    # sync channel: pulses 1600/3 samples apart
    edges = rising_edges(audio[:, 2], 0.25)
    assert len(edges) > 100 and np.allclose(np.diff(edges), 1600 / 3, atol=0.05)
    # monitoring, from the last ~0.25 s: speech-like headsets, the 0.5 pulse on sync
    assert live.peak[2] == pytest.approx(0.5, abs=0.02)
    assert live.rms[2] == pytest.approx(0.5 * np.sqrt(1e-3 * 90), rel=0.1)  # 1 ms pulses at 90 Hz
    for k in (0, 1):
        assert 0 < live.rms[k] <= live.peak[k] < 10 ** (-6 / 20)
    assert live.peak_dbfs[2] == pytest.approx(-6.0, abs=0.5)


def test_dropped_block_is_an_overflow_in_the_log_and_the_counter(tmp_path):
    cap, _ = sim_capture()
    with cap:
        cap.start_recording(tmp_path)
        wait_blocks(cap, 5)
        cap.stream.drop(cap.stream.truth[-1].block + 20)  # a block ~0.2 s from now is lost
        time.sleep(0.6)
        summary = cap.stop_recording()
        status = cap.status()
        truth = list(cap.stream.truth)
    lost = [t for t in truth if t.dropped]
    assert len(lost) == 1
    log = read_block_log(tmp_path / "blocks.rec")
    flagged = np.flatnonzero(log["status"] & INPUT_OVERFLOW)
    assert len(flagged) == 1 and summary.overflows == 1 and status.overflows == 1
    # the flagged block is the one delivered right after the lost one
    s0 = truth[0].first_sample
    after = next(t for t in truth if t.first_sample > lost[0].first_sample)
    delivered = [t for t in truth if not t.dropped]
    assert int(log["first_sample"][flagged[0]]) == delivered.index(after) * 480
    # the counter counts delivered frames: contiguous across the gap (the pulse train measures it)
    assert np.array_equal(log["first_sample"][1:], log["first_sample"][:-1] + log["frames"][:-1])
    audio, _ = sf.read(tmp_path / "input.rf64", dtype="float64")
    assert len(audio) == int(log["frames"].sum())
    assert s0 >= 0
    edges = rising_edges(audio[:, 2], 0.25)
    gaps = np.diff(edges) - 1600 / 3
    jumps = np.flatnonzero(np.abs(gaps) > 0.05)
    assert len(jumps) == 1
    assert (gaps[jumps[0]] % (1600 / 3)) == pytest.approx((1600 / 3) - 480 % (1600 / 3), abs=0.05)


def test_idle_streaming_writes_nothing(tmp_path):
    cap, _ = sim_capture()
    with cap:
        wait_blocks(cap, 20)
        status = cap.status()
    assert status.blocks >= 20 and status.frames == 480 * status.blocks and not status.recording
    assert status.recorded_frames == 0 and status.first_recorded_sample is None
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(AudioCaptureError, match="not recording"):
        cap.stop_recording()


def test_second_recording_into_the_same_directory_refuses(tmp_path):
    cap, _ = sim_capture()
    with cap:
        cap.start_recording(tmp_path)
        time.sleep(0.2)
        first = cap.stop_recording()
        before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
        with pytest.raises(FileExistsError, match="input.rf64"):
            cap.start_recording(tmp_path)
        assert not cap.recording
        time.sleep(0.1)
        # a log alone is refused too, and the audio file is not created
        other = tmp_path / "other"
        other.mkdir()
        RecordWriter(other / "blocks.rec", "audio-blocks").close()
        with pytest.raises(FileExistsError, match="blocks.rec"):
            cap.start_recording(other)
        assert not (other / "input.rf64").exists()
        with pytest.raises(FileNotFoundError):
            cap.start_recording(tmp_path / "missing")
        # and recording elsewhere still works
        fresh = tmp_path / "fresh"
        fresh.mkdir()
        cap.start_recording(fresh)
        with pytest.raises(AudioCaptureError, match="already recording"):
            cap.start_recording(fresh)
        time.sleep(0.1)
        second = cap.stop_recording()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before
    assert first.frames > 0 and second.frames > 0 and second.first_sample > first.first_sample


def test_channel_selection_and_not_open(tmp_path):
    cap, sig = sim_capture("sounddevice://x?channels=3,1&sync=3&blocksize=256")
    with pytest.raises(AudioCaptureError, match="not open"):
        cap.start_recording(tmp_path)
    with cap:
        cap.start_recording(tmp_path)
        time.sleep(0.3)
        cap.stop_recording()
        s0 = cap.stream.truth[0].first_sample
    log = read_block_log(tmp_path / "blocks.rec")
    audio, _ = sf.read(tmp_path / "input.rf64", dtype="float64")
    expected = make_signal().render(s0 + int(log["first_sample"][0]), len(audio))[:, [2, 0]]
    assert audio.shape[1] == 2 and np.abs(audio - expected).max() <= PCM24_STEP


def test_read_block_log_refuses_other_kinds(tmp_path):
    with RecordWriter(tmp_path / "p.rec", "pulse") as w:
        w.append(b"x" * 32, 1, 2)
    with pytest.raises(BlockLogError, match="'pulse'"):
        read_block_log(tmp_path / "p.rec")
    with RecordWriter(tmp_path / "b.rec", "audio-blocks") as w:
        w.append(b"x" * 31, 1, 2)
    with pytest.raises(BlockLogError, match="31-byte"):
        read_block_log(tmp_path / "b.rec")
    RecordWriter(tmp_path / "e.rec", "audio-blocks").close()
    assert len(read_block_log(tmp_path / "e.rec")) == 0
