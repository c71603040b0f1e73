"""The mocap recorder over real UDP with the simulated Motive: raw on disk, decoded at finalize."""

from __future__ import annotations

import json
import os
import shutil
import time

import numpy as np
import pytest

from rig.natnet import MessageId
from rig.natnet.client import NatNetClient
from rig.natnet.decode import decode
from rig.recorders.mocap import MODELDEF, PACKETS, STREAM, MocapRecorder, finalize_motion
from rig.sim.rig import SimConfig, SimRig
from rig.store.records import RecordReader
from rig.store.record_scan import read_index

from natnet_server import free_udp_port

pytestmark = pytest.mark.network

GARBAGE = [b"\x07\x00\xff\xff" + b"\x01\x02\x03\x04" * 3, b"\xde\xad\xbe\xef" * 5]


@pytest.fixture(scope="module")
def rig():
    group = f"239.255.{44 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    sim = SimRig(SimConfig(audio="none", pulse_box=False, command_port=0, data_port=free_udp_port(),
                           multicast_group=group, fps=120)).start()  # fmt: skip
    client = NatNetClient("127.0.0.1", command_port=sim.motive.command_port)
    statuses: list[dict] = []
    try:
        client.connect()
        recorder = MocapRecorder(client, on_status=statuses.append).start()
        yield sim, client, recorder, statuses
        recorder.close()
    finally:
        client.close()
        sim.stop()


@pytest.fixture(scope="module")
def take(rig, tmp_path_factory):
    sim, client, recorder, statuses = rig
    directory = tmp_path_factory.mktemp("take") / "mocap"
    deadline = time.monotonic() + 3
    while recorder.stats.frames < 30 and time.monotonic() < deadline:  # idle streaming
        time.sleep(0.02)
    idle = {"frames": recorder.stats.frames, "exists": directory.exists(), "status": recorder.status()}
    recorder.start_take(directory)
    time.sleep(0.7)
    # broken datagrams from the server itself (the client drops anyone else's): a frame that is not one
    # from its data port, four words from its command port
    sim.motive.data.sendto(GARBAGE[0], client._command.getsockname())
    sim.motive.command.sendto(GARBAGE[1], client._command.getsockname())
    time.sleep(0.8)
    summary = recorder.stop_take()
    return directory, summary, idle, statuses


def frames_on_disk(path):
    with RecordReader(path) as reader:
        # the garbage that claims to be a frame is not one
        return [r for r in reader if r.payload[:2] == MessageId.FRAME_OF_DATA.to_bytes(2, "little") and r.payload not in GARBAGE]


def test_idle_streams_and_writes_nothing(take):
    directory, summary, idle, statuses = take
    assert idle["frames"] >= 30 and idle["exists"] is False
    assert idle["status"]["state"] == "idle" and idle["status"]["fps"] > 60
    assert idle["status"]["frame_number"] is not None and idle["status"]["performers"] == 2
    assert any(s["state"] == "recording" for s in statuses) and any(s["state"] == "idle" for s in statuses)


def test_every_frame_received_is_on_disk(take, rig):
    directory, summary, _, _ = take
    _, client, recorder, _ = rig
    frames = frames_on_disk(directory / PACKETS)
    assert len(frames) + 1 == summary["frames"] and len(frames) > 150  # ~1.5 s at 120 fps
    # The client's own count over the take window (its counters tick a hair before the queue).
    assert abs(summary["client_frames"] - len(frames)) <= 2
    assert summary["client_queue_overflows"] == 0 and summary["client_dropped_frames"] == 0
    numbers = [int.from_bytes(r.payload[4:8], "little") for r in frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # none lost by the recorder
    assert summary["start_recv_ns"] <= frames[0].recv_ns and frames[-1].recv_ns < summary["stop_recv_ns"]
    stream = json.loads((directory / STREAM).read_text())
    assert stream["natnet_version"] == "4.1" and stream["clock_frequency"] == 10_000_000
    assert stream["server_info"]["app_name"]
    with RecordReader(directory / MODELDEF) as r:
        defs = list(r)
    assert defs and all(d.payload[:2] == MessageId.MODEL_DEF.to_bytes(2, "little") for d in defs)
    assert defs[0].recv_ns < summary["start_recv_ns"]  # the current definitions, carried into the take


def test_garbage_is_stored_raw_counted_and_skipped(take):
    directory, summary, _, _ = take
    with RecordReader(directory / PACKETS) as reader:
        payloads = [r.payload for r in reader]
    for junk in GARBAGE:
        assert junk in payloads
    assert summary["client_malformed"] == len(GARBAGE)
    with np.load(finalize_motion(directory)) as motion:
        assert int(motion["malformed"]) == len(GARBAGE) and len(motion["malformed_offsets"]) == len(GARBAGE)


def test_finalize_matches_direct_decoding(take):
    directory, summary, _, _ = take
    path = finalize_motion(directory)
    assert path == directory / "motion.npz" and not (directory / "motion.npz.tmp").exists()
    decoded = [decode(r.payload, "4.1") for r in frames_on_disk(directory / PACKETS)]
    with np.load(path) as m:
        names = list(m["performers"])
        assert names == ["Performer1", "Performer2"]
        for k, name in enumerate(names):
            fn = m[f"{name}/frame_number"]
            assert m[f"{name}/positions"].shape == (len(decoded), 51, 3) and m[f"{name}/positions"].dtype == np.float32
            assert m[f"{name}/orientations"].shape == (len(decoded), 51, 4)
            assert m[f"{name}/valid"].shape == (len(decoded), 51) and m[f"{name}/valid"].all()
            assert np.array_equal(fn, np.arange(fn[0], fn[0] + len(fn))) and (m[f"{name}/run"] == 0).all()
            direct = np.stack([f.skeletons[k].bones.position for f in decoded])
            assert np.array_equal(m[f"{name}/positions"], direct)
            assert np.array_equal(m[f"{name}/orientations"], np.stack([f.skeletons[k].bones.orientation for f in decoded]))
            assert len(m[f"{name}/bone_names"]) == 51 and m[f"{name}/parent_ids"][0] <= 0
            assert (m[f"{name}/parent_ids"][1:] > 0).all()
        offsets = m["markers/offsets"]
        assert len(offsets) == len(decoded) + 1 and offsets[-1] == len(m["markers/id"])
        mid = len(decoded) // 2
        got = m["markers/position"][offsets[mid] : offsets[mid + 1]]
        assert np.array_equal(got, decoded[mid].labeled_markers.position)
        assert int(m["truncated_at"]) == -1 and int(m["runs"]) == 1
    again = finalize_motion(directory)  # re-runnable, same result
    with np.load(again) as a, np.load(path) as b:
        assert np.array_equal(a["Performer1/positions"], b["Performer1/positions"])


def test_torn_tail_keeps_everything_before_it(take, tmp_path):
    directory, _, _, _ = take
    torn = tmp_path / "torn"
    shutil.copytree(directory, torn)
    (torn / "motion.npz").unlink(missing_ok=True)
    index = read_index(torn / PACKETS)
    k = len(index.offset) * 2 // 3
    with open(torn / PACKETS, "r+b") as f:
        f.truncate(int(index.offset[k]) + 28 + int(index.length[k]) // 2)  # mid-payload of record k
    before = [r for r in frames_on_disk(torn / PACKETS)]
    assert all(r.offset < index.offset[k] for r in before)
    with np.load(finalize_motion(torn)) as m:
        assert int(m["truncated_at"]) == int(index.offset[k])
        fn = m["Performer1/frame_number"]
        assert len(fn) == len(before) and fn[-1] == int.from_bytes(before[-1].payload[4:8], "little")
