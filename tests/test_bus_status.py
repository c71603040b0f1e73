"""rig.bus status PUB/SUB, endpoints and the loopback-only rule, over real ZMQ sockets."""

from __future__ import annotations

import time

import pytest
import zmq

from rig.bus import (
    BusMessageError,
    ControlServer,
    Endpoints,
    InsecureEndpointError,
    RateLimiter,
    StatusPublisher,
    StatusSubscriber,
    is_loopback,
)
from rig.bus.handoff import HandoffPublisher

pytestmark = pytest.mark.network


def _publish_until_received(pub, sub, topic, payload, timeout=3.0):
    """Publish until the subscriber hears it (a SUB misses what was sent before it joined)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(topic, payload)
        got = sub.receive(timeout=0.05)
        if got is not None:
            return got
    raise AssertionError(f"{topic} never arrived")


@pytest.mark.parametrize("kind", ["tcp", "ipc"])
def test_pub_sub_topics_and_latest(kind, tmp_path):
    endpoint = "tcp://127.0.0.1:*" if kind == "tcp" else f"ipc://{tmp_path}/status"
    with StatusPublisher(endpoint) as pub, StatusSubscriber(pub.endpoint) as every, \
            StatusSubscriber(pub.endpoint, topics=("status.audio",)) as audio_only:
        topic, msg = _publish_until_received(pub, every, "status.mocap", {"fps": 360.0, "dropped": 0})
        assert topic == "status.mocap" and msg["fps"] == 360.0
        assert isinstance(msg["t_wall_ns"], int) and isinstance(msg["t_mono_ns"], int) and isinstance(msg["seq"], int)
        _publish_until_received(pub, audio_only, "status.audio", {"peak_dbfs": [-12.0, -30.5, None]})
        every.drain()
        sent = pub.publish("status.pulse", {"rate_hz": 1.0, "locked": True})
        time.sleep(0.05)
        every.drain()
        latest = every.latest()
        assert set(latest) >= {"status.mocap", "status.audio", "status.pulse"}
        assert latest["status.pulse"] == sent
        # the audio-only subscriber never sees other topics
        while (got := audio_only.receive(timeout=0.05)) is not None:
            assert got[0] == "status.audio"
        assert set(audio_only.latest()) == {"status.audio"}


def test_seq_counts_per_topic():
    with StatusPublisher("tcp://127.0.0.1:*") as pub:
        assert [pub.publish("status.mocap", {})["seq"] for _ in range(3)] == [0, 1, 2]
        assert pub.publish("status.audio", {})["seq"] == 0


def test_publish_rejects_bad_messages():
    with StatusPublisher("tcp://127.0.0.1:*") as pub:
        for topic in ("take.ready", "mocap", "status.Mocap", "status."):
            with pytest.raises(BusMessageError) as info:
                pub.publish(topic, {})
            assert info.value.field == "topic"
        with pytest.raises(BusMessageError, match="seq"):
            pub.publish("status.mocap", {"seq": 3})
        with pytest.raises(BusMessageError) as info:
            pub.publish("status.mocap", {"latency_ms": float("nan")})
        assert info.value.field == "payload"
        assert pub.publish("status.mocap", {})["seq"] == 0  # failed publishes did not use a number


def test_subscriber_skips_malformed_messages():
    ctx = zmq.Context()
    raw = ctx.socket(zmq.PUB)
    raw.linger = 0
    port = raw.bind_to_random_port("tcp://127.0.0.1")
    try:
        with StatusSubscriber(f"tcp://127.0.0.1:{port}") as sub:
            deadline = time.monotonic() + 3
            got = None
            while got is None and time.monotonic() < deadline:
                raw.send_multipart([b"status.mocap", b"not json"])
                raw.send_multipart([b"status.mocap"])
                raw.send_multipart([b"status.mocap", b'{"fps": 90}'])
                got = sub.receive(timeout=0.05)
            assert got == ("status.mocap", {"fps": 90})
            assert sub.malformed >= 2
    finally:
        raw.close()
        ctx.term()


def test_rate_limiter_steady_period_without_bursts():
    now = [0.0]
    limiter = RateLimiter(4.0, clock=lambda: now[0])
    fired = []
    for i in range(100):  # 1 s in 10 ms steps
        now[0] = i * 0.01
        if limiter.ready():
            fired.append(round(now[0], 2))
    assert fired == [0.0, 0.25, 0.5, 0.75]
    now[0] = 5.0  # long stall: one slot, not a burst
    assert limiter.ready() and not limiter.ready()
    with pytest.raises(ValueError):
        RateLimiter(0)


def test_endpoints_and_loopback():
    ep = Endpoints()
    assert (ep.control, ep.status, ep.handoff) == ("tcp://127.0.0.1:5700", "tcp://127.0.0.1:5701", "tcp://127.0.0.1:5702")
    assert ep.is_loopback() and Endpoints.ipc("/tmp/rig").control == "ipc:///tmp/rig/control"
    for url in ("tcp://127.0.0.1:5700", "tcp://127.0.0.2:1", "tcp://localhost:5700", "tcp://[::1]:5700", "ipc:///tmp/x", "inproc://x",
                "tcp://127.0.0.1:*"):
        assert is_loopback(url), url
    for url in ("tcp://0.0.0.0:5700", "tcp://*:5700", "tcp://192.168.1.20:5700", "tcp://eth0:5700", "tcp://[::]:5700",
                "tcp://rig-audio.local:5700"):
        assert not is_loopback(url), url
    for bad in ("127.0.0.1:5700", "udp://127.0.0.1:5700", "tcp://127.0.0.1", "tcp://"):
        with pytest.raises(ValueError):
            is_loopback(bad)
    with pytest.raises(ValueError, match="status"):
        Endpoints(status="http://x")


@pytest.mark.parametrize("url", ["tcp://0.0.0.0:*", "tcp://*:*"])
def test_non_loopback_bind_refused_without_curve(url):
    with pytest.raises(InsecureEndpointError, match="CURVE"):
        ControlServer(url, {})
    with pytest.raises(InsecureEndpointError):
        StatusPublisher(url)
    with pytest.raises(InsecureEndpointError):
        HandoffPublisher(url)
