"""The audio recorder process end to end: PortAudio's JACK host API on a dummy JACK server,
fed by the simulated headsets, driven over the bus (ZMQ control + status) like the supervisor does.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from rig.audio import read_block_log
from rig.bus import ControlClient, StatusSubscriber
from rig.recorders.process import NICENESS, raise_priority

FS = 48_000
JACK_PERIOD = 1024  # 21 ms: room for a Python JACK client and a Python PortAudio callback on one GIL
URL = "sounddevice://system?hostapi=JACK&channels=1,2,3&sync=3"
SYNC_COLUMN = 2

pytestmark = pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class AudioProcess:
    """``python -m rig.recorders.process --kind audio`` on the JACK server ``server_name``, with its bus clients."""

    def __init__(self, server_name: str | None, url: str, log_path: Path):
        self.control = f"tcp://127.0.0.1:{_free_tcp_port()}"
        self.status_endpoint = f"tcp://127.0.0.1:{_free_tcp_port()}"
        self.log_path = log_path
        env = {k: v for k, v in os.environ.items() if k != "JACK_DEFAULT_SERVER"}
        if server_name is not None:  # PortAudio's JACK host API reads it at init (or the URL names the server)
            env["JACK_DEFAULT_SERVER"] = server_name
        cmd = [sys.executable, "-m", "rig.recorders.process", "--kind", "audio", "--device", url,
               "--control", self.control, "--status", self.status_endpoint]  # fmt: skip
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self.client = ControlClient(self.control, timeout=5.0)
        self.sub = StatusSubscriber(self.status_endpoint, topics=("status.audio",))

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_status(self, predicate, timeout: float) -> dict:
        """The first status within ``timeout`` s that ``predicate`` accepts (fails with the last one seen)."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"the recorder exited ({self.proc.returncode}):\n{self.log()}"
            msg = self.sub.receive(timeout=0.3)
            if msg is None:
                continue
            topic, last = msg
            assert topic == "status.audio"
            if predicate(last):
                return last
        pytest.fail(f"no status within {timeout} s accepted; last {last}\n{self.log()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.client.close()
        self.sub.close()
        self._log.close()


@pytest.fixture
def jack_server():
    from rig.sim.jack_backend import JackServer

    with JackServer(sample_rate=FS, period=JACK_PERIOD, capture_channels=4) as server:  # a fresh name per test
        yield server


def test_audio_recorder_process_through_portaudio_jack(jack_server, tmp_path):
    from rig.sim.conversation import Conversation
    from rig.sim.headsets import HeadsetSignal
    from rig.sim.jack_backend import JackHeadsets
    from rig.sim.timeline import Timeline

    sig = HeadsetSignal(Conversation(seed=6, mean_turn_s=1.0), Timeline(fps=90, sample_rate=FS))
    take = tmp_path / "take" / "audio"
    with JackHeadsets(sig, jack_server.name) as headsets:
        rec = AudioProcess(jack_server.name, URL, tmp_path / "recorder.log")
        try:
            idle = rec.wait_status(lambda s: s["blocks"] > 0, 20.0)
            assert idle["state"] == "idle" and idle["error"] is None and idle["directory"] is None
            assert idle["sample_rate"] == FS and idle["channels"] == [1, 2, 3] and idle["disk_free_bytes"] is None
            headsets.wait_connected(timeout=10.0, client="PortAudio*")
            # Live levels while idle: the sync pulses (0.5 FS) and both talkers within a few seconds.
            seen = np.full(3, -np.inf)

            def loud(s):
                seen[:] = np.maximum(seen, s["peak_dbfs"])
                return bool(np.all(seen[:2] > -40.0) and abs(seen[SYNC_COLUMN] - 20 * np.log10(0.5)) < 0.5)

            status = rec.wait_status(loud, 10.0)
            assert len(status["peak_dbfs"]) == len(status["rms_dbfs"]) == 3
            assert all(r <= p for r, p in zip(status["rms_dbfs"], status["peak_dbfs"]))

            t0 = time.perf_counter()
            reply = rec.client.request("start_take", directory=str(take))
            t1 = time.perf_counter()
            assert reply["ok"], reply
            recording = rec.wait_status(lambda s: s["state"] == "recording" and s["recorded_frames"] > 0, 3.0)
            assert recording["directory"] == str(take) and recording["disk_free_bytes"] > 0
            time.sleep(2.0 - (time.perf_counter() - t1))
            t2 = time.perf_counter()
            reply = rec.client.request("stop_take")
            t3 = time.perf_counter()
            assert reply["ok"], reply
            summary = reply["summary"]
            after = rec.wait_status(lambda s: s["state"] == "idle", 3.0)
            assert after["directory"] is None and after["disk_free_bytes"] is None
            xruns = headsets.xruns
            # The process runs ahead of everything else where it may (as root it may), and says how its callback fared.
            nice = int(Path(f"/proc/{rec.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()[16])
            assert nice == NICENESS["audio"] or os.geteuid() != 0
            assert after["ring_overruns"] == 0 and after["timing"]["blocks"] >= summary["blocks"]

            rec.proc.send_signal(signal.SIGTERM)
            assert rec.proc.wait(10) == 0, rec.log()
        finally:
            rec.close()

    assert summary["error"] is None and summary["directory"] == str(take)
    timing = summary["timing"]
    assert timing["blocks"] == summary["blocks"] and sum(timing["callback_us_histogram"].values()) == summary["blocks"]
    assert 0 < timing["callback_max_us"] < JACK_PERIOD / FS * 1e6  # a copy, far inside a period
    assert timing["ring_high_water_blocks"] >= 1 and timing["to_disk_max_ms"] > 0
    audio, rate = sf.read(take / "input.rf64", dtype="float64")
    assert rate == FS and audio.ndim == 2 and audio.shape[1] == 3
    # Blocks whose callback ran between the start and the stop: the window lies within
    # [t0, t3] and covers [t1, t2], each to within one JACK period.
    assert (t2 - t1) * FS - JACK_PERIOD <= len(audio) <= (t3 - t0) * FS + JACK_PERIOD
    assert abs(len(audio) - 2.0 * FS) < 0.25 * FS
    log = read_block_log(take / "blocks.rec")
    assert len(audio) == int(log["frames"].sum()) == summary["frames"] and len(log) == summary["blocks"]
    assert log["first_sample"][0] == summary["first_sample"]
    assert np.array_equal(log["first_sample"][1:], log["first_sample"][:-1] + log["frames"][:-1])
    assert np.all(np.diff(log["recv_ns"]) > 0) and np.all(np.diff(log["adc_time"]) > 0)
    if xruns == 0:  # a JACK xrun is the loaded machine's fault; without one nothing may be lost
        assert summary["overflows"] == 0
    # The take holds the signal: the sync pulses every 1600/3 samples, sound on the headsets.
    sync = audio[:, SYNC_COLUMN]
    edges = np.flatnonzero((sync[:-1] < 0.25) & (sync[1:] >= 0.25))
    regular = np.isclose(np.diff(edges), 1600 / 3, atol=1.01)
    assert len(edges) > 150
    if xruns == 0 and summary["overflows"] == 0:
        assert regular.all()
    else:  # an xrun drops a period at the seam: the pulse train is regular on either side of it
        assert regular.mean() > 0.95, (xruns, summary["overflows"], np.diff(edges)[~regular])
    # (one talker may be silent for these 2 s: then its microphone still picks up the other's bleed)
    assert np.all(np.abs(audio[:, :2]).max(axis=0) > 1e-4)


def test_the_url_names_the_jack_server(jack_server, tmp_path):
    """No $JACK_DEFAULT_SERVER: the recorder finds the server by the URL's jack_server= alone."""
    rec = AudioProcess(None, f"{URL}&jack_server={jack_server.name}", tmp_path / "recorder.log")
    try:
        status = rec.wait_status(lambda s: s["blocks"] > 0, 20.0)
        assert status["state"] == "idle" and status["error"] is None and status["running"]
    finally:
        rec.close()


def test_audio_recorder_process_exits_2_on_a_bad_device(jack_server, tmp_path):
    for url, expect in [
        ("sounddevice://NoSuchInterface?hostapi=JACK&channels=1,2", ["NoSuchInterface", "input devices", "'system'"]),
        ("sounddevice://system?hostapi=JACK&channels=1-9", ["channels=1-9", ">= 9 inputs", "'system'"]),  # 4 capture ports
        ("sounddevice://system?hostapi=JACK&bogus=1", ["bogus", "unknown key"]),
        # a server that is not running: PortAudio has no JACK host API, and the error says what to check
        ("sounddevice://system?hostapi=JACK&jack_server=rig-no-such-server",
         ["no host API matches 'JACK'", "is jackd running", "jackd -n rig-no-such-server"]),
    ]:
        rec = AudioProcess(jack_server.name, url, tmp_path / "bad.log")
        try:
            assert rec.proc.wait(20) == 2, rec.log()
            text = rec.log()
            assert "could not open" in text and url in text, text
            for needle in expect:
                assert needle in text, (needle, text)
        finally:
            rec.close()


def test_a_nice_value_the_system_refuses_is_logged_and_the_recorder_runs_on(monkeypatch, caplog):
    import rig.recorders.process as process

    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(process.os, "setpriority", refuse)
    current = os.getpriority(os.PRIO_PROCESS, 0)
    assert raise_priority(current - 5) == current
    assert "cannot run at nice" in caplog.text and "limits.conf" in caplog.text
    assert raise_priority(current + 1) == current  # never made lower in priority than it is
