"""``rig monitor``: the dashboard's rendering (pure), the merging of status messages, and the
command against a real coordinator on the simulated rig (real recorder processes, NatNet
multicast on loopback, JACK through PortAudio, the pulse box pty, ZMQ)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.cli import monitor
from rig.cli.monitor import CLIP_DBFS, STALE_S, Dashboard, meter, render

from natnet_server import free_udp_port

network = pytest.mark.network
GIB = 1 << 30


def _status(state="recording", **extra) -> dict:
    status = {
        "state": state, "root": "/data/takes", "take": "/data/takes/S01/T003" if state == "recording" else None,
        "elapsed_s": 72.43 if state == "recording" else None, "disk_free_bytes": 80 * GIB,
        "recorders": {"mocap": None, "audio": None, "pulse": None}, "restarts": {"mocap": 0, "audio": 0, "pulse": 0},
        "pulse_lock": {"pulse": "locked"}, "last_take": None, "last_error": None, "abandoned_takes": [], "received_at": 100.0,
    }  # fmt: skip
    status.update(extra)
    return status


def _recorders(now=100.0, **changes) -> dict:
    recs = {
        "mocap": {"kind": "mocap", "state": "recording", "pid": 11, "fps": 89.98, "dropped": 2, "malformed": 0, "latency_ms": 5.63,
                  "server_latency_ms": 4.6, "frame_number": 1234, "performers": 2, "motive_recording": None, "error": None,
                  "received_at": now - 0.1, "supervisor": {"alive": True, "pid": 11, "restarts": 0}},
        "audio": {"kind": "audio", "state": "recording", "pid": 12, "sample_rate": 48000, "channels": [1, 2, 3], "sync_channel": 3,
                  "peak_dbfs": [-12.0, -30.0, -6.02], "rms_dbfs": [-30.0, -45.0, -16.0], "overflows": 0, "running": True,
                  "error": None, "received_at": now - 0.2, "supervisor": {"alive": True, "pid": 12, "restarts": 0}},
        "pulse": {"kind": "pulse", "state": "recording", "pid": 13, "rate_hz": 90.0001, "last_pulse_age_s": 0.012, "pulses": 1110,
                  "connected": True, "bad_lines": 0, "error": None, "received_at": now - 0.1,
                  "supervisor": {"alive": True, "pid": 13, "restarts": 0}},
    }  # fmt: skip
    for name, fields in changes.items():
        recs[name].update(fields)
    return recs


def _block(text: str, name: str) -> str:
    """The lines of one recorder's block in a rendered screen."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"{name} "))
    end = next((i for i in range(start + 1, len(lines)) if lines[i][:1] not in (" ", "")), len(lines))
    return "\n".join(lines[start:end])


# ---------------------------------------------------------------------------- render()


def test_recording_shows_the_take_elapsed_time_and_every_recorder():
    text = render(_status(take_faults={"mocap": {"counts": {"dropped": 2}}}), _recorders(), now=100.0)
    first = text.splitlines()[0]
    assert first.startswith("RECORDING  S01/T003  01:12.4") and first.endswith("80.0 GiB free")
    assert "89.98" not in text and "90.0 fps" in _block(text, "mocap") and "dropped 2" in _block(text, "mocap")
    assert "latency 5.6 ms (Motive 4.6 ms)" in text
    assert "90.000 Hz  locked" in _block(text, "pulse")
    assert "overflows 0" in _block(text, "audio") and "XRUN" not in text
    assert "restarts 0" in _block(text, "mocap")
    assert "STALE" not in text and "CLIP" not in text and "DOWN" not in text
    assert "frame 1234" in text and "performers 2" in text and "~" not in text  # wrapped, not cut
    assert "disk" not in _block(text, "audio")  # the same file system as the root: the header says it


def test_datagrams_from_other_senders_are_shown_in_capitals():
    assert "FOREIGN" not in _block(render(_status(), _recorders(), now=100.0), "mocap")
    text = render(_status(take_faults={"mocap": {"counts": {"foreign": 2000}}}), _recorders(mocap={"foreign": 2100}), now=100.0)
    assert "FOREIGN 2000" in _block(text, "mocap")


def test_a_recorder_disk_is_shown_when_it_differs_from_the_roots():
    text = render(_status(), _recorders(audio={"disk_free_bytes": 3 * GIB}), now=100.0)
    assert "disk 3.0 GiB" in _block(text, "audio") and "disk" not in _block(text, "mocap")


def test_idle_shows_no_take_and_the_last_one():
    status = _status("idle", last_take={"path": "/data/takes/S01/T002", "state": "ready", "verdict": "locked", "error": None})
    text = render(status, _recorders(), now=100.0)
    first = text.splitlines()[0]
    assert first.startswith("IDLE  (no take)  last take S01/T002: ready, sync locked")
    assert "RECORDING" not in text
    # the take being finalized is named, not the one before it (still last_take until this one is done)
    finalizing = render(_status("finalizing", finalizing="/x/S01/T003", last_take={"path": "/x/S01/T002"}), {}, 100.0)
    assert finalizing.startswith("FINALIZING  S01/T003") and "T002" not in finalizing.splitlines()[0]
    assert render({}, {}, 0.0) == "coordinator: no status yet"


def test_hours_in_the_elapsed_time():
    assert render(_status(elapsed_s=3723.25), _recorders(), 100.0).startswith("RECORDING  S01/T003  1:02:03.2")


def test_audio_meters_per_channel():
    text = _block(render(_status(), _recorders(audio={"rms_dbfs": [-30.0, -150.0, -16.0]}), now=100.0), "audio")
    lines = text.splitlines()
    assert lines[2].split()[:6] == ["in1", "peak", "-12.0", "rms", "-30.0", "dBFS"]
    assert lines[3].split()[:6] == ["in2", "peak", "-30.0", "rms", "-inf", "dBFS"]  # digital silence
    assert lines[4].split()[:3] == ["in3", "sync", "peak"]
    # the bar: '#' up to the RMS, '-' on to the peak, over -60..0 dBFS
    assert meter(-12.0, -30.0, 20) == "[" + "#" * 10 + "-" * 6 + " " * 4 + "]"
    assert meter(None, None, 10) == "[" + " " * 10 + "]"
    assert meter(-150.0, -150.0, 10) == "[" + " " * 10 + "]"
    assert meter(0.0, -3.0, 10) == "[" + "#" * 10 + "]"
    assert meter(5.0, 1.0, 10) == "[" + "#" * 10 + "]"  # never past its width
    assert meter(-12.0, -30.0, 30) in lines[2]  # 30 cells at 100 columns


def test_clipping_is_flagged_on_its_channel_only():
    recs = _recorders(audio={"peak_dbfs": [0.0, CLIP_DBFS - 0.1, CLIP_DBFS]})
    lines = _block(render(_status(), recs, now=100.0), "audio").splitlines()
    assert lines[2].endswith("CLIP") and not lines[3].endswith("CLIP") and lines[4].endswith("CLIP")


def test_overflows_and_a_stopped_stream():
    status = _status(take_faults={"audio": {"counts": {"overflows": 3}}})
    text = _block(render(status, _recorders(audio={"overflows": 3, "running": False}), now=100.0), "audio")
    assert "overflows 3 XRUN" in text and "STREAM STOPPED" in text


def test_in_a_take_only_the_takes_own_counts_are_shown():
    """The xruns, drops and disconnects of an earlier take never stay on screen in the next (none counted yet: 0)."""
    from rig.cli.common import status_line
    from rig.cli.monitor import TAKE_COUNTERS
    from rig.coordinator.take_faults import COUNTERS

    assert TAKE_COUNTERS == {key for counters in COUNTERS.values() for key in counters}
    recs = _recorders(audio={"overflows": 10}, mocap={"dropped": 7, "foreign": 5}, pulse={"disconnects": 2})
    for faults in (None, {}, {"audio": {"counts": {}}}, {"audio": {"counts": {"overflows": 0}}}):
        status = _status(take_faults=faults, recorders=recs)
        text = render(status, recs, now=100.0)
        assert "overflows 0" in _block(text, "audio") and "XRUN" not in text, faults
        assert "dropped 0" in _block(text, "mocap") and "FOREIGN" not in text, faults
        line = status_line(status)
        assert "xrun 0" in line and "drop 0" in line and "disconnects" not in line, (faults, line)
    idle = _status("idle", recorders=recs)  # between takes: what the recorders counted
    assert "overflows 10 XRUN" in _block(render(idle, recs, now=100.0), "audio") and "xrun 10" in status_line(idle)


def test_a_recorder_without_fresh_status_is_stale():
    now = 100.0
    recs = _recorders(now, audio={"received_at": now - STALE_S - 1.5})
    text = render(_status(), recs, now)
    assert "STALE (no status for 3.5 s)" in _block(text, "audio").splitlines()[0]
    assert "STALE" not in _block(text, "mocap") and "STALE" not in _block(text, "pulse")
    assert "STALE" not in render(_status(), _recorders(now, audio={"received_at": now - STALE_S + 0.1}), now)
    # the coordinator itself
    text = render(_status(received_at=now - 4.0), _recorders(now), now)
    assert "STALE (no coordinator status for 4.0 s)" in text.splitlines()[1]
    # no time known: no verdict
    recs = _recorders(now)
    del recs["pulse"]["received_at"]
    assert "STALE" not in render(_status(), recs, now)


def test_down_failed_errors_and_pulse_lock():
    recs = _recorders(mocap={"supervisor": {"alive": False, "restarts": 2}},
                      pulse={"state": "failed", "error": "pulse/events.rec: No space left on device", "connected": False})  # fmt: skip
    status = _status(restarts={"mocap": 2, "audio": 0, "pulse": 0}, pulse_lock={"pulse": "off_rate +512 ppm"},
                     last_error="take /data/takes/S01/T003 stopped: disk nearly full", abandoned_takes=["/data/takes/S01/T001"])  # fmt: skip
    text = render(status, recs, now=100.0)
    assert "restarts 2  DOWN" in _block(text, "mocap")
    pulse = _block(text, "pulse")
    assert "FAILED" in pulse.splitlines()[0] and "OFF RATE +512 ppm" in pulse and "NOT CONNECTED" in pulse
    assert "error: pulse/events.rec: No space left on device" in pulse
    assert "error: take /data/takes/S01/T003 stopped: disk nearly full" in text
    assert "rig take recover /data/takes/S01/T001" in text
    assert "NO PULSES" in render(_status(pulse_lock={"pulse": "no_pulses"}), _recorders(pulse={"rate_hz": None}), 100.0)


def test_a_recorder_that_has_not_reported_yet():
    recs = _recorders()
    recs["audio"] = None
    assert "audio  no status yet (starting, or restarting after a crash)" in render(_status(), recs, now=100.0)


@pytest.mark.parametrize("width", [40, 60, 80, 100, 160])
def test_lines_fit_the_width(width):
    status = _status(last_error="x" * 300, root="/very/long/" + "r" * 200)
    recs = _recorders(pulse={"error": "e" * 400})
    text = render(status, recs, now=100.0, width=width)
    assert max(len(line) for line in text.splitlines()) <= width
    assert "\x1b" not in text


def test_silence_level_matches_the_audio_recorder():
    from rig.recorders.audio import SILENCE_DBFS

    assert monitor.SILENCE_DBFS == SILENCE_DBFS


# ---------------------------------------------------------------------------- merging


def _coordinator_message(t_wall_ns: int, recorder_stamps: dict[str, int | None]) -> dict:
    recs = {}
    for name, stamp in recorder_stamps.items():
        recs[name] = None if stamp is None else {"kind": name, "state": "idle", "pid": 7, "t_wall_ns": stamp, "seq": 1,
                                                 "supervisor": {"alive": True, "pid": 7, "restarts": 0}}  # fmt: skip
    return {**_status("idle"), "recorders": recs, "t_wall_ns": t_wall_ns, "seq": 3}


def test_dashboard_ages_embedded_recorder_status_by_the_coordinators_stamps():
    dash = Dashboard()
    t = 1_700_000_000_000_000_000
    # mocap's status was 0.25 s old when the coordinator published; pulse's 3 s (stalled)
    message = _coordinator_message(t, {"mocap": t - 250_000_000, "pulse": t - 3_000_000_000, "audio": None})
    dash.update("status.coordinator", message, 50.0)
    assert dash.heard_coordinator and dash.coordinator["received_at"] == 50.0
    assert dash.recorders["mocap"]["received_at"] == pytest.approx(49.75)
    assert dash.recorders["audio"] is None
    text = render(dash.coordinator, dash.recorders, 50.5)
    assert "STALE" in _block(text, "pulse") and "STALE" not in _block(text, "mocap")
    snap = dash.snapshot(50.5, "tcp://127.0.0.1:5701")
    json.dumps(snap, allow_nan=False)
    assert "received_at" not in snap and all(s is None or "received_at" not in s for s in snap["recorders"].values())
    assert snap["monitor"]["endpoint"] == "tcp://127.0.0.1:5701" and snap["monitor"]["stale"] == ["pulse"]
    assert snap["monitor"]["recorder_age_s"]["mocap"] == pytest.approx(0.75) and snap["monitor"]["coordinator_age_s"] == 0.5
    assert snap["state"] == "idle" and snap["recorders"]["mocap"]["t_wall_ns"] == t - 250_000_000


def test_dashboard_prefers_the_fresher_copy_and_keeps_the_supervisors_view():
    dash = Dashboard()
    t = 1_700_000_000_000_000_000
    dash.update("status.coordinator", _coordinator_message(t, {"mocap": t - 100_000_000}), 10.0)
    # the recorder's own 4 Hz status, fresher than the coordinator's copy
    direct = {"kind": "mocap", "state": "recording", "pid": 7, "fps": 90.0, "t_wall_ns": t + 10**9}
    dash.update("status.mocap", direct, 11.0, role="mocap")
    assert dash.recorders["mocap"]["state"] == "recording" and dash.recorders["mocap"]["received_at"] == 11.0
    assert dash.recorders["mocap"]["supervisor"]["alive"] is True
    # an older copy from the coordinator does not undo it, but its supervisor view is taken
    old = _coordinator_message(t + 2 * 10**8, {"mocap": t - 100_000_000})
    old["recorders"]["mocap"]["supervisor"]["restarts"] = 1
    dash.update("status.coordinator", old, 11.1)
    assert dash.recorders["mocap"]["state"] == "recording" and dash.recorders["mocap"]["supervisor"]["restarts"] == 1
    # a direct message without a role is matched by pid, then by kind
    dash.update("status.mocap", {"kind": "mocap", "state": "idle", "pid": 7}, 12.0)
    assert dash.recorders["mocap"]["state"] == "idle" and set(dash.recorders) == {"mocap"}


# ---------------------------------------------------------------------------- the command


def test_register_adds_the_command():
    parser = argparse.ArgumentParser(prog="rig")
    monitor.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["monitor", "--config", "rig.toml", "--once", "--json", "--duration", "3"])
    assert args.run is monitor.monitor_command and args.once and args.json and args.duration == 3.0 and args.config == "rig.toml"
    args = parser.parse_args(["monitor"])
    assert not args.once and not args.json and args.duration is None and args.config is None


def _monitor(*argv: str, timeout: float = 30.0, **kwargs) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rig.cli.monitor", *argv]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)


def test_a_bad_config_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus]\nstatus = 5\n[devices]\nmocap = \"sim://\"\n")
    done = _monitor("--once", "--config", str(bad))
    assert done.returncode == 2 and "bad.toml" in done.stderr and "bus.status" in done.stderr, done.stderr


@network
def test_once_without_a_coordinator_names_the_endpoint(tmp_path):
    port = free_udp_port()
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f'[devices]\nmocap = "sim://"\n[bus]\nstatus = "tcp://127.0.0.1:{port}"\n')
    started = time.monotonic()
    done = _monitor("--once", "--config", str(cfg))
    took = time.monotonic() - started
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"no coordinator publishing on tcp://127.0.0.1:{port}: is `rig record`/`rig session run` running?" in done.stderr
    assert done.stdout == "" and 4.5 < took < 20, took
    done = _monitor("--once", "--json", "--timeout", "0.5", "--config", str(cfg))
    assert done.returncode == 1 and f"tcp://127.0.0.1:{port}" in done.stderr and done.stdout == ""


def _rig_config(tmp_path: Path, audio: bool) -> Path:
    group = f"239.255.{110 + os.getpid() % 8}.{10 + os.getpid() % 240}"
    path = tmp_path / "rig.toml"
    path.write_text(f"""
[storage]
root = "{tmp_path / 'data'}"
session = "S01"
[devices]
mocap = "sim://"
pulse = "sim://"
{'audio = "sim://"' if audio else ''}
[rates]
fps = 90
sample_rate = 48000
[bus]
control = "tcp://127.0.0.1:{free_udp_port()}"
status = "tcp://127.0.0.1:{free_udp_port()}"
handoff = "tcp://127.0.0.1:{free_udp_port()}"
[sim]
command_port = {free_udp_port()}
data_port = {free_udp_port()}
multicast_group = "{group}"
jack_server = "rig-mon-{os.getpid()}"
audio = "{'jack' if audio else 'none'}"
""")
    return path


@contextlib.contextmanager
def _coordinator(path: Path):
    from rig.cli.simdevices import start_simulated_devices
    from rig.coordinator import Coordinator
    from rig.coordinator.config import load_config

    config = load_config(path)
    old_jack = os.environ.get("JACK_DEFAULT_SERVER")
    sim, devices = start_simulated_devices(config)  # its own process, as rig record runs it
    coordinator = None
    try:
        coordinator = Coordinator(config, devices=devices, min_free_bytes=0, recorder_log_level="WARNING").start()
        assert coordinator.wait_ready(30.0), coordinator.status()
        yield coordinator
    finally:
        if coordinator is not None:
            coordinator.shutdown()
        sim.stop()
        if old_jack is None:
            os.environ.pop("JACK_DEFAULT_SERVER", None)
        else:
            os.environ["JACK_DEFAULT_SERVER"] = old_jack


@network
def test_monitor_a_running_coordinator(tmp_path):
    audio = shutil.which("jackd") is not None
    cfg = _rig_config(tmp_path, audio)
    with _coordinator(cfg) as coordinator:
        endpoint = coordinator.status_address
        time.sleep(1.0)  # a few status rounds: fps and the pulse rate are measured by then
        # --once --json: one merged status line
        done = _monitor("--once", "--json", "--config", str(cfg))
        assert done.returncode == 0, done.stderr
        lines = done.stdout.splitlines()
        assert len(lines) == 1
        snap = json.loads(lines[0])
        assert snap["state"] == "idle" and snap["take"] is None and snap["monitor"]["endpoint"] == endpoint
        roles = ["mocap", "pulse"] + (["audio"] if audio else [])
        assert sorted(snap["recorders"]) == sorted(roles)
        for role in roles:
            s = snap["recorders"][role]
            assert s["kind"] == role and s["state"] == "idle" and s["supervisor"]["alive"] is True
            assert 0 <= snap["monitor"]["recorder_age_s"][role] < STALE_S
        assert snap["monitor"]["stale"] == []
        assert snap["recorders"]["mocap"]["fps"] > 30
        assert snap["pulse_lock"]["pulse"] == "locked"
        if audio:
            assert len(snap["recorders"]["audio"]["peak_dbfs"]) == 3
        # --once while recording: the dashboard
        coordinator.start_take("T001", participants=("P01", "P02"))
        time.sleep(1.0)
        done = _monitor("--once", "--config", str(cfg))
        assert done.returncode == 0, done.stderr
        screen = done.stdout
        assert screen.startswith(f"rig monitor  {endpoint}"), screen
        assert "RECORDING  S01/T001" in screen and "GiB free" in screen, screen
        assert " fps  dropped " in _block(screen, "mocap") and "recording" in _block(screen, "mocap").splitlines()[0]
        assert "Hz  locked" in _block(screen, "pulse")
        if audio:
            assert "in3 sync" in _block(screen, "audio") and "dBFS  [" in _block(screen, "audio")
        assert "STALE" not in screen and "\x1b" not in screen
        # live, not a terminal: one block a second until --duration
        done = _monitor("--duration", "3", "--config", str(cfg))
        assert done.returncode == 0, done.stderr
        assert done.stdout.count(f"rig monitor  {endpoint}") >= 2 and done.stdout.count("RECORDING  S01/T001") >= 2, done.stdout
        # --json live: a line a second; Ctrl-C ends it with 0
        proc = subprocess.Popen([sys.executable, "-m", "rig.cli.monitor", "--json", "--config", str(cfg)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        first = proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert json.loads(first)["state"] == "recording" and all(json.loads(line)["take"] for line in out.splitlines())
        coordinator.stop_take(wait=False)


def test_fixed_recorder_ports_are_subscribed_directly():
    from rig.coordinator.config import parse_config

    config = parse_config('[devices]\nmocap = "sim://"\naudio = "sim://"\npulse = "sim://"\n[bus]\nrecorder_base_port = 6010\n')
    endpoint, subs = monitor._subscribers(config)
    try:
        assert endpoint == config.bus.status
        assert [(role, sub.endpoint, sub.topics) for role, sub in subs] == [
            (None, config.bus.status, ("status.",)),
            ("mocap", "tcp://127.0.0.1:6011", ("status.mocap",)),
            ("audio", "tcp://127.0.0.1:6013", ("status.audio",)),
            ("pulse", "tcp://127.0.0.1:6015", ("status.pulse",)),
        ]  # the supervisor's plan: recorder i publishes on base + 2i + 1
    finally:
        for _, sub in subs:
            sub.close()


def test_a_remote_coordinator_needs_its_public_key(tmp_path):
    from rig.coordinator.config import parse_config

    (tmp_path / "clients").mkdir()
    text = ('[devices]\nmocap = "sim://"\n[bus]\nstatus = "tcp://10.0.0.9:5701"\n'
            '[bus.curve]\nsecret_key_file = "me.key_secret"\nauthorized_keys_dir = "clients"\n')
    config = parse_config(text, base_dir=tmp_path)
    with pytest.raises(ValueError, match="server_public_key_file"):
        monitor._subscribers(config)


@network
def test_once_json_over_curve(tmp_path, capsys):
    import threading

    from rig.bus import StatusPublisher
    from rig.bus.curve import ServerCurve, generate_keypair, save_keypair

    server, client = generate_keypair(), generate_keypair()
    save_keypair(server, tmp_path / "keys" / "coordinator")
    save_keypair(client, tmp_path / "keys" / "monitor")
    port = free_udp_port()
    cfg = tmp_path / "rig.toml"
    cfg.write_text(f'[devices]\nmocap = "sim://"\n[bus]\nstatus = "tcp://127.0.0.1:{port}"\n[bus.curve]\n'
                   f'secret_key_file = "keys/monitor.key_secret"\nserver_public_key_file = "keys/coordinator.key"\n')  # fmt: skip
    stop = threading.Event()
    payload = {k: v for k, v in _status("idle").items() if k != "received_at"}
    with StatusPublisher(f"tcp://127.0.0.1:{port}", curve=ServerCurve(server, allowed_clients=[client.public])) as pub:
        def coordinator():  # publishes as the coordinator does, only faster
            while not stop.wait(0.1):
                pub.publish("status.coordinator", payload)

        thread = threading.Thread(target=coordinator)
        thread.start()
        try:
            parser = argparse.ArgumentParser(prog="rig")
            monitor.register(parser.add_subparsers(dest="command", required=True))
            args = parser.parse_args(["monitor", "--once", "--json", "--config", str(cfg)])
            handler = signal.getsignal(signal.SIGTERM)
            assert args.run(args) == 0
            assert signal.getsignal(signal.SIGTERM) is handler  # restored
        finally:
            stop.set()
            thread.join()
    snap = json.loads(capsys.readouterr().out)
    assert snap["state"] == "idle" and snap["monitor"]["endpoint"] == f"tcp://127.0.0.1:{port}" and snap["seq"] >= 0
