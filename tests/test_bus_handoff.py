"""rig.bus hand-off: take.ready over real ZMQ sockets and the spool a restarted consumer catches up from."""

from __future__ import annotations

import json
import time

import pytest

from rig.bus import BusMessageError, HandoffPublisher, HandoffSubscriber, Spool, TAKE_READY

pytestmark = pytest.mark.network


def _receive(sub, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = sub.receive(timeout=0.05)
        if got is not None:
            return got
    return None


def test_publish_ready_and_catch_up_after_consumer_restart(tmp_path):
    spool = Spool(tmp_path / "spool")
    manifest = {"files": {"mocap.natnet": "ab" * 32}, "state": "ready"}
    with HandoffPublisher(f"ipc://{tmp_path}/handoff", spool=spool) as pub:
        # consumer up: it hears the message live (warm up the connection with a probe take first)
        with HandoffSubscriber(pub.endpoint) as sub:
            got = None
            deadline = time.monotonic() + 3
            while got is None and time.monotonic() < deadline:
                pub.publish_ready(str(tmp_path / "takes" / "probe"), {})
                got = sub.receive(timeout=0.05)
            assert got is not None and got[0] == TAKE_READY
            sub.drain()
            sent = pub.publish_ready(str(tmp_path / "takes" / "s01_t001"), manifest)
            topic, msg = _receive(sub)
            assert (topic, msg["name"], msg["manifest"]) == (TAKE_READY, "s01_t001", manifest)
            assert msg == sent
            spool.ack("probe")
            spool.ack("s01_t001")
        # consumer down: two takes finish meanwhile
        pub.publish_ready(str(tmp_path / "takes" / "s01_t002"), manifest)
        pub.publish_ready(str(tmp_path / "takes" / "s01_t003"), {"state": "recovered"})
        # consumer restarts: nothing arrives on the socket, the spool has both
        with HandoffSubscriber(pub.endpoint) as sub:
            assert sub.receive(timeout=0.1) is None
            restarted = Spool(tmp_path / "spool")
            pending = restarted.pending()
            assert [e["name"] for e in pending] == ["s01_t002", "s01_t003"]
            assert pending[0]["take_path"].endswith("s01_t002") and pending[1]["manifest"] == {"state": "recovered"}
            for entry in pending:
                restarted.ack(entry["name"])
            restarted.ack("s01_t003")  # at-least-once: acknowledging twice is fine
            assert restarted.pending() == []
            assert restarted.acked() == ["probe", "s01_t001", "s01_t002", "s01_t003"]


def test_spool_entries_are_atomic_and_names_validated(tmp_path):
    spool = Spool(tmp_path)
    path = spool.add({"name": "t1", "take_path": "/x/t1", "manifest": {}})
    assert json.loads(path.read_text())["name"] == "t1"
    assert [p.name for p in (tmp_path / "pending").iterdir()] == ["t1.json"]  # no temporary file left
    (tmp_path / "pending" / ".t2.123.tmp").write_text("{half")  # a crash mid-write leaves only this
    (tmp_path / "pending" / "t3.json").write_text("{half")  # and a foreign, broken file is skipped
    assert [e["name"] for e in spool.pending()] == ["t1"]
    for bad in ("../etc", "a b", "", "x" * 129, "take.1", None):
        with pytest.raises(ValueError):
            spool.add({"name": bad})
    with pytest.raises(KeyError):
        spool.ack("never")
    with pytest.raises(ValueError):
        spool.ack("../t1")


def test_publish_ready_validates(tmp_path):
    with HandoffPublisher("tcp://127.0.0.1:*", spool=tmp_path / "spool") as pub:
        with pytest.raises(ValueError):
            pub.publish_ready("/data/takes/bad name", {})
        with pytest.raises(BusMessageError) as info:
            pub.publish_ready("/data/takes/t1", ["not", "a", "dict"])
        assert info.value.field == "manifest"
        assert pub.publish_ready("/data/takes/whatever", {}, name="t9")["name"] == "t9"
        assert [e["name"] for e in pub.spool.pending()] == ["t9"]
