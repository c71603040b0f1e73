"""``rig sim``: the whole simulated rig as an operator starts it, seen through real clients."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from jack_helpers import jack_system_device, portaudio_on

from rig.cli.sim import describe_endpoints
from rig.natnet.client import NatNetClient

from natnet_server import free_udp_port

pytestmark = pytest.mark.network
jack_needed = pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")


def start_sim(*args, tmp_path=None):
    command = [sys.executable, "-m", "rig.cli", "sim", "--json", "--command-port", str(free_udp_port()),
               "--data-port", str(free_udp_port()), *args]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    if not line.startswith("ready "):
        process.kill()
        raise AssertionError(f"rig sim did not get ready: {line!r} {process.stderr.read()}")
    return process, json.loads(line[len("ready "):])


def stop_sim(process) -> int:
    process.send_signal(signal.SIGINT)
    try:
        return process.wait(15)
    finally:
        if process.poll() is None:
            process.kill()


def rising_edges(x: np.ndarray, threshold: float) -> np.ndarray:
    above = x >= threshold
    i = np.flatnonzero(~above[:-1] & above[1:])
    return i + (threshold - x[i]) / (x[i + 1] - x[i])


@jack_needed
def test_rig_sim_with_jack_audio_natnet_and_the_pulse_box(tmp_path):
    import serial

    truth = tmp_path / "truth"
    server = f"rig-test-{os.getpid()}"
    process, endpoints = start_sim("--audio", "jack", "--jack-server", server, "--unicast", "--seed", "5",
                                   "--truth", str(truth), "--pulse-link", str(tmp_path / "pulsebox"))
    try:
        natnet, jack, box = endpoints["natnet"], endpoints["jack"], endpoints["pulse_box"]
        assert natnet["multicast"] is False and natnet["natnet_version"] == "4.1" and natnet["fps"] == 90
        assert jack["server"] == server and len(jack["ports"]) == 3
        # the ready line without --json, from these endpoints (it once looked for "audio" there)
        line = describe_endpoints(endpoints)
        assert line.startswith("ready natnet 127.0.0.1:") and f"jack server {server} ports " in line
        assert f"pulse box {box['path']}" in line and f"truth {truth}" in line

        # Mocap: two performers, full skeletons with fingers, on a 90 fps grid.
        with NatNetClient("127.0.0.1", command_port=natnet["command_port"]) as client:
            frames = [f for _, f in zip(range(45), (fr for _, fr in client.frames(timeout=3)))]
            names = [d.name for d in client.model_definitions.skeletons]
        assert names == ["Performer1", "Performer2"]
        assert [len(s.bones) for s in frames[-1].skeletons] == [51, 51]
        mids = np.array([f.mid_exposure_ticks for f in frames], dtype=np.int64)
        assert np.allclose(np.diff(mids) / 1e7, 1 / 90, atol=2e-4)  # JACK's clock, mapped to host ticks

        # Audio: through PortAudio's JACK host API, as the recorder will.
        with portaudio_on(server) as sd:
            device = jack_system_device(sd)
            audio = sd.rec(int(2.5 * 48_000), samplerate=48_000, channels=3, device=device, dtype="float32", blocking=True)
        sync = audio[24_000:, 2]  # the first half second: before the sim's client was connected to ours
        edges = rising_edges(sync, 0.25)
        assert len(edges) > 100
        spacing = np.diff(edges)
        assert np.median(spacing) == pytest.approx(1600 / 3, abs=0.01)
        assert np.abs(audio[24_000:, :2]).max() > 0.01  # the headsets carry sound

        # The pulse box: a real pseudo-terminal behind the stable link.
        with serial.Serial(box["link"], 115200, timeout=1.0) as port:
            lines = [port.readline() for _ in range(20)]
        pulses = [line for line in lines if line.startswith(b"$PLS,")]
        indices = [int(line.split(b",")[1]) for line in pulses]
        assert len(pulses) >= 10 and indices == list(range(indices[0], indices[0] + len(indices)))
    finally:
        assert stop_sim(process) == 0

    meta = json.loads((truth / "meta.json").read_text())
    assert meta["fps"] == 90 and meta["seed"] == 5
    with open(truth / "frames.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100 and rows[0].keys() >= {"frame_number", "genlock_time_s", "audio_sample", "outcome"}
    k = np.array([int(r["genlock_index"]) for r in rows])
    samples = np.array([float(r["audio_sample"]) for r in rows])
    assert np.allclose(samples, k * 1600 / 3)
    assert (truth / "audio_blocks.csv").stat().st_size > 100
    assert (truth / "pulses.csv").stat().st_size > 100
    assert (truth / "pulsebox.csv").stat().st_size > 100


def test_rig_sim_without_audio_runs_for_its_duration(tmp_path):
    started = time.monotonic()
    process, endpoints = start_sim("--audio", "none", "--no-pulse-box", "--fps", "120", "--natnet-version", "3.0",
                                   "--duration", "1.5")
    assert process.wait(20) == 0
    assert 1.4 < time.monotonic() - started < 15
    assert endpoints["natnet"]["natnet_version"] == "3.0" and endpoints["audio"] == "none"


def test_rig_sim_rejects_unknown_faults_and_versions():
    bad = subprocess.run([sys.executable, "-m", "rig.cli", "sim", "--faults", "loss=0.1,gremlins=3"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "gremlins" in bad.stderr and "Accepted:" in bad.stderr and "restart@T" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "rig.cli", "sim", "--natnet-version", "2.9"], capture_output=True, text=True)
    assert bad.returncode == 2 and "4.2" in bad.stderr
