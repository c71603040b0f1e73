"""Finalize reads restarted recorders' segments (<role>/segment-N/): one motion, one sync map, one audio timeline.

The takes are written offline, without processes: the synthetic rig (rig.sim.synthetic) says
what each recorder logged and when it was down, and the recorders' own writers put it on disk.
"""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest

from rig.audio.capture import BLOCK_LOG_KIND, BLOCK_STRUCT, INPUT_OVERFLOW
from rig.natnet import FrameOfData, LabeledMarkers, ModelDefinitions, RigidBodies, RigidBodyDescription, SkeletonData, SkeletonDescription
from rig.natnet.encode import encode
from rig.natnet.messages import ServerInfo
from rig.natnet.version import Version
from rig.store.layout import PULSE_LOG as PULSE_EVENTS
from rig.pulse.log import KIND as PULSE_KIND
from rig.pulse.log import encode_pulse
from rig.recorders.mocap import MocapWriter
from rig.sim.synthetic import RecorderRestart, SyntheticSpec, synthesize
from rig.store import AudioFileWriter, RecordWriter
from rig.take import audio_segments, read_audio
from rig.take import create_take, finalize, info, read_manifest, recover, verify
from rig.store.layout import MANIFEST
from rig.take import finalize_motion
from rig.store.layout import segment_dirs
from rig.take.syncmap import SyncMap

FPS, RATE, BONES = 90.0, 48_000, 3
V41, V31, V40 = Version(4, 1), Version(3, 1), Version(4, 0)
WALL = 1_700_000_000_000_000_000  # any UTC origin: nothing here reads wall times


def segment_path(take_dir, role, k):
    return take_dir / role if k == 0 else take_dir / role / f"segment-{k}"


def bone_positions(frame_number: int) -> np.ndarray:
    """What a frame's bones say: its own number, so a decoded frame can be checked against its datagram."""
    p = np.zeros((BONES, 3))
    p[:, 0] = (frame_number % 1000) / 1000
    p[:, 1] = np.arange(BONES)
    return p


def ramp(first: int, frames: int) -> np.ndarray:
    """Channel 1 of the test audio: its own position in the concatenation (exact in PCM_24)."""
    return ((np.arange(first, first + frames) % 4096) - 2048) / 4096


MODELS = ModelDefinitions([SkeletonDescription("Alice", 1, [RigidBodyDescription(f"Alice_B{b}", b, b - 1, [0, 0.1, 0])
                                                            for b in range(1, BONES + 1)])])  # fmt: skip


def write_mocap(take_dir, synth, versions):
    """Each mocap segment with its own NatNet version(s): ``versions[k]`` is a version, or (v, (index, v2))."""
    info_ = ServerInfo("Motive", Version(3, 1), V41, synth.clock_frequency, 1511, True, "239.255.42.99")
    for k in range(int(synth.mocap_segment.max()) + 1):
        rows = np.flatnonzero(synth.mocap_segment == k)
        version, change = (versions[k], None) if isinstance(versions[k], Version) else versions[k]
        with MocapWriter(segment_path(take_dir, "mocap", k), server_info=info_, version=version) as w:
            if k == 0:  # the definitions current at start; the restarted recorder had none (they carry over)
                w.append_model_definitions(encode(MODELS, version), int(synth.recv_ns[rows[0]]) - 10**6, WALL)
            for i, row in enumerate(rows):
                if change is not None and i == change[0]:
                    version = change[1]
                number = int(synth.frame_number[row])
                bones = RigidBodies.from_columns((1 << 16) | np.arange(1, BONES + 1), bone_positions(number), np.tile([0, 0, 0, 1.0], (BONES, 1)))
                frame = FrameOfData(number, skeletons=[SkeletonData(1, bones)],
                                    labeled_markers=LabeledMarkers.from_columns(LabeledMarkers.make_id(1, [1]), [[number % 7, 0, 0]]),
                                    timestamp=number / FPS, mid_exposure_ticks=int(synth.mid_exposure_ticks[row]),
                                    data_received_ticks=int(synth.mid_exposure_ticks[row]) + 1,
                                    transmit_ticks=int(synth.transmit_ticks[row]), params=0)  # fmt: skip
                recv = int(synth.recv_ns[row])
                w.append(encode(frame, version), recv, WALL + recv, version=version)


def write_audio(take_dir, synth):
    for k in range(int(synth.block_segment.max()) + 1):
        directory = segment_path(take_dir, "audio", k)
        directory.mkdir(parents=True, exist_ok=True)
        first, stop = synth.segment_range(k)
        with AudioFileWriter(directory / "input.rf64", RATE, 2) as f:
            for a in range(first, stop, 48_000):
                n = min(48_000, stop - a)
                f.write(np.c_[synth.render_sync(a, n), ramp(a, n)].astype(np.float32))
        with RecordWriter(directory / "blocks.rec", BLOCK_LOG_KIND) as log:
            for row in np.flatnonzero(synth.block_segment == k):
                status = INPUT_OVERFLOW if synth.block_overflow[row] else 0
                stream_first = int(synth.block_stream_first_sample[row])
                payload = np.array([(stream_first, int(synth.block_frames[row]), stream_first / RATE, 0.0, status)], BLOCK_STRUCT)
                host = int(synth.block_host_ns[row])
                log.append(payload.tobytes(), host, WALL + host)


def write_pulses(take_dir, synth):
    for k in range(int(synth.pulse_segment.max()) + 1):
        directory = segment_path(take_dir, "pulse", k)
        directory.mkdir(parents=True, exist_ok=True)
        with RecordWriter(directory / PULSE_EVENTS, PULSE_KIND) as log:
            for row in np.flatnonzero(synth.pulse_segment == k):
                host = int(synth.pulse_host_ns[row])
                log.append(encode_pulse(int(synth.pulse_index[row]), int(synth.pulse_box_us[row])), host, WALL + host)


def write_take(root, name, synth, versions):
    take = create_take(root, "S01", name, rates={"fps": FPS, "sample_rate": RATE}, audio={"sync_column": 0})
    write_mocap(take.path, synth, versions)
    write_audio(take.path, synth)
    write_pulses(take.path, synth)
    take.stop()
    take.close()
    return take.path


RESTARTS = [RecorderRestart("mocap", 12.0, gap_s=1.5), RecorderRestart("audio", 20.0, gap_s=2.0),
            RecorderRestart("pulse", 8.0, gap_s=1.0), RecorderRestart("mocap", 27.0, gap_s=0.7)]  # fmt: skip


@pytest.fixture(scope="module")
def segmented(tmp_path_factory):
    """A 36 s take: mocap restarted twice (three NatNet versions), audio once (an overflow after), pulse once."""
    synth = synthesize(SyntheticSpec(duration_s=36, seed=7, loss=0.02, overflow_at_s=[30.0], recorder_restarts=RESTARTS))
    root = tmp_path_factory.mktemp("root")
    take_dir = write_take(root, "T001", synth, [V41, (V31, (500, V40)), V40])
    t0 = time.perf_counter()
    manifest = finalize(take_dir)
    return synth, take_dir, manifest, time.perf_counter() - t0


def copy_of(take_dir, tmp_path):
    dst = tmp_path / "S01" / take_dir.name
    shutil.copytree(take_dir, dst)
    return dst


# ---------------------------------------------------------------------------- discovery


def test_segment_dirs_in_numeric_order(tmp_path):
    role = tmp_path / "mocap"
    for name in ("segment-10", "segment-9", "segment-2", "segment-1", "segment-x", "segment-01", "segment-0"):
        (role / name).mkdir(parents=True)
    (role / "segment-3").write_text("a file, not a segment")
    assert [p.relative_to(tmp_path).as_posix() for p in segment_dirs(role)] == [
        "mocap", "mocap/segment-1", "mocap/segment-2", "mocap/segment-9", "mocap/segment-10"]  # fmt: skip
    assert segment_dirs(tmp_path / "nothing") == []


# ---------------------------------------------------------------------------- the segmented take


def test_manifest_lists_segments_and_warns_per_restart(segmented):
    synth, take_dir, m, _ = segmented
    assert m["state"] == "ready"
    assert m["segments"] == {"mocap": ["mocap", "mocap/segment-1", "mocap/segment-2"], "audio": ["audio", "audio/segment-1"],
                             "pulse": ["pulse", "pulse/segment-1"]}  # fmt: skip
    assert "mocap: recorder restarted 2 time(s): 3 segments" in m["warnings"]
    assert "audio: recorder restarted 1 time(s): 2 segments" in m["warnings"]
    assert "pulse: recorder restarted 1 time(s): 2 segments" in m["warnings"]
    assert len(m["warnings"]) == 3, m["warnings"]  # the restarts, nothing else
    for rel in ("mocap/segment-1/packets.rec", "mocap/segment-2/stream.json", "audio/segment-1/input.rf64", "pulse/segment-1/events.rec"):
        assert rel in m["files"]
    assert info(take_dir)["recorder_restarts"] == {"mocap": 2, "audio": 1, "pulse": 1}
    assert verify(take_dir).ok, verify(take_dir).problems


def test_motion_merges_every_segment_with_its_own_version(segmented):
    synth, take_dir, m, _ = segmented
    with np.load(take_dir / "mocap" / "motion.npz") as mz:
        fn = mz["Alice/frame_number"]
        assert np.array_equal(fn, np.unique(synth.frame_number))  # every frame logged, in any segment, once
        assert int(mz["malformed"]) == 0 and int(mz["runs"]) == 1  # a recorder restart is not a server restart
        assert np.all(mz["Alice/run"] == 0)
        # the restarts are gaps of missing frame numbers (the server kept numbering)
        for r in (0, 1):
            before = synth.frame_number[synth.mocap_segment == r].max()
            after = synth.frame_number[synth.mocap_segment == r + 1].min()
            assert not np.any((fn > before) & (fn < after)) and after - before > 0.5 * FPS
        # decoded with the right version: the bones say which frame they are
        expect = np.stack([bone_positions(n) for n in fn]).astype(np.float32)
        assert np.array_equal(mz["Alice/positions"], expect) and mz["Alice/valid"].all()
        # the definitions of segment 0 name the bones of every segment
        assert list(mz["Alice/bone_names"]) == [f"Alice_B{b}" for b in range(1, BONES + 1)]
        assert list(mz["segments"]) == [".", "segment-1", "segment-2"]
        assert list(mz["segment_natnet_version"]) == ["4.1", "3.1", "4.0"]
        assert mz["segment_frames"].sum() == len(synth.frame_number) and list(mz["segment_truncated_at"]) == [-1, -1, -1]
        assert mz["markers/offsets"][-1] == len(fn)
    assert m["motion"]["frames"] == {"Alice": len(fn)} and m["mocap"]["frames"] == len(synth.frame_number)


def test_finalize_motion_of_one_directory_and_explicit_segments(segmented, tmp_path):
    _, take_dir, _, _ = segmented
    copy = copy_of(take_dir, tmp_path)
    only0 = np.load(finalize_motion(copy / "mocap", segments=[copy / "mocap"]))
    assert list(only0["segments"]) == ["."] and only0["Alice/frame_number"].max() < 120_000 + 12.1 * FPS
    plain = np.load(finalize_motion(copy / "mocap" / "segment-1"))  # a plain directory, as recorders call it
    assert list(plain["segments"]) == ["."] and str(plain["natnet_version"]) == "3.1"
    assert len(plain["skeleton1/frame_number"]) > 0 and list(plain["skeleton1/bone_names"]) == [""] * BONES  # no definitions there


def test_sync_map_through_the_restarts_to_the_microsecond(segmented):
    synth, take_dir, m, _ = segmented
    sm = SyncMap.load(take_dir)
    assert sm.method == "sync_channel" and sm.verdict == "locked", sm.warnings
    err = synth.alignment_error_us(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    assert np.sqrt(np.mean(err**2)) < 2.0 and np.max(np.abs(err)) < 10.0
    # frames the restarted mocap recorder logged, mapped into the later audio file
    audio1 = synth.segment_range(1)[0]
    late = np.isin(sm.frame_number, synth.frame_number[synth.mocap_segment == 2]) & (sm.audio_sample > audio1)
    assert late.sum() > 5 * FPS
    assert np.isfinite(sm.audio_sample).sum() > len(sm.frame_number) - 2.2 * FPS  # only the audio gap is unmapped
    # both discontinuities measured from the pulse train: the restart gap, the overflow in the later segment
    audio_gaps = [g for g in sm.gaps if g["stream"] == "audio"]
    assert len(audio_gaps) == 2
    (_, restart_missing), (_, overflow_missing) = synth.dropped_true_samples  # in true order: the restart, the overflow
    assert audio_gaps[0]["at_sample"] == audio1 and abs(audio_gaps[0]["missing_samples"] - restart_missing) < 0.5
    assert restart_missing > 1.5 * RATE and overflow_missing == 1024
    assert abs(audio_gaps[1]["missing_samples"] - overflow_missing) < 0.5
    assert any("discontinuit" in w for w in sm.warnings)


def test_audio_positions_index_the_concatenation(segmented):
    synth, take_dir, m, _ = segmented
    (a0, b0), (a1, b1) = synth.segment_range(0), synth.segment_range(1)
    assert m["audio_summary"]["files"] == [{"path": "audio/input.rf64", "first_position": 0, "frames": b0},
                                           {"path": "audio/segment-1/input.rf64", "first_position": b0, "frames": b1 - a1}]  # fmt: skip
    assert m["audio_summary"]["frames"] == b1 and m["audio_summary"]["overflows"] == 1
    segs = audio_segments(take_dir)
    assert [(s.first_position, s.frames, s.sample_rate, s.channels) for s in segs] == [(0, b0, RATE, 2), (b0, b1 - a1, RATE, 2)]
    x = read_audio(take_dir, b0 - 300, b0 + 200)
    assert x.shape == (500, 2) and x.dtype == np.float32
    assert np.array_equal(x[:, 1], ramp(b0 - 300, 500).astype(np.float32))
    assert np.allclose(x[:, 0], synth.render_sync(b0 - 300, 500), atol=2e-7)
    assert read_audio(take_dir, b1, b1).shape == (0, 2)
    with pytest.raises(ValueError, match=f"{b1 - 10}..{b1 + 1}.*0..{b1}"):
        read_audio(take_dir, b1 - 10, b1 + 1)
    with pytest.raises(ValueError, match="outside"):
        read_audio(take_dir, -1, 5)
    # the audio of frames after the restart: its sync channel edge is where the map says the frame is
    sm = SyncMap.load(take_dir)
    row = int(np.flatnonzero(sm.audio_sample > b0 + 5 * RATE)[0])
    start, stop = sm.audio_range(row, row + 89)
    assert read_audio(take_dir, start, stop, segments=segs).shape == (stop - start, 2)


def test_pulse_segments_are_concatenated(segmented, tmp_path):
    synth, take_dir, _, _ = segmented
    copy = copy_of(take_dir, tmp_path)
    manifest = read_manifest(copy)
    manifest["audio"]["sync_column"] = None  # no sync channel: the pulse box is the evidence
    # the box's delay against the audio, as the take with its sync channel measured it ([rates] box_delay_ms)
    manifest["rates"]["box_delay_ms"] = SyncMap.load(take_dir).stats["box_delay_s"] * 1e3
    (copy / MANIFEST).write_text(json.dumps(manifest))
    m = finalize(copy)
    sm = SyncMap.load(copy)
    assert m["sync"]["method"] == "pulse_box" and not any("restarted" in w for w in sm.warnings)  # no box restart seen
    assert any("misses" in w for w in sm.warnings)  # the pulses of the reader's gap, and only those
    missing = int(synth.pulse_index[-1] - synth.pulse_index[0] + 1 - len(synth.pulse_index))
    assert any(f"misses {missing} pulse" in w for w in sm.warnings), sm.warnings
    err = synth.alignment_error_us(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    assert np.sqrt(np.mean(err**2)) < 100.0
    assert [g["measured_by"] for g in sm.gaps if g["stream"] == "audio"] == ["pulse_box", "pulse_box"]


def test_torn_tails_in_segments_are_read_around_then_recovered(segmented, tmp_path):
    synth, take_dir, before, _ = segmented
    copy = copy_of(take_dir, tmp_path)
    torn = ["mocap/packets.rec", "mocap/segment-1/packets.rec", "audio/blocks.rec", "pulse/events.rec"]
    sizes = {}
    for rel in torn:  # what kill -9 leaves: the start of a record that never finished
        path = copy / rel
        sizes[rel] = path.stat().st_size
        with open(path, "ab") as f:
            f.write(b"\xa5RK\x5a\x40\x00\x00\x00partial")  # a header that says 64 bytes follow; 7 do
    m = finalize(copy)
    assert m["state"] == "ready" and m["sync"]["verdict"] == "locked", m["warnings"]
    assert m["sync"]["mapped_frames"] == before["sync"]["mapped_frames"] and m["motion"] == before["motion"]
    with np.load(copy / "mocap" / "motion.npz") as mz:
        assert list(mz["segment_truncated_at"]) == [sizes["mocap/packets.rec"], sizes["mocap/segment-1/packets.rec"], -1]
    report = verify(copy)
    assert not report.ok and sum("torn tail" in p for p in report.problems) == len(torn), report.problems
    r = recover(copy, force=True)  # it was finalized above: recover refuses a finished take without --force
    assert r["state"] == "recovered" and r["sync"]["verdict"] == "locked"
    assert all(any(m.startswith(rel) for m in r["recovery"]["mismatches"]) for rel in torn), r["recovery"]["mismatches"]
    for rel in torn:
        assert r["recovery"]["records"][rel]["bytes_dropped"] == 15 and (copy / rel).stat().st_size == sizes[rel]
    assert set(r["recovery"]["audio_files"]) == {"audio/input.rf64", "audio/segment-1/input.rf64"}
    assert verify(copy).ok


def test_a_segment_without_its_audio_file_is_left_out_not_fatal(segmented, tmp_path):
    synth, take_dir, _, _ = segmented
    copy = copy_of(take_dir, tmp_path)
    (copy / "audio" / "segment-1" / "input.rf64").unlink()
    m = finalize(copy)
    assert m["state"] == "ready" and m["sync"] is not None
    assert any("segment-1/input.rf64 is missing" in w for w in m["warnings"]), m["warnings"]
    assert [f["path"] for f in m["audio_summary"]["files"]] == ["audio/input.rf64"]
    sm = SyncMap.load(copy)
    assert np.nanmax(sm.audio_sample) < synth.segment_range(0)[1]
    err = synth.alignment_error_us(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    assert np.max(np.abs(err)) < 10.0


def test_an_unreadable_segment_file_is_left_out_not_fatal(segmented, tmp_path):
    synth, take_dir, before, _ = segmented
    copy = copy_of(take_dir, tmp_path)
    for rel in ("mocap/segment-2/packets.rec", "pulse/segment-1/events.rec"):
        with open(copy / rel, "r+b") as f:
            f.write(b"garbage!")  # the file header's magic
    m = finalize(copy)
    assert m["state"] == "ready" and m["sync"]["verdict"] == "locked", m["warnings"]
    assert any(w.startswith("mocap log: mocap/segment-2/packets.rec is unreadable") for w in m["warnings"]), m["warnings"]
    assert any(w.startswith("pulse: pulse/segment-1/events.rec is unreadable") for w in m["warnings"]), m["warnings"]
    late = int((synth.mocap_segment == 2).sum())
    assert m["motion"]["frames"]["Alice"] == before["motion"]["frames"]["Alice"] - late
    assert m["sync"]["frames"] == before["sync"]["frames"] - late


def test_finalize_motion_speed_did_not_regress(segmented):
    _, take_dir, _, _ = segmented
    t0 = time.perf_counter()
    path = finalize_motion(take_dir / "mocap")
    per_frame = (time.perf_counter() - t0) / len(np.load(path)["markers/frame_number"])
    assert per_frame < 300e-6  # ~76 µs a frame on the reference machine; a loose bound for slow CI


# ---------------------------------------------------------------------------- one segment: as before


def test_a_take_with_only_segment_0(tmp_path):
    synth = synthesize(SyntheticSpec(duration_s=12, seed=3, loss=0.02))
    take_dir = write_take(tmp_path, "T002", synth, [V41])
    m = finalize(take_dir)
    assert m["segments"] == {"mocap": ["mocap"], "audio": ["audio"], "pulse": ["pulse"]}
    assert not any("restarted" in w for w in m["warnings"]) and m["sync"]["verdict"] == "locked", m["warnings"]
    total = synth.segment_range(0)[1]
    assert m["audio_summary"]["files"] == [{"path": "audio/input.rf64", "first_position": 0, "frames": total}]
    sm = SyncMap.load(take_dir)
    assert not [g for g in sm.gaps if g["stream"] == "audio"]
    err = synth.alignment_error_us(sm.frame_number, sm.mocap_segment, sm.audio_sample)
    assert np.sqrt(np.mean(err**2)) < 2.0
    with np.load(take_dir / "mocap" / "motion.npz") as mz:
        assert list(mz["segments"]) == ["."] and np.array_equal(mz["Alice/frame_number"], np.unique(synth.frame_number))
        assert mz["malformed_files"].shape == (0,) and int(mz["truncated_at"]) == -1
    assert np.array_equal(read_audio(take_dir, 0, 1000)[:, 1], ramp(0, 1000).astype(np.float32))
    assert info(take_dir)["recorder_restarts"] == {"mocap": 0, "audio": 0, "pulse": 0}
