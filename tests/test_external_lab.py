"""The whole routine against a separately started ``rig sim``, as a lab runs it against Motive.

``rig sim --truth`` runs on its own (NatNet on UDP, the headsets on a JACK server named in the
audio URL, the pulse box on a pseudo-terminal: :class:`rig.sim.lab.Lab`), and the operator's
commands are given a ``rig.toml`` with the devices' real URLs and ``[motive] simulator = true``
(the cue switch). ``rig calibrate`` calibrates one participant, ``rig session run --auto`` the
other and records a short session. Judged against the simulator's truth: the bone lengths
against ``bodies.json``, the cues against its activity events.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibration.profile import ProfileStore
from calibration.skeleton import UNOBSERVABLE
from rig.sim.lab import Lab
from rig.take import read_manifest, verify

pytestmark = pytest.mark.network

PROTOCOL = """
[session]
name = "L01"

[[participants]]
id = "P01"
role = "A"

[[participants]]
id = "P02"
role = "B"

[calibration]
steps = ["rom"]                # the skeleton: rig calibrate does the audio and clap steps for P01
rom = "quick"
reuse_profiles = true          # P01 was calibrated with rig calibrate

[[subsessions]]
name = "conversation1"
kind = "conversation"
topics = 2
target_s = 5

[[subsessions]]
name = "retelling1"
kind = "retelling"
watcher = "B"
video = "story-1"
watch_s = 1
tell_target_s = 4
retell_target_s = 4
"""


def _rig(*args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=timeout)


def _rms_mm(profile, truth: dict) -> tuple[float, int]:
    lengths = profile.bone_lengths()
    errors = [(lengths[b] - truth[b]) * 1000 for b in lengths if b in truth and b not in UNOBSERVABLE]
    return float(np.sqrt(np.mean(np.square(errors)))), len(errors)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab")
    with Lab(out, cues=True, ltc=None, session="calibration") as running:
        calibrate = _rig("calibrate", "--participant", "P01", "--rom", "quick", "--yes", "--config", str(running.config), timeout=300)
        protocol = out / "L01.toml"
        protocol.write_text(PROTOCOL)
        session = _rig("session", "run", str(protocol), "--auto", "--config", str(running.config), timeout=400)
    yield running, calibrate, session


def test_the_config_names_real_urls_and_the_cue_switch(lab):
    running, _, _ = lab
    text = running.config.read_text()
    assert "natnet://127.0.0.1?" in text and "serial:///" in text and "sim://" not in text
    assert f"hostapi=JACK&jack_server={running.endpoints['jack']['server']}" in text and "simulator = true" in text


def test_rig_calibrate_passes_the_first_time_within_half_a_millimetre(lab):
    running, calibrate, _ = lab
    assert calibrate.returncode == 0, calibrate.stdout + calibrate.stderr
    assert "operator: P01: stand in the T-pose" in calibrate.stdout and "operator: P01: clap five times" in calibrate.stdout
    assert "that did not work" not in calibrate.stdout and "no T-pose" not in calibrate.stdout + calibrate.stderr
    root = running.out / "takes"
    profile = ProfileStore(root).load("P01")
    assert sorted(Path(t).name for t in profile.takes) == ["P01-audio", "P01-claps", "P01-rom"]  # no step redone
    truth = json.loads((running.truth / "bodies.json").read_text())["Performer1"]["bone_lengths"]
    rms, bones = _rms_mm(profile, truth)
    print(f"\nP01 (rig calibrate): {bones} bones, RMS {rms:.3f} mm against the simulator's truth")
    assert bones >= 45 and rms <= 0.5
    assert profile.audio["noise_floor_dbfs"] < profile.audio["speech_dbfs"] - 20
    assert profile.latency["claps"] >= 3 and abs(profile.latency["mean_offset_ms"]) < 11.1  # within a frame
    report = _rig("calibrate", "report", "P01", "--config", str(running.config), "--json", timeout=60)
    assert report.returncode == 0 and json.loads(report.stdout)["version"] == 1


def test_rig_session_run_calibrates_records_and_cues_the_external_simulator(lab):
    running, _, session = lab
    assert session.returncode == 0, session.stdout + session.stderr
    root = running.out / "takes"
    assert "calibration of P01: reusing profile v1" in session.stdout, session.stdout
    session_dir = root / "L01"
    takes = sorted(p.name for p in session_dir.iterdir() if p.is_dir())
    assert takes == ["P02-rom", "conversation1-talk-pair", "retelling1-retell-P01", "retelling1-tell-P02"]
    for take in takes:
        manifest = read_manifest(session_dir / take)
        assert manifest["state"] == "ready" and verify(session_dir / take).ok, (take, manifest.get("error"))
    truth = json.loads((running.truth / "bodies.json").read_text())["Performer2"]["bone_lengths"]
    rms, bones = _rms_mm(ProfileStore(root).load("P02"), truth)
    print(f"\nP02 (rig session run): {bones} bones, RMS {rms:.3f} mm against the simulator's truth")
    assert bones >= 45 and rms <= 0.5
    # the cues reached the simulated performers: the simulator's own record of what they did
    events = [json.loads(line) for line in (running.truth / "events.jsonl").read_text().splitlines()]
    did = [(e["performer"], e["activity"]) for e in events if e.get("event") == "activity"]
    for cue in [("Performer1", "rom-quick"), ("Performer1", "claps"), ("Performer2", "rom-quick"), ("Performer1", "absent"),
                ("Performer2", "speak"), ("Performer1", "silent"), ("Performer1", "speak")]:  # fmt: skip
        assert cue in did, (cue, did)
