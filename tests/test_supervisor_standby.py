"""A warm standby beside each recorder: it takes over after a kill -9, and leaves with its supervisor.

Real processes and transports: the simulated Motive over UDP multicast, the pulse box on a pty,
the recorders' ZMQ control and status; the standby gets its orders on a real pipe.
"""

from __future__ import annotations

import io
import os
import signal
import time

import pytest

from rig.coordinator import Supervisor
from rig.coordinator import supervisor as supervisor_module
from rig.recorders.process import wait_as_standby
from rig.sim.rig import SimConfig, SimRig
from rig.store.records import RecordReader

from natnet_server import free_udp_port
from waiting import wait_until

pytestmark = pytest.mark.network


def test_standby_orders_are_one_json_line_and_end_of_input_dismisses():
    assert wait_as_standby("pulse", io.StringIO("")) is None  # the supervisor went away
    orders = wait_as_standby("pulse", io.StringIO('{"control": "tcp://127.0.0.1:5", "status": "tcp://127.0.0.1:6"}\n'))
    assert orders == {"control": "tcp://127.0.0.1:5", "status": "tcp://127.0.0.1:6"}
    with pytest.raises(ValueError, match="must name the control and status endpoints"):
        wait_as_standby("pulse", io.StringIO('{"control": 5}\n'))


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_the_standby_takes_over_a_killed_recorder_and_a_new_one_waits(tmp_path, monkeypatch):
    monkeypatch.setattr(supervisor_module, "STANDBY_DELAY", 0.5)
    group = f"239.255.{44 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    link = tmp_path / "pulsebox"
    sim = SimRig(SimConfig(audio="none", pulse_box=True, command_port=0, data_port=free_udp_port(),
                           multicast_group=group, fps=120, pulse_link=str(link))).start()  # fmt: skip
    sup = None
    pids: list[int] = []
    try:
        sup = Supervisor({
            "mocap": ("mocap", f"natnet://127.0.0.1?command_port={sim.motive.command_port}&multicast=1"),
            "pulse": ("pulse", f"serial://{link}"),
        }).start()  # fmt: skip
        assert sup.wait_ready(10.0), sup.status()
        standby = wait_until(lambda: (sup.status()["mocap"] or {}).get("supervisor", {}).get("standby"), 10.0)
        assert standby and standby != sup.recorders["mocap"].pid
        (tmp_path / "data").mkdir()
        take = sup.start_take(tmp_path / "data", "S01", "T001")
        time.sleep(0.5)
        first = sup.recorders["mocap"].pid
        pids += [first, standby, sup.recorders["pulse"].pid]
        os.kill(first, signal.SIGKILL)
        assert wait_until(lambda: sup.recorders["mocap"].pid == standby, 5.0), (standby, sup.recorders["mocap"].pid, sup.events)
        packets = take.path / "mocap" / "segment-1" / "packets.rec"
        assert wait_until(lambda: packets.exists() and packets.stat().st_size > 4096, 5.0)
        # the next standby waits beside the new recorder
        second = wait_until(lambda: (sup.status()["mocap"] or {}).get("supervisor", {}).get("standby"), 10.0)
        assert second and second not in (first, standby)
        pids.append(second)
        manifest = sup.stop_take()
    finally:
        if sup is not None:
            sup.shutdown()
        sim.stop()
    assert manifest["state"] == "ready", manifest.get("warnings")
    with RecordReader(take.path / "mocap" / "segment-1" / "packets.rec") as reader:
        assert sum(1 for _ in reader) > 30
    kinds = [e["kind"] for e in sup.events]
    assert kinds.count("recorder_crashed") == 1 and kinds.count("recorder_resumed") == 1, sup.events
    # nothing is left behind: recorders and standbys exit with the supervisor
    assert wait_until(lambda: not any(_alive(p) for p in pids), 5.0), [p for p in pids if _alive(p)]


def test_without_restarts_there_is_no_standby(tmp_path, monkeypatch):
    monkeypatch.setattr(supervisor_module, "STANDBY_DELAY", 0.5)
    link = tmp_path / "pulsebox"
    sim = SimRig(SimConfig(audio="none", pulse_box=True, command_port=0, data_port=free_udp_port(), pulse_link=str(link))).start()
    try:
        with Supervisor({"pulse": ("pulse", f"serial://{link}")}, restart=False) as sup:
            assert sup.wait_ready(10.0)
            time.sleep(supervisor_module.STANDBY_DELAY + 0.5)
            assert sup.recorders["pulse"].standby is None
    finally:
        sim.stop()
