"""The coordinator over real recorder processes and the simulated rig: takes over ZMQ control,
status.coordinator, one coordinator per root, Motive's own recording, a full disk.

Real transports: NatNet multicast on loopback, the pulse box on a pty, ZMQ between the
coordinator, its recorder processes and the test's control client.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import time
from pathlib import Path

import pytest

from rig.bus import ControlClient, StatusSubscriber
from rig.cli.simdevices import start_simulated_devices
from rig.coordinator import Coordinator, CoordinatorError, RootLockedError
from rig.coordinator.config import load_config
from rig.take import read_manifest, verify

from natnet_server import free_udp_port
from waiting import wait_until

pytestmark = pytest.mark.network


def write_config(path: Path, root: Path, *, fps: int = 120, motive_record: bool = False, audio: bool = False) -> Path:
    path.write_text(f"""
[storage]
root = "{root}"
session = "S01"

[devices]
mocap = "sim://"
pulse = "sim://"
{'audio = "sim://"' if audio else ''}

[rates]
fps = {fps}

[motive]
record = {'true' if motive_record else 'false'}

[bus]
control = "tcp://127.0.0.1:{free_udp_port()}"
status = "tcp://127.0.0.1:{free_udp_port()}"
""")
    return path


def _sim_overrides() -> dict:
    group = f"239.255.{60 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    return {"command_port": 0, "data_port": free_udp_port(), "multicast_group": group}


@contextlib.contextmanager
def running(config, **coordinator_args):
    sim, devices = start_simulated_devices(config, in_process=True, **_sim_overrides())
    coordinator = None
    try:
        coordinator = Coordinator(config, devices=devices, **coordinator_args).start()
        assert coordinator.wait_ready(15.0), coordinator.status()
        yield coordinator, sim
    finally:
        if coordinator is not None:
            coordinator.shutdown()
        sim.stop()


def test_takes_over_zmq_control_with_status_and_marks(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", tmp_path / "data"))
    with running(config, min_free_bytes=0) as (coordinator, _sim):
        sub = StatusSubscriber(coordinator.status_address, topics=("status.coordinator",))
        client = ControlClient(coordinator.control, timeout=5.0)
        try:
            msg = sub.receive(timeout=3.0)
            assert msg is not None and msg[0] == "status.coordinator" and msg[1]["state"] == "idle"
            reply = client.request("start_take", take="T001", participants=["P01", "P02"], protocol_step="topic 1")
            assert reply["ok"], reply
            path = Path(reply["path"])
            assert path == tmp_path / "data" / "S01" / "T001"
            assert not client.request("start_take", take="T002")["ok"]  # one take at a time
            time.sleep(1.0)
            assert client.request("mark", label="laugh", who="P01")["ok"]
            for bad in ({"label": "x" * 900_000}, {"label": "a", "nested": {"a": [1]}}, {"label": "a", "kind": "stop"},
                        {"label": "a", **{f"f{i}": i for i in range(17)}}):  # fmt: skip
                reply = client.request("mark", **bad)  # refused, said why; the journal is not filled
                assert not reply["ok"] and "mark" in reply["error"], reply
            status = client.request("status")
            assert status["state"] == "recording" and status["take"] == str(path)
            assert status["recorders"]["mocap"]["state"] == "recording"
            seen = wait_until(lambda: (m := sub.receive(timeout=0.5)) and m[1]["state"] == "recording" and m[1], 3.0)
            assert seen and seen["elapsed_s"] > 0
            time.sleep(0.5)
            reply = client.request("stop_take")  # returns at once; finalize runs in the background
            assert reply["ok"] and reply["state"] == "stopped", reply
            last = coordinator.wait_finalized(60.0)
            assert last["state"] == "ready", last
            assert not client.request("mark", label="late")["ok"]
        finally:
            client.close()
            sub.close()
    manifest = read_manifest(path)
    assert manifest["state"] == "ready" and manifest["participants"] == ["P01", "P02"]
    assert manifest["mocap"]["frames"] > 100
    events = [json.loads(line) for line in (path / "events.jsonl").read_text().splitlines()]
    marks = [e for e in events if e["kind"] == "mark"]
    assert marks and marks[0]["label"] == "laugh" and marks[0]["who"] == "P01"
    assert verify(path).ok


def test_a_second_coordinator_on_the_same_root_refuses(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", tmp_path / "data"))
    with running(config, min_free_bytes=0) as (coordinator, _sim):
        other = Coordinator(config, devices=coordinator.devices, control="tcp://127.0.0.1:*", status="tcp://127.0.0.1:*")
        with pytest.raises(RootLockedError, match=f"pid.*{os.getpid()}"):
            other.start()
    # released on shutdown: the next one starts
    again = Coordinator(config, devices={"mocap": ("mocap", "natnet://127.0.0.1?command_port=9")}, control="tcp://127.0.0.1:*",
                        status="tcp://127.0.0.1:*")  # fmt: skip
    again._root_lock.acquire()
    again._root_lock.release()


def test_the_lock_goes_with_a_killed_coordinator(tmp_path):
    root = tmp_path / "data"
    script = f"import fcntl, os, time, sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n" \
             f"from rig.coordinator import RootLock\nRootLock({str(root)!r}).acquire(); print('locked', flush=True); time.sleep(60)"
    proc = subprocess.Popen([os.sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        from rig.coordinator import RootLock

        with pytest.raises(RootLockedError, match=str(proc.pid)):
            RootLock(root).acquire()
        proc.kill()
        proc.wait(5)
        RootLock(root).acquire().release()
    finally:
        proc.kill()


def test_too_little_free_space_refuses_a_take(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", tmp_path / "data"))
    with running(config, min_free_bytes=1 << 62) as (coordinator, _sim):
        with pytest.raises(CoordinatorError, match="MB free"):
            coordinator.start_take("T001")
        assert coordinator.take is None
        assert not (tmp_path / "data" / "S01" / "T001").exists()


def test_an_unusable_root_is_a_clear_error(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", Path("/proc/version/data")))
    coordinator = Coordinator(config, devices={"mocap": ("mocap", "natnet://127.0.0.1?command_port=9")})
    with pytest.raises(CoordinatorError, match="storage root '/proc/version/data' is not usable"):
        coordinator.start()


def test_motive_records_with_every_take(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", tmp_path / "data", motive_record=True))
    with running(config, min_free_bytes=0) as (coordinator, sim):
        assert not sim.motive.recording
        take = coordinator.start_take("T001")
        assert sim.motive.recording and sim.motive.take_name == "S01_T001"
        assert wait_until(lambda: (coordinator.status()["recorders"]["mocap"] or {}).get("motive_recording") is True, 3.0)
        time.sleep(2.5)  # past the grace period: the flag check runs
        coordinator.stop_take()
        assert not sim.motive.recording
    events = [json.loads(line) for line in (take.path / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert kinds.count("motive_recording") == 2
    assert not [e for e in events if e["kind"] == "warning" and e.get("source") == "motive"], events


def test_motive_not_recording_is_journaled(tmp_path):
    config = load_config(write_config(tmp_path / "rig.toml", tmp_path / "data", motive_record=True))
    with running(config, min_free_bytes=0) as (coordinator, sim):
        sim.motive.edit_mode = True  # Motive in Edit mode refuses StartRecording
        take = coordinator.start_take("T001")
        time.sleep(2.8)
        coordinator.stop_take()
    events = [json.loads(line) for line in (take.path / "events.jsonl").read_text().splitlines()]
    warnings = [e["message"] for e in events if e["kind"] == "warning" and e.get("source") == "motive"]
    assert any("StartRecording" in w for w in warnings), warnings
    assert any("recording flag is clear" in w for w in warnings), warnings


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mount)], capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a size-limited tmpfs here: {result.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk_stops_the_take_cleanly_and_spares_earlier_takes(tmp_path, small_disk):
    config = load_config(write_config(tmp_path / "rig.toml", small_disk, fps=360))
    with running(config, min_free_bytes=0, stop_free_bytes=0) as (coordinator, _sim):
        coordinator.start_take("T001")
        time.sleep(0.5)
        first = coordinator.stop_take()
        assert first["state"] == "ready"
        before = {p: p.read_bytes() for p in (small_disk / "S01" / "T001").rglob("*") if p.is_file() and p.name != "events.jsonl"}
        coordinator.start_take("T002")
        stopped = wait_until(lambda: coordinator.take is None, 30.0, 0.2)  # 360 fps × 2 performers fills 3 MB in seconds
        assert stopped, coordinator.status()
        last = coordinator.wait_finalized(30.0)
        assert last["path"].endswith("T002")
        assert "No space left on device" in (coordinator.last_error or "") + (last.get("error") or ""), (coordinator.last_error, last)
        status = coordinator.status()
        assert status["recorders"]["mocap"]["supervisor"]["alive"]  # the recorder lives on
    assert verify(small_disk / "S01" / "T001").ok
    after = {p: p.read_bytes() for p in before}
    assert after == before
    manifest = read_manifest(small_disk / "S01" / "T002")
    assert manifest["state"] in ("recording", "stopped", "ready")  # as far as the full disk let it get
