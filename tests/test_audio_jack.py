"""AudioCapture through the real PortAudio JACK host API, fed by the simulated headsets (rig.sim.jack_backend)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from jack_helpers import portaudio_on
import soundfile as sf

from rig.audio import INPUT_OVERFLOW, AudioCapture, parse_audio_url, read_block_log
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.timeline import Timeline

FS = 48_000
JACK_PERIOD = 1024  # 21 ms: room for a Python JACK client and a Python PortAudio callback on one GIL

pytestmark = pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")


@pytest.fixture(scope="module")
def jack_server():
    from rig.sim.jack_backend import JackServer

    with JackServer(sample_rate=FS, period=JACK_PERIOD, capture_channels=4) as server:
        yield server


@pytest.fixture
def portaudio(jack_server):
    """sounddevice re-initialised so that PortAudio's JACK host API sees the test's server."""
    with portaudio_on(jack_server.name) as sd:
        yield sd


def rising_edges(x: np.ndarray, threshold: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    i = np.flatnonzero((x[:-1] < threshold) & (x[1:] >= threshold))
    return i + (threshold - x[i]) / (x[i + 1] - x[i])


def test_capture_through_portaudio_jack(jack_server, portaudio, tmp_path):
    from rig.sim.jack_backend import JackHeadsets

    spec = parse_audio_url("sounddevice://system?channels=1,2,3&sync=3&rate=48000&hostapi=JACK")
    for attempt in range(3):  # a JACK xrun is the loaded machine's fault, not the recorder's: retry
        take = tmp_path / f"try{attempt}"
        take.mkdir()
        sig = HeadsetSignal(Conversation(seed=6), Timeline(fps=90, sample_rate=FS))
        with JackHeadsets(sig, jack_server.name) as headsets:
            cap = AudioCapture(spec)  # the real sounddevice.InputStream
            with cap:
                headsets.wait_connected(timeout=5.0, client="PortAudio*")
                time.sleep(0.1)  # blocks from before the connection carry silence
                cap.start_recording(take)
                time.sleep(1.5)
                summary = cap.stop_recording()
                status = cap.status()
            xruns = headsets.xruns
        if xruns == 0:
            break
    else:
        pytest.fail("JACK reported xruns in each of 3 recordings (machine overloaded?)")
    assert cap.device_index is not None
    log = read_block_log(take / "blocks.rec")
    audio, rate = sf.read(take / "input.rf64", dtype="float64")
    assert rate == FS and audio.shape[1] == 3
    assert len(audio) == int(log["frames"].sum()) == summary.frames > 1.3 * FS
    assert np.array_equal(log["first_sample"][1:], log["first_sample"][:-1] + log["frames"][:-1])
    assert not np.any(log["status"] & INPUT_OVERFLOW) and status.overflows == 0
    assert np.all(np.diff(log["adc_time"]) > 0)
    # the sync channel: every pulse there, 1600/3 samples apart
    edges = rising_edges(audio[:, spec.sync_column], 0.25)
    k = np.round((edges - edges[0]) * 3 / 1600).astype(int)
    assert len(edges) > 100 and np.array_equal(k, np.arange(len(k))), "a pulse is missing or extra"
    assert np.allclose(np.diff(edges), 1600 / 3, atol=0.05)
    assert status.peak[spec.sync_column] == pytest.approx(0.5, abs=0.02)
