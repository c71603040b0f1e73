"""The simulated headsets: the signal itself, the in-process stream, and real audio through JACK + PortAudio."""

from __future__ import annotations

import queue
import shutil
import time
from fractions import Fraction

import numpy as np
import pytest
from jack_helpers import jack_system_device, portaudio_on

from rig.sim.conversation import Conversation
from rig.sim.audio_blocks import BlockTruth, DropPolicy
from rig.sim.headsets import HeadsetSignal
from rig.sim.inproc_audio import InProcessInputStream
from rig.sim.timeline import HostClock, Timeline

FS = 48_000


def rising_edges(x: np.ndarray, threshold: float) -> np.ndarray:
    """Linearly interpolated upward crossings of ``threshold`` (fractional sample positions)."""
    x = np.asarray(x, dtype=np.float64)
    i = np.flatnonzero((x[:-1] < threshold) & (x[1:] >= threshold))
    return i + (threshold - x[i]) / (x[i + 1] - x[i])


def signal(seed: int = 1, **kwargs) -> HeadsetSignal:
    timeline = kwargs.pop("timeline", Timeline(fps=90, sample_rate=FS))
    return HeadsetSignal(Conversation(seed=seed), timeline, **kwargs)


def envelope(x: np.ndarray, window: int) -> np.ndarray:
    n = len(x) // window
    return np.sqrt(np.mean(x[: n * window].astype(np.float64).reshape(n, window) ** 2, axis=1))


# ---------------------------------------------------------------------- HeadsetSignal


@pytest.mark.parametrize("rate, first", [(48_000, 0), (44_100, 0), (48_000, 10**8)])
def test_pulse_edges_recovered_to_subsample_accuracy(rate, first):
    sig = signal(timeline=Timeline(fps=90, sample_rate=rate), channels=("sync",))
    n = 2 * rate
    x = sig.render(first, n)[:, 0]
    edges = first + rising_edges(x, sig.pulse_amplitude / 2)
    j = sig.pulse_indices(first, n)
    truth = sig.pulse_sample_positions(j)
    # an edge cut by the ends of the block is not measurable
    inner = lambda e: e[(e > first + 3) & (e < first + n - 3)]  # noqa: E731
    edges, truth = inner(edges), inner(truth)
    assert len(edges) == len(truth) == pytest.approx(180, abs=1)
    error_us = np.abs(edges - truth) / rate * 1e6
    assert error_us.max() < 2.0
    spacing = Fraction(rate) / 90  # 1600/3 at 48 kHz, 490 at 44.1 kHz
    assert np.allclose(np.diff(truth), float(spacing), atol=1e-6)
    assert np.allclose(np.diff(edges), float(spacing), atol=0.05)  # 1 µs
    if rate == 48_000 and first == 0:
        assert np.allclose(truth, np.arange(1, 180) * 1600 / 3, atol=1e-9)


def test_word_clock_drift_shows_in_the_pulse_spacing():
    onset = 1.0
    sig = signal(timeline=Timeline(fps=90, sample_rate=FS, drift_ppm=20, drift_onset=onset), channels=("sync",))
    x = sig.render(0, 3 * FS)[:, 0]
    edges = rising_edges(x, 0.25)
    j = np.round(edges * 3 / 1600).astype(int)  # drift of 40 µs over 2 s keeps the index unambiguous
    assert np.abs(edges - sig.pulse_sample_positions(j)).max() / FS * 1e6 < 2.0
    before = j / 90 < onset - 0.01
    after = j / 90 > onset + 0.01
    slope_before = np.polyfit(j[before], edges[before], 1)[0]
    slope_after = np.polyfit(j[after], edges[after], 1)[0]
    nominal = 1600 / 3
    assert abs(slope_before / nominal - 1) < 0.1e-6
    assert abs(slope_after / nominal - 1 - 20e-6) < 0.5e-6


def test_ac_coupled_sync_keeps_the_edges():
    sig = signal(channels=("sync",), ac_coupling_hz=10.0)
    x = sig.render(FS + 100, 2 * FS)[:, 0].astype(np.float64)
    assert abs(x.mean()) < 0.005  # no DC through a high-pass
    assert x.min() < -0.03  # the baseline sits below zero between pulses
    edges = FS + 100 + rising_edges(x, 0.2)
    j = np.round(edges * 3 / 1600).astype(int)
    offset = edges - sig.pulse_sample_positions(j)
    assert len(edges) == 180
    assert np.ptp(offset) / FS * 1e6 < 1.0  # a constant shift, not jitter
    assert abs(np.mean(offset)) / FS * 1e6 < 10.0


def test_headsets_follow_their_own_speaker():
    conv = Conversation(seed=4)
    sig = HeadsetSignal(conv, Timeline(fps=90, sample_rate=FS))
    seconds = 20
    x = sig.render(0, seconds * FS)
    window = FS // 50  # 20 ms
    centres = (np.arange(seconds * 50) + 0.5) / 50
    for k in (0, 1):
        env = envelope(x[:, k], window)
        own = np.corrcoef(env, conv.energy(k, centres))[0, 1]
        other = np.corrcoef(env, conv.energy(1 - k, centres))[0, 1]
        assert own > 0.9, (k, own)
        assert other < 0.3, (k, other)
        assert own > other + 0.6
    assert x[:, 2].max() == pytest.approx(0.5, abs=0.01)  # the sync channel


def test_speech_level_noise_floor_and_bleed():
    conv = Conversation(seed=2)
    sig = HeadsetSignal(conv, Timeline(fps=90, sample_rate=FS), bleed=0.05, noise_dbfs=-70)
    n = 20 * FS
    x = sig.render(0, n).astype(np.float64)
    t = np.arange(n) / FS
    peak_dbfs = 20 * np.log10(np.abs(x[:, :2]).max())
    assert -15.0 < peak_dbfs < -9.0
    # the noise floor where nobody speaks: -70 dBFS rms (AES17: a full-scale sine is 0 dBFS)
    silent = (conv.energy(0, t) == 0) & (conv.energy(1, t) == 0) & (conv.energy(0, t - 0.01) == 0) & (conv.energy(1, t - 0.01) == 0)
    assert silent.mean() > 0.1
    rms = np.sqrt(np.mean(x[silent, 0] ** 2))
    assert 20 * np.log10(rms * np.sqrt(2)) == pytest.approx(-70, abs=0.5)
    # bleed: where only speaker 1 talks, headset 1 holds 0.05 x speaker 1's voice, 1.5 m (210 samples) late
    d = sig.bleed_delay_samples
    assert d == round(1.5 / 343 * FS) == 210
    v1 = sig.voice(1, -d, n)  # v1[i] is speaker 1's voice at sample i - d
    only_1 = (conv.energy(0, t) == 0) & (conv.energy(1, t - d / FS) > 0.2)
    gain = np.dot(x[only_1, 0], v1[only_1]) / np.dot(v1[only_1], v1[only_1])
    assert gain == pytest.approx(0.05, abs=0.002)
    # and not at another delay
    v1_early = sig.voice(1, -d + 40, n)
    wrong = np.dot(x[only_1, 0], v1_early[only_1]) / np.dot(v1_early[only_1], v1_early[only_1])
    assert abs(wrong) < 0.02
    # the own channel is the clean voice plus bleed plus noise, nothing else
    v0 = sig.voice(0, 0, n)
    residual = x[:, 0] - v0 - 0.05 * v1
    assert np.sqrt(np.mean(residual**2)) == pytest.approx(rms, rel=0.05)


def test_render_is_deterministic_and_block_size_independent():
    sig = signal(seed=3, ac_coupling_hz=20.0, channels=("headset1", "headset2", "sync", "silence"))
    n = 3 * FS
    start = 2 * FS + 17
    whole = sig.render(start, n)
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.choice(np.arange(1, n), 60, replace=False))
    pieces = list(zip(np.r_[0, cuts], np.r_[cuts, n], strict=True))
    rendered = {}
    for a, b in rng.permutation(pieces):  # out of order, too
        rendered[a] = sig.render(start + a, b - a)
    chunked = np.concatenate([rendered[a] for a, _ in pieces])
    assert np.array_equal(whole, chunked)
    assert np.array_equal(whole, signal(seed=3, ac_coupling_hz=20.0, channels=sig.channels).render(start, n))
    assert not np.array_equal(whole, signal(seed=3, ac_coupling_hz=20.0, channels=sig.channels, noise_dbfs=-60).render(start, n))
    assert whole.dtype == np.float32 and whole.shape == (n, 4)
    assert np.all(np.isfinite(whole)) and np.abs(whole).max() < 1.0


def test_bad_channel_names_are_rejected_with_the_accepted_list():
    with pytest.raises(ValueError, match="headset1, headset2, sync, ltc, silence"):
        signal(channels=("headset1", "vitc"))


def test_drop_policy_is_reproducible():
    p = DropPolicy(0.2, seed=7)
    chosen = [b for b in range(1000) if p(b)]
    assert chosen == [b for b in range(1000) if DropPolicy(0.2, seed=7)(b)]
    assert 150 < len(chosen) < 250
    assert chosen != [b for b in range(1000) if DropPolicy(0.2, seed=8)(b)]
    q = DropPolicy({3, 5})
    assert [b for b in range(10) if q(b)] == [3, 5]
    with pytest.raises(ValueError):
        DropPolicy(1.5)


# ---------------------------------------------------------------------- InProcessInputStream


def record_inproc(seconds: float, **kwargs):
    got = queue.Queue()

    def callback(indata, frames, time_info, status):
        got.put((time.perf_counter_ns(), frames, time_info, status, indata.copy()))

    stream = InProcessInputStream(callback=callback, **kwargs)
    with stream:
        assert stream.active
        time.sleep(seconds)
    assert not stream.active and stream.closed
    out = []
    while not got.empty():
        out.append(got.get())
    return stream, out


def test_inprocess_stream_delivers_blocks_on_time():
    sig = signal(seed=5)
    clock = HostClock(FS)
    stream, blocks = record_inproc(0.6, samplerate=FS, blocksize=480, channels=3, signal=sig, clock=clock)
    assert stream.samplerate == FS and stream.blocksize == 480 and stream.channels == 3
    assert stream.latency == pytest.approx(0.01)
    assert 50 <= len(blocks) <= 61
    truth = stream.truth
    assert [t.dropped for t in truth] == [False] * len(truth)
    assert [t.block for t in truth] == list(range(len(truth)))
    assert all(b.first_sample - a.first_sample == 480 for a, b in zip(truth, truth[1:]))
    adc = np.array([b[2].inputBufferAdcTime for b in blocks])
    assert np.allclose(np.diff(adc), 0.01, atol=2e-6)  # contiguous blocks, one sample clock
    for (called_ns, frames, info, status, data), t in zip(blocks, truth, strict=False):
        assert frames == 480 and data.shape == (480, 3) and data.dtype == np.float32
        assert not status and not status.input_overflow
        assert info.inputBufferAdcTime == pytest.approx(clock.host_ns_at(t.first_sample) / 1e9, abs=1e-6)
        # a block is delivered once its last sample has been taken, and promptly
        late = called_ns / 1e9 - (info.inputBufferAdcTime + 0.01)
        assert -1e-4 < late < 0.02
        assert info.currentTime >= info.inputBufferAdcTime + 0.01 - 1e-4
        assert t.genlock_time == pytest.approx(t.first_sample / FS)
        assert np.array_equal(data, sig.render(t.first_sample, 480))


def test_inprocess_stream_dropped_block_is_an_overflow():
    sig = signal(seed=5)
    stream, blocks = record_inproc(0.3, samplerate=FS, blocksize=480, signal=sig, drop_blocks={3, 7}, start_sample=1000)
    truth = stream.truth
    assert truth[0].first_sample == 1000
    assert [t.block for t in truth if t.dropped] == [3, 7]
    flags = [bool(b[3].input_overflow) for b in blocks]
    assert flags[:8] == [False, False, False, True, False, False, True, False]
    delivered = [t for t in truth if not t.dropped]
    for b, t in zip(blocks, delivered, strict=False):
        assert np.array_equal(b[4], sig.render(t.first_sample, 480))
    assert blocks[3][2].inputBufferAdcTime - blocks[2][2].inputBufferAdcTime == pytest.approx(0.02, abs=2e-6)
    assert all(isinstance(t, BlockTruth) for t in truth)


def test_inprocess_stream_drop_at_a_genlock_time():
    sig = signal(seed=5)
    stream, blocks = record_inproc(0.25, samplerate=FS, blocksize=480, signal=sig, start_sample=0, drop_at=[0.1, 0.1001, -1.0])
    dropped = [t for t in stream.truth if t.dropped]
    assert [t.first_sample for t in dropped] == [4800]  # the block holding sample 0.1 s x 48 kHz; two times, one block
    assert sum(bool(b[3].input_overflow) for b in blocks) == 1


def test_inprocess_stream_contract_details():
    import sounddevice as sd

    with pytest.raises(sd.PortAudioError, match="Invalid sample rate"):
        InProcessInputStream(samplerate=44_100, signal=signal(), callback=lambda *a: None)
    finished = []
    calls = []

    def callback(indata, frames, time_info, status):
        calls.append(indata.copy())
        if len(calls) == 3:
            raise sd.CallbackStop

    stream = InProcessInputStream(samplerate=FS, blocksize=256, channels=5, dtype="int16", callback=callback,
                                  finished_callback=lambda: finished.append(True), signal=signal())  # fmt: skip
    stream.start()
    deadline = time.monotonic() + 2
    while stream.active and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not stream.active and finished == [True] and len(calls) == 3
    assert calls[0].shape == (256, 5) and calls[0].dtype == np.int16
    assert not calls[0][:, 3:].any()  # inputs beyond the signal's are silent
    stream.close()
    assert stream.closed


# ---------------------------------------------------------------------- real audio: JACK + PortAudio

# A Python JACK client and a Python PortAudio callback share one GIL in these tests; a
# 1024-frame period (21 ms) leaves them room on a loaded 2-core machine (256 works, but
# xruns now and then).
JACK_PERIOD = 1024

jack_needed = pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")


@pytest.fixture(scope="module")
def jack_server():
    if shutil.which("jackd") is None:
        pytest.skip("jackd is not installed (apt-get install jackd2)")
    from rig.sim.jack_backend import JackServer

    with JackServer(sample_rate=FS, period=JACK_PERIOD, capture_channels=4) as server:
        yield server
    assert not server.running


@pytest.fixture
def portaudio(jack_server):
    """sounddevice, re-initialised to see the test's JACK server, and the index of its 'system' device."""
    with portaudio_on(jack_server.name) as sd:
        yield sd, jack_system_device(sd)


class Recording:
    """One recording through PortAudio of a fresh JackHeadsets, and what the sim says happened."""

    def __init__(self, sd, device, server, make_signal, seconds: float, drop_after_s: float | None = None):
        from rig.sim.jack_backend import JackHeadsets

        self.signal = make_signal()
        self.twin = make_signal()  # renders the truth without touching the signal JACK plays
        blocks, flags, estimates = [], [], []
        with JackHeadsets(self.signal, server.name) as headsets:
            self.port_names = headsets.port_names
            clock = headsets.clock

            def callback(indata, frames, time_info, status):
                # where the sim is now: within a period or so after the block's first sample
                estimates.append(clock.now_samples())
                blocks.append(indata.copy())
                flags.append(int(status._flags))

            self.jack_clock = clock.jack_clock
            now = clock.now_samples()
            self.clock_error_ns = clock.host_ns_at(now) - time.perf_counter_ns()
            self.dropped_block = None
            if drop_after_s is not None:
                self.dropped_block = headsets.next_block + int(drop_after_s * FS / server.period)
                headsets.drop(self.dropped_block)
            with sd.InputStream(device=device, channels=3, samplerate=FS, dtype="float32", callback=callback) as stream:
                self.fed = headsets.wait_connected(timeout=5.0, client="PortAudio*")
                start = len(blocks)  # blocks from before the connection carry silence
                c0 = (clock.now_samples(), time.perf_counter_ns())
                time.sleep(seconds)
                c1 = (clock.now_samples(), time.perf_counter_ns())
                stop = len(blocks)
                self.connections = headsets.connections()
                self.samplerate = stream.samplerate
            self.truth = list(headsets.truth)
            self.xruns = headsets.xruns
        self.clock_rate = (c1[0] - c0[0]) / (c1[1] - c0[1]) * 1e9
        self.audio = np.concatenate(blocks[start:stop])
        self.flags = flags[start:stop]
        self.estimate = estimates[start]

    def locate(self, span: int) -> int:
        """The signal sample index of ``audio[0]``: the offset near the estimate whose sync channel matches exactly."""
        n = 4096
        for offset in range(int(self.estimate) - 2 * span, int(self.estimate) + span + 2):
            if np.array_equal(self.audio[:n, 2], self.twin.render(offset, n)[:, 2]):
                return offset
        raise AssertionError(f"the recorded sync channel matches no offset near {self.estimate}")


def record_without_xruns(*args, attempts: int = 3, **kwargs) -> Recording:
    """A recording during which JACK reported no xrun (a late Python callback is the machine's, not the sim's, fault)."""
    for _ in range(attempts):
        rec = Recording(*args, **kwargs)
        if rec.xruns == 0:
            return rec
    pytest.fail(f"JACK reported xruns in each of {attempts} recordings (machine overloaded?)")


@jack_needed
def test_jack_headsets_recorded_through_portaudio(jack_server, portaudio):
    sd, device = portaudio
    rec = record_without_xruns(sd, device, jack_server, lambda: HeadsetSignal(Conversation(seed=6, mean_turn_s=1.0), Timeline(fps=90, sample_rate=FS)), 2.0)
    assert rec.port_names == ["rig-sim-headsets:headset1", "rig-sim-headsets:headset2", "rig-sim-headsets:sync"]
    # PortAudio's client is "PortAudio"; it numbers its ports on from stream to stream (in_0.. for the
    # first stream of the process, in_3.. for the next three-channel one, ...)
    first = int(rec.fed[0].rsplit("_", 1)[1])
    assert rec.fed == [f"PortAudio:in_{first + c}" for c in range(3)]
    assert rec.connections == {out: [dest] for out, dest in zip(rec.port_names, rec.fed, strict=True)}
    assert rec.samplerate == FS
    # JACK's clock in perf_counter_ns terms: µs resolution, DLL-smoothed; its rate is the host's raw clock
    assert rec.jack_clock in ("raw", "monotonic")  # jack2 on Linux: CLOCK_MONOTONIC_RAW
    assert abs(rec.clock_error_ns) < 2e6
    assert rec.clock_rate == pytest.approx(FS, rel=1e-3)
    audio = rec.audio
    assert len(audio) > 1.8 * FS
    assert not any(f & 0x2 for f in rec.flags)
    # the sync channel: pulses 1600/3 samples apart, fitted slope within 1 ppm
    edges = rising_edges(audio[:, 2], 0.25)
    k = np.round((edges - edges[0]) * 3 / 1600).astype(int)
    assert np.array_equal(k, np.arange(len(k))), "a pulse is missing or extra"
    slope = np.polyfit(k, edges, 1)[0]
    assert abs(slope / (1600 / 3) - 1) < 1e-6
    # every recorded sample is the signal's, at one fixed offset (JACK's frame counter is the sim's clock)
    offset = rec.locate(jack_server.period)
    assert np.array_equal(audio, rec.twin.render(offset, len(audio)))
    blocks = {t.first_sample: t for t in rec.truth}
    assert offset in blocks and not blocks[offset].dropped
    # the headsets carry speech where the conversation says
    conv = rec.twin.conversation
    window = FS // 50
    env = np.stack([envelope(audio[:, k], window) for k in (0, 1)], axis=1)
    n_win = len(env)
    t = (offset + np.arange(n_win * window)) / FS
    per_window = lambda e: e.reshape(n_win, window)  # noqa: E731
    energy = np.stack([per_window(conv.energy(k, t)).mean(axis=1) for k in (0, 1)], axis=1)
    lag = rec.twin.bleed_delay_samples / FS
    silent = [(per_window(conv.energy(k, t)).max(axis=1) == 0) & (per_window(conv.energy(k, t - lag)).max(axis=1) == 0) for k in (0, 1)]
    quiet = silent[0] & silent[1]
    for k in (0, 1):
        loud = energy[:, k] > 0.3
        assert loud.sum() > 5 and quiet.sum() > 5, "the recording should hold both voices and pauses"
        assert env[loud, k].min() > 10 ** (-45 / 20)
        assert env[quiet, k].max() < 10 ** (-60 / 20)
        assert np.corrcoef(env[:, k], energy[:, k])[0, 1] > 0.85


@jack_needed
def test_jack_dropped_block_shows_only_in_the_pulse_train(jack_server, portaudio):
    sd, device = portaudio
    period = jack_server.period
    rec = record_without_xruns(sd, device, jack_server, lambda: HeadsetSignal(Conversation(seed=6), Timeline(fps=90, sample_rate=FS)),
                               1.4, drop_after_s=0.6)  # fmt: skip
    dropped = [t for t in rec.truth if t.dropped]
    assert [t.block for t in dropped] == [rec.dropped_block]
    assert dropped[0].frames == period
    after = next(t for t in rec.truth if t.block == rec.dropped_block + 1)
    assert not after.dropped and after.first_sample == dropped[0].first_sample + period
    assert after.device_frame == dropped[0].device_frame  # block b+1 played where b should have been
    assert not any(f & 0x2 for f in rec.flags), "PortAudio cannot see the emulated overflow"
    audio = rec.audio
    edges = rising_edges(audio[:, 2], 0.25)
    k = np.round((edges - edges[0]) * 3 / 1600).astype(int)
    residual = edges - edges[0] - k * 1600 / 3
    # the pulse lattice slips by the lost samples, once
    jumps = np.flatnonzero(np.abs(np.diff(residual)) > 1.0)
    assert len(jumps) == 1
    step = residual[jumps[0] + 1] - residual[jumps[0]]
    assert step % (1600 / 3) == pytest.approx((-period) % (1600 / 3), abs=0.01)
    offset = rec.locate(period)
    cut = dropped[0].first_sample - offset
    assert 0 < cut < len(audio)
    assert np.array_equal(audio[:cut], rec.twin.render(offset, cut))
    assert np.array_equal(audio[cut:], rec.twin.render(offset + cut + period, len(audio) - cut))


@jack_needed
def test_jack_server_without_realtime_and_attach():
    from rig.sim.jack_backend import JackHeadsets, JackServer, JackServerError

    with JackServer(sample_rate=44_100, period=512, realtime=False) as server:
        assert server.running and server.command[:4] == ["jackd", "-n", server.name, "-r"] and "44100" in server.command
        attached = JackServer.attach(server.name)
        assert (attached.sample_rate, attached.period, attached.capture_channels) == (44_100, 512, 8)
        attached.stop()  # not ours: still running
        assert server.running
        with pytest.raises(ValueError, match="44100 Hz"):
            JackHeadsets(signal(), server.name)  # a 48 kHz signal
        sig = signal(timeline=Timeline(fps=90, sample_rate=44_100))
        with JackHeadsets(sig, server.name, connect_to=None) as headsets:
            time.sleep(0.1)
            first = headsets.truth[0]
            assert first.first_sample == 0 and first.frames == 512 and not first.dropped
            assert headsets.client_name == "rig-sim-headsets"
            assert abs(headsets.clock.now_samples() - headsets.truth[-1].first_sample) < 3 * 512
    assert not server.running
    assert "JACK server starting" in server.output
    with pytest.raises(JackServerError, match="not installed"):
        JackServer(jackd="no-such-jackd").start()
    with pytest.raises(JackServerError, match="no JACK server"):
        JackServer.attach("rig-no-such-server", timeout=0.2)


RECORDER = """
import os, sys, time
import numpy as np
import sounddevice as sd
api = next(i for i, a in enumerate(sd.query_hostapis()) if a["name"] == "JACK Audio Connection Kit")
device = next(d["index"] for d in sd.query_devices() if d["hostapi"] == api and d["name"] == "system")
blocks = []
with sd.InputStream(device=device, channels=4, samplerate=48000, dtype="float32",
                    callback=lambda indata, frames, t, status: blocks.append(indata.copy())):
    time.sleep(0.3)
print(" ".join(str(int(np.count_nonzero(blocks[0][:, c]))) for c in range(4)))
"""


@jack_needed
def test_a_fresh_stream_gets_every_channel_from_its_first_block():
    """As from a real interface: a recorder process that opens the device (after a JACK restart, say) records
    every channel of the sim from its first block, at the lab's long period, where each query costs jackd a period."""
    import os
    import subprocess
    import sys

    from rig.sim.jack_backend import JackHeadsets, JackServer
    from rig.sim.ltc import LtcSignal

    timeline = Timeline(fps=90, sample_rate=FS)
    sig = HeadsetSignal(Conversation(seed=3), timeline, channels=("headset1", "headset2", "sync", "ltc"), ltc=LtcSignal(timeline, "30"))
    with JackServer(sample_rate=FS, period=2048, capture_channels=4) as server, JackHeadsets(sig, server.name):
        env = dict(os.environ, JACK_DEFAULT_SERVER=server.name)
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", RECORDER], env=env, capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stderr
            counts = [int(n) for n in out.stdout.split()]
            assert len(counts) == 4 and min(counts) > 0, f"samples not silent in the first block, per channel: {counts}"
