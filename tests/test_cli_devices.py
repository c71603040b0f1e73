"""``rig devices``: the configured devices and what the host sees: a real JACK server through
PortAudio, a NatNet server on loopback, a pseudo-terminal, and a host without PortAudio."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

import pytest
from natnet_server import LoopbackServer, free_udp_port

from rig.cli import devices
from rig.coordinator.config import default_config

network = pytest.mark.network


def _devices(*argv: str, env: dict | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "rig.cli.devices", *argv]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def test_register_adds_the_command():
    parser = argparse.ArgumentParser(prog="rig")
    devices.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["devices", "--config", "rig.toml", "--json"])
    assert args.run is devices.devices_command and args.json and args.config == "rig.toml"


def test_the_fallback_knows_the_embedded_default():
    # used when the configuration loader cannot import (no PortAudio): keep it equal to the loader's
    assert devices.DEFAULT_DEVICES == {role: (d.kind, d.url) for role, d in default_config().devices.items()}


@network
def test_natnet_ping():
    server = LoopbackServer(version="4.1", multicast=False).start()
    try:
        found = devices.natnet_ping(f"natnet://127.0.0.1?command_port={server.command_port}&multicast=0")
    finally:
        server.stop()
    assert found["answered"], found
    assert found["app"] == "Motive 3.1" and found["natnet_version"] == "4.1" and found["multicast"] is False
    assert 0 < found["rtt_ms"] < 1000
    port = free_udp_port()
    started = time.monotonic()
    silent = devices.natnet_ping(f"natnet://127.0.0.1?command_port={port}")
    assert not silent["answered"] and f"127.0.0.1:{port}" in silent["error"] and "within 1 s" in silent["error"]
    assert 0.9 < time.monotonic() - started < 3


def test_a_bad_config_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[devices]\naudio = "sounddevice://X?bogus=1"\n')
    done = _devices("--config", str(bad))
    assert done.returncode == 2 and "bad.toml:2: devices.audio" in done.stderr, done.stderr


@network
@pytest.mark.skipif(shutil.which("jackd") is None, reason="jackd is not installed (apt-get install jackd2)")
def test_lists_configured_devices_portaudio_on_jack_serial_and_natnet(tmp_path):
    from rig.sim.jack_backend import JackServer

    motive = LoopbackServer(version="4.1", multicast=True).start()
    silent_port = free_udp_port()
    master, slave = os.openpty()
    pty = os.ttyname(slave)
    cfg = tmp_path / "rig.toml"
    try:
        with JackServer(capture_channels=4) as jack:
            cfg.write_text(f"""
[devices]
mocap = "sim://"
audio = "sim://"
pulse = "sim://"
motive = "natnet://127.0.0.1?command_port={motive.command_port}&multicast=1"
spare_motive = "natnet://127.0.0.1?command_port={silent_port}"
interface = "sounddevice://system?hostapi=JACK&channels=1,2"
missing_interface = "sounddevice://NoSuchInterface?channels=1,2"
box = "serial://{pty}"
gone_box = "serial:///dev/ttyNOSUCH0"
[sim]
jack_server = "{jack.name}"
""")
            env = {k: v for k, v in os.environ.items() if k != "JACK_DEFAULT_SERVER"}  # found through [sim] jack_server
            done = _devices("--json", "--config", str(cfg), env=env)
            text = _devices("--config", str(cfg), env=env)
    finally:
        motive.stop()
        os.close(master)
        os.close(slave)
    # a go/no-go check: three of the devices cannot be used, each is named, and the exit status says no
    assert done.returncode == 1, done.stderr
    assert "NOT READY: spare_motive (NO ANSWER" in done.stderr and "missing_interface (NOT FOUND" in done.stderr
    assert "gone_box (MISSING" in done.stderr
    report = json.loads(done.stdout)
    assert report["ready"] is False
    assert [d["role"] for d in report["devices"] if not d["ok"]] == ["spare_motive", "missing_interface", "gone_box"]
    assert report["config"] == str(cfg) and report["config_note"] is None and report["jack_server"] == jack.name
    by_role = {d["role"]: d for d in report["devices"]}
    roles = ["mocap", "audio", "pulse", "motive", "spare_motive", "interface", "missing_interface", "box", "gone_box"]
    assert list(by_role) == roles
    for role in ("mocap", "audio", "pulse"):
        assert by_role[role]["sim"] and by_role[role]["status"].startswith("simulated") and by_role[role]["kind"] == role
    assert by_role["motive"]["natnet"]["answered"]
    assert by_role["motive"]["status"].startswith("answers: Motive 3.1, NatNet 4.1, multicast")
    assert not by_role["spare_motive"]["natnet"]["answered"] and by_role["spare_motive"]["status"].startswith("NO ANSWER")
    missing = by_role["missing_interface"]["status"]
    assert missing.startswith("NOT FOUND") and "NoSuchInterface" in missing
    assert by_role["box"]["serial"] == {"path": pty, "exists": True, "listed": False, "description": None}
    assert by_role["box"]["status"].startswith("present")
    assert by_role["gone_box"]["status"].startswith("MISSING")
    pa = report["portaudio"]
    assert pa["available"] and pa["error"] is None and pa["version"].startswith("PortAudio")
    jack_api = next(a for a in pa["hostapis"] if a["name"] == "JACK Audio Connection Kit")
    system = next(d for d in pa["input_devices"] if d["hostapi"] == jack_api["index"] and d["name"] == "system")
    assert system["max_input_channels"] == 4 and system["default_samplerate"] == 48000
    # the device both the simulated headsets and the sounddevice:// URL would record from
    assert by_role["interface"]["selects"]["index"] == system["index"] == by_role["audio"]["selects"]["index"]
    assert by_role["interface"]["status"] == f"selects [{system['index']}] 'system' (JACK Audio Connection Kit)"
    assert sorted(system["selected_by"]) == ["audio", "interface"]
    assert isinstance(report["serial_ports"], list) and all("device" in p for p in report["serial_ports"])
    # the same as text
    assert text.returncode == 1, text.stderr
    assert f"[{system['index']}] 'system'  JACK Audio Connection Kit  4 in  48000 Hz" in text.stdout
    assert "<- audio  <- interface" in text.stdout and "NO ANSWER" in text.stdout and "serial ports:" in text.stdout


def test_without_portaudio_the_rest_is_still_listed(tmp_path):
    # a host without libportaudio: sounddevice's import raises as it does there
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sounddevice.py").write_text('raise OSError("PortAudio library not found")\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shim), *filter(None, [os.environ.get("PYTHONPATH")])]))
    done = _devices("--json", env=env)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert not report["portaudio"]["available"] and "PortAudio library not found" in report["portaudio"]["error"]
    assert "libportaudio2" in report["portaudio"]["error"] and "libportaudio2" in done.stderr
    assert [(d["role"], d["status"]) for d in report["devices"]][0] == ("mocap", "simulated")
    # the configuration is still validated: its loader does not need PortAudio (rig.audio imports
    # sounddevice only when a stream is opened)
    assert report["config_note"] is None and report["config"]
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[devices]\ninterface = "sounddevice://OctaMic?channels=1,2"\nbox = "serial:///dev/ttyNOSUCH0"\n')
    text = _devices("--config", str(cfg), env=env)
    assert text.returncode == 1, text.stderr  # neither device can be used
    assert "interface  audio  sounddevice://OctaMic?channels=1,2" in text.stdout
    assert "NOT FOUND: PortAudio is not available" in text.stdout
    assert "MISSING" in text.stdout and "PortAudio: PortAudio is not available" in text.stdout


def test_embedded_default_as_text():
    done = _devices()
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("configuration: <embedded default>\ndevices:\n  mocap  mocap  sim://  simulated\n"), done.stdout
    assert "PortAudio: " in done.stdout and "serial ports:" in done.stdout
