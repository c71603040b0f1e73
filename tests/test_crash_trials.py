"""kill -9 at random points: each recorder (under a live coordinator) and the coordinator itself.

Twelve trials on one simulated rig (Motive over UDP multicast, the headsets through JACK
into PortAudio, the pulse box on a pty), the victim and the moment drawn from a seeded
generator. After each, the take must be readable and complete to within 1 s:

* a killed recorder loses at most the last second before the kill (it flushes every
  0.5 s), the supervisor restarts it into ``<role>/segment-1/``, the take ends ``ready``
  and every other recorder recorded throughout;
* a killed coordinator (``rig record`` in its own process) takes its recorders down with
  it cleanly (they notice their parent is gone), the root lock is free at once, and
  ``rig take recover`` finalizes the take (``recovered``) with everything up to the kill.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import soundfile as sf

from rig.audio.capture import read_block_log
from rig.cli.simdevices import start_simulated_devices
from rig.coordinator import Coordinator, RootLock
from rig.coordinator.config import load_config
from rig.pulse.log import read_pulse_log
from rig.store.records import RecordReader
from rig.take import read_manifest, recover, verify

from natnet_server import free_udp_port
from waiting import wait_until

pytestmark = pytest.mark.network

TRIALS = 12
SEED = 20261214
LOSS_LIMIT_NS = 1_000_000_000  # at most 1 s of data lost before a kill


def _config_text(root: Path, devices: dict[str, tuple[str, str]]) -> str:
    lines = [f'[storage]\nroot = "{root}"\nsession = "S01"\n\n[devices]']
    lines += [f'{role} = "{url}"' for role, (_, url) in devices.items()]
    lines.append(f'\n[rates]\nfps = 120\n\n[bus]\ncontrol = "tcp://127.0.0.1:{free_udp_port()}"\nstatus = "tcp://127.0.0.1:{free_udp_port()}"\n')
    return "\n".join(lines)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """One simulated rig for every trial; the config names its real endpoints (no sim://)."""
    base = tmp_path_factory.mktemp("crash")
    sim_cfg = base / "sim.toml"
    sim_cfg.write_text('[storage]\nroot = "x"\n[devices]\nmocap = "sim://"\naudio = "sim://"\npulse = "sim://"\n[rates]\nfps = 120\n'
                       f'[sim]\njack_server = "rig-crash-{os.getpid()}"\n')  # fmt: skip
    group = f"239.255.{70 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    sim, devices = start_simulated_devices(load_config(sim_cfg), command_port=0, data_port=free_udp_port(), multicast_group=group)
    try:
        yield base, devices
    finally:
        sim.stop()


def _last_recv_ns(path: Path) -> int | None:
    last = None
    with RecordReader(path, resync=True) as reader:
        for record in reader:
            last = record.recv_ns
    return last


def _last_host_ns(take: Path, role: str) -> int | None:
    """The host time of the newest data a role's first segment holds."""
    base = take / role
    if role == "mocap":
        return _last_recv_ns(base / "packets.rec")
    if role == "audio":
        blocks = read_block_log(base / "blocks.rec")
        with sf.SoundFile(base / "input.rf64") as f:
            assert f.frames >= int(blocks["frames"].sum()) - 4096  # the samples of every logged block, bar the last buffer
        return int(blocks["recv_ns"][-1]) if len(blocks) else None
    events = read_pulse_log(base / "events.rec")
    return int(events["host_ns"][-1]) if len(events) else None


def _check_complete(take: Path, role: str, kill_ns: int) -> None:
    started_ns = read_manifest(take)["started_host_ns"]
    last = _last_host_ns(take, role)
    if kill_ns - started_ns < LOSS_LIMIT_NS and last is None:
        return  # killed before its first flush: less than a second lost, all of it
    assert last is not None, f"{role}: nothing on disk"
    assert last >= kill_ns - LOSS_LIMIT_NS, f"{role}: data ends {(kill_ns - last) / 1e9:.2f} s before the kill"


def _trial_plan() -> list[tuple[str, float]]:
    rng = random.Random(SEED)
    victims = ["mocap", "audio", "pulse", "coordinator"] * (TRIALS // 4)
    return [(victim, rng.uniform(0.3, 2.5)) for victim in victims]


@contextlib.contextmanager
def _coordinator(config, devices):
    coordinator = Coordinator(config, devices=devices, min_free_bytes=0).start()
    try:
        assert coordinator.wait_ready(20.0), coordinator.status()
        yield coordinator
    finally:
        coordinator.shutdown()


def test_kill_9_recorders_under_a_live_coordinator(rig):
    base, devices = rig
    root = base / "recorders"
    cfg = base / "rig.toml"
    cfg.write_text(_config_text(root, devices))
    config = load_config(cfg)
    plan = [p for p in _trial_plan() if p[0] != "coordinator"]
    with _coordinator(config, devices) as coordinator:
        for number, (victim, at) in enumerate(plan):
            take = coordinator.start_take(f"T{number:02d}-{victim}")
            time.sleep(at)
            rec = coordinator.supervisor.recorders[victim]
            seen = len(coordinator.supervisor.events)
            kill_ns = time.perf_counter_ns()
            os.kill(rec.pid, signal.SIGKILL)
            assert wait_until(lambda: any(e["kind"] == "recorder_resumed" and e["name"] == victim
                                     for e in coordinator.supervisor.events[seen:]), 15.0), coordinator.supervisor.events[seen:]  # fmt: skip
            time.sleep(1.0)
            manifest = coordinator.stop_take()
            path = take.path
            assert manifest["state"] == "ready", manifest["warnings"]
            assert (path / victim / "segment-1").is_dir()
            assert verify(path).ok, verify(path).problems
            _check_complete(path, victim, kill_ns)
            for other in ("mocap", "audio", "pulse"):
                if other != victim:  # the others kept recording through the crash
                    assert not (path / other / "segment-1").exists()
                    last = _last_host_ns(path, other)
                    assert last is not None and last > kill_ns + 500_000_000
            assert manifest["mocap"]["frames"] > 0 and manifest["audio_summary"]["seconds"] > 0


def test_kill_9_the_coordinator_then_recover(rig):
    base, devices = rig
    root = base / "coordinator"
    cfg = base / "rig-coordinator.toml"
    cfg.write_text(_config_text(root, devices))
    plan = [p for p in _trial_plan() if p[0] == "coordinator"]
    assert len(plan) >= 3
    for number, (_, at) in enumerate(plan):
        name = f"T{number:02d}-coordinator"
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "record", "--take", name, "--config", str(cfg), "--json"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
        path = root / "S01" / name
        try:
            # recording once every recorder wrote something
            assert wait_until(lambda: (path / "mocap" / "packets.rec").exists() and (path / "audio" / "blocks.rec").exists()
                         and (path / "pulse" / "events.rec").exists(), 30.0), proc.stderr.read() if proc.poll() is not None else "not yet"  # fmt: skip
            time.sleep(at)
            children = _children(proc.pid)
            kill_ns = time.perf_counter_ns()
            proc.send_signal(signal.SIGKILL)
            proc.wait(5)
        finally:
            if proc.poll() is None:
                proc.kill()
        # its recorders notice and stop (their files closed cleanly), the lock is free
        assert wait_until(lambda: not any(_alive(pid) for pid in children), 5.0), [p for p in children if _alive(p)]
        RootLock(root).acquire().release()
        assert read_manifest(path)["state"] == "recording"
        manifest = recover(path)
        assert manifest["state"] == "recovered"
        assert verify(path).ok, verify(path).problems
        for role in ("mocap", "audio", "pulse"):
            _check_complete(path, role, kill_ns)
        assert manifest["mocap"]["frames"] > 0 and manifest["sync"] is not None


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
