"""rig.handoff.TakeConsumer over real ZMQ (loopback TCP) and a real spool directory.

The publisher is the coordinator's (:class:`rig.bus.handoff.HandoffPublisher` with a spool under
``<root>/spool``); takes are named ``<session>-<take>`` as the coordinator names them.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from rig.bus import HandoffPublisher, Spool
from rig.handoff import TakeConsumer
from rig.take.aligned import TakeNotReadyError
from rig.take import create_take

pytestmark = pytest.mark.network

SUBSCRIPTION_S = 0.5  # PUB/SUB: let the consumer's subscription reach the publisher before sending live


def _publisher(root: Path) -> HandoffPublisher:
    return HandoffPublisher("tcp://127.0.0.1:*", spool=Spool(root / "spool"))


def _announce(pub: HandoffPublisher, root: Path, take: str, state: str = "ready") -> dict:
    return pub.publish_ready(str(root / "S01" / take), {"session": "S01", "take": take, "state": state}, name=f"S01-{take}")


def test_a_consumer_that_was_down_replays_the_spool_then_hears_takes_live(tmp_path):
    with _publisher(tmp_path) as pub:
        _announce(pub, tmp_path, "T001")
        _announce(pub, tmp_path, "T002")  # the consumer is down: only the spool has these
        # a long rescan: within this test only take.ready can bring a take spooled after the replay
        with TakeConsumer(tmp_path, pub.endpoint, name="features", rescan_s=60.0) as consumer:
            time.sleep(SUBSCRIPTION_S)
            _announce(pub, tmp_path, "T003")  # in the spool *and* queued on the socket: yielded once
            ready = consumer.iter_ready(timeout=1.5)
            replayed = [next(ready) for _ in range(3)]
            assert [e["name"] for e in replayed] == ["S01-T001", "S01-T002", "S01-T003"]
            assert replayed[0]["take_path"] == str(tmp_path / "S01" / "T001") and replayed[0]["manifest"]["state"] == "ready"
            for entry in replayed:
                consumer.ack(entry["name"])
            live = _announce(pub, tmp_path, "T004")
            started = time.monotonic()
            entry = next(ready)
            assert entry["name"] == "S01-T004" and entry["take_path"] == live["take_path"]
            assert time.monotonic() - started < 1.0  # heard, not found by a rescan (60 s)
            consumer.ack("S01-T004")
            assert list(ready) == []  # T003's queued message was a duplicate; then 1.5 s of nothing
            assert consumer.pending() == []


def test_spool_only_consumer_finds_new_takes_by_rescanning(tmp_path):
    with _publisher(tmp_path) as pub:
        consumer = TakeConsumer(tmp_path, None, name="backup", rescan_s=0.2)
        ready = consumer.iter_ready(timeout=2.0)
        _announce(pub, tmp_path, "T001")
        assert next(ready)["name"] == "S01-T001"
        consumer.close()


def test_acknowledgements_are_per_consumer(tmp_path):
    with _publisher(tmp_path) as pub:
        for take in ("T001", "T002"):
            _announce(pub, tmp_path, take)
        features = TakeConsumer(tmp_path, name="features")
        backup = TakeConsumer(tmp_path, name="backup")
        features.ack("S01-T001")
        features.ack("S01-T001")  # idempotent
        assert [e["name"] for e in features.pending()] == ["S01-T002"]
        assert [e["name"] for e in backup.pending()] == ["S01-T001", "S01-T002"]
        assert (tmp_path / "spool" / "consumers" / "features" / "acked" / "S01-T001.json").is_file()
        assert features.acked() == ["S01-T001"] and backup.acked() == []
        # the shared entries are untouched: a tool using the spool's global ack still sees both
        assert [e["name"] for e in Spool(tmp_path / "spool").pending()] == ["S01-T001", "S01-T002"]
        # a global ack (a single-consumer tool) moves the entry; our consumers still find it
        Spool(tmp_path / "spool").ack("S01-T002")
        assert [e["name"] for e in features.pending()] == ["S01-T002"]
        # a take spooled again (recovered after it failed) is pending again for everyone
        _announce(pub, tmp_path, "T001", state="recovered")
        assert [e["name"] for e in features.pending()] == ["S01-T002", "S01-T001"]
        assert features.pending()[1]["manifest"]["state"] == "recovered"
        with pytest.raises(KeyError, match="no spool entry 'S01-T404'"):
            features.ack("S01-T404")
        assert sorted(backup.ack_all()) == ["S01-T001", "S01-T002"] and backup.pending() == []
        with pytest.raises(ValueError):
            TakeConsumer(tmp_path, name="no/slashes")


def test_a_take_that_is_not_ready_is_refused_with_the_reason(tmp_path):
    with create_take(tmp_path, "S01", "T007", participants=("P01",)) as take:
        take.stop()  # stopped, never finalized (the recorder PC lost power during finalize, say)
    with _publisher(tmp_path) as pub:
        _announce(pub, tmp_path, "T007", state="stopped")
        _announce(pub, tmp_path, "T008")  # spooled, but its directory is gone
        consumer = TakeConsumer(tmp_path, name="features")
        stopped, gone = consumer.pending()
        with pytest.raises(TakeNotReadyError, match=r"the take is 'stopped', not ready: `rig take recover` finalizes it"):
            consumer.open(stopped)
        with pytest.raises(TakeNotReadyError, match=r"take S01-T008 .* cannot be opened: .*not a directory"):
            consumer.open(gone)
        with pytest.raises(TakeNotReadyError, match="names no take_path"):
            consumer.open({"name": "S01-T009"})
        assert len(consumer.pending()) == 2  # refusing is not acknowledging
