"""Device faults per take: counters from 0 with the take, conditions in words, journaled, summarized at finalize."""

from __future__ import annotations

import json

from rig.cli.common import status_line
from rig.coordinator.take_faults import TakeFaults
from rig.take.journal import device_fault_warnings, read_events


def statuses(**changes):
    base = {
        "mocap": {"kind": "mocap", "pid": 11, "fps": 90.0, "frames": 1000, "dropped": 40, "restarts": 1, "malformed": 0,
                  "queue_overflows": 0},
        "audio": {"kind": "audio", "pid": 12, "running": True, "overflows": 10, "peak_dbfs": [-20.0]},
        "pulse": {"kind": "pulse", "pid": 13, "connected": True, "last_pulse_age_s": 0.01, "disconnects": 2, "bad_lines": 0,
                  "rate_hz": 90.0},
    }  # fmt: skip
    for name, fields in changes.items():
        base[name] = {**base[name], **fields}
    return base


def test_counters_start_at_zero_with_the_take_and_faults_are_journaled_once():
    faults = TakeFaults(statuses())
    assert faults.update(statuses(), now=1.0) == []
    assert all(v == 0 for counts in faults.counts.values() for v in counts.values())
    events = faults.update(statuses(mocap={"dropped": 45, "restarts": 2}, audio={"overflows": 12}), now=2.0)
    assert {(e["recorder"], e["fault"], e["count"]) for e in events} == {("mocap", "frames_lost", 5), ("mocap", "motive_restart", 1),
                                                                        ("audio", "xrun", 2)}  # fmt: skip
    assert faults.update(statuses(mocap={"dropped": 46, "restarts": 2}, audio={"overflows": 12}), now=2.5) == []  # within a second
    assert faults.counts["mocap"]["dropped"] == 6


def test_conditions_begin_and_end_and_a_restarted_recorder_keeps_the_takes_counts():
    faults = TakeFaults(statuses())
    events = faults.update(statuses(pulse={"connected": False}), now=1.0)
    assert [(e["fault"], e["detail"]) for e in events] == [("disconnected", "pulse box disconnected")]
    ended = faults.update(statuses(), now=2.0)
    assert [e["fault"] for e in ended] == ["disconnected_ended"]
    faults.update(statuses(audio={"overflows": 13}), now=3.0)
    restarted = faults.update(statuses(audio={"pid": 99, "overflows": 1}), now=5.0)  # a new process counts from 0 again
    assert faults.counts["audio"]["overflows"] == 4 and [e["count"] for e in restarted] == [4]


def test_the_status_line_says_the_faults_of_this_take_in_words():
    faults = TakeFaults(statuses())
    faults.update(statuses(mocap={"dropped": 43, "restarts": 2}, pulse={"connected": False}), now=1.0)
    recorders = statuses(mocap={"dropped": 43, "restarts": 2}, pulse={"connected": False})
    line = status_line({"take": "/r/S01/T2", "elapsed_s": 3.0, "recorders": recorders, "take_faults": faults.status(),
                        "pulse_lock": {"pulse": "locked"}})  # fmt: skip
    assert "drop 3" in line and "MOTIVE RESTARTED 1" in line and "DISCONNECTED" in line and "locked" not in line
    assert "xrun 0" in line  # the 10 overflows of earlier takes are not this take's


def test_finalize_turns_the_journal_into_warnings(tmp_path):
    lines = [{"kind": "create"}, {"kind": "device_fault", "recorder": "mocap", "fault": "frames_lost", "count": 3},
             {"kind": "device_fault", "recorder": "mocap", "fault": "frames_lost", "count": 7},
             {"kind": "device_fault", "recorder": "pulse", "fault": "disconnected", "count": 1, "detail": "pulse box disconnected"},
             {"kind": "device_fault", "recorder": "pulse", "fault": "disconnected_ended", "count": 1}]  # fmt: skip
    (tmp_path / "events.jsonl").write_text("\n".join(json.dumps(e) for e in lines) + '\n{"kind": "device_fa')  # torn tail
    warnings = device_fault_warnings(read_events(tmp_path))
    assert warnings == ["during the take: mocap: frames lost: 7", "during the take: pulse: pulse box disconnected"]


def test_a_recorder_that_did_not_stop_is_a_warning_of_the_take():
    from rig.take.journal import device_fault_warnings

    events = [{"kind": "recorder_stop_failed", "name": "mocap", "error": "no reply to 'stop_take' within 3 s"},
              {"kind": "recorder_stopped", "name": "audio"}]  # fmt: skip
    (warning,) = device_fault_warnings(events)
    assert "the mocap recorder did not stop the take when asked (no reply to 'stop_take' within 3 s)" in warning
    assert device_fault_warnings(iter(events)) == [warning]  # any iterable, read once
