"""``rig record`` as an operator runs it: real processes, Ctrl-C, exit codes."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rig.take import read_manifest, verify

from rig_config import sim_rig_toml

pytestmark = pytest.mark.network


def _config(tmp_path: Path, root: Path) -> Path:
    return sim_rig_toml(tmp_path, root, "cli", session="S07")


def test_ctrl_c_stops_rig_record_cleanly(tmp_path):
    root = tmp_path / "takes"
    proc = subprocess.Popen([sys.executable, "-m", "rig", "record", "--take", "T001", "--config", str(_config(tmp_path, root)),
                             "--participants", "P01,P02"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    take = root / "S07" / "T001"
    deadline = time.monotonic() + 40
    while not (take / "mocap" / "packets.rec").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert any("mocap" in line and "fps" in line and "pulse" in line for line in lines), out  # the status lines
    assert f"take {take}: ready" in out, out
    manifest = read_manifest(take)
    assert manifest["state"] == "ready" and manifest["participants"] == ["P01", "P02"]
    assert manifest["mocap"]["frames"] > 150 and manifest["audio_summary"]["seconds"] > 2
    assert manifest["sync"]["method"] == "sync_channel"
    assert verify(take).ok
    # the same take again: refused, nothing overwritten
    again = subprocess.run([sys.executable, "-m", "rig", "record", "--take", "T001", "--config", str(tmp_path / "rig.toml"),
                            "--duration", "1"], capture_output=True, text=True, timeout=90)  # fmt: skip
    assert again.returncode == 2 and "exists" in again.stderr, again.stderr
    assert verify(take).ok


def test_rig_record_duration_json(tmp_path):
    root = tmp_path / "takes"
    done = subprocess.run([sys.executable, "-m", "rig", "record", "--take", "T002", "--config", str(_config(tmp_path, root)),
                           "--duration", "2", "--json"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    manifest = json.loads(done.stdout)
    assert manifest["state"] == "ready" and manifest["sync"]["verdict"] in ("locked", "degraded")


def test_bad_config_and_names_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[devices]\nmocap = \"natnet://10.0.0.5?bogus=1\"\n")
    r = subprocess.run([sys.executable, "-m", "rig", "record", "--take", "T1", "--config", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "bad.toml:2: devices.mocap" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "rig", "record", "--take", "../T1", "--config", str(_config(tmp_path, tmp_path / "t")),
                        "--duration", "1"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "take" in r.stderr and "../T1" in r.stderr, r.stderr
