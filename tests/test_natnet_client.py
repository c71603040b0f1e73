"""The NatNet client against a real UDP server on loopback (unicast and multicast)."""

from __future__ import annotations

import time

import pytest

from rig.natnet import FrameOfData, MessageId, Version
from rig.natnet.client import NatNetClient
from rig.natnet.discovery import discover

from natnet_server import LoopbackServer, skeleton_models

pytestmark = pytest.mark.network


def wait_for(predicate, timeout=5.0, step=0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


@pytest.fixture(params=[False, True], ids=["unicast", "multicast"])
def server(request):
    srv = LoopbackServer(multicast=request.param).start()
    yield srv
    srv.stop()


def make_client(server, **kwargs):
    return NatNetClient("127.0.0.1", local="127.0.0.1", command_port=server.command_port, **kwargs)


def test_connects_and_receives_models_and_frames(server):
    with make_client(server) as client:
        assert client.server_info.app_name == "Motive"
        assert client.version == Version(4, 1)
        assert client.multicast is server.multicast
        assert [d.name for d in client.model_definitions.descriptions] == ["Performer1", "Performer1"]
        frames = []
        for packet, frame in client.frames(timeout=2.0):
            frames.append(frame)
            if len(frames) == 20:
                break
        assert len(frames) == 20
        assert all(isinstance(f, FrameOfData) for f in frames)
        numbers = [f.frame_number for f in frames]
        assert numbers == list(range(numbers[0], numbers[0] + 20))
        assert frames[0].skeletons[0].bones.position.shape == (5, 3)
        latest = client.latest()
        assert latest is not None and latest[1].frame_number >= numbers[-1]
        assert client.stats.malformed == 0


def test_unicast_frames_from_the_data_port_reach_the_command_endpoint():
    # Motive answers commands from 1510 and streams unicast frames from 1511 to the endpoint the client
    # connected from: the client reads both on its one socket
    srv = LoopbackServer(multicast=False).start()
    try:
        assert srv.data.getsockname()[1] == srv.data_port != srv.command_port
        with make_client(srv) as client:
            assert not client.multicast
            got = [frame for _, frame in zip(range(30), (f for _, f in client.frames(timeout=2.0)))]
            assert len(got) == 30 and client.stats.malformed == 0
    finally:
        srv.stop()


def test_every_datagram_is_kept_with_its_receive_time(server):
    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 30)
        kinds = set()
        last_ns = 0
        for count, packet in enumerate(client.datagrams(timeout=1.0)):
            kinds.add(packet.message_id)
            assert packet.recv_ns >= last_ns
            last_ns = packet.recv_ns
            assert abs(packet.wall_ns - time.time_ns()) < 10e9
            if count > 40:
                break
        assert {MessageId.SERVER_INFO, MessageId.MODEL_DEF, MessageId.FRAME_OF_DATA} <= kinds


def test_counts_injected_gaps_exactly(server):
    with make_client(server, queue_datagrams=False) as client:
        assert wait_for(lambda: client.stats.frames >= 10)
        for _ in range(3):
            server.skip_next = 5
            time.sleep(0.1)
        server.skip_next = 1
        assert wait_for(lambda: client.stats.dropped_frames >= 16)
        time.sleep(0.2)
        assert client.stats.dropped_frames == 16
        assert client.stats.restarts == 0


def test_follows_a_model_change(server):
    with make_client(server, queue_datagrams=False) as client:
        assert len(client.model_definitions.skeletons[0].bones) == 5
        server.change_models(skeleton_models(n_bones=7, name="Performer2"))
        assert wait_for(lambda: client.model_definitions.skeletons[0].name == "Performer2")
        assert len(client.model_definitions.skeletons[0].bones) == 7
        assert client.stats.model_changes >= 1
        assert wait_for(lambda: client.latest()[1].skeletons[0].bones.position.shape == (7, 3))


def test_recovers_from_a_server_restart(server):
    with make_client(server, queue_datagrams=False, silence_timeout=0.5) as client:
        assert wait_for(lambda: client.stats.frames >= 10)
        server.stop()
        time.sleep(0.3)
        restarted = LoopbackServer(
            multicast=server.multicast, command_port=server.command_port, data_port=server.data_port,
            group=server.group, start_frame=1, app_version=Version(3, 2),
        ).start()
        try:
            assert wait_for(lambda: client.stats.restarts >= 1, timeout=5)
            assert wait_for(lambda: client.latest()[1].frame_number < 500, timeout=5)
            frames_after = client.stats.frames
            assert wait_for(lambda: client.stats.frames > frames_after + 20)
            assert client.server_info.app_version == Version(3, 2)
            assert client.stats.dropped_frames == 0
        finally:
            restarted.stop()


def test_commands_and_their_replies(server):
    with make_client(server, queue_datagrams=False) as client:
        assert client.frame_rate() == pytest.approx(120.0)
        assert client.current_mode() == 0
        assert client.set_record_take_name("Session1_Take01") == 0
        assert client.start_recording() == 0
        assert wait_for(lambda: client.latest() is not None and client.latest()[1].recording)
        assert client.stop_recording() == 0
        assert client.bitstream() == Version(4, 1)
        assert client.get_property("", "Master Rate") == "120.0"
        assert client.set_property("", "Master Rate", 120) == 0
        assert client.subscribe_to_data("Skeleton", "All") == 0
        assert client.live_mode() == 0 and client.edit_mode() == 0
        assert "SetRecordTakeName,Session1_Take01" in server.requests
        with pytest.raises(Exception, match="does not know"):
            client._int_command("NoSuchCommand")


def test_clock_mapping_from_echoes(server):
    with make_client(server, queue_datagrams=False, echo_interval=0.05) as client:
        assert wait_for(lambda: client.clock.estimate() is not None and client.clock.estimate().samples_seen >= 10)
        estimate = client.clock.estimate()
        assert 0 < estimate.uncertainty_ns < 5_000_000
        # The server's ticks count perf_counter_ns from its start: map "now" both ways.
        now = time.perf_counter_ns()
        ticks = 123_456_789_000 + (now - server._t0) * 10_000_000 // 1_000_000_000
        assert abs(client.clock.to_local_ns(ticks) - now) < estimate.uncertainty_ns + 1_000_000
        assert client.clock.to_local_ns(round(client.clock.to_server_ticks(now))) == pytest.approx(now, abs=200)


def test_malformed_datagrams_are_counted_not_fatal(server):
    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 5)
        target = client._command.getsockname()
        server.data.sendto(b"\x07\x00\x10\x00garbage", target)  # a truncated frame from the server's data port
        server.command.sendto(b"\x05\x00", target)  # a truncated model definition from its command port
        server.command.sendto(b"\x63\x00\x00\x00", target)  # an unknown message id
        assert wait_for(lambda: client.stats.malformed >= 3)
        frames = client.stats.frames
        assert wait_for(lambda: client.stats.frames > frames + 5)


def test_datagrams_from_anyone_but_the_server_are_dropped_and_counted(server):
    import socket

    from rig.natnet import encode

    with make_client(server) as client:
        assert wait_for(lambda: client.stats.frames >= 5)
        forged = encode(server.make_frame(), server.version)  # a well-formed frame, from a stranger
        targets = [client._command.getsockname()]
        if server.multicast:
            targets.append((server.group, server.data_port))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            for target in targets:
                for _ in range(50):
                    s.sendto(forged, target)
                s.sendto(b"\x03\x00\x04\x00\x00\x00\x00\x00", target)  # a "response"
        # a frame from the server's command port is not one of its frames either
        server.command.sendto(forged, client._command.getsockname())
        assert wait_for(lambda: client.stats.foreign >= 51 * len(targets) + 1), client.stats
        assert client.stats.malformed == 0 and client.stats.restarts == 0 and client.stats.duplicate_frames == 0
        frames = client.stats.frames
        assert wait_for(lambda: client.stats.frames > frames + 5)


def test_discovery_by_broadcast():
    import socket
    srv = LoopbackServer(multicast=True)
    # Discovery needs a server that listens on every address (broadcasts are not sent to 127.0.0.1).
    srv.start()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("0.0.0.0", 0))
    port = listener.getsockname()[1]
    import threading
    from rig.natnet import decode, encode

    def answer():
        listener.settimeout(2)
        try:
            data, source = listener.recvfrom(70000)
        except TimeoutError:
            return
        decode(data)
        listener.sendto(encode(srv.server_info()), source)

    t = threading.Thread(target=answer)
    t.start()
    try:
        found = discover(0.5, broadcast="127.255.255.255", port=port)
    finally:
        t.join()
        listener.close()
        srv.stop()
    assert [info.app_name for _, info in found] == ["Motive"]
