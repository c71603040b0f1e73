"""Skeleton calibration (calibration.skeleton) against the simulator's per-participant truth, and calibration.markers.

The range-of-motion takes are generated offline with the simulator's own geometry (tests/rom_motion.py).
Run with -s to see the achieved bone-length errors.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from calibration.markers import MarkerTrajectories, dense_markers
from calibration.skeleton import UNOBSERVABLE, CalibrationError, estimate_skeleton
from rig.natnet import FrameOfData, LabeledMarkers, MarkerSetDescription, ModelDefinitions
from rig.natnet.encode import encode
from rig.natnet.messages import ServerInfo
from rig.natnet.version import Version
from rig.recorders.mocap import MocapWriter
from rig.devices import skeleton as layout
from rig.devices.skeleton import MARKER_NAMES, MARKER_SEGMENT, PARENT
from rig.sim import skeleton as sim
from rig.take import finalize_motion
from rom_motion import drop_markers, rom_take


def _traj(markers):
    return MarkerTrajectories(np.arange(len(markers)), markers, layout.MARKER_NAMES, asset="P", fps=90.0)


def _score(cal, body, label):
    truth = body.bone_lengths()
    offsets = dict(zip(layout.BONE_NAMES, body.offsets()))
    err = np.array([(e.length_m - truth[b]) * 1000 for b, e in cal.bones.items()])
    ang = []
    for b, e in cal.bones.items():
        t = offsets[b]
        ang.append(np.degrees(np.arccos(np.clip(e.offset_m @ t / np.linalg.norm(e.offset_m) / np.linalg.norm(t), -1, 1))))
    rms = float(np.sqrt(np.mean(err**2)))
    worst = max(cal.bones, key=lambda b: abs(cal.bones[b].length_m - truth[b]))
    print(f"\n{label}: {len(err)} bones, bone-length RMS error {rms:.2f} mm, max {np.abs(err).max():.2f} mm ({worst}), "
          f"offset direction median {np.median(ang):.1f} deg, max {np.max(ang):.1f} deg")  # fmt: skip
    return rms, np.array(ang), err


def test_the_simulator_puts_every_marker_on_its_segment():
    assert list(PARENT) == list(layout.BONE_NAMES)
    assert list(PARENT.values()) == [b.parent for b in layout.SKELETON]
    bones, _ = sim.Body().marker_offsets()
    assert [MARKER_SEGMENT[m] for m in MARKER_NAMES] == [layout.BONE_NAMES[i] for i in bones]


def test_clean_rom_gives_bone_lengths_within_2_mm():
    body = sim.Body.random(11)
    markers, truth = rom_take(body, seed=11)
    t0 = time.perf_counter()
    cal = estimate_skeleton(_traj(markers))
    elapsed = time.perf_counter() - t0
    rms, ang, _ = _score(cal, body, f"clean ROM ({elapsed:.1f} s)")
    assert set(cal.bones) == set(layout.BONE_NAMES) - set(UNOBSERVABLE)
    assert set(cal.missing) == set(UNOBSERVABLE)
    assert rms <= 2.0
    assert np.median(ang) < 5 and ang.max() < 30
    assert all(0 <= e.confidence <= 1 and e.frames_used > 100 for b, e in cal.bones.items() if b != "Hip")  # Hip: T-pose frames
    assert abs(cal.bones["Hip"].length_m - truth["lengths"]["Hip"]) < 0.005
    assert cal.to_json()["bones"]["LFArm"]["length_m"] == pytest.approx(cal.bones["LFArm"].length_m)


def test_five_percent_dropout_gives_bone_lengths_within_5_mm():
    body = sim.Body.random(23)
    markers, _ = rom_take(body, seed=23)
    dropped = drop_markers(markers, 0.05, seed=23)
    assert 0.045 < np.isnan(dropped[..., 0]).mean() < 0.06
    cal = estimate_skeleton(_traj(dropped), strict=False)
    rms, ang, _ = _score(cal, body, "5 % dropout")
    assert len(cal.bones) >= len(layout.BONE_NAMES) - len(UNOBSERVABLE) - 2  # at most two flagged uncertain, never wrong silently
    assert rms <= 5.0
    assert np.median(ang) < 5


def test_absent_performer_is_told_to_step_into_view():
    markers, _ = rom_take(sim.Body.random(5), seed=5, duration=20)
    markers[90:] = np.nan  # walked out after a second
    with pytest.raises(CalibrationError) as info:
        estimate_skeleton(_traj(markers))
    assert "in view" in str(info.value) and "capture volume" in info.value.what_to_redo


def test_missing_hand_names_the_glove():
    markers, _ = rom_take(sim.Body.random(6), seed=6, duration=20)
    left_glove = [i for i, m in enumerate(layout.MARKER_NAMES) if m in layout.GLOVE_MARKERS and m.startswith("L")]
    markers[:, left_glove] = np.nan
    with pytest.raises(CalibrationError) as info:
        estimate_skeleton(_traj(markers))
    assert "the left hand's glove markers were never seen" in str(info.value)
    assert "glove" in info.value.what_to_redo and "range-of-motion" in info.value.what_to_redo


def test_frozen_knee_is_named_and_never_returned():
    body = sim.Body.random(7)
    markers, _ = rom_take(body, seed=7, duration=30, freeze=("LShin",))
    cal = estimate_skeleton(_traj(markers), strict=False)
    assert "LShin" in cal.missing and "LShin" not in cal.bones and cal.problems
    assert "RShin" in cal.bones  # the other knee is fine
    with pytest.raises(CalibrationError) as info:
        cal.check()  # what strict estimation raises (the routine asks this of a result, not for a second fit)
    assert "left knee" in str(info.value) and "left knee" in info.value.what_to_redo


def test_no_tpose_is_reported():
    markers, _ = rom_take(sim.Body.random(8), seed=8, duration=20, tpose_s=0.0)
    with pytest.raises(CalibrationError) as info:
        estimate_skeleton(_traj(markers[200:]))
    assert "T-pose" in str(info.value)


def test_dense_markers_reads_motion_npz(tmp_path):
    rng = np.random.default_rng(1)
    version = Version(4, 1)
    names = layout.MARKER_NAMES
    defs = ModelDefinitions([sim.skeleton_description("Alice", 1, sim.Body()), MarkerSetDescription("Alice", names),
                             sim.skeleton_description("Bob", 2, sim.Body(height=1.8)), MarkerSetDescription("Bob", names)])  # fmt: skip
    info = ServerInfo("Motive", Version(3, 1), version, 1_000_000, 1511, True, "239.255.42.99")
    n, M = 12, len(names)
    truth = {a: rng.normal(0, 1, (n, M, 3)).astype(np.float32) for a in (1, 2)}
    shown = rng.random((n, M)) > 0.1
    recv0 = 10**9
    mocap = tmp_path / "take" / "mocap"
    with MocapWriter(mocap, server_info=info, version=version) as w:
        w.append_model_definitions(encode(defs, version), recv0 - 10**6, recv0)
        for k in range(n):
            ids, pos = [], []
            for asset in (1, 2):
                j = np.flatnonzero(shown[k]) if asset == 1 else np.arange(M)
                ids.append(LabeledMarkers.make_id(asset, j + 1))
                pos.append(truth[asset][k, j])
            frame = FrameOfData(100 + k, labeled_markers=LabeledMarkers.from_columns(np.concatenate(ids), np.concatenate(pos)),
                                timestamp=k / 90)  # fmt: skip
            w.append(encode(frame, version), recv0 + k * 11_111_111, recv0 + k * 11_111_111)
    finalize_motion(mocap)
    traj = dense_markers(tmp_path / "take", "Alice")
    assert traj.names == names and traj.frame_number.tolist() == list(range(100, 100 + n))
    assert np.array_equal(traj.seen(), shown)
    np.testing.assert_array_equal(traj.positions[shown], truth[1][shown].astype(np.float64))
    bob = dense_markers(mocap / "motion.npz", "Bob")
    np.testing.assert_array_equal(bob.positions, truth[2].astype(np.float64))
    with pytest.raises(ValueError, match="Carol"):
        dense_markers(mocap, "Carol")


def _sim_rom_take(seed: int = 0):
    """The simulator's own ROM activity (rig.sim.activities), performer 0's labeled markers at 90 fps."""
    from rig.sim.activities import ROM_DURATION_S
    from rig.sim.conversation import Conversation
    from rig.sim.performers import Performers

    perf = Performers(Conversation(seed=seed), seed=seed)
    perf.set_activity(1, "absent", at=0.0)
    perf.set_activity(0, "tpose", at=0.5)
    perf.set_activity(0, "rom", at=3.5)
    n = int((3.5 + ROM_DURATION_S) * 90)
    markers = np.full((n, len(layout.MARKER_NAMES), 3), np.nan)
    for k in range(n):
        lm = perf.frame(k, k / 90).labeled_markers
        mine = lm.model_id == perf.ids[0]
        markers[k, lm.marker_id[mine] - 1] = lm.position[mine]
    return perf.bodies[0], markers


def test_sim_rom_calibrates():
    body, markers = _sim_rom_take(0)
    truth = body.bone_lengths()
    expected = set(layout.BONE_NAMES) - set(UNOBSERVABLE)
    # (dropouts: test_five_percent_dropout_gives_bone_lengths_within_5_mm)
    for label, m, limit in (("sim ROM", markers, 2.0),):
        t0 = time.perf_counter()
        cal = estimate_skeleton(_traj(m), strict=False)
        elapsed = time.perf_counter() - t0
        err = np.array([(e.length_m - truth[b]) * 1000 for b, e in cal.bones.items()])
        rms = float(np.sqrt(np.mean(err**2)))
        print(f"\n{label}: {len(cal.bones)} bones in {elapsed:.1f} s, RMS {rms:.2f} mm, missing {sorted(set(cal.missing) - set(UNOBSERVABLE))}")
        assert {"Ab", "Chest", "Neck", "Head"} <= set(cal.bones)
        assert len(expected - set(cal.bones)) <= 2  # at most two finger end joints flagged uncertain, never wrong silently
        assert rms <= limit
