"""Frames forged with Motive's own address and data port: held, found out of sequence, counted, never a restart.

A spoofer on a raw socket can send from Motive's address and data port, so the client's source
check cannot tell its frames apart. Here the loopback server's own data socket sends them
(exactly what a spoofer achieves) between its real frames: frame numbers -2**31, -1, 1,
2**31-1 and 10**6, a frame with tick counters out of range, and a burst of random
frame-shaped datagrams. A real restart (frame numbers start again low and go on) is still one.
"""

from __future__ import annotations

import random
import time

import numpy as np
import pytest

from rig.natnet import MessageId, encode
from rig.natnet.client import NatNetClient
from rig.recorders.mocap import MocapRecorder
from rig.take import finalize_motion, frame_runs

from natnet_server import LoopbackServer

pytestmark = pytest.mark.network

OUTLIERS = (-(2**31), -1, 1, 2**31 - 1, 10**6)
FORGED_SKELETON = 1  # the real performer's id and bones: only the frame number gives it away


@pytest.fixture(params=[False, True], ids=["unicast", "multicast"])
def server(request):
    srv = LoopbackServer(multicast=request.param, fps=240.0).start()
    yield srv
    srv.stop()


def make_client(server, **kwargs):
    return NatNetClient("127.0.0.1", local="127.0.0.1", command_port=server.command_port, **kwargs)


def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.01)
    return predicate()


def spoof(srv: LoopbackServer, data: bytes) -> None:
    """Send from the server's own data socket: Motive's address and data port."""
    if srv.multicast:
        srv.data.sendto(data, (srv.group, srv.data_port))
    else:
        for endpoint in list(srv.clients):
            srv.data.sendto(data, endpoint)


def forged(srv: LoopbackServer, number: int, ticks: int | None = None) -> bytes:
    frame = srv.make_frame()
    frame.frame_number = number
    frame.timestamp = 0.0
    if ticks is not None:
        frame.mid_exposure_ticks = frame.data_received_ticks = frame.transmit_ticks = ticks
    return encode(frame, srv.version)


def random_frames(n: int, seed: int = 3) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        payload = rng.randbytes(rng.randint(0, 600))
        out.append(int(MessageId.FRAME_OF_DATA).to_bytes(2, "little") + len(payload).to_bytes(2, "little") + payload)
    return out


def real_frames(client: NatNetClient, spoofed: set[bytes]):
    """Every frame datagram the client delivered that the server streamed (not one of ours)."""
    client.close()
    return [p for p in client.datagrams() if p.message_id == MessageId.FRAME_OF_DATA and p.data not in spoofed]


def assert_delivered_once(real, client):
    numbers = [p.frame_number for p in real]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), "a real frame lost, repeated or reordered"
    assert client.stats.frames == sum(p.version is not None for p in real)  # frames before server info are not counted


def test_spoofed_outliers_are_out_of_sequence_not_restarts(server):
    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 20)
        sent = [forged(server, n) for n in OUTLIERS] + [forged(server, server.frame_number + 5, ticks=2**64 - 1)]
        for data in sent:
            spoof(server, data)
            time.sleep(0.03)  # real frames in between
        assert wait_for(lambda: client.stats.out_of_sequence >= len(OUTLIERS))
        time.sleep(0.1)
        s = client.stats
        assert (s.restarts, s.dropped_frames, s.late_frames, s.duplicate_frames) == (0, 0, 0, 0)
        assert s.out_of_sequence == len(OUTLIERS)
        assert s.malformed == 1  # the one with tick counters >= 2**63 never reaches the frame tracker
        assert 900 < client.latest()[1].frame_number < 10**5  # never a forged frame
        assert_delivered_once(real_frames(client, set(sent)), client)


def test_a_burst_of_random_frame_shaped_datagrams(server):
    burst = random_frames(500)
    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 20)
        for i, data in enumerate(burst):
            spoof(server, data)
            if i % 50 == 0:
                time.sleep(0.005)
        assert wait_for(lambda: client.stats.malformed + client.stats.out_of_sequence == len(burst))
        time.sleep(0.1)
        s = client.stats
        assert (s.restarts, s.dropped_frames, s.late_frames, s.duplicate_frames) == (0, 0, 0, 0)
        assert s.malformed + s.out_of_sequence == len(burst) and s.out_of_sequence > 10
        assert_delivered_once(real_frames(client, set(burst)), client)


def test_a_real_restart_is_still_one_restart(server):
    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 20)
        spoof(server, forged(server, -1))
        time.sleep(0.05)
        server.frame_number = 3  # Motive started again: low numbers, and they go on
        assert wait_for(lambda: client.stats.restarts >= 1)
        time.sleep(0.05)
        spoof(server, forged(server, 2**31 - 1))
        time.sleep(0.2)
        s = client.stats
        assert s.restarts == 1 and s.out_of_sequence == 2
        assert (s.dropped_frames, s.late_frames, s.duplicate_frames) == (0, 0, 0)
        assert client.latest()[1].frame_number < 500


def test_a_take_with_spoofed_frames_is_one_run_of_the_real_frames(server, tmp_path):
    with make_client(server) as client, MocapRecorder(client) as recorder:
        assert wait_for(lambda: client.stats.frames >= 20)
        recorder.start_take(tmp_path / "mocap")
        time.sleep(0.1)
        sent = [forged(server, n) for n in OUTLIERS]
        for data in sent:
            spoof(server, data)
            time.sleep(0.03)
        time.sleep(0.1)
        assert recorder.status()["out_of_sequence"] == len(OUTLIERS)
        summary = recorder.stop_take()
    assert summary["client_out_of_sequence"] == len(OUTLIERS) and summary["client_dropped_frames"] == 0
    with np.load(finalize_motion(tmp_path / "mocap")) as m:
        assert int(m["runs"]) == 1 and int(m["out_of_sequence"]) == len(OUTLIERS)
        assert len(m["out_of_sequence_offsets"]) == len(OUTLIERS)
        fn = m["Performer1/frame_number"]
        assert np.array_equal(fn, np.arange(fn[0], fn[0] + len(fn))) and (m["Performer1/run"] == 0).all()
        assert np.array_equal(m["markers/frame_number"], fn)
    # the datagrams are on disk as received: the forged ones too (record raw, decode later)
    assert summary["frames"] == len(fn) + len(OUTLIERS)


def test_frame_runs_holds_outliers_and_confirms_restarts():
    ns = np.arange(40, dtype=np.int64) * 4_000_000  # 250 fps
    fn = np.arange(1000, 1040, dtype=np.int64)
    fn[[5, 12, 20]] = [-(2**31), 2**31 - 1, 1]
    runs, keep, starts = frame_runs(fn, ns)
    assert np.flatnonzero(~keep).tolist() == [5, 12, 20] and starts == [] and (runs == 0).all()
    fn[30:] = np.arange(3, 13)  # a real restart
    runs, keep, starts = frame_runs(fn, ns)
    assert starts == [30] and (runs[30:] == 1).all() and (runs[:30] == 0).all() and keep[30:].all()
    fn[36:] = [2**31 - 1, 10, 10**6, 10**6 + 1]  # the last two are held when the take ends: unconfirmed, left out
    runs, keep, starts = frame_runs(fn, ns)
    assert np.flatnonzero(~keep).tolist() == [5, 12, 20, 36, 38, 39] and starts == [30]
