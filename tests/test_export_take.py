"""export_take on real takes of the simulated rig, checked with independent readers.

Two takes are recorded once for the module (each ~4 s, real transports: NatNet multicast,
JACK through PortAudio, the pulse box's pty): a conversation of P01 and P02 with a cast, a
protocol step and an operator mark, like the session runner records it; and the same
without any audio device (finalized without a sync map). The exports are then read with
the ``bvh`` package, soundfile and pyxdf, and the BVH's forward kinematics compared with
Motive's own joints.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from xml.etree import ElementTree

import bvh as bvhlib
import numpy as np
import pytest
import pyxdf
import soundfile as sf
from scipy.spatial.transform import Rotation

from rig.cli.common import running_rig, wait_ready
from rig.coordinator.config import load_config
from rig.export import export_take
from rig.export.bvh import motive_offsets
from rig.export.skeleton import JOINT_MAP, JOINT_NAMES
from rig.take.aligned import TakeNotReadyError, open_aligned

from bvh_fk import bvh_positions, read_bvh
from rig_config import sim_rig_toml

pytestmark = pytest.mark.network

STEP = "conversation: conversation1 talk (topics: travel; food)"
CAST = {"P01": {"asset": "Performer1", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}}


def _record(tmp: Path, tag: str, *, audio: bool) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = sim_rig_toml(tmp, tmp / "takes", tag)
    if not audio:  # no audio device: the simulator runs without JACK and the take has no audio
        cfg.write_text(cfg.read_text().replace('audio = "sim://"\n', ""))
    with running_rig(load_config(cfg)) as coordinator:
        wait_ready(coordinator)
        take = coordinator.start_take("T001", participants=tuple(CAST), protocol_step=STEP, cast=CAST)
        time.sleep(1.5)
        coordinator.mark("laugh")
        time.sleep(2.5)
        manifest = coordinator.stop_take(wait=True)
    assert manifest["state"] == "ready", manifest
    return Path(take.path)


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    return {"audio": _record(root / "a", "expa", audio=True), "silent": _record(root / "n", "expn", audio=False)}


@pytest.fixture(scope="module")
def exported(takes, tmp_path_factory):
    take = open_aligned(takes["audio"])
    profile = {"format": 1, "participant": "P01", "version": 3, "created_utc": "2026-01-01T00:00:00+00:00",
               "skeleton": {"method": "test: the asset's own skeleton", "bones": motive_offsets(take.motion("P01")), "missing": {}}}  # fmt: skip
    out = tmp_path_factory.mktemp("out")
    result = export_take(takes["audio"], out, profiles={"P01": profile}, sample_rate=44100, deep={"P01"})
    return take, result, Path(result["directory"])


def _motive_world(motion) -> np.ndarray:
    """Motive's joints in world (m), from the streamed data (root in world, the others local), computed here."""
    n, B = len(motion), len(motion.bone_names)
    rot = Rotation.from_quat(motion.orientations.reshape(-1, 4)).as_matrix().reshape(n, B, 3, 3)
    wr, wp = np.empty_like(rot), np.empty((n, B, 3))
    for b in range(B):
        p = motion.parents[b]
        if p < 0:
            wr[:, b], wp[:, b] = rot[:, b], motion.positions[:, b]
        else:
            wr[:, b] = wr[:, p] @ rot[:, b]
            wp[:, b] = wp[:, p] + (wr[:, p] @ motion.positions[:, b, :, None])[..., 0]
    return wp


def test_the_files_are_there_under_twh_names(exported):
    take, result, out = exported
    names = {p.name for p in out.iterdir()}
    assert names == {"take_T001_hasFingers_deepP01_scale_local.bvh", "take_T001_hasFingers_shallowP02_scale_local.bvh",
                     "take_T001_hasFingers_deepP01_scale_local.wav", "take_T001_hasFingers_shallowP02_scale_local.wav",
                     "P01.bvh", "P02.bvh", "P01.wav", "P02.wav", "T001.xdf", "metadata.json"}  # fmt: skip
    assert (out / "P01.bvh").read_bytes() == (out / "take_T001_hasFingers_deepP01_scale_local.bvh").read_bytes()
    assert (out / "P02.wav").stat().st_ino == (out / "take_T001_hasFingers_shallowP02_scale_local.wav").stat().st_ino
    assert result["warnings"] == ["P02: no calibration profile given: the BVH has the TWH template's bone offsets"]
    with pytest.raises(FileExistsError):
        export_take(take.path, out.parent)


def test_bvh_reads_back_in_the_twh_layout(exported):
    take, result, out = exported
    for p in ("P01", "P02"):
        mocap, names, parents, values = read_bvh(out / f"{p}.bvh")
        assert names == list(JOINT_NAMES)
        assert all(mocap.joint_channels(n) == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"] for n in names)
        assert mocap.frame_time == pytest.approx(1 / 90, abs=1e-7)
        assert mocap.nframes == result["timeline"]["frames"] == len(take.motion(p))  # no dropped frame in this take
        assert np.isfinite(values).all()


def test_forward_kinematics_of_the_bvh_reproduces_motives_joints(exported):
    take, result, out = exported
    _, names, parents, values = read_bvh(out / "P01.bvh")  # calibrated: the profile's offsets
    pos = bvh_positions(names, parents, values)
    motion = take.motion("P01")
    truth = _motive_world(motion) * 100.0
    bones = [b.split("_", 1)[1] for b in motion.bone_names]
    errors = {twh: float(np.abs(pos[:, names.index(twh)] - truth[:, bones.index(m)]).max()) for twh, m in JOINT_MAP.items()}
    for twh in ("b_l_wrist", "b_r_wrist", "b_l_index3", "b_r_index3", "b_l_thumb3"):
        assert errors[twh] < 0.01, (twh, errors[twh])  # cm
    assert max(errors.values()) < 0.01
    # P02 has the template's proportions: only the pelvis is where Motive has it
    _, names2, parents2, values2 = read_bvh(out / "P02.bvh")
    pos2 = bvh_positions(names2, parents2, values2)
    m2 = take.motion("P02")
    assert np.abs(pos2[:, names2.index("b_root")] - _motive_world(m2)[:, 0] * 100).max() < 0.01


def test_wav_is_mono_starts_with_frame_0_and_lasts_as_long(exported, tmp_path):
    take, result, out = exported
    frames = result["timeline"]["frames"]
    for p in ("P01", "P02"):
        info = sf.info(str(out / f"{p}.wav"))
        assert info.channels == 1 and info.samplerate == 44100 and info.subtype == "PCM_24"  # the recording's own
        assert info.frames == frames * 490
    # at the take's own rate, sample n is the recorded sample ceil(position(frame 0) - spf/2) + n
    native = export_take(take.path, tmp_path, formats=("wav",))
    x, sr = sf.read(native["files"]["P01.wav"]["path"], dtype="float32")
    assert sr == 48000 and abs(len(x) - frames * 1600 / 3) <= 0.5
    row = int(take.motion("P01").rows[0])
    a = take.sync.audio_sample
    first = next(r for r in range(len(a)) if np.isfinite(a[r]))
    start = int(np.ceil(a[first] - (first - row) * 1600 / 3 - 800 / 3))  # frame 0's position, extrapolated on the lock
    recorded = take.audio("P01")
    n = np.arange(len(x))
    inside = (start + n >= 0) & (start + n < len(recorded))
    assert np.abs(x[inside] - recorded[start + n[inside]]).max() <= 1e-7  # 24 bits as recorded: the same samples
    assert np.all(x[~inside] == 0.0)  # never recorded: exact zeros
    assert (~inside).sum() == native["files"]["P01.wav"]["zero_samples"]


@pytest.mark.parametrize("dejitter", [True, False])
def test_xdf_streams_are_on_the_genlock_timeline(exported, dejitter):
    take, result, out = exported
    streams, _ = pyxdf.load_xdf(str(out / "T001.xdf"), dejitter_timestamps=dejitter)
    by = {s["info"]["name"][0]: s for s in streams}
    assert set(by) == {"Performer1 mocap", "Performer2 mocap", "P01 headset", "P02 headset", "pulses", "markers"}
    for asset, p in (("Performer1", "P01"), ("Performer2", "P02")):
        s = by[f"{asset} mocap"]
        motion = take.motion(p)
        assert s["time_stamps"][0] == take.sync.genlock_time[motion.rows[0]]
        assert s["time_stamps"][-1] == take.sync.genlock_time[motion.rows[-1]]
        assert np.array_equal(s["time_stamps"], motion.times)
        hip = s["time_series"][:, 0:3]
        assert np.allclose(hip, motion.positions[:, 0], atol=1e-6)  # the root: world in both
        wrist = motion.bone_names.index(f"{asset}_LHand")
        assert np.allclose(s["time_series"][:, wrist * 7 : wrist * 7 + 3], _motive_world(motion)[:, wrist], atol=1e-5)
    audio = by["P01 headset"]
    assert audio["info"]["nominal_srate"] == ["48000.0"] and audio["time_series"].dtype == np.float32
    assert np.array_equal(audio["time_series"][:, 0], take.audio("P01"))
    a, t = take.sync.audio_sample, take.sync.genlock_time
    ok = np.isfinite(a) & np.isfinite(t)
    stamped = np.interp(a[ok], np.arange(len(audio["time_stamps"])), audio["time_stamps"])
    assert np.max(np.abs(stamped - t[ok])) < 1 / 48000
    markers = by["markers"]
    labels = [row[0] for row in markers["time_series"]]
    assert "laugh" in labels
    laugh = markers["time_stamps"][labels.index("laugh")]
    assert 0.5 < laugh < 3.5  # marked 1.5 s into a 4 s take
    pulses = by["pulses"]
    assert np.allclose(np.diff(pulses["time_stamps"]), np.diff(pulses["time_series"][:, 0]) / 90.0)  # counted


def test_durations_agree_within_a_frame(exported):
    take, result, out = exported
    bvh_s = bvhlib.Bvh((out / "P01.bvh").read_text()).nframes / 90.0
    wav_s = sf.info(str(out / "P01.wav")).duration
    streams, _ = pyxdf.load_xdf(str(out / "T001.xdf"), dejitter_timestamps=False)
    mocap = next(s for s in streams if s["info"]["name"][0] == "Performer1 mocap")["time_stamps"]
    xdf_s = mocap[-1] - mocap[0] + 1 / 90
    assert abs(bvh_s - wav_s) < 1 / 90 and abs(bvh_s - xdf_s) < 1 / 90
    for name, f in result["files"].items():
        assert abs(f["duration_s"] - bvh_s) < 1 / 90, name


def test_metadata_names_the_take_the_step_and_the_calibration(exported):
    take, result, out = exported
    meta = json.loads((out / "metadata.json").read_text())
    assert (meta["session"], meta["take"], meta["subsession"], meta["kind"], meta["phase"]) == ("S01", "T001", "conversation1", "conversation", "talk")
    assert meta["topics"] == ["travel", "food"]
    p1, p2 = meta["participants"]["P01"], meta["participants"]["P02"]
    assert p1["calibration"]["version"] == 3 and p1["offsets"] == "partly calibrated"  # all but the Hip (not streamed)
    assert p1["calibration"]["bone_lengths_m"]["LFArm"] > 0.2
    assert p2["calibration"] is None and p2["offsets"] == "template" and p1["deep"] and not p2["deep"]
    assert meta["sync"]["verdict"] == take.sync.verdict and meta["sync"]["method"] == take.sync.method
    assert meta["timeline"]["frames"] == result["timeline"]["frames"] and meta["timeline"]["wav_sample_rate"] == 44100
    assert any(e["kind"] == "mark" and e["label"] == "laugh" and 45 < e["frame"] < 315 for e in meta["events"])
    assert meta["software"]["name"] == "talking-hands-rig"
    assert meta["files"]["P01.bvh"]["alias_of"] == "take_T001_hasFingers_deepP01_scale_local.bvh"


def test_a_take_that_is_not_ready_is_refused(takes, tmp_path):
    copy = tmp_path / "S01" / "T001"
    shutil.copytree(takes["audio"], copy)
    manifest = json.loads((copy / "take.json").read_text())
    (copy / "take.json").write_text(json.dumps({**manifest, "state": "stopped"}))
    with pytest.raises(TakeNotReadyError, match="not ready"):
        export_take(copy, tmp_path / "out")
    (copy / "take.json").write_text(json.dumps(manifest))
    with open(copy / "mocap" / "motion.npz", "r+b") as f:  # one flipped byte
        f.seek(100)
        b = f.read(1)
        f.seek(100)
        f.write(bytes([b[0] ^ 0xFF]))
    with pytest.raises(TakeNotReadyError, match="verification"):
        export_take(copy, tmp_path / "out")
    assert not (tmp_path / "out" / "T001").exists()


@pytest.mark.parametrize(("field", "value"), [("take", "../../escaped"), ("session", "/etc"), ("cast", {"../P9": {"asset": "x"}}),
                                             ("participants", ["P01", "a/b"])])  # fmt: skip
def test_a_crafted_manifest_cannot_name_paths_outside_the_output(takes, tmp_path, field, value):
    from rig.take import TakeError

    copy = tmp_path / "S01" / "T001"
    shutil.copytree(takes["audio"], copy)
    manifest = json.loads((copy / "take.json").read_text())
    (copy / "take.json").write_text(json.dumps({**manifest, field: value}))
    out = tmp_path / "deep" / "out"
    with pytest.raises(TakeError, match=field.rstrip("s") if field != "cast" else "cast key"):
        export_take(copy, out)
    for what in ("features", "export"):  # the CLI says what is wrong, exit 1, and writes nothing
        done = subprocess.run([sys.executable, "-m", "rig", what, str(copy.parent), "--out", str(out)], capture_output=True, text=True, timeout=120)
        assert done.returncode != 0 and field.rstrip("s") in done.stdout + done.stderr, (what, done.stdout, done.stderr)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*") if "S01" not in p.parts) in ([], ["deep"], ["deep", "deep/out"])


def test_a_take_without_audio_still_exports_its_motion(takes, tmp_path):
    result = export_take(takes["silent"], tmp_path)
    out = Path(result["directory"])
    assert sorted(p.name for p in out.iterdir() if p.suffix == ".wav") == []
    assert any("no audio" in w and "WAV" in w for w in result["warnings"])
    assert any("no sync map" in w for w in result["warnings"])
    mocap = bvhlib.Bvh((out / "P01.bvh").read_text())
    assert mocap.get_joints_names() == list(JOINT_NAMES) and mocap.nframes > 300
    streams, _ = pyxdf.load_xdf(str(out / "T001.xdf"))
    assert {s["info"]["type"][0] for s in streams} == {"MoCap", "Pulse", "Markers"}
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["sync"]["verdict"] == "unlocked" and "wav" not in meta["participants"]["P01"]


def _ffprobe(path: Path) -> dict:
    if shutil.which("ffprobe") is None:
        pytest.skip("ffprobe is not installed (apt-get install ffmpeg; ./setup.sh --test does)")
    done = subprocess.run(["ffprobe", "-v", "error", "-show_streams", "-show_format", "-of", "json", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_wav_is_a_broadcast_wav_with_its_take_and_time_of_day(takes, tmp_path):
    """bext and iXML, read back by wavinfo and ffprobe: who, which take, and WAV sample 0 as samples since midnight
    on the timecode Motive stamped (the simulated rig's LTC starts at 10:00:00:00)."""
    from wavinfo import WavInfoReader

    take = open_aligned(takes["audio"])
    result = export_take(takes["audio"], tmp_path, formats=("wav",))
    meta = json.loads(Path(result["metadata"]).read_text())
    tod = take.sync.stats["time_of_day"]
    for p, channel in (("P01", 1), ("P02", 2)):
        path = Path(result["directory"]) / f"{p}.wav"
        start = meta["participants"][p]["wav_start_genlock_s"]
        expected = round(((start + tod["offset_s"]) % 86_400) * 48_000)
        assert result["files"][f"{p}.wav"]["time_reference"] == expected
        assert 36_000 * 48_000 <= expected < 36_600 * 48_000  # within ten minutes of the sim's 10:00:00:00
        info = WavInfoReader(str(path))
        assert (info.fmt.sample_rate, info.fmt.channel_count, info.fmt.bits_per_sample) == (48_000, 1, 24)
        bext = info.bext
        assert bext.originator == "talking-hands-rig" and bext.time_reference == expected
        assert "T001" in bext.description and f"{p} headset (input {channel})" in bext.description
        assert bext.originator_ref == f"{take.manifest['session']}/T001/{p}"
        assert bext.originator_date == take.manifest["started_utc"][:10]
        assert bext.coding_history.startswith("A=PCM,F=48000,W=24,M=mono,T=talking-hands-rig")
        ixml = info.ixml
        assert (ixml.scene, ixml.take) == (take.manifest["session"], "T001")
        assert [t.name for t in ixml.track_list] == [f"{p} headset (input {channel})"]
        speed = ElementTree.fromstring(ixml.xml_str()).find("SPEED")
        assert (speed.findtext("TIMECODE_RATE"), speed.findtext("TIMECODE_FLAG")) == (f"{tod['timecode_rate']}/1", "NDF")
        stamp = int(speed.findtext("TIMESTAMP_SAMPLES_SINCE_MIDNIGHT_HI")) << 32
        assert stamp + int(speed.findtext("TIMESTAMP_SAMPLES_SINCE_MIDNIGHT_LO")) == expected
        probe = _ffprobe(path)
        stream, tags = probe["streams"][0], probe["format"]["tags"]
        assert (stream["codec_name"], stream["sample_rate"], stream["channels"]) == ("pcm_s24le", "48000", 1)
        assert int(tags["time_reference"]) == expected and tags["encoded_by"] == "talking-hands-rig"  # bext Originator
        assert tags["originator_reference"] == bext.originator_ref and "T001" in tags["comment"]
        x, _ = sf.read(str(path), dtype="float32")  # the samples are untouched by the chunks
        assert len(x) == result["files"][f"{p}.wav"]["samples"]


@pytest.mark.parametrize("subtype, codec, bits", [("PCM_16", "pcm_s16le", 16), ("FLOAT", "pcm_f32le", 32)])
def test_rig_export_subtype(takes, tmp_path, subtype, codec, bits):
    session = takes["audio"].parent
    done = subprocess.run([sys.executable, "-m", "rig", "export", str(session), "--formats", "wav", "--subtype", subtype,
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    path = tmp_path / session.name / "T001" / "P01.wav"
    assert sf.info(str(path)).subtype == subtype
    probe = _ffprobe(path)
    assert probe["streams"][0]["codec_name"] == codec and "time_reference" in probe["format"]["tags"]
    from wavinfo import WavInfoReader

    assert WavInfoReader(str(path)).bext.coding_history.startswith(f"A=PCM,F=48000,W={bits},")


def test_bvh_euler_channels_are_continuous_and_the_same_rotations_as_wrapped(exported, tmp_path):
    """The default BVH's rotation channels never jump by a turn or a branch flip; read back with the bvh package and
    this test's own forward kinematics they give the joints the wrapped (TWH-style) export gives (and the default
    export's joints are Motive's: test_forward_kinematics_of_the_bvh_reproduces_motives_joints)."""
    take, result, out = exported
    assert result["files"]["P01.bvh"]["euler"] == "continuous"
    smooth_dir = Path(export_take(take.path, tmp_path / "c", formats=("bvh",))["directory"])
    wrapped = export_take(take.path, tmp_path / "w", formats=("bvh",), euler="wrapped")
    assert wrapped["files"]["P01.bvh"]["euler"] == "wrapped"
    for p in ("P01", "P02"):
        _, names, parents, smooth = read_bvh(smooth_dir / f"{p}.bvh")
        _, _, _, raw = read_bvh(Path(wrapped["directory"]) / f"{p}.bvh")
        steps = np.abs(np.diff(smooth[:, :, 3:], axis=0))
        assert steps.max() < 30.0, (p, steps.max())  # degrees per frame at 90 fps: only the motion itself
        assert np.abs(raw[:, :, 3:]).max() <= 180.0 + 1e-4  # wrapped: scipy's principal angles
        pos_smooth = bvh_positions(names, parents, smooth)
        pos_raw = bvh_positions(names, parents, raw)
        assert np.abs(pos_smooth - pos_raw).max() < 0.01, p  # cm: the same rotations


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return name
    pytest.skip("no headless Chromium (apt-get install chromium; ./setup.sh --test does)")


def test_the_take_report_loads_in_chromium_with_every_image(takes, tmp_path):
    """rig report writes the take's page and the session's index; headless Chromium opens each: it loads, nothing
    reaches the console, every image decodes (the page's own check), and a screenshot is kept."""
    browser = _chromium()
    session = takes["audio"].parent
    out = tmp_path / "reports"
    done = subprocess.run([sys.executable, "-m", "rig", "report", str(session), "--out", str(out), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    index = Path(json.loads(done.stdout)["index"])
    page = out / "T001.html"
    assert index.is_file() and page.is_file() and 'href="T001.html"' in index.read_text().replace("'", '"')
    summary = json.loads((out / "T001.json").read_text())
    assert summary["verdict"] == "locked" and set(summary["bleed_db"]) == {"P01", "P02"}
    for html_file, images in ((page, 5), (index, 0)):
        run = subprocess.run([browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
                              "--virtual-time-budget=5000", "--dump-dom", html_file.as_uri()],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-2000:]
        assert f'data-images="ok {images}"' in run.stdout if images else 'data-images="ok' in run.stdout, run.stdout[-500:]
        console = [line for line in run.stderr.splitlines() if ":CONSOLE" in line]
        assert not console, console
    shot = tmp_path / "T001.png"
    subprocess.run([browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,2600",
                    f"--screenshot={shot}", page.as_uri()], capture_output=True, timeout=120)
    assert shot.stat().st_size > 50_000  # the artefact: a page with its plots drawn
    print(f"report screenshot: {shot}")
