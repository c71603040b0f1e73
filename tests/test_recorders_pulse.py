"""The pulse recorder on the simulated pulse box's real pseudo-terminal."""

from __future__ import annotations

import json
import time

import numpy as np

from rig.pulse.log import read_pulse_log
from rig.pulse.serial_box import PulseBoxReader
from rig.recorders.pulse import PulseRecorder
from rig.sim.pulsebox import PulseBox, PulseBoxFaults
from rig.sim.timeline import HostClock, Timeline


def test_records_pulses_only_inside_the_take(tmp_path):
    timeline = Timeline(fps=90)
    with PulseBox(timeline, HostClock(), faults=PulseBoxFaults(missing=[60, 61, 100]), seed=3) as box:
        with PulseBoxReader(box.path) as reader:
            assert reader.wait_connected(2.0)
            recorder = PulseRecorder(reader).start()
            time.sleep(0.4)  # idle: counted, not written
            idle = recorder.pulses_seen
            assert not (tmp_path / "pulse").exists()  # idle: counted, nothing written
            recorder.start_take(tmp_path / "pulse")
            time.sleep(1.2)
            summary = recorder.stop_take()
            recorder.close()
    assert idle > 10
    log = read_pulse_log(tmp_path / "pulse" / "events.rec")
    assert len(log) == summary["written"] > 80
    assert np.all(log["host_ns"] >= summary["start_ns"]) and np.all(log["host_ns"] <= summary["stop_ns"] + 20_000_000)
    steps = np.diff(log["index"])
    assert steps.min() >= 1 and int(np.sum(steps - 1)) == 3  # the three pulses the box never reported
    spacing = np.diff(log["box_us"]) / steps
    assert np.allclose(spacing, 1e6 / 90, atol=2)
    events = [json.loads(line) for line in (tmp_path / "pulse" / "box_events.jsonl").read_text().splitlines()]
    assert all({"kind", "host_ns", "detail"} <= set(e) for e in events)
