"""The paper's §3.3 analysis on a real simulated session: the analysis finds the simulator's couplings.

One session is recorded for the module on the simulated rig (NatNet multicast, JACK through
PortAudio, the pulse box's pty, ZMQ), through ``rig session run --auto``: a 25 s free
conversation and a short retelling, no calibration steps (the participants' profiles exist).
(25 s, not 40: in this simulated conversation every coupling below still clears its threshold
at 25 s by as much as at 40 s, the tightest being a finger speed's correlation with its own
loudness at lag 0, 0.22 against 0.1, also with the recorded window shifted by up to 16 s; three
other simulated conversations pass too. At 20 s the speech-gesture margins grow thin.)
The simulator (``rig.sim.performers``, ``rig.sim.conversation``) moves each person's fingers
with their own wrist and makes hand motion follow the speaker's syllables, so:

* wrist-finger coupling: intra-person correlation of wrist speed and finger speed clearly
  positive on both sides, and a strong arm-hand group cell;
* speech-gesture coupling: a person's finger speed cross-correlates with their own loudness
  with a clearly positive peak near lag 0, well above its correlation with the other's loudness.

Also: the take's FK agrees with Motive's labeled glove markers, the synthesis data of a real
take carry the acoustic columns, and ``rig analyze`` prints its summary.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from calibration.profile import ParticipantProfile, ProfileStore
from features.analysis import FEATURES, GROUPS, analyze_session
from features.motion import motion_features
from features.quaternions import qconj, qrot
from features.synthesis import load_synthesis, write_synthesis
from rig.cli import analyze as analyze_cli
from rig.take.aligned import open_aligned

from rig_config import sim_rig_toml

pytestmark = pytest.mark.network

PROTOCOL = """
[session]
name = "S33"
[[participants]]
id = "P01"
role = "A"
[[participants]]
id = "P02"
role = "B"
[calibration]
steps = []
reuse_profiles = true
[[subsessions]]
name = "conversation1"
kind = "conversation"
topics = 2
target_s = 25
[[subsessions]]
name = "retelling1"
kind = "retelling"
watcher = "B"
video = "story-2"
watch_s = 1
tell_target_s = 3
retell_target_s = 3
"""
CONVERSATION = "conversation1-talk-pair"


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("analysis-session")
    root = tmp / "root"
    root.mkdir()
    cfg = sim_rig_toml(tmp, root, "features-analysis")
    protocol = tmp / "protocol.toml"
    protocol.write_text(PROTOCOL)
    for p in ("P01", "P02"):
        ProfileStore(root).save(ParticipantProfile.new(p, notes="made by the test"))
    run = subprocess.run([sys.executable, "-m", "rig", "session", "run", str(protocol), "--auto", "--config", str(cfg)],
                         capture_output=True, text=True, timeout=420)  # fmt: skip
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    session_dir = root / "S33"
    # a calibration take beside them (its manifest is all the analysis reads of it): skipped
    fake = session_dir / "P01-rom"
    fake.mkdir()
    manifest = json.loads((session_dir / "retelling1-tell-P02" / "take.json").read_text())
    manifest |= {"take": "P01-rom", "protocol_step": "calibration: rom P01"}
    (fake / "take.json").write_text(json.dumps(manifest))
    return session_dir


@pytest.fixture(scope="module")
def report(session, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("analysis-out") / "an"
    return analyze_session(session, out, backend="numpy")


def test_the_analysis_reads_every_conversation_and_retelling_take_and_skips_calibration(report):
    assert sorted(t["take"] for t in report["takes"]) == [CONVERSATION, "retelling1-retell-P01", "retelling1-tell-P02"]
    assert {t["kind"] for t in report["takes"]} == {"conversation", "retelling"}
    assert report["skipped"] == [{"take": "P01-rom", "reason": "a calibration take"}]
    assert report["participants"] == ["P01", "P02"]
    conv = next(t for t in report["takes"] if t["take"] == CONVERSATION)
    assert conv["seconds"] > 20 and conv["acoustic"]  # the whole 25 s take
    for p in ("P01", "P02"):
        m = np.array(report["intra"][p]["matrix"], dtype=float)
        assert m.shape == (len(FEATURES), len(FEATURES)) and np.allclose(np.diag(m), 1.0)
        assert np.allclose(m, m.T, equal_nan=True)
        assert np.array(report["intra"][p]["group_matrix"], dtype=float).shape == (len(GROUPS), len(GROUPS))
    inter = report["inter"]["P01|P02"]
    assert np.array(inter["matrix"], dtype=float).shape == (len(FEATURES), len(FEATURES))


def test_wrist_finger_coupling_is_found(report):
    for p in ("P01", "P02"):
        f = report["findings"][p]
        for side in "LR":
            assert f["wrist_finger_r"][side] > 0.3, (p, side, f)
        for cell in ("LArm~LHand", "RArm~RHand"):
            assert abs(f["arm_hand_cells"][cell]) > 0.5, (p, cell, f)
        # and the group cell names the pair it took from the two groups
        g = report["intra"][p]
        i, j = g["groups"].index("LArm"), g["groups"].index("LHand")
        a, b = g["group_pairs"][i][j]
        assert a in GROUPS["LArm"] and b in GROUPS["LHand"]


def test_speech_gesture_coupling_is_found(report):
    lags = np.array(report["xcorr_lags_s"])
    assert lags[0] == pytest.approx(-2.0) and lags[-1] == pytest.approx(2.0)
    for p in ("P01", "P02"):
        own = report["xcorr"][p]["finger_speed~own_loudness"]
        other = report["xcorr"][p]["finger_speed~other_loudness"]
        assert len(own["r"]) == len(lags)
        assert own["peak_r"] > 0.2, (p, own["peak_r"])
        assert abs(own["peak_lag_s"]) <= 0.5, (p, own["peak_lag_s"])
        assert own["r_at_0"] > 0.1, (p, own["r_at_0"])
        assert own["peak_r"] > other["peak_r"] + 0.1, (p, own["peak_r"], other["peak_r"])
        assert own["r_at_0"] > other["r_at_0"] + 0.1, (p, own["r_at_0"], other["r_at_0"])
        # pitch curves exist (the simulator does not couple pitch to motion: no claim on their size)
        assert len(report["xcorr"][p]["finger_speed~own_pitch"]["r"]) == len(lags)


def test_plots_and_the_report_are_written(report):
    out = Path(report["out_dir"])
    assert sorted(report["plots"]) == ["inter_P01_P02.png", "intra_P01.png", "intra_P02.png", "xcorr_P01.png", "xcorr_P02.png"]
    for name in report["plots"]:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
    on_disk = json.loads(Path(report["report"]).read_text())
    assert on_disk["findings"] == report["findings"]
    with pytest.raises(FileExistsError):
        analyze_session(report["session_dir"], out, backend="numpy", plots=False)


def test_rig_analyze_prints_the_summary(session, tmp_path):
    parser = argparse.ArgumentParser(prog="rig")
    analyze_cli.register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "cli"
    args = parser.parse_args(["analyze", str(session), "--out", str(out), "--backend", "numpy"])
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert args.run(args) == 0
    text = buf.getvalue()
    assert "session S33: 3 take(s) analysed" in text and "skipped P01-rom: a calibration take" in text
    assert "P01: wrist-finger speed r" in text and f"report: {out / 'report.json'}" in text
    assert str(out / "xcorr_P02.png") in text
    again = parser.parse_args(["analyze", str(session), "--out", str(out)])
    assert again.run(again) == 2  # the report is not overwritten
    default = parser.parse_args(["analyze", str(session), "--backend", "numpy", "--json"])
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert default.run(default) == 0
    printed = json.loads(buf.getvalue())
    assert printed["out_dir"] == str(session / "analysis")
    shutil.rmtree(session / "analysis")


def test_fk_of_the_take_agrees_with_the_labeled_glove_markers(session):
    """The bone poses FK builds from the streamed local rotations hold Motive's glove markers rigidly, where the body puts them."""
    from rig.sim.performers import DEFAULT_BODIES
    from rig.devices.skeleton import GLOVE_MARKERS, MARKER_NAMES

    take = open_aligned(session / CONVERSATION)
    mf = motion_features(take, "P01")
    bones, offsets = DEFAULT_BODIES[0].marker_offsets()
    with np.load(session / CONVERSATION / "mocap" / "motion.npz") as npz:
        m_fn, m_off, m_id, m_pos = (npz[f"markers/{k}"] for k in ("frame_number", "offsets", "id", "position"))
    frame_at = {int(f): i for i, f in enumerate(mf.frame_number)}
    checked = 0
    for name in GLOVE_MARKERS:
        marker = MARKER_NAMES.index(name)
        want_id = (1 << 16) | (marker + 1)  # Performer1 streams as skeleton 1; marker ids are 1-based
        local = []
        for k in range(0, len(m_fn), 7):
            i = frame_at.get(int(m_fn[k]))
            ids = m_id[m_off[k] : m_off[k + 1]]
            hit = np.flatnonzero(ids == want_id)
            if i is None or not len(hit):
                continue
            p = m_pos[m_off[k] + hit[0]].astype(float)
            b = bones[marker]
            local.append(qrot(qconj(mf.world_quats[i, b]), p - mf.world_positions[i, b]))
        local = np.array(local)
        assert len(local) > 100, name
        assert np.max(np.std(local, axis=0)) < 1e-3, (name, np.std(local, axis=0))
        assert np.linalg.norm(np.median(local, axis=0) - offsets[marker]) < 1e-3, name
        checked += 1
    assert checked == len(GLOVE_MARKERS)


def test_synthesis_data_of_a_real_take(session, tmp_path):
    take = open_aligned(session / CONVERSATION)
    from features.acoustic import acoustic_features

    summary = write_synthesis(take, "P02", tmp_path, acoustic=acoustic_features(take, "P02", backend="numpy"))
    data = load_synthesis(summary["path"])
    assert data["acoustic_names"].tolist() == ["loudness", "alpha_ratio"]
    assert data["participant"].item() == "P02" and data["asset"].item() == "Performer2"
    assert 0.1 < data["mask"].mean() < 0.95 and data["valid"].mean() > 0.95
    assert np.isfinite(data.inputs(masked=True)).all()
    assert any("no skeleton" in w for w in summary["warnings"])  # the test's profiles carry no calibration


def _rig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=300)


def test_rig_features_and_export_run_over_the_session_in_parallel(session, tmp_path):
    takes = [CONVERSATION, "retelling1-retell-P01", "retelling1-tell-P02"]
    done = _rig("features", str(session), "--backend", "numpy", "--jobs", "2", "--out", str(tmp_path / "features"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3 of 3 take(s) done" in done.stdout and "P01-rom" not in done.stdout  # the calibration take is left out
    for take in takes:
        out = tmp_path / "features" / session.name / take
        for p in ("P01", "P02"):
            data = load_synthesis(out / f"synthesis-{p}.npz")
            assert data.frames > 0 and "loudness" in data["acoustic_names"].tolist()
            acoustic = np.load(out / f"acoustic-{p}.npz")
            assert acoustic["values"].shape[0] == np.load(session / take / "sync.npz")["frame_number"].shape[0]
        report = json.loads((out / "features.json").read_text())
        assert report["participants"] == ["P01", "P02"]
        # the backend that ran (asked for by name here), and its version
        assert (report["backend"], report["backend_requested"]) == ("numpy", "numpy")
        assert report["backend_version"] == np.__version__
        assert {p: b["backend"] for p, b in report["backends"].items()} == {"P01": "numpy", "P02": "numpy"}
    done = _rig("export", str(session), "--formats", "bvh,wav", "--out", str(tmp_path / "export"))
    assert done.returncode == 0, done.stdout + done.stderr
    assert sorted(p.name for p in (tmp_path / "export" / session.name / CONVERSATION).glob("P0?.*")) == [
        "P01.bvh", "P01.wav", "P02.bvh", "P02.wav"]  # fmt: skip


def test_rig_features_refuses_a_take_that_is_not_ready_and_does_the_others(session, tmp_path):
    copy = tmp_path / "root" / session.name
    for take in ("retelling1-tell-P02", "retelling1-retell-P01"):
        shutil.copytree(session / take, copy / take)
    manifest = json.loads((copy / "retelling1-tell-P02" / "take.json").read_text())
    (copy / "retelling1-tell-P02" / "take.json").write_text(json.dumps({**manifest, "state": "stopped"}))
    done = _rig("features", str(copy), "--backend", "numpy")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "retelling1-tell-P02: refused:" in done.stdout and "not ready" in done.stdout, done.stdout
    assert "1 of 2 take(s) done" in done.stdout and (tmp_path / "root" / "features" / session.name / "retelling1-retell-P01").is_dir()
    bad = _rig("export", str(copy), "--formats", "bvh,mp4")
    assert bad.returncode == 2 and "mp4" in bad.stderr


def test_rig_export_shows_progress_on_a_terminal_only_and_each_warning_once(session, tmp_path):
    """Stages of the running takes on stderr when it is a terminal (a pseudo-terminal here), nothing when it is not;
    a worker's warnings are printed once, with its take's result, never also as the worker's log lines."""
    import fcntl
    import pty
    import struct
    import termios

    plain = _rig("export", str(session), "--formats", "bvh,xdf", "--out", str(tmp_path / "plain"))
    assert plain.returncode == 0, plain.stdout + plain.stderr
    assert plain.stderr.strip() == "", plain.stderr  # no progress, no worker log lines on a pipe
    warned = [line for line in plain.stdout.splitlines() if line.startswith("  warning: ")]
    assert warned, plain.stdout  # the takes' notes (frames at the edges, the template's offsets) come with the result
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 160, 0, 0))  # a terminal's size (tqdm draws to it)
    seen = []

    def read() -> None:  # while the command runs: a full terminal buffer would block its writes
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: every slave side is closed
                return
            if not chunk:
                return
            seen.append(chunk)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        done = subprocess.run([sys.executable, "-m", "rig", "export", str(session), "--formats", "bvh,xdf", "--jobs", "1",
                               "--out", str(tmp_path / "tty")], stdout=subprocess.PIPE, stderr=slave, text=True, timeout=300)
    finally:
        time.sleep(0.5)  # let the reader drain: closing the last slave fd drops what is still unread
        os.close(slave)
        reader.join(10)
        os.close(master)
    assert done.returncode == 0, done.stdout
    text = b"".join(seen).decode(errors="replace")
    assert "P01 bvh" in text and "xdf" in text and "rig export" in text, text[-2000:]
    for line in warned:
        assert line[len("  warning: "):] not in text  # printed once, on stdout
