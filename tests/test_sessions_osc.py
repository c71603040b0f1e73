"""sessions.osc: cues out and remote control in, over real UDP sockets on loopback with python-osc at the other end."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

import pytest
from pythonosc import osc_server, udp_client
from pythonosc.dispatcher import Dispatcher

from sessions.osc import COMMANDS, CueSender, OscError, RemoteControl, parse_osc_target

pytestmark = pytest.mark.network

DEADLINE = 5.0


def wait_for(condition: Callable[[], bool], timeout: float = DEADLINE) -> bool:
    """Poll ``condition`` every few milliseconds until it holds or ``timeout`` passes."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


class Receiver:
    """A real python-osc UDP server on loopback that records every message it gets."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, tuple]] = []
        self._lock = threading.Lock()
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(self._record)
        self.server = osc_server.ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = self.server.server_address[1]
        self.url = f"osc.udp://127.0.0.1:{self.port}"
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()

    def _record(self, address: str, *args) -> None:
        with self._lock:
            self.messages.append((address, args))

    def got(self, n: int) -> list[tuple[str, tuple]]:
        assert wait_for(lambda: len(self.messages) >= n), f"expected {n} messages, got {self.messages}"
        time.sleep(0.02)  # a short grace so that a surplus message would show up too
        with self._lock:
            return list(self.messages)

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=DEADLINE)


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


@pytest.fixture
def receivers():
    rs = [Receiver(), Receiver()]
    yield rs
    for r in rs:
        r.close()


def free_udp_port() -> int:
    """A loopback UDP port that nothing listens on (bound, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# parse_osc_target


@pytest.mark.parametrize(
    "text, expected",
    [
        ("osc.udp://127.0.0.1:9000", ("127.0.0.1", 9000)),
        ("osc.udp://127.0.0.1:9000/", ("127.0.0.1", 9000)),
        ("127.0.0.1:9000", ("127.0.0.1", 9000)),
        ("video-pc.lab:7770", ("video-pc.lab", 7770)),
        ("osc.udp://[::1]:9000", ("::1", 9000)),
        ("[::1]:57120", ("::1", 57120)),
    ],
)
def test_parse_osc_target(text, expected):
    assert parse_osc_target(text) == expected


@pytest.mark.parametrize(
    "text, why",
    [
        ("127.0.0.1", "no port"),
        ("osc.udp://127.0.0.1", "no port"),
        (":9000", "no host"),
        ("host:0", "out of range"),
        ("host:65536", "not a number"),
        ("host:port", "not a number"),
        ("osc.tcp://127.0.0.1:9000", "not supported"),
        ("http://127.0.0.1:9000", "not supported"),
        ("osc.udp://127.0.0.1:9000/rig", "no path"),
        ("::1:9000", "not a number"),
    ],
)
def test_parse_osc_target_rejects_with_the_text(text, why):
    with pytest.raises(OscError) as info:
        parse_osc_target(text)
    assert repr(text) in str(info.value) and why in str(info.value)
    assert isinstance(info.value, ValueError)


# CueSender


def test_every_cue_arrives_with_its_address_and_arguments_in_order(receiver):
    with CueSender([receiver.url]) as cues:
        cues.session_event("started", "s01")
        cues.take_started("s01", "t001", "free_conversation", "talk")
        cues.video_play("clip07.mp4", "retell")
        cues.video_stop("clip07.mp4")
        cues.take_stopped("s01", "t001", "stopped")
        cues.session_event("ended", "s01", "all steps done")
        cues.send("/rig/clap", 3, 0.5, True, "x")
    expected = [
        ("/rig/session/started", ("s01", "")),
        ("/rig/take/start", ("s01", "t001", "free_conversation", "talk")),
        ("/rig/video/play", ("clip07.mp4", "retell")),
        ("/rig/video/stop", ("clip07.mp4",)),
        ("/rig/take/stop", ("s01", "t001", "stopped")),
        ("/rig/session/ended", ("s01", "all steps done")),
        ("/rig/clap", (3, 0.5, True, "x")),
    ]
    assert receiver.got(len(expected)) == expected
    assert cues.sent == len(expected) and cues.errors == 0
    assert [(address, args) for _, address, args in cues.log] == expected
    times = [t for t, _, _ in cues.log]
    assert times == sorted(times) and abs(times[-1] - time.time()) < 60


def test_prefix(receiver):
    with CueSender([f"127.0.0.1:{receiver.port}"], prefix="/lab/rig2") as cues:
        cues.take_started("s01", "t002", "retell", "watch")
        cues.session_event("paused", "s01", "participant break")
    assert receiver.got(2) == [
        ("/lab/rig2/take/start", ("s01", "t002", "retell", "watch")),
        ("/lab/rig2/session/paused", ("s01", "participant break")),
    ]


def test_two_targets_both_receive(receivers):
    with CueSender([r.url for r in receivers]) as cues:
        for k in range(5):
            cues.video_play(f"clip{k}.mp4", "retell")
    expected = [("/rig/video/play", (f"clip{k}.mp4", "retell")) for k in range(5)]
    for r in receivers:
        assert r.got(5) == expected
    assert cues.sent == 5 and cues.errors == 0


def test_no_targets_sends_nothing_but_counts_and_logs():
    with CueSender() as cues:
        cues.take_started("s01", "t001", "free", "talk")
        cues.video_stop("v.mp4")
    assert cues.sent == 2 and cues.errors == 0 and [a for _, a, _ in cues.log] == ["/rig/take/start", "/rig/video/stop"]


def test_a_closed_port_does_not_raise(receiver):
    dead = free_udp_port()
    with CueSender([f"127.0.0.1:{dead}", receiver.url]) as cues:
        for k in range(3):  # the ICMP port unreachable of the first must not break the later ones
            cues.take_started("s01", f"t00{k}", "free", "talk")
    assert cues.sent == 3
    assert receiver.got(3) == [("/rig/take/start", ("s01", f"t00{k}", "free", "talk")) for k in range(3)]


def test_a_send_error_is_logged_and_counted_not_raised(receiver, monkeypatch, caplog):
    dead = free_udp_port()
    real_send = udp_client.UDPClient.send

    def failing_send(self, content):
        if self._port == dead:
            raise OSError(101, "Network is unreachable")
        real_send(self, content)

    monkeypatch.setattr(udp_client.UDPClient, "send", failing_send)
    caplog.set_level(logging.WARNING, logger="sessions.osc")
    with CueSender([f"127.0.0.1:{dead}", receiver.url]) as cues:
        cues.video_play("clip.mp4", "retell")
        cues.video_stop("clip.mp4")
    assert cues.sent == 2 and cues.errors == 2
    assert receiver.got(2) == [("/rig/video/play", ("clip.mp4", "retell")), ("/rig/video/stop", ("clip.mp4",))]
    assert sum("Network is unreachable" in r.getMessage() and str(dead) in r.getMessage() for r in caplog.records) == 2


def test_send_after_close_counts_an_error():
    cues = CueSender([f"127.0.0.1:{free_udp_port()}"])
    cues.close()
    cues.close()  # idempotent
    cues.video_stop("v.mp4")
    assert cues.sent == 1 and cues.errors == 1


@pytest.mark.parametrize("event", ["Started", "take-start", "", "a/b", "start*"])
def test_session_event_name_is_validated(event):
    with CueSender() as cues, pytest.raises(OscError, match="session event"):
        cues.session_event(event, "s01")
    assert cues.sent == 0


@pytest.mark.parametrize("address", ["rig/take", "/rig/take start", "/rig/*", "/rig//x", "/", ""])
def test_bad_addresses_raise_before_sending(address):
    with CueSender() as cues, pytest.raises(OscError, match="OSC address"):
        cues.send(address, "x")
    assert cues.sent == 0


def test_unencodable_argument_raises_before_sending():
    with CueSender() as cues, pytest.raises(OscError, match="cannot encode"):
        cues.send("/rig/x", object())
    assert cues.sent == 0 and cues.log == []


def test_bad_target_raises_at_construction():
    with pytest.raises(OscError, match="'nowhere'"):
        CueSender(["nowhere"])
    with pytest.raises(OscError, match="cannot resolve"):
        CueSender(["no-such-host.invalid:9000"])
    with pytest.raises(OscError, match="OSC address"):
        CueSender(prefix="rig")


# RemoteControl


class Commands:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple]] = []

    def __call__(self, command: str, args: tuple) -> None:
        self.calls.append((command, args))


def client_for(remote: RemoteControl) -> udp_client.SimpleUDPClient:
    return udp_client.SimpleUDPClient("127.0.0.1", remote.address[1])


def test_commands_from_a_python_osc_client_reach_on_command():
    commands = Commands()
    with RemoteControl(commands) as remote:
        assert remote.address[0] == "127.0.0.1" and remote.address[1] > 0 and remote.running
        with client_for(remote) as client:
            client.send_message("/rig/next", [])
            client.send_message("/rig/mark", "laughs at 12:03")
            client.send_message("/rig/stop", [])
            client.send_message("/rig/skip", [])
            client.send_message("/rig/redo", [])
            client.send_message("/rig/abort", [])
            client.send_message("/rig/mark", [])
            assert wait_for(lambda: len(commands.calls) == 7)
    assert commands.calls == [
        ("next", ()),
        ("mark", ("laughs at 12:03",)),
        ("stop", ()),
        ("skip", ()),
        ("redo", ()),
        ("abort", ()),
        ("mark", ("",)),
    ]
    assert {c for c, _ in commands.calls} == set(COMMANDS)
    assert remote.received == 7 and remote.rejected == 0 and not remote.running


def test_tablet_buttons_fire_on_press_not_on_release():
    commands = Commands()
    with RemoteControl(commands) as remote, client_for(remote) as client:
        client.send_message("/rig/next", 1.0)  # TouchOSC button press
        client.send_message("/rig/next", 0.0)  # ... and its release
        client.send_message("/rig/stop", 1)
        client.send_message("/rig/stop", 0)
        assert wait_for(lambda: remote.received + remote.ignored == 4)
    assert commands.calls == [("next", ()), ("stop", ())]
    assert remote.received == 2 and remote.ignored == 2 and remote.rejected == 0


def test_unknown_addresses_and_bad_arguments_are_rejected_and_counted(caplog):
    caplog.set_level(logging.INFO, logger="sessions.osc")
    commands = Commands()
    with RemoteControl(commands) as remote, client_for(remote) as client:
        client.send_message("/rig/launch", [])  # unknown command under the prefix
        client.send_message("/rig/mark", 42)  # mark's argument must be text
        client.send_message("/rig/mark", ["a", "b"])  # one text only
        client.send_message("/rig/next", "now")  # not a button value
        client.send_message("/rig/*", [])  # a pattern must not fire every command
        client.send_message("/other/next", [])  # outside the prefix
        client.send_message("/rig", [])
        client.send_message("/rig/next", [])  # still serving after all that
        assert wait_for(lambda: remote.rejected == 7 and remote.received == 1)
    assert commands.calls == [("next", ())]
    text = caplog.text
    assert "/rig/launch" in text and "/rig/mark (42,)" in text and "rejected" in text


def test_datagrams_that_are_not_osc_are_rejected():
    commands = Commands()
    with RemoteControl(commands) as remote, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"hello", remote.address)
        raw.sendto(b"/rig/next\x00\x00\x00,s\x00", remote.address)  # truncated: a string argument is missing
        assert wait_for(lambda: remote.rejected == 2)
    assert commands.calls == [] and remote.received == 0


def _nested_bundle(depth: int) -> bytes:
    """``depth`` bundles, each holding the next, the innermost holding /rig/next (OSC 1.0 bundle layout)."""
    inner = b"/rig/next\x00\x00\x00,\x00\x00\x00"
    for _ in range(depth):
        inner = b"#bundle\x00" + (1).to_bytes(8, "big") + len(inner).to_bytes(4, "big") + inner
    return inner


def test_a_deeply_nested_bundle_is_rejected_and_the_server_keeps_serving():
    commands = Commands()
    deep = _nested_bundle(400)
    assert len(deep) < 9000  # one datagram, as it came from the network
    with RemoteControl(commands) as remote, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(deep, remote.address)
        raw.sendto(_nested_bundle(2), remote.address)  # a bundle in a bundle is fine
        assert wait_for(lambda: remote.rejected == 1 and len(commands.calls) == 1)
        with client_for(remote) as client:
            client.send_message("/rig/abort", [])  # still serving
            assert wait_for(lambda: commands.calls[-1] == ("abort", ()))
        assert remote.running
    assert commands.calls == [("next", ()), ("abort", ())]


@pytest.mark.parametrize("size", [-4, 0, 2**31 - 1, 6])
def test_a_bundle_element_size_that_does_not_frame_its_bytes_is_rejected(size):
    # python-osc steps by the element sizes unchecked: -4 stepped back onto itself and held the server
    # thread in a loop for ever (the hostile campaign's "bundle element size negative").
    message = b"/rig/next\x00\x00\x00,\x00\x00\x00"
    bad = b"#bundle\x00" + (1).to_bytes(8, "big") + size.to_bytes(4, "big", signed=True) + message
    commands = Commands()
    with RemoteControl(commands) as remote, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(bad, remote.address)
        raw.sendto(_nested_bundle(1), remote.address)
        assert wait_for(lambda: remote.rejected == 1 and len(commands.calls) == 1)
        raw.sendto(b"#bundle\x00" + (1).to_bytes(8, "big"), remote.address)  # an empty bundle is well-formed
        raw.sendto(_nested_bundle(3), remote.address)
        assert wait_for(lambda: len(commands.calls) == 2) and remote.running and remote.rejected == 1
    assert commands.calls == [("next", ()), ("next", ())]


def test_an_exception_in_on_command_is_logged_not_fatal(caplog):
    calls = []

    def on_command(command, args):
        calls.append(command)
        if command == "stop":
            raise RuntimeError("runner not in a take")

    caplog.set_level(logging.ERROR, logger="sessions.osc")
    with RemoteControl(on_command) as remote, client_for(remote) as client:
        client.send_message("/rig/stop", [])
        assert wait_for(lambda: len(calls) == 1)
        client.send_message("/rig/next", [])
        assert wait_for(lambda: len(calls) == 2)
    assert calls == ["stop", "next"] and remote.received == 2
    assert "runner not in a take" in caplog.text


def test_custom_prefix_and_explicit_port():
    commands = Commands()
    port = free_udp_port()
    with RemoteControl(commands, port=port, prefix="/lab/a") as remote, client_for(remote) as client:
        assert remote.address == ("127.0.0.1", port)
        client.send_message("/rig/next", [])
        client.send_message("/lab/a/next", [])
        assert wait_for(lambda: remote.received == 1 and remote.rejected == 1)
    assert commands.calls == [("next", ())]


def test_non_loopback_bind_needs_allow_remote():
    for host in ("0.0.0.0", ""):
        with pytest.raises(OscError, match="no authentication"):
            RemoteControl(Commands(), host=host)


def test_allowed_senders_filter_other_addresses(caplog):
    caplog.set_level(logging.WARNING, logger="sessions.osc")
    commands = Commands()
    with RemoteControl(commands, host="0.0.0.0", allow_remote=True, allowed_senders=("10.9.9.9",)) as remote:
        assert remote.address[0] == "0.0.0.0"
        with client_for(remote) as client:  # from 127.0.0.1, not the allowed tablet
            client.send_message("/rig/abort", [])
            client.send_message("/rig/next", [])
            assert wait_for(lambda: remote.rejected == 2)
    assert commands.calls == [] and remote.received == 0
    assert "allowed_senders" in caplog.text


def test_allowed_senders_accept_the_listed_address():
    commands = Commands()
    with RemoteControl(commands, host="0.0.0.0", allow_remote=True, allowed_senders=("127.0.0.1",)) as remote:
        with client_for(remote) as client:
            client.send_message("/rig/next", [])
            assert wait_for(lambda: remote.received == 1)
    assert commands.calls == [("next", ())] and remote.rejected == 0


def test_bad_arguments_raise():
    with pytest.raises(OscError, match="'tablet'"):
        RemoteControl(Commands(), allowed_senders=("tablet",))
    with pytest.raises(OscError, match="port"):
        RemoteControl(Commands(), port=70000)
    with pytest.raises(OscError, match="OSC address"):
        RemoteControl(Commands(), prefix="/rig/")


def test_close_is_idempotent_and_works_unstarted():
    remote = RemoteControl(Commands())
    remote.close()  # never started: must not wait for a serve loop
    remote.close()
    started = RemoteControl(Commands()).start()
    assert started.start() is started and started.running
    started.close()
    started.close()
    assert not started.running
    with pytest.raises(OscError, match="closed"):
        started.start()


def test_close_from_inside_on_command():
    holder: dict = {}

    def on_command(command, args):
        holder["remote"].close()

    remote = holder["remote"] = RemoteControl(on_command).start()
    with client_for(remote) as client:
        client.send_message("/rig/abort", [])
        assert wait_for(lambda: not remote._thread.is_alive())
    assert remote.received == 1


def test_unknown_type_tags_and_non_finite_button_values_are_rejected():
    # python-osc drops type tags it does not know (",Z" read as no argument: /rig/next fired), and a NaN
    # or infinite "button value" is not the press of a button (the hostile campaign's findings).
    import struct

    commands = Commands()
    with RemoteControl(commands) as remote, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"/rig/next\x00\x00\x00,Z\x00\x00\x00\x00\x00\x00", remote.address)
        raw.sendto(b"/rig/next\x00\x00\x00,f\x00\x00" + struct.pack(">f", float("nan")), remote.address)
        raw.sendto(b"/rig/next\x00\x00\x00,f\x00\x00" + struct.pack(">f", float("inf")), remote.address)
        raw.sendto(b"/rig/next\x00\x00\x00,f\x00\x00" + struct.pack(">f", 1.0), remote.address)
        assert wait_for(lambda: remote.rejected == 3 and len(commands.calls) == 1)
    assert commands.calls == [("next", ())]
