"""Write failures on a really full (or read-only) file system: the recorders keep streaming, lose nothing written.

Each test mounts its own small tmpfs (we run as root here; where mounting is not permitted
the tests skip and say so), lets a recorder fill it, and checks the contract of
:mod:`rig.recorders`: ``state: "failed"`` with ``error: "<file>: [Errno 28] No space left on
device"``, streaming goes on, the files read back up to their last complete record (and
:func:`rig.store.records.recover` trims the torn tail), ``stop_take`` returns the error, and
the next take into a healthy directory records normally. ``start_take`` into a read-only
mount or under a file (``/proc/version/x``) is refused with a clear error and the recorder
stays idle.

The mocap recorder runs as its own process (``python -m rig.recorders.process``, driven over
the bus) against the simulated Motive over UDP; pulse and audio run in-process on the
simulated pulse box's pty and the in-process audio stream. (The mocap process also gets
its ``motive_recording`` status checked here, since the fixture is at hand.)
"""

from __future__ import annotations

import errno
import functools
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from rig.natnet import MessageId
from rig.store.records import RecordReader, recover

from natnet_server import free_udp_port
from waiting import wait_until

ENOSPC_TEXT = f"[Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"
NOT_A_DIRECTORY = "/proc/version/x"  # a path under a file: even root cannot create it


@contextmanager
def tmpfs(path: Path, size: str = "256k", *, readonly: bool = False):
    """A fresh tmpfs of ``size`` mounted at ``path`` (``readonly``: ``-o ro``), unmounted after."""
    if shutil.which("mount") is None:
        pytest.skip("no mount(8) here: cannot make a small file system to fill")
    path.mkdir(parents=True, exist_ok=True)
    options = f"size={size}" + (",ro" if readonly else "")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"mounting a tmpfs at {path} is not permitted here (uid {os.getuid()}): {done.stderr.strip()}")
    try:
        yield path
    finally:
        if subprocess.run(["umount", str(path)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(path)], check=True)  # a straggling open file: detach anyway


def fill(mount: Path, leave: int) -> None:
    """Fill the file system at ``mount`` up to ``leave`` bytes of free space (a page or so)."""
    filler = mount / "filler"
    chunk = b"\0" * 4096
    with open(filler, "wb", buffering=0) as f:
        try:
            while True:
                f.write(chunk)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
        os.ftruncate(f.fileno(), max(0, f.tell() - leave))
    assert shutil.disk_usage(mount).free >= leave


def _records(path: Path) -> tuple[list, int | None]:
    with RecordReader(path) as reader:
        records = list(reader)
        return records, reader.truncated_at


def check_readable_and_recover(path: Path) -> list:
    """The complete records of ``path``; a torn tail is trimmed by recover() and nothing else changes."""
    before, torn = _records(path)
    report = recover(path)
    after, torn_after = _records(path)
    assert torn_after is None and len(after) == len(before) == report.complete_records
    assert report.truncated == (torn is not None)
    return after


# ------------------------------------------------------------------------------------ mocap


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RecorderProcess:
    def __init__(self, kind: str, url: str, log_path: Path):
        from rig.bus import ControlClient, StatusSubscriber

        control, status = f"tcp://127.0.0.1:{_free_tcp_port()}", f"tcp://127.0.0.1:{_free_tcp_port()}"
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "rig.recorders.process", "--kind", kind, "--device", url,
                                      "--control", control, "--status", status],
                                     stdout=self._log, stderr=subprocess.STDOUT)  # fmt: skip
        self.client = ControlClient(control, timeout=5.0)
        self.sub = StatusSubscriber(status, topics=(f"status.{kind}",))

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def status(self, predicate=lambda s: True, timeout: float = 5.0) -> dict:
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"the recorder exited ({self.proc.returncode}):\n{self.log()}"
            msg = self.sub.receive(timeout=0.3)
            if msg is not None:
                last = msg[1]
                if predicate(last):
                    return last
        pytest.fail(f"no status within {timeout} s accepted; last {last}\n{self.log()[-3000:]}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.client.close()
        self.sub.close()
        self._log.close()


@pytest.fixture(scope="module")
def mocap_process(tmp_path_factory):
    from rig.sim.rig import SimConfig, SimRig

    group = f"239.255.{60 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    sim = SimRig(SimConfig(audio="none", pulse_box=False, command_port=0, data_port=free_udp_port(),
                           multicast_group=group, fps=120)).start()  # fmt: skip
    rec = None
    try:
        url = f"natnet://127.0.0.1?command_port={sim.motive.command_port}&multicast=1"
        rec = RecorderProcess("mocap", url, tmp_path_factory.mktemp("mocap-log") / "recorder.log")
        rec.status(lambda s: s["frames"] > 10 and s["fps"] > 60, 15.0)
        rec.sim = sim
        yield rec
        rec.proc.send_signal(signal.SIGTERM)
        assert rec.proc.wait(10) == 0, rec.log()
    finally:
        if rec is not None:
            rec.close()
        sim.stop()


def _frame_numbers(records) -> list[int]:
    frame = MessageId.FRAME_OF_DATA.to_bytes(2, "little")
    return [int.from_bytes(r.payload[4:8], "little") for r in records if r.payload[:2] == frame]


@pytest.mark.network
def test_mocap_disk_full_fails_the_take_not_the_recorder(mocap_process, tmp_path):
    rec = mocap_process
    with tmpfs(tmp_path / "full", "256k") as mount:
        take = mount / "S01" / "T001" / "mocap"
        reply = rec.client.request("start_take", directory=str(take))
        assert reply["ok"], reply
        failed = rec.status(lambda s: s["state"] == "failed", 10.0)
        assert failed["error"].endswith(ENOSPC_TEXT) and failed["error"].startswith(str(take)), failed["error"]
        assert failed["directory"] == str(take) and failed["recording"] is True
        assert failed["disk_free_bytes"] is not None and failed["disk_free_bytes"] < 64 * 1024
        # Still streaming: frames keep arriving at the full rate, the process lives.
        later = rec.status(lambda s: s["frames"] > failed["frames"] + 120, 5.0)
        assert later["state"] == "failed" and later["fps"] > 60 and later["error"] == failed["error"]
        reply = rec.client.request("stop_take")
        assert reply["ok"], reply
        summary = reply["summary"]
        assert summary["error"] == failed["error"]
        idle = rec.status(lambda s: s["state"] == "idle", 3.0)
        assert idle["error"] is None and idle["directory"] is None and idle["disk_free_bytes"] is None

        # Everything that reached the disk reads back; the torn tail is all recover() trims.
        packets = check_readable_and_recover(take / "packets.rec")
        numbers = _frame_numbers(packets)
        assert len(numbers) > 10 and numbers == list(range(numbers[0], numbers[0] + len(numbers)))
        assert len(packets) <= summary["written"]
        assert check_readable_and_recover(take / "modeldef.rec")

    # Healthy again: the next take records normally.
    good = tmp_path / "good" / "mocap"
    assert rec.client.request("start_take", directory=str(good))["ok"]
    rec.status(lambda s: s["state"] == "recording" and s["written"] > 90, 5.0)
    summary = rec.client.request("stop_take")["summary"]
    assert summary["error"] is None and summary["frames"] > 60
    records, torn = _records(good / "packets.rec")
    assert torn is None and len(records) == summary["written"]


@pytest.mark.network
def test_mocap_start_take_where_nothing_can_be_written(mocap_process, tmp_path):
    rec = mocap_process
    with tmpfs(tmp_path / "ro", "64k", readonly=True) as mount:
        for directory, code in [(mount / "T001" / "mocap", errno.EROFS), (Path(NOT_A_DIRECTORY) / "mocap", errno.ENOTDIR)]:
            reply = rec.client.request("start_take", directory=str(directory))
            assert reply["ok"] is False and reply["errno"] == code and reply["directory"] == str(directory), reply
            assert str(directory.parent) in reply["error"] and os.strerror(code) in reply["error"], reply
            status = rec.status(lambda s: True, 2.0)
            assert status["state"] == "idle" and status["error"] is None and status["directory"] is None
    live = rec.status(lambda s: s["fps"] > 60, 3.0)
    assert live["state"] == "idle"
    good = tmp_path / "good" / "mocap"
    assert rec.client.request("start_take", directory=str(good))["ok"]
    # told again (a supervisor resuming a restarted recorder before its status says so): it is, so yes
    again = rec.client.request("start_take", directory=str(good))
    assert again["ok"] and again.get("already") is True, again
    other = rec.client.request("start_take", directory=str(tmp_path / "other" / "mocap"))
    assert other["ok"] is False and "already recording" in other["error"], other
    time.sleep(0.3)
    assert rec.client.request("stop_take")["summary"]["error"] is None


@pytest.mark.network
def test_mocap_status_follows_motives_recording_flag(mocap_process):
    # Not a write failure, but the same process: status shows the newest frame's RECORDING bit.
    rec, motive = mocap_process, mocap_process.sim.motive
    assert rec.status(lambda s: True)["motive_recording"] is False
    motive.recording = True  # what Motive's StartRecording does (the sim's command handler sets this)
    try:
        rec.status(lambda s: s["motive_recording"] is True, 3.0)
    finally:
        motive.recording = False
    assert rec.status(lambda s: s["motive_recording"] is False, 3.0)["state"] == "idle"


# ------------------------------------------------------------------------------------ pulse


@pytest.fixture
def pulse_recorder():
    from rig.pulse.serial_box import PulseBoxReader
    from rig.recorders.pulse import PulseRecorder
    from rig.sim.pulsebox import PulseBox
    from rig.sim.timeline import HostClock, Timeline

    with PulseBox(Timeline(fps=90), HostClock(), seed=3) as box, PulseBoxReader(box.path) as reader:
        assert reader.wait_connected(2.0)
        recorder = PulseRecorder(reader).start()
        try:
            assert wait_until(lambda: recorder.pulses_seen > 10, 3.0)
            yield recorder
        finally:
            recorder.close()


def test_pulse_disk_full_fails_the_take_not_the_recorder(pulse_recorder, tmp_path):
    from rig.pulse.log import read_pulse_log

    recorder = pulse_recorder
    with tmpfs(tmp_path / "full", "256k") as mount:
        fill(mount, leave=16 * 1024)  # ~3 s of pulses
        take = mount / "T001" / "pulse"
        recorder.start_take(take)
        status = wait_until(lambda: (s := recorder.status())["state"] == "failed" and s, 15.0)
        assert status, recorder.status()
        assert status["error"] == f"{take / 'events.rec'}: {ENOSPC_TEXT}", status["error"]
        seen = recorder.pulses_seen
        assert wait_until(lambda: recorder.pulses_seen > seen + 20, 2.0)  # still counting
        summary = recorder.stop_take()
        assert summary["error"] == status["error"] and recorder.status()["state"] == "idle"
        assert recorder.status()["error"] is None

        check_readable_and_recover(take / "events.rec")
        pulses = read_pulse_log(take / "events.rec")
        assert 100 < len(pulses) <= summary["written"]
        assert np.all(np.diff(pulses["index"]) == 1)  # every pulse up to the failure

    good = tmp_path / "good" / "pulse"
    recorder.start_take(good)
    time.sleep(0.5)
    summary = recorder.stop_take()
    assert summary["error"] is None and len(read_pulse_log(good / "events.rec")) == summary["written"] > 20


def test_pulse_start_take_where_nothing_can_be_written(pulse_recorder, tmp_path):
    recorder = pulse_recorder
    with tmpfs(tmp_path / "ro", "64k", readonly=True) as mount:
        with pytest.raises(OSError, match="Read-only file system") as info:
            recorder.start_take(mount / "T001" / "pulse")
        assert info.value.errno == errno.EROFS and str(mount / "T001") in str(info.value)
    with pytest.raises(NotADirectoryError, match="/proc/version"):
        recorder.start_take(Path(NOT_A_DIRECTORY) / "pulse")
    assert recorder.status()["state"] == "idle" and not recorder.recording
    seen = recorder.pulses_seen
    assert wait_until(lambda: recorder.pulses_seen > seen + 10, 2.0)
    recorder.start_take(tmp_path / "good" / "pulse")
    time.sleep(0.3)
    assert recorder.stop_take()["error"] is None


# ------------------------------------------------------------------------------------ audio

FS = 48_000
AUDIO_URL = "sounddevice://sim?channels=1,2,3&sync=3&rate=48000&blocksize=480"


@pytest.fixture
def audio_recorder():
    from rig.audio import AudioCapture, parse_audio_url
    from rig.recorders.audio import AudioRecorder
    from rig.sim.conversation import Conversation
    from rig.sim.headsets import HeadsetSignal
    from rig.sim.inproc_audio import InProcessInputStream
    from rig.sim.timeline import HostClock, Timeline

    sig = HeadsetSignal(Conversation(seed=5, mean_turn_s=1.0), Timeline(fps=90, sample_rate=FS))
    sig.prepare(30 * FS)  # generate the script ahead: the stream thread only renders
    factory = functools.partial(InProcessInputStream, signal=sig, clock=HostClock(FS))
    with AudioRecorder(AudioCapture(parse_audio_url(AUDIO_URL), stream_factory=factory)) as recorder:
        assert wait_until(lambda: recorder.status()["blocks"] > 20, 3.0)
        yield recorder


def test_audio_disk_full_fails_the_take_not_the_stream(audio_recorder, tmp_path):
    from rig.audio import read_block_log

    recorder = audio_recorder
    with tmpfs(tmp_path / "full", "256k") as mount:  # ~0.6 s of 3 x PCM_24 at 48 kHz
        take = mount / "T001" / "audio"
        recorder.start_take(take)
        status = wait_until(lambda: (s := recorder.status())["state"] == "failed" and s, 5.0)
        assert status, recorder.status()
        assert status["error"] == f"{take / 'input.rf64'}: {ENOSPC_TEXT}", status["error"]
        blocks = status["blocks"]
        assert wait_until(lambda: recorder.status()["blocks"] > blocks + 20, 2.0)  # the stream goes on
        live = recorder.status()
        assert live["state"] == "failed" and live["peak_dbfs"][2] == pytest.approx(20 * np.log10(0.5), abs=0.3)
        summary = recorder.stop_take()
        assert summary["error"] == status["error"] and summary["frames"] > 0.3 * FS
        assert recorder.status()["state"] == "idle" and recorder.status()["error"] is None

        audio, rate = sf.read(take / "input.rf64", dtype="float64")  # closed at the failure: a valid header
        assert rate == FS and audio.shape[1] == 3 and len(audio) >= summary["frames"]
        log = read_block_log(take / "blocks.rec")  # what reached the disk before it filled
        assert int(log["frames"].sum()) <= summary["frames"]
        check_readable_and_recover(take / "blocks.rec")

    good = tmp_path / "good" / "audio"
    recorder.start_take(good)
    time.sleep(0.5)
    summary = recorder.stop_take()
    assert summary["error"] is None
    on_disk = len(sf.read(good / "input.rf64")[0])
    assert on_disk == summary["frames"] == int(read_block_log(good / "blocks.rec")["frames"].sum()) > 0.3 * FS


def test_audio_start_take_where_nothing_can_be_written(audio_recorder, tmp_path):
    recorder = audio_recorder
    with tmpfs(tmp_path / "ro", "64k", readonly=True) as mount:
        with pytest.raises(OSError, match="Read-only file system"):
            recorder.start_take(mount / "T001" / "audio")
    with pytest.raises(NotADirectoryError, match="/proc/version"):
        recorder.start_take(Path(NOT_A_DIRECTORY) / "audio")
    status = recorder.status()
    assert status["state"] == "idle" and status["error"] is None and not recorder.recording
    assert wait_until(lambda: recorder.status()["blocks"] > status["blocks"] + 10, 2.0)
    recorder.start_take(tmp_path / "good" / "audio")
    time.sleep(0.3)
    assert recorder.stop_take()["error"] is None
