"""The simulated Motive on real sockets: our client in every version, an independent client, faults."""

from __future__ import annotations

import socket
import time

import pytest

from rig.natnet import FrameOfData, MessageId, Version
from rig.natnet.client import NatNetClient
from rig.sim.faults import FaultPlan
from rig.sim.motive import MotiveConfig, SimMotive, smpte
from rig.sim.timeline import HostClock, Timeline

from natnet_server import free_udp_port
from sim_scene import TinyScene

pytestmark = pytest.mark.network
VERSIONS = ["3.0", "3.1", "4.0", "4.1", "4.2"]
_groups = iter(range(10, 250))


def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def start_motive(version="4.1", multicast=False, fps=120.0, faults="", truth=None, **config):
    timeline = Timeline(fps=fps)
    plan = FaultPlan.parse(faults)
    cfg = MotiveConfig(natnet_version=version, fps=fps, multicast=multicast, command_port=0, data_port=free_udp_port(),
                       multicast_group=f"239.255.43.{next(_groups)}", **config)
    motive = SimMotive(cfg, TinyScene(), HostClock(timeline.sample_rate), timeline, plan.network, truth)
    for t in plan.restart_at:
        motive.schedule_restart(t)
    for t in plan.models_at:
        motive.schedule_model_change(t)
    return motive.start()


def latest(client) -> FrameOfData | None:
    newest = client.latest()
    return None if newest is None else newest[1]


def client_for(motive, **kwargs):
    return NatNetClient("127.0.0.1", command_port=motive.command_port, **kwargs)


@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
@pytest.mark.parametrize("version", VERSIONS)
def test_our_client_in_every_version(version, multicast):
    motive = start_motive(version, multicast)
    try:
        with client_for(motive) as client:
            assert client.version == Version.parse(version)
            assert client.multicast is multicast
            assert client.model_definitions.skeletons[0].name == "Tiny"
            got = []
            for _packet, frame in client.frames(timeout=2.0):
                got.append(frame)
                if len(got) == 30:
                    break
            numbers = [f.frame_number for f in got]
            assert numbers == list(range(numbers[0], numbers[0] + 30))
            f = got[-1]
            assert f.mid_exposure_ticks < f.data_received_ticks < f.transmit_ticks
            assert f.timestamp == pytest.approx(f.frame_number / 120.0)
            assert f.skeletons[0].bones.position.shape == (4, 3)
            assert client.stats.malformed == 0 and client.stats.dropped_frames == 0
    finally:
        motive.stop()


def test_frame_timing_and_timecode():
    motive = start_motive("4.1", fps=120.0)
    try:
        with client_for(motive) as client:
            frames = [f for _, f in zip(range(240), (fr for _, fr in client.frames(timeout=2.0)))]
    finally:
        motive.stop()
    freq = motive.config.clock_frequency
    mids = [f.mid_exposure_ticks for f in frames]
    periods = [(b - a) / freq for a, b in zip(mids, mids[1:])]
    assert all(abs(p - 1 / 120) < 2e-6 for p in periods)  # exposures are on the genlock grid
    latency = [(f.transmit_ticks - f.mid_exposure_ticks) / freq for f in frames]
    assert 0.0055 <= min(latency)  # exposure → transmit is never shorter than the camera pipeline
    # 120 fps on 30 fps timecode: 4 subframes per timecode frame
    subframes = [f.timecode_subframe for f in frames]
    assert set(subframes) == {0, 1, 2, 3}
    first = frames[0]
    assert first.timecode_string.startswith("10:00:")


def test_smpte_drop_frame():
    assert smpte(0, 30, True) == (0, 0, 0, 0)
    assert smpte(1800, 30, True) == (0, 1, 0, 2)  # 00:01:00;02 — frames 0 and 1 are dropped
    assert smpte(17982, 30, True) == (0, 10, 0, 0)  # ten minutes keep their frames
    assert smpte(30 * 3600, 30, False) == (1, 0, 0, 0)


def test_commands_recording_flag_and_frame_rate():
    motive = start_motive("4.1")
    try:
        with client_for(motive, queue_datagrams=False) as client:
            assert client.frame_rate() == pytest.approx(120.0)
            assert client.set_record_take_name("S01_T01") == 0 and motive.take_name == "S01_T01"
            assert client.start_recording() == 0
            assert wait_for(lambda: latest(client) is not None and latest(client).recording)
            assert client.current_mode() == 1
            assert client.stop_recording() == 0
            assert wait_for(lambda: not latest(client).recording)
            assert client.edit_mode() == 0 and wait_for(lambda: latest(client).edit_mode)
            assert client.live_mode() == 0
            assert client.get_property("", "Master Rate") == "120"
            assert client.set_property("", "Master Rate", 240) == 0
            assert client.frame_rate() == pytest.approx(240.0)
            assert wait_for(lambda: client.stats.fps > 200, timeout=4)
            assert client.set_property("", "Master Rate", 1000) == 1
            assert client.subscribe_to_data("Skeleton", "All") == 0
            assert client.bitstream() == Version(4, 1)
    finally:
        motive.stop()


def test_unicast_bitstream_switch():
    motive = start_motive("4.2", multicast=False)
    try:
        with client_for(motive, bitstream="3.0", queue_datagrams=False) as client:
            assert client.version == Version(3, 0)
            assert client.bitstream() == Version(3, 0)
            assert wait_for(lambda: latest(client) is not None and latest(client).precision_timestamp_secs is None)
            assert client.stats.malformed == 0
    finally:
        motive.stop()


def test_unicast_client_dropped_after_keepalive_timeout():
    motive = start_motive("4.1", keepalive_timeout_s=0.5)
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(1.0)
        sock.sendto(b"\x00\x00\x05\x00Ping\x00", ("127.0.0.1", motive.command_port))  # a 2.x-style connect
        assert MessageId(sock.recvfrom(70000)[0][0]) == MessageId.SERVER_INFO
        assert sock.recvfrom(70000)[0][0] == MessageId.FRAME_OF_DATA
        assert wait_for(lambda: not motive.clients, timeout=2.0)
        sock.settimeout(0.3)
        while True:  # drain what was in flight, then silence
            try:
                sock.recvfrom(70000)
            except TimeoutError:
                break
        with pytest.raises(TimeoutError):
            sock.recvfrom(70000)
        sock.close()
    finally:
        motive.stop()


def test_connect_variants_and_garbage():
    motive = start_motive("4.1", multicast=True)
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(1.0)
        variants = [b"\x00\x00\x00\x00", b"\x00\x00\x05\x00Ping\x00", b"\x00\x00\x08\x01" + b"NatNetLib".ljust(256, b"\0") + bytes([3, 0, 0, 0, 3, 0, 0, 0]),
                    b"\x0e\x00\x00\x00", b"\x00\x00\x00\x00\x00"]
        for packet in variants:
            sock.sendto(packet, ("127.0.0.1", motive.command_port))
            reply = sock.recvfrom(70000)[0]
            assert reply[0] == MessageId.SERVER_INFO and len(reply) == 4 + 279
        for junk in (b"", b"\x05", b"\x07\x00\xff\xff", b"\xff\xff\x00\x00", bytes(range(256)) * 4):
            sock.sendto(junk, ("127.0.0.1", motive.command_port))
        sock.sendto(b"\x02\x00\x0c\x00TestRequest\x00", ("127.0.0.1", motive.command_port))
        reply = sock.recvfrom(70000)[0]
        assert reply[0] == MessageId.UNRECOGNIZED_REQUEST and len(reply) == 4 + 264
        assert wait_for(lambda: motive.stats.bad_requests >= 4)
        sock.close()
    finally:
        motive.stop()


@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
def test_independent_client_from_the_package_index(multicast):
    """TimSchneider42's ``natnet`` (PyPI) connects to the sim and decodes its stream."""
    natnet = pytest.importorskip("natnet")
    motive = start_motive("4.1", multicast=multicast)
    frames, descriptions = [], []
    try:
        client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                     multicast_address=motive.config.multicast_group, command_port=motive.command_port,
                                     data_port=motive.config.data_port, use_multicast=multicast)
        client.on_data_frame_received_event.handlers.append(frames.append)
        client.on_data_description_received_event.handlers.append(descriptions.append)
        with client:
            assert client.server_info.nat_net_protocol_version.major == 4
            client.request_modeldef()
            deadline = time.monotonic() + 5
            while (len(frames) < 20 or not descriptions) and time.monotonic() < deadline:
                client.update_sync()
                time.sleep(0.005)
    finally:
        motive.stop()
    assert len(frames) >= 20 and descriptions
    frame = frames[-1]
    numbers = [f.prefix.frame_number for f in frames]
    assert numbers == sorted(numbers)
    assert len(frame.skeletons[0].rigid_bodies) == 4
    skeleton_names = [s.name for s in descriptions[-1].skeletons]
    assert skeleton_names == ["Tiny"]


def test_faults_are_observable_by_the_client():
    motive = start_motive("4.1", faults="loss=0.05,burst=0.02:5,dup=0.02,reorder=0.02,truncate=0.01,jitter=2ms,restart@2.5,models@1.0", seed=3)
    try:
        with client_for(motive, queue_datagrams=False, silence_timeout=0.5) as client:
            assert wait_for(lambda: client.stats.restarts >= 1, timeout=6)
            assert wait_for(lambda: client.stats.frames > 400, timeout=6)
            s = client.stats
            assert s.dropped_frames > 0 and s.duplicate_frames > 0 and s.late_frames > 0 and s.malformed > 0
            assert s.model_changes >= 1
            assert [d.name for d in client.model_definitions.rigid_bodies] == ["Prop1"]
    finally:
        motive.stop()


@pytest.mark.parametrize("fps, drop", [(89.91, True), (120.0, False), (100.0, False)])
def test_sim_timecode_decodes_to_consecutive_mocap_frames(fps, drop):
    """The sim's SMPTE labels, read back with rig.pulse.timecode, count every mocap frame once."""
    import numpy as np

    from rig.pulse.timecode import mocap_frame_index

    timeline = Timeline(fps=fps)
    motive = SimMotive(MotiveConfig(fps=fps, command_port=0), TinyScene(), HostClock(), timeline)
    assert motive._tc_drop is drop
    k = np.r_[np.arange(0, 500), np.arange(int(fps * 59.5), int(fps * 61)), np.arange(int(fps * 599), int(fps * 601))]
    labels = [motive._timecode(int(i)) for i in k]
    index = mocap_frame_index(np.array([t for t, _ in labels], np.uint32), np.array([s for _, s in labels]),
                              fps=fps, tc_rate=motive._tc_rate, drop_frame=drop)
    assert np.array_equal(index - index[0], k - k[0])
    assert labels[0][0] >> 24 == 10  # the configured start, 10:00:00:00
