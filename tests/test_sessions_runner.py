"""The session runner on the simulated rig: ``rig demo`` end to end with its OSC cues caught by a
real OSC server and a mark from an OSC "tablet"; the runner killed mid-take and resumed; the
operator's commands (mark, redo, skip, abort, resume); and what is refused before anything runs.

Real transports throughout: NatNet multicast, JACK through PortAudio, the pulse box's pty,
ZMQ, and OSC over UDP on loopback.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import ThreadingOSCUDPServer
from pythonosc.udp_client import SimpleUDPClient

from calibration.profile import ParticipantProfile, ProfileStore
from rig.cli.simdevices import start_simulated_devices
from rig.coordinator import Coordinator
from rig.coordinator.config import load_config
from rig.take import read_manifest, verify
from sessions.journal import JOURNAL_FILE, read_entries
from sessions.protocol import parse_protocol
from sessions.runner import SessionRunner

from bvh_fk import feet_heights
from natnet_server import free_udp_port
from rig_config import sim_rig_toml

pytestmark = pytest.mark.network

SHORT = """
[session]
name = "S09"
[[participants]]
id = "P01"
role = "A"
[[participants]]
id = "P02"
role = "B"
[calibration]
steps = ["claps"]
reuse_profiles = true
[[subsessions]]
name = "conversation1"
kind = "conversation"
topics = 2
target_s = 8
[[subsessions]]
name = "retelling1"
kind = "retelling"
watcher = "B"
video = "story-2"
watch_s = 1
tell_target_s = 3
retell_target_s = 3
"""


def _rig(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=timeout, **kw)


def _profiles(root: Path, *ids: str) -> None:
    for p in ids:
        ProfileStore(root).save(ParticipantProfile.new(p, notes="made by the test"))


def _journal(session_dir: Path) -> list[dict]:
    try:
        return read_entries(session_dir / JOURNAL_FILE)
    except (OSError, ValueError):
        return []


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


class _OscCatcher:
    """A real OSC server on loopback that keeps every message it gets."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, tuple]] = []
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(lambda address, *args: self.messages.append((address, args)))
        self.server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_rig_demo_runs_the_session_with_osc_cues_and_a_tablet_mark(tmp_path):
    catcher = _OscCatcher()
    control_port = free_udp_port()
    root = tmp_path / "takes"
    cfg = sim_rig_toml(tmp_path, root, "demo", extra=f'[osc]\ncues = ["127.0.0.1:{catcher.port}"]\ncontrol = "127.0.0.1:{control_port}"\n')
    session_dir = root / "demo1"

    def recording(take: str) -> bool:
        events = session_dir / take / "events.jsonl"
        return events.exists() and '"kind": "create"' in events.read_text()  # text: a half-written line is no error

    def tablet() -> None:  # the operator marks a moment of the conversation from a tablet, once it records
        _wait_for(lambda: recording("conversation1-talk-pair"), 240, "the conversation take")
        time.sleep(1.0)
        SimpleUDPClient("127.0.0.1", control_port).send_message("/rig/mark", "laugh")

    threading.Thread(target=tablet, daemon=True).start()
    started = time.monotonic()
    try:
        done = _rig("demo", "--config", str(cfg), "--session", "demo1", timeout=400)
    finally:
        catcher.close()
    print(f"\nrig demo: {time.monotonic() - started:.0f} s")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "session demo1" in done.stdout and ": finished" in done.stdout and "hand-off: 9 take(s)" in done.stdout, done.stdout
    takes = sorted(p.name for p in session_dir.iterdir() if p.is_dir())
    assert takes == ["P01-audio", "P01-claps", "P01-rom", "P02-audio", "P02-claps", "P02-rom", "conversation1-talk-pair",
                     "retelling1-retell-P02", "retelling1-tell-P01"]  # fmt: skip: every step passed the first time
    for take in takes:
        assert read_manifest(session_dir / take)["state"] == "ready" and verify(session_dir / take).ok, take
    # the whole calibration: a skeleton, audio levels and the clap latency in each participant's profile
    for who in ("P01", "P02"):
        assert ProfileStore(root).versions(who) == [1]
        profile = ProfileStore(root).load(who)
        assert len(profile.bone_lengths()) >= 45 and profile.audio and profile.latency["claps"] >= 3, who
    events = [json.loads(line) for line in (session_dir / "conversation1-talk-pair" / "events.jsonl").read_text().splitlines()]
    assert any(e.get("kind") == "mark" and e.get("label") == "laugh" for e in events), events
    addresses = [a for a, _ in catcher.messages]
    assert addresses == ["/rig/session/started", "/rig/take/start", "/rig/take/stop", "/rig/video/play", "/rig/video/stop",
                         "/rig/take/start", "/rig/take/stop", "/rig/take/start", "/rig/take/stop", "/rig/session/finished"], addresses  # fmt: skip
    assert catcher.messages[1][1] == ("demo1", "conversation1-talk-pair", "conversation1", "talk")
    assert catcher.messages[2][1] == ("demo1", "conversation1-talk-pair", "ready")
    assert catcher.messages[3][1] == ("story-1", "retelling1")
    assert len(list((root / "spool" / "pending").glob("demo1-*.json"))) == 9
    # the consumer side: the session's takes caught up from the spool, features and exports written
    for take in ("conversation1-talk-pair", "retelling1-tell-P01", "retelling1-retell-P02"):
        assert (root / "features" / "demo1" / take / "synthesis-P01.npz").is_file(), done.stdout
        export = root / "export" / "demo1" / take
        assert {p.name for p in export.iterdir()} >= {"P01.bvh", "P02.wav", f"{take}.xdf", "metadata.json"}
        notes = json.loads((root / "features" / "demo1" / take / "features.json").read_text())["warnings"]
        # the profiles' skeletons, not the take's offsets or the template; every bone tracked (nobody out of view)
        assert not [n for n in notes if "no skeleton" in n or "not tracked" in n or "template" in n], notes
        participants = json.loads((export / "metadata.json").read_text())["participants"]
        for who in ("P01", "P02"):
            assert participants[who]["offsets"] == "calibrated", participants[who]
            feet = feet_heights(export / f"{who}.bvh")  # the simulated performers stand: both feet on the floor
            for side in "lr":
                ball = feet[f"{side}_ball"]
                assert np.abs(ball).max() < 2.0, (take, who, side, ball.min(), ball.max())  # cm
                assert 5.0 < np.median(feet[f"{side}_ankle"]) < 9.0  # the ankle above it, where a person's is (template: 1.7-10 cm)
    assert not (root / "features" / "demo1" / "P01-audio").exists()  # calibration takes are not handed to synthesis


def test_the_runner_killed_mid_take_resumes_where_it_stopped(tmp_path):
    root = tmp_path / "takes"
    cfg = sim_rig_toml(tmp_path, root, "crash")
    protocol = tmp_path / "S09.toml"
    protocol.write_text(SHORT)
    _profiles(root, "P01", "P02")
    session_dir = root / "S09"
    run = subprocess.Popen([sys.executable, "-m", "rig", "session", "run", str(protocol), "--auto", "--config", str(cfg)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        _wait_for(lambda: any(e.get("unit") == "conversation1/talk" and e["kind"] == "step_started" for e in _journal(session_dir)),
                  120, "the conversation take to start")  # fmt: skip
        time.sleep(3.0)
        os.kill(run.pid, signal.SIGKILL)
    finally:
        out = run.communicate(timeout=30)[0]
    interrupted = session_dir / "conversation1-talk-pair"
    assert read_manifest(interrupted)["state"] == "recording", out
    before = _journal(session_dir)
    assert [e["kind"] for e in before][-1] == "step_started"

    done = _wait_for(lambda: (r := _rig("session", "resume", "S09", "--auto", "--config", str(cfg))).returncode != 3 and r,
                     60, "the root lock of the killed runner to be free")  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert "conversation1-talk-pair was interrupted by a crash: recovered (recovered)" in done.stdout, done.stdout

    # every take intact: the interrupted one recovered with what it had, the unit recorded again into a new take
    m = read_manifest(interrupted)
    assert m["state"] == "recovered" and verify(interrupted).ok
    assert m["mocap"]["frames"] >= 2.0 * 90, m["mocap"]
    takes = sorted(p.name for p in session_dir.iterdir() if p.is_dir())
    assert takes == ["conversation1-talk-pair", "conversation1-talk-pair-2", "retelling1-retell-P01", "retelling1-tell-P02"]
    for take in takes[1:]:
        assert read_manifest(session_dir / take)["state"] == "ready" and verify(session_dir / take).ok, take
    after = _journal(session_dir)
    assert after[: len(before)] == before  # the journal is only appended to
    kinds = [e["kind"] for e in after[len(before):]]
    assert kinds[:3] == ["resumed", "take_recovered", "step_failed"] and kinds[-1] == "session_finished", kinds

    status = _rig("session", "status", "S09", "--config", str(cfg), "--json", timeout=60)
    summary = json.loads(status.stdout)
    assert summary["finished"] and summary["pending"] == [] and len(summary["takes"]) == 4
    assert {t["take"]: t["state"] for t in summary["takes"]}["conversation1-talk-pair"] == "recovered"
    assert summary["calibration"] == {"P01": "profile v1 exists", "P02": "profile v1 exists"}
    again = _rig("session", "resume", "S09", "--auto", "--config", str(cfg), timeout=60)
    assert again.returncode == 2 and "finished" in again.stderr


def test_operator_commands_mark_redo_skip_abort_and_resume(tmp_path):
    root = tmp_path / "takes"
    config = load_config(sim_rig_toml(tmp_path, root, "ops"))
    _profiles(root, "P01", "P02")
    text = SHORT.replace('steps = ["claps"]', "steps = []")
    protocol = parse_protocol(text)
    said: list[str] = []
    sim, devices = start_simulated_devices(config)
    try:
        with Coordinator(config, devices=devices, min_free_bytes=0) as coordinator:
            assert coordinator.wait_ready(30.0)
            runner = SessionRunner(coordinator, protocol, say=said.append, simulated=True, protocol_text=text)

            def operator() -> None:
                def recording(name):
                    return _wait_for(lambda: coordinator.take is not None and coordinator.take.path.name == name, 60, name)

                runner.command("next")  # start the conversation
                recording("conversation1-talk-pair")
                time.sleep(1.0)
                runner.command("mark", "nod")
                runner.command("mark", "x" * 100_000)  # a label no journal should hold: refused, the take goes on
                runner.command("redo")  # stopped and kept; the instructions again, then next records it again
                runner.command("next")
                recording("conversation1-talk-pair-2")
                runner.command("next")  # ... and stopped
                runner.command("skip")  # skip the watch phase before it starts
                runner.command("next")  # tell
                recording("retelling1-tell-P02")
                runner.command("abort")

            threading.Thread(target=operator, daemon=True).start()
            summary = runner.run()
            assert not summary.finished and summary.pending == ["retelling1/retell"], summary.lines()
            assert summary.skipped == ["retelling1/watch"]
            assert any("aborted" in s and "rig session resume S09" in s for s in said), said

            resumed = SessionRunner.resume(coordinator, "S09", say=said.append, simulated=True, auto=True)
            summary = resumed.run()
    finally:
        sim.stop()
    assert summary.finished and summary.pending == []
    rows = {r.take: r for r in summary.takes}
    assert sorted(rows) == ["conversation1-talk-pair", "conversation1-talk-pair-2", "retelling1-retell-P01", "retelling1-tell-P02"]
    assert all(r.state == "ready" and r.verified for r in rows.values())
    events = (root / "S09" / "conversation1-talk-pair" / "events.jsonl").read_text()
    assert '"label": "nod"' in events and "stopped by the operator: redo" in events and "x" * 1000 not in events
    assert any(line.startswith("mark refused: a mark's label is text of at most 500 characters") for line in said), said
    assert "\n".join(summary.lines()).count("good") >= 1


def test_refused_before_the_rig_starts(tmp_path):
    root = tmp_path / "takes"
    cfg = sim_rig_toml(tmp_path, root, "refuse")
    bad = tmp_path / "bad.toml"
    bad.write_text(SHORT.replace('kind = "retelling"', 'kind = "retold"'))
    r = _rig("session", "run", str(bad), "--config", str(cfg), timeout=60)
    assert r.returncode == 2 and f"{bad}:" in r.stderr and "kind" in r.stderr, r.stderr
    line = int(r.stderr.split(f"{bad}:")[1].split(":")[0])
    assert bad.read_text().splitlines()[line - 1].strip() == 'kind = "retold"'

    nocal = tmp_path / "nocal.toml"
    nocal.write_text(SHORT.replace('steps = ["claps"]', "steps = []"))
    r = _rig("session", "run", str(nocal), "--config", str(cfg), "--participants", "P07,P08", timeout=60)
    assert r.returncode == 2 and "unknown participant(s) P07, P08" in r.stderr, r.stderr
    r = _rig("session", "run", str(nocal), "--config", str(cfg), "--participants", "P07", timeout=60)
    assert r.returncode == 2 and "two ids" in r.stderr, r.stderr
    r = _rig("session", "run", str(nocal), "--config", str(cfg), "--session", "../up", timeout=60)
    assert r.returncode == 2 and "../up" in r.stderr, r.stderr

    (root / "S09").mkdir(parents=True)
    r = _rig("session", "run", str(nocal), "--config", str(cfg), timeout=60)
    assert r.returncode == 2 and "already exists" in r.stderr and "rig session resume S09" in r.stderr, r.stderr
    r = _rig("session", "resume", "S10", "--config", str(cfg), timeout=60)
    assert r.returncode == 2 and "no session 'S10'" in r.stderr, r.stderr
