"""The take lifecycle on a real recorded take: create → record (UDP mocap + in-process audio) → stop → finalize → verify/recover."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from rig.audio import AudioCapture, parse_audio_url
from rig.natnet.client import NatNetClient
from rig.recorders.mocap import MocapRecorder
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.inproc_audio import InProcessInputStream
from rig.sim.rig import SimConfig, SimRig
from rig.store import InvalidNameError, RecordReader, TakeExistsError
from rig.take import TakeError, create_take, finalize, info, read_manifest, recover, verify
from rig.store.layout import JOURNAL as EVENTS, MANIFEST
from rig.take.syncmap import SyncMap

from natnet_server import free_udp_port

pytestmark = pytest.mark.network

AUDIO_URL = "sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&blocksize=480"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One short real take, stopped but not finalized: (root, take_dir)."""
    root = tmp_path_factory.mktemp("root")
    group = f"239.255.{52 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    sim = SimRig(SimConfig(audio="none", pulse_box=False, command_port=0, data_port=free_udp_port(),
                           multicast_group=group, fps=120)).start()  # fmt: skip
    client = NatNetClient("127.0.0.1", command_port=sim.motive.command_port)
    try:
        client.connect()
        # The audio follows the rig's own master clock and timeline: genlocked to the mocap.
        signal = HeadsetSignal(Conversation(seed=3, mean_turn_s=1.0), sim.timeline)
        signal.prepare(30 * 48_000)
        factory = functools.partial(InProcessInputStream, signal=signal, clock=sim.clock)
        with MocapRecorder(client).start() as recorder, AudioCapture(parse_audio_url(AUDIO_URL), stream_factory=factory) as cap:
            deadline = time.monotonic() + 3
            while recorder.stats.frames < 30 and time.monotonic() < deadline:
                time.sleep(0.02)
            take = create_take(root, "S01", "T001", participants=("P01", "P02"), protocol_step="free conversation",
                               devices={"mocap": "natnet://127.0.0.1", "audio": AUDIO_URL}, rates={"sample_rate": 48_000})  # fmt: skip
            recorder.start_take(take.path / "mocap")
            cap.start_recording(take.path / "audio")
            take.event("mark", label="hello")
            time.sleep(1.5)
            cap.stop_recording()
            recorder.stop_take()
            take.stop()
            take.close()
    finally:
        client.close()
        sim.stop()
    return root, take.path


@pytest.fixture(scope="module")
def finalized(recorded, tmp_path_factory):
    root, take_dir = recorded
    return take_dir, finalize(take_dir)


def copy_of(take_dir, tmp_path):
    dst = tmp_path / "S01" / take_dir.name
    shutil.copytree(take_dir, dst)
    return dst


def test_manifest_at_create_and_stop(recorded):
    _, take_dir = recorded
    m = read_manifest(take_dir)
    assert m["session"] == "S01" and m["take"] == "T001" and m["participants"] == ["P01", "P02"]
    assert m["protocol_step"] == "free conversation" and m["devices"]["audio"] == AUDIO_URL
    assert m["audio"]["sync_column"] == 2 and m["software"]["version"]
    assert m["stopped_host_ns"] > m["started_host_ns"] and m["stopped_utc"]
    kinds = [json.loads(line)["kind"] for line in (take_dir / EVENTS).read_text().splitlines()]
    assert kinds[:3] == ["create", "mark", "stop"]


def test_finalize_writes_motion_sync_and_checksums(finalized):
    take_dir, m = finalized
    assert m["state"] == "ready", m["warnings"]
    assert (take_dir / "mocap" / "motion.npz").exists()
    assert (take_dir / "sync.npz").exists() and (take_dir / "sync.json").exists()
    sm = SyncMap.load(take_dir)
    assert len(sm.frame_number) > 120 and sm.fps == 120.0
    assert np.isfinite(sm.audio_sample).mean() > 0.8
    assert sm.method == "sync_channel" and sm.verdict != "unlocked", sm.warnings
    # audio positions advance at exactly 400 samples per frame (48 kHz / 120 fps)
    ok = np.isfinite(sm.audio_sample)
    assert np.allclose(np.diff(sm.audio_sample[ok]) / np.diff(sm.frame_number[ok]), 400, atol=0.01)
    listed = set(m["files"])
    for rel in ("mocap/packets.rec", "mocap/modeldef.rec", "mocap/stream.json", "mocap/motion.npz", "audio/input.rf64",
                "audio/blocks.rec", "sync.npz", "sync.json", EVENTS):
        assert rel in listed and len(m["files"][rel]["sha256"]) == 64
    assert MANIFEST not in listed
    assert m["files"]["mocap/packets.rec"]["records"] == m["mocap"]["datagrams"]  # what verify localizes damage with
    assert m["audio_summary"]["sync_edges"] > 100 and m["mocap"]["fps"] == 120.0
    report = verify(take_dir)
    assert report.ok, report.problems
    assert finalize(take_dir)["files"]["mocap/packets.rec"] == m["files"]["mocap/packets.rec"]  # re-runnable
    assert verify(take_dir).ok


def test_tampered_byte_names_the_file(finalized, tmp_path):
    take_dir, _ = finalized
    copy = copy_of(take_dir, tmp_path)
    path = copy / "audio" / "input.rf64"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    report = verify(copy)
    assert not report.ok and any(p.startswith("audio/input.rf64") for p in report.problems), report.problems
    assert all("input.rf64" in p for p in report.problems)


def test_truncated_packets_are_recovered(finalized, tmp_path):
    take_dir, before = finalized
    copy = copy_of(take_dir, tmp_path)
    path = copy / "mocap" / "packets.rec"
    with RecordReader(path) as r:
        offsets = [rec.offset for rec in r]
    cut = offsets[-10] + 17  # mid-record: the header of the 10th last record is torn
    with open(path, "r+b") as f:
        f.truncate(cut)
    assert not verify(copy).ok
    with pytest.raises(TakeError, match="finished .ready.: recover is for takes that did not finish"):
        recover(copy)  # a finished take: re-hashing it would make the cut look intact
    m = recover(copy, force=True)
    assert m["state"] == "recovered" and m["recovery"]["previous_state"] == "ready"
    assert any(w.startswith("re-finalized after it had finished; then: mocap/packets.rec: size") for w in m["warnings"]), m["warnings"]
    rec = m["recovery"]["records"]["mocap/packets.rec"]
    assert rec["records_kept"] == len(offsets) - 10 and rec["bytes_dropped"] == 17
    assert path.stat().st_size == offsets[-10]
    assert m["sync"]["frames"] >= before["sync"]["frames"] - 10 and m["sync"]["verdict"] != "unlocked"
    assert verify(copy).ok
    kinds = [json.loads(line)["kind"] for line in (copy / EVENTS).read_text().splitlines()]
    assert "recovered" in kinds and kinds[-1] == "finalize"


def test_finalize_without_audio_warns(finalized, tmp_path):
    take_dir, _ = finalized
    copy = copy_of(take_dir, tmp_path)
    shutil.rmtree(copy / "audio")
    m = finalize(copy)
    assert m["state"] == "ready" and m["sync"] is None and (copy / "mocap" / "motion.npz").exists()
    assert any(w.startswith("audio") for w in m["warnings"])
    assert verify(copy).ok


def test_refuses_existing_take_and_bad_names(recorded):
    root, _ = recorded
    with pytest.raises(TakeExistsError):
        create_take(root, "S01", "T001")
    for args, kw in ((("S 1", "T002"), {}), (("S01", "../x"), {}), (("S01", "T003"), {"participants": ("P/1",)})):
        with pytest.raises(InvalidNameError):
            create_take(root, *args, **kw)
    assert not (root / "S01" / "T003").exists()


def rig_cli(*args):
    return subprocess.run([sys.executable, "-m", "rig.cli", "take", *map(str, args)], capture_output=True, text=True, timeout=60)


def test_cli(finalized, tmp_path):
    take_dir, _ = finalized
    copy = copy_of(take_dir, tmp_path)
    out = rig_cli("info", copy, "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["state"] == "ready" and summary["frames"] > 120 and 1.0 < summary["audio_seconds"] < 2.5
    assert summary["verdict"] in ("locked", "degraded") and summary == info(copy) | {"path": str(copy)}
    assert rig_cli("verify", copy).returncode == 0
    (copy / "sync.json").write_text("{}\n")
    bad = rig_cli("verify", copy, "--json")
    assert bad.returncode == 1 and any("sync.json" in p for p in json.loads(bad.stdout)["problems"])
    refused = rig_cli("recover", copy, "--json")
    assert refused.returncode == 2 and "recover is for takes that did not finish" in refused.stderr
    rec = rig_cli("recover", copy, "--force", "--json")
    assert rec.returncode == 0, rec.stderr
    out = json.loads(rec.stdout)
    assert out["state"] == "recovered" and rig_cli("verify", copy).returncode == 0
    assert any("then: sync.json: size 3" in w for w in out["warnings"]), out["warnings"]  # never laundered
    nope = rig_cli("info", tmp_path)
    assert nope.returncode == 2 and "not a take" in nope.stderr


def test_open_aligned_puts_motion_and_audio_on_the_sync_map(finalized, tmp_path):
    from rig.take.aligned import TakeNotReadyError, open_aligned
    from rig.take import read_audio

    take_dir, manifest = finalized
    take = open_aligned(take_dir)
    sync = SyncMap.load(take_dir)
    assert take.sync.verdict == sync.verdict and set(take.performers) == set(manifest["motion"]["performers"])
    for motion in take.performers.values():
        assert (motion.rows >= 0).all() and np.array_equal(sync.frame_number[motion.rows], motion.frame_number)
        assert np.array_equal(motion.times, sync.genlock_time[motion.rows], equal_nan=True)
        assert motion.positions.shape == (len(motion), len(motion.bone_names), 3) and motion.parents[0] == -1
        assert np.nanmin(np.diff(motion.times)) > 0
    if take.cast:  # paired in order when the take names no cast, and said so
        assert any("names no cast" in w for w in take.warnings)
    if take.has_audio:
        first = next(iter(take.cast))
        np.testing.assert_array_equal(take.audio(first, 100, 600), read_audio(take_dir, 100, 600)[:, take.channel(first)])
        pos = take.audio_positions(np.array([0, -1]))
        assert np.isnan(pos[1]) and (np.isnan(pos[0]) or pos[0] == sync.audio_sample[0])

    copy = copy_of(take_dir, tmp_path)
    (copy / "mocap" / "motion.npz").write_bytes(b"tampered")
    with pytest.raises(TakeNotReadyError, match="failed verification"):
        open_aligned(copy)
    m = json.loads((copy / MANIFEST).read_text())
    m["state"] = "stopped"
    (copy / MANIFEST).write_text(json.dumps(m))
    with pytest.raises(TakeNotReadyError, match="'stopped', not ready.*rig take recover"):
        open_aligned(copy)
