"""The supervisor over real recorder processes: kill -9 the mocap recorder mid-take, it comes back.

Real transports throughout: the simulated Motive over UDP multicast, the simulated pulse
box on a pty, ZMQ control and status between the supervisor and its recorder processes.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from rig.coordinator import Supervisor
from rig.coordinator import supervisor as supervisor_module
from rig.devices.url import NatNetSpec
from rig.pulse.log import read_pulse_log
from rig.sim.rig import SimConfig, SimRig
from rig.store.records import RecordReader

from natnet_server import free_udp_port

pytestmark = pytest.mark.network


def test_natnet_url_gives_the_client_options():
    spec = NatNetSpec.parse("natnet://10.0.0.5?command_port=1510&multicast=0&local=10.0.0.9")
    assert spec.server == "10.0.0.5"
    assert spec.client_options() == {"command_port": 1510, "multicast": False, "local": "10.0.0.9"}
    with pytest.raises(ValueError, match="unknown option"):
        NatNetSpec.parse("natnet://10.0.0.5?bogus=1")


def _wait(predicate, timeout: float, step: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return predicate()


def _records(path) -> int:
    with RecordReader(path, resync=True) as reader:
        return sum(1 for _ in reader)


def test_kill_9_mocap_recorder_mid_take(tmp_path):
    group = f"239.255.{52 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    link = tmp_path / "pulsebox"
    sim = SimRig(SimConfig(audio="none", pulse_box=True, command_port=0, data_port=free_udp_port(),
                           multicast_group=group, fps=120, pulse_link=str(link))).start()  # fmt: skip
    sup = None
    procs = []
    try:
        sup = Supervisor({
            "mocap": ("mocap", f"natnet://127.0.0.1?command_port={sim.motive.command_port}&multicast=1"),
            "pulse": ("pulse", f"serial://{link}"),
        }).start()  # fmt: skip
        assert sup.wait_ready(8.0), sup.status()
        status = sup.status()
        assert status["mocap"]["kind"] == "mocap" and status["pulse"]["kind"] == "pulse"
        assert _wait(lambda: (sup.status()["mocap"] or {}).get("frames", 0) > 10, 3.0)  # streaming while idle

        (tmp_path / "data").mkdir()
        take = sup.start_take(tmp_path / "data", "S01", "T001")
        time.sleep(1.0)
        first = sup.recorders["mocap"].proc
        procs.append(first)
        killed_at = time.monotonic()
        os.kill(first.pid, signal.SIGKILL)
        crashed = _wait(lambda: [e for e in sup.events if e["kind"] == "recorder_crashed"], 1.0 + supervisor_module.POLL_INTERVAL)
        assert crashed and time.monotonic() - killed_at <= 1.0 + 2 * supervisor_module.POLL_INTERVAL
        assert crashed[0]["name"] == "mocap" and crashed[0]["pid"] == first.pid
        assert first.poll() is not None
        assert _wait(lambda: any(e["kind"] == "recorder_resumed" for e in sup.events), 8.0), sup.events
        second = sup.recorders["mocap"].proc
        procs.append(second)
        assert second.pid != first.pid
        assert _wait(lambda: (sup.status()["mocap"] or {}).get("written", 0) > 30, 3.0), sup.status()
        time.sleep(0.5)
        procs.append(sup.recorders["pulse"].proc)
        manifest = sup.stop_take()
    finally:
        if sup is not None:
            sup.shutdown()
        sim.stop()

    assert all(p.poll() is not None for p in procs)
    assert all(r.proc.poll() is not None for r in sup.recorders.values())
    assert manifest["state"] == "ready", manifest.get("warnings")

    events = [json.loads(line) for line in (take.path / "events.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in events]
    assert kinds.index("recorder_crashed") < kinds.index("recorder_restarted") < kinds.index("recorder_resumed") < kinds.index("stop")
    crash = events[kinds.index("recorder_crashed")]
    restart = events[kinds.index("recorder_restarted")]
    assert crash["name"] == restart["name"] == "mocap" and crash["at_ns"] <= restart["at_ns"]

    # Both mocap segments are on disk: before the crash and after the restart.
    mocap = take.path / "mocap"
    assert _records(mocap / "packets.rec") > 30
    assert _records(mocap / "segment-1" / "packets.rec") > 30
    assert "mocap/segment-1/packets.rec" in manifest["files"]
    # The new process recorded from its start (--take-directory), before its first status told
    # the supervisor it was up: nothing waited for a start_take round trip.
    resumed = events[kinds.index("recorder_resumed")]
    with RecordReader(mocap / "segment-1" / "packets.rec") as reader:
        assert next(iter(reader)).recv_ns < resumed["at_ns"]

    # The pulse recorder kept recording across the crash: no gap in the pulse indices.
    pulses = read_pulse_log(take.path / "pulse" / "events.rec")
    assert len(pulses) > 120 * 2
    assert np.all(np.diff(pulses["index"]) == 1)
    crash_ns = crash["at_ns"]
    assert pulses["host_ns"][0] < crash_ns < pulses["host_ns"][-1]


def test_a_recorder_whose_port_was_taken_comes_up_on_new_ports(tmp_path):
    """Ports picked ahead can be taken before the recorder binds (any ephemeral port can land there)."""
    import zmq

    link = tmp_path / "pulsebox"
    sim = SimRig(SimConfig(audio="none", pulse_box=True, command_port=0, data_port=free_udp_port(), pulse_link=str(link))).start()
    sup = None
    squatter = zmq.Context.instance().socket(zmq.REP)
    try:
        sup = Supervisor({"pulse": ("pulse", f"serial://{link}")})
        squatter.bind(sup.recorders["pulse"].control)  # taken before the recorder starts
        taken = sup.recorders["pulse"].control
        sup.start()
        assert sup.wait_ready(15.0), sup.events
        assert sup.recorders["pulse"].control != taken
        assert any(e["kind"] == "recorder_crashed" for e in sup.events)
    finally:
        squatter.close(0)
        if sup is not None:
            sup.shutdown()
        sim.stop()


@pytest.mark.parametrize(
    ("participants", "step", "fragment"),
    [
        ("P01", None, "a list of participant names, not str 'P01'"),  # used to become participants P, 0 and 1
        ([f"P{i}" for i in range(17)], None, "at most 16 in one take, not 17"),
        ([{"a": 1}], None, "participants[0]: a participant name, not dict"),
        (["P01"], {"a": [1]}, "protocol_step: text of at most 4000 characters, not dict"),
        (["P01"], "s" * 500_000, "not 500000 characters"),
    ],
)
def test_start_take_arguments_from_the_network_are_checked(participants, step, fragment):
    # The hostile campaign (bench/hostile_campaign.py) sent these to the coordinator's control endpoint.
    from rig.coordinator.coordinator import CoordinatorError, check_take_args

    with pytest.raises(CoordinatorError) as err:
        check_take_args(participants, step)
    assert fragment in str(err.value)
    check_take_args(("P01", "P02"), "conversation: conversation1 talk (topics: a; b)")  # what the runner sends
    check_take_args([], None)


def test_recorders_record_only_under_the_storage_root(tmp_path):
    """Anyone on the host can reach a recorder's loopback control port: its start_take names no other place."""
    link = tmp_path / "pulsebox"
    root = tmp_path / "data"
    root.mkdir()
    (tmp_path / "elsewhere").mkdir()
    (root / "escape").symlink_to(tmp_path / "elsewhere")
    sim = SimRig(SimConfig(audio="none", pulse_box=True, command_port=0, data_port=free_udp_port(), pulse_link=str(link))).start()
    try:
        with Supervisor({"pulse": ("pulse", f"serial://{link}")}, root=root) as sup:
            assert sup.wait_ready(10.0)
            for bad in ("", str(tmp_path / "elsewhere" / "T1"), str(root / ".." / "T1"), str(root / "escape" / "T1"), str(root)):
                reply = sup.request("pulse", "start_take", directory=bad)
                assert reply["ok"] is False and ("not under the storage root" in reply["error"] or "must be a path" in reply["error"]), (bad, reply)
            assert not any((tmp_path / "elsewhere").iterdir()) and not (tmp_path / "T1").exists()
            reply = sup.request("pulse", "start_take", directory=str(root / "S01" / "T1" / "pulse"))
            assert reply.get("ok", True) is not False, reply
            assert sup.request("pulse", "stop_take")["summary"]["directory"] == str(root / "S01" / "T1" / "pulse")
    finally:
        sim.stop()
