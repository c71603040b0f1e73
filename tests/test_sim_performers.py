"""The simulated performers: Motive's skeleton conventions, determinism, kinematic truth, conversational structure, occlusions."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rig.devices.skeleton import (
    BONE_IDS,
    BONE_NAMES,
    GLOVE_MARKERS,
    HAND_SUIT_MARKERS,
    MARKER_NAMES,
    N_BONES,
    PARENT_IDS,
    PARENTS,
    SKELETON,
    SUIT_MARKERS,
    bone_index,
)
from rig.natnet import FrameOfData, MarkerParams, ModelDefinitions, decode, encode
from rig.sim.conversation import Conversation
from rig.sim.performers import Performers
from rig.sim.skeleton import Body

FPS = 30.0
DURATION = 240.0


@pytest.fixture(scope="module")
def conversation():
    return Conversation(seed=11)


@pytest.fixture(scope="module")
def performers(conversation):
    return Performers(conversation, seed=11)


@pytest.fixture(scope="module")
def motion(performers):
    return performers.motion(np.arange(0.0, DURATION, 1 / FPS))


def _strip(name: str, asset: str) -> str:
    assert name.startswith(asset + "_"), name
    return name[len(asset) + 1 :]


# --------------------------------------------------------------------------- Motive's conventions


@pytest.mark.parametrize("fixture, version", [("modeldef_packet_v2.bin", "2.10"), ("modeldef_packet_skeleton_v3.bin", "3.0")])
def test_body_bones_names_ids_parents_and_order_match_motive(fixtures_dir, fixture, version):
    defs = decode((fixtures_dir / fixture).read_bytes(), version)
    (skeleton,) = defs.skeletons
    names = [_strip(b.name, skeleton.name) for b in skeleton.bones]
    assert names == list(BONE_NAMES[:21])
    assert [b.id for b in skeleton.bones] == [int(i) for i in BONE_IDS[:21]]
    assert [b.parent_id for b in skeleton.bones] == [int(i) for i in PARENT_IDS[:21]]
    assert skeleton.bones[0].parent_id == 0 and sorted(b.id for b in skeleton.bones) == list(range(1, 22))
    marker_set = next(m for m in defs.marker_sets if m.name == skeleton.name)
    marker_names = [n[len(skeleton.name) + 1 :] if n.startswith(skeleton.name + "_") else n for n in marker_set.marker_names]
    assert marker_names == list(SUIT_MARKERS)


def test_finger_bones_follow_motive_naming():
    fingers = SKELETON[21:]
    assert len(fingers) == 30 and [b.id for b in fingers] == list(range(22, 52))
    for side in "LR":
        for finger in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
            chain = [SKELETON[bone_index(f"{side}{finger}{j}")] for j in (1, 2, 3)]
            assert [b.parent for b in chain] == [f"{side}Hand", f"{side}{finger}1", f"{side}{finger}2"]
    assert all(PARENTS[i] < i for i in range(1, N_BONES))  # parents precede children in the stream order
    assert len(MARKER_NAMES) == len(set(MARKER_NAMES)) == 37 + 32


def test_offsets_use_motives_axes(fixtures_dir):
    """Left is +X, toes point +Z, Y up, as in the Motive 2.x model definition and the 1.10 frame."""
    fixture = decode((fixtures_dir / "modeldef_packet_skeleton_v3.bin").read_bytes(), "3.0").skeletons[0]
    ours = Body(height=1.75).offsets()
    for i, bone in enumerate(fixture.bones):
        theirs = np.asarray(bone.offset, dtype=float)
        big = np.abs(theirs) > 0.03  # the components that say which way a bone points
        assert np.array_equal(np.sign(theirs[big]), np.sign(ours[i][big])), bone.name
        assert np.linalg.norm(ours[i]) == pytest.approx(np.linalg.norm(theirs), rel=0.6), bone.name  # a similar build
    # the captured frame: the root bone in world coordinates, every other bone at its offset from its parent
    frame = decode((fixtures_dir / "mocapframe_packet_v2.bin").read_bytes(), "2.10")
    defs = decode((fixtures_dir / "modeldef_packet_v2.bin").read_bytes(), "2.10")
    bones = frame.skeletons[0].bones
    offsets = np.array([b.offset for b in defs.skeletons[0].bones])
    assert np.linalg.norm(bones.position[0] - offsets[0]) > 0.3  # the Hip is somewhere in the room
    lengths = np.linalg.norm(bones.position[1:], axis=1)
    assert np.allclose(lengths, np.linalg.norm(offsets[1:], axis=1), rtol=0.2)
    assert bones.position[bone_index("LUArm"), 0] > 0 and bones.position[bone_index("LThigh"), 0] > 0  # left = +X
    assert bones.position[bone_index("LToe"), 2] > 0  # toes forward = +Z


def test_model_definitions_name_everything_like_motive(performers):
    defs = ModelDefinitions(performers.model_definitions())
    assert [type(d).__name__ for d in defs.descriptions] == [
        "SkeletonDescription", "MarkerSetDescription", "SkeletonDescription", "MarkerSetDescription", "MarkerSetDescription"
    ]  # fmt: skip
    for skeleton, name, sid, body in zip(defs.skeletons, performers.names, performers.ids, performers.bodies):
        assert skeleton.name == name and skeleton.id == sid
        assert [b.name for b in skeleton.bones] == [f"{name}_{b}" for b in BONE_NAMES]
        assert [b.parent_id for b in skeleton.bones] == list(PARENT_IDS)
        assert np.allclose([b.offset for b in skeleton.bones], body.offsets(), atol=1e-7)
    assert defs.marker_sets[0].marker_names == MARKER_NAMES
    assert defs.marker_sets[-1].name == "all"
    assert defs.marker_sets[-1].marker_names == tuple(f"{n}_{m}" for n in performers.names for m in MARKER_NAMES)


@pytest.mark.parametrize("version", ["3.0", "4.1", "4.2"])
def test_model_definitions_round_trip_through_natnet(performers, version):
    defs = ModelDefinitions(performers.model_definitions())
    back = decode(encode(defs, version), version)
    assert [d.name for d in back.descriptions] == [d.name for d in defs.descriptions]
    for ours, theirs in zip(defs.skeletons, back.skeletons):
        assert theirs.id == ours.id
        assert [(b.name, b.id, b.parent_id) for b in theirs.bones] == [(b.name, b.id, b.parent_id) for b in ours.bones]
        assert np.array_equal([b.offset for b in theirs.bones], [b.offset for b in ours.bones])
    assert [m.marker_names for m in back.marker_sets] == [m.marker_names for m in defs.marker_sets]


def test_frame_sections_follow_motive(performers):
    f = performers.frame(450, 5.0)
    assert [m.name for m in f.marker_sets] == [*performers.names, "all"]
    assert all(len(m.positions) == len(MARKER_NAMES) for m in f.marker_sets[:2])
    for skeleton, sid, offsets in zip(f.skeletons, performers.ids, performers.offsets):
        assert skeleton.id == sid
        assert list(skeleton.bones.id) == [(sid << 16) | int(i) for i in BONE_IDS]
        assert np.allclose(skeleton.bones.position[1:], offsets[1:], atol=1e-7)  # children: their offset in the parent
        assert np.allclose(np.linalg.norm(skeleton.bones.orientation, axis=1), 1.0, atol=1e-6)
        assert skeleton.bones.tracking_valid.all()
    lm = f.labeled_markers
    assert set(lm.model_id) <= set(performers.ids)
    assert lm.marker_id.min() >= 1 and lm.marker_id.max() <= len(MARKER_NAMES)
    suit = np.isin(lm.marker_id, np.arange(1, 38))
    assert np.allclose(lm.size[suit], 0.014, rtol=0.05) and np.allclose(lm.size[~suit], 0.0095, rtol=0.05)
    assert (lm.params == (MarkerParams.POINT_CLOUD_SOLVED | MarkerParams.HAS_MODEL)).all()
    assert ((lm.residual > 0) & (lm.residual < 0.001)).all()
    # labeled positions are the true marker positions plus sub-millimetre noise
    for p, sid in enumerate(performers.ids):
        mine = lm.model_id == sid
        truth = f.markers[p, lm.marker_id[mine] - 1]
        assert np.abs(lm.position[mine] - truth).max() < 0.001


# --------------------------------------------------------------------------- determinism


def _frame_bytes(f) -> bytes:
    sections = dict(marker_sets=f.marker_sets, skeletons=f.skeletons, labeled_markers=f.labeled_markers)
    return encode(FrameOfData(f.k, **sections, timestamp=f.T, params=0), "4.1")


def test_frames_are_deterministic_and_independent_of_the_order_asked():
    ks = [0, 1, 2, 90, 4000, 4001, 27000, 333]
    a = Performers(Conversation(seed=4), seed=4, occlusion_rate=0.05)
    b = Performers(Conversation(seed=4), seed=4, occlusion_rate=0.05)
    first = {k: a.frame(k, k / 90) for k in ks}
    second = {k: b.frame(k, k / 90) for k in reversed(ks)}
    again = {k: a.frame(k, k / 90) for k in ks[::3]}
    for k in ks:
        assert _frame_bytes(first[k]) == _frame_bytes(second[k])
        assert np.array_equal(first[k].joints, second[k].joints)
        assert np.array_equal(first[k].occluded, second[k].occluded)
    for k, f in again.items():
        assert _frame_bytes(f) == _frame_bytes(first[k])
    other = Performers(Conversation(seed=4), seed=5, occlusion_rate=0.05).frame(90, 1.0)
    assert _frame_bytes(other) != _frame_bytes(first[90])


def test_motion_batch_equals_frames(performers):
    times = np.array([0.5, 3.0, 61.25])
    m = performers.motion(times)
    for i, T in enumerate(times):
        f = performers.frame(int(T * 90), T)
        assert np.allclose(m.joints[i], f.joints, atol=1e-12)


# --------------------------------------------------------------------------- kinematic truth


def _client_fk(defs: ModelDefinitions, frame: FrameOfData) -> np.ndarray:
    """What a client reconstructs from the wire alone: (2, 51, 3) world joints."""
    out = []
    for description, data in zip(defs.skeletons, frame.skeletons):
        parent_row = {b.id: i for i, b in enumerate(description.bones)}
        pos = np.zeros((len(description.bones), 3))
        rot: list[Rotation] = [None] * len(description.bones)  # type: ignore[list-item]
        for i, b in enumerate(description.bones):
            q = Rotation.from_quat(np.asarray(data.bones.orientation[i], dtype=float))
            if b.parent_id == 0:
                pos[i], rot[i] = data.bones.position[i], q
            else:
                j = parent_row[b.parent_id]
                pos[i] = pos[j] + rot[j].apply(np.asarray(data.bones.position[i], dtype=float))
                rot[i] = rot[j] * q
        out.append(pos)
    return np.array(out)


@pytest.mark.parametrize("version", ["3.0", "4.1"])
def test_forward_kinematics_of_the_streamed_bones_gives_the_true_joints(performers, version):
    defs = decode(encode(ModelDefinitions(performers.model_definitions()), version), version)
    for k in (0, 1234, 9000):
        f = performers.frame(k, k / 90)
        wire = decode(encode(FrameOfData(k, skeletons=f.skeletons, params=0), version), version)
        joints = _client_fk(defs, wire)
        assert np.abs(joints - f.joints).max() < 2e-5  # float32 on the wire


def test_skeleton_forward_kinematics_helper_agrees(performers, motion):
    from rig.sim.skeleton import forward_kinematics

    q = motion.local_quaternions[:50]
    local = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))
    _, joints = forward_kinematics(local, motion.joints[:50, :, 0], performers.offsets)
    assert np.abs(joints - motion.joints[:50]).max() < 1e-9


def test_bone_lengths_measured_from_joints_are_the_body_parameters(conversation):
    bodies = (Body(height=1.83, lengths={"LFArm": 0.335, "RHand": 0.27}, scale={"Shin": 1.04}), Body.random(3))
    perf = Performers(conversation, seed=2, bodies=bodies)
    defs = ModelDefinitions(perf.model_definitions())
    for k in (10, 5000, 20000):
        f = perf.frame(k, k / 90)
        joints_from_wire = _client_fk(defs, decode(encode(FrameOfData(k, skeletons=f.skeletons, params=0), "4.1"), "4.1"))
        for p, body in enumerate(bodies):
            expected = body.bone_lengths()
            for joints in (f.joints[p], joints_from_wire[p]):
                measured = np.linalg.norm(joints[1:] - joints[PARENTS[1:]], axis=1)
                assert np.abs(measured - [expected[n] for n in BONE_NAMES[1:]]).max() < 1e-4
            assert np.allclose(f.bone_lengths[p], [expected[n] for n in BONE_NAMES])
    assert bodies[0].bone_lengths()["LFArm"] == pytest.approx(0.335) and bodies[0].bone_lengths()["RHand"] == pytest.approx(0.27)
    assert bodies[0].bone_lengths()["LShin"] == pytest.approx(0.245 * 1.83 * 1.04)


def test_bodies_are_validated():
    with pytest.raises(ValueError, match="height"):
        Body(height=3.0)
    with pytest.raises(ValueError, match="no bone"):
        Body(scale={"Tail": 1.1})
    with pytest.raises(ValueError, match="Hip"):
        Body(lengths={"Hip": 0.9})
    with pytest.raises(ValueError, match="two"):
        Performers(Conversation(), bodies=(Body(),))


# --------------------------------------------------------------------------- plausible, smooth motion


def test_no_nans_and_human_poses(motion):
    assert np.isfinite(motion.joints).all() and np.isfinite(motion.local_quaternions).all() and np.isfinite(motion.markers).all()
    assert np.allclose(np.linalg.norm(motion.local_quaternions, axis=-1), 1.0, atol=1e-9)
    J = motion.joints
    toes = J[:, :, [bone_index("LToe"), bone_index("RToe")], 1]
    assert np.abs(toes).max() < 0.02  # standing on the floor
    for side in "LR":
        upper = J[:, :, bone_index(f"{side}UArm")] - J[:, :, bone_index(f"{side}FArm")]
        fore = J[:, :, bone_index(f"{side}Hand")] - J[:, :, bone_index(f"{side}FArm")]
        cos = (upper * fore).sum(-1) / np.linalg.norm(upper, axis=-1) / np.linalg.norm(fore, axis=-1)
        inner = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert inner.min() > 50 and inner.max() < 180.01  # the elbow neither over-flexes nor hyperextends
        tip = J[:, :, bone_index(f"{side}Index3")] - J[:, :, bone_index(f"{side}Hand")]
        assert np.linalg.norm(tip, axis=-1).min() > 0.05  # the finger does not fold into the palm
    wrists = J[:, :, [bone_index("LHand"), bone_index("RHand")]]
    assert wrists[..., 1].min() > 0.5 and wrists[..., 1].max() < 1.9


def test_motion_is_smooth_at_360_fps(performers):
    t = np.arange(30.0, 60.0, 1 / 360)
    m = performers.motion(t)
    step = np.linalg.norm(np.diff(m.joints, axis=0), axis=-1)
    assert step.max() < 0.012  # < 4.3 m/s anywhere, fingertips included
    accel = np.linalg.norm(np.diff(m.joints, 2, axis=0), axis=-1) * 360**2
    assert accel.max() < 120.0  # m/s²: no jumps in velocity either
    dots = np.abs((m.local_quaternions[1:] * m.local_quaternions[:-1]).sum(-1))
    assert dots.min() > 0.999
    assert (m.local_quaternions[1:] * m.local_quaternions[:-1]).sum(-1).min() > 0  # no sign flips on the wire


def test_performers_stand_facing_each_other(performers, motion):
    hips = motion.joints[:, :, 0]
    assert np.allclose(np.linalg.norm(hips[:, 0] - hips[:, 1], axis=-1), performers.distance, atol=0.1)
    for p in (0, 1):
        forward = motion.world_rotations[:, p, 0] @ np.array([0.0, 0.0, 1.0])
        towards = hips[:, 1 - p] - hips[:, p]
        towards /= np.linalg.norm(towards, axis=-1, keepdims=True)
        assert (forward * towards).sum(-1).min() > 0.95


# --------------------------------------------------------------------------- conversational structure


def _smooth(x: np.ndarray, seconds: float = 1.0) -> np.ndarray:
    n = int(seconds * FPS)
    return np.convolve(x, np.ones(n) / n, mode="same")


def _speed(points: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.linalg.norm(np.diff(points, axis=0), axis=-1) * FPS]


def test_speaker_wrists_move_with_their_speech_energy(conversation, motion):
    J = motion.joints
    wrist_energy = {p: _smooth(_speed(J[:, p, bone_index("LHand")]) + _speed(J[:, p, bone_index("RHand")])) for p in (0, 1)}
    speech = {p: _smooth(conversation.energy(p, motion.t)) for p in (0, 1)}
    for p in (0, 1):
        own = np.corrcoef(wrist_energy[p], speech[p])[0, 1]
        listener = np.corrcoef(wrist_energy[1 - p], speech[p])[0, 1]
        assert own > 0.25, own
        assert own > listener + 0.3, (own, listener)


def test_fingers_move_with_the_wrist_of_their_own_side(motion):
    J, q = motion.joints, motion.local_quaternions
    for p in (0, 1):
        for side, other in (("L", "R"), ("R", "L")):
            rows = [bone_index(f"{side}{f}{j}") for f in ("Index", "Middle", "Ring", "Pinky") for j in (1, 2, 3)]
            flexion = (2 * np.arccos(np.clip(np.abs(q[:, p, rows, 3]), 0, 1))).mean(-1)
            finger_activity = _smooth(np.abs(np.r_[0.0, np.diff(flexion)]) * FPS)
            same = np.corrcoef(finger_activity, _smooth(_speed(J[:, p, bone_index(f"{side}Hand")])))[0, 1]
            opposite = np.corrcoef(finger_activity, _smooth(_speed(J[:, p, bone_index(f"{other}Hand")])))[0, 1]
            assert same > 0.5 and same > opposite + 0.15, (p, side, same, opposite)


def test_listener_nods_at_the_scripted_nods(conversation, motion):
    t = motion.t

    def excursion(pitch, x):  # peak head pitch near x above the level just before and after
        around = (np.abs(t - x) >= 0.6) & (np.abs(t - x) <= 1.5)
        return pitch[np.abs(t - x) <= 0.15].max() - np.median(pitch[around])

    rng = np.random.default_rng(0)
    for p in (0, 1):
        forward = motion.world_rotations[:, p, bone_index("Head")] @ np.array([0.0, 0.0, 1.0])
        pitch = -np.arcsin(forward[:, 1])  # + = head down
        nods = [n for n in conversation.nods if n.speaker == p and 2.0 < n.time < DURATION - 2.0]
        assert len(nods) >= 10
        times = np.array([n.time for n in nods])
        amplitude = np.array([n.amplitude for n in nods])
        ratio = np.array([excursion(pitch, x) for x in times]) / amplitude
        assert np.median(ratio) > 0.8 and np.mean(ratio > 0.6) > 0.7
        # elsewhere the head does not dip like that
        control = [x for x in rng.uniform(2.0, DURATION - 2.0, 400) if np.abs(times - x).min() > 1.5][:100]
        assert np.mean([excursion(pitch, x) > 0.6 * amplitude.mean() for x in control]) < 0.25
        # the listener nods: most nods fall outside the nodder's own turns
        assert conversation.speaking(p, times).mean() < 0.5


def test_gestures_follow_the_script(conversation, performers):
    """At a pointing apex the hand reaches out, raised, with the index extended and the other fingers curled."""
    points = [g for s in (0, 1) for g in conversation.gestures_between(s, 5.0, 200.0) if g.kind == "point"]
    assert points
    for g in points[:8]:
        m = performers.motion(np.array([g.apex]))
        J, markers = m.joints[0, g.speaker], m.markers[0, g.speaker]
        side = "L" if g.hand == "left" else "R"
        wrist, hip = J[bone_index(f"{side}Hand")], J[0]
        assert wrist[1] - hip[1] > 0.1  # raised above the waist
        assert np.linalg.norm(wrist[[0, 2]] - hip[[0, 2]]) > 0.4  # reaching out
        index, middle = (np.linalg.norm(markers[MARKER_NAMES.index(f"{side}{f}Tip")] - wrist) for f in ("Index", "Middle"))
        assert index > middle + 0.02  # the index is straight, the (longer) middle finger curled


# --------------------------------------------------------------------------- occlusions


def _occlusion_run(rate: float, seconds: float = 120.0, **kwargs):
    perf = Performers(Conversation(seed=8), seed=8, occlusion_rate=rate, **kwargs)
    ks = np.arange(0, int(seconds * FPS))
    return perf, [perf.frame(int(k), k / FPS) for k in ks]


def test_occlusions_drop_markers_at_the_configured_rate_mostly_on_hands():
    rate = 0.03
    perf, frames = _occlusion_run(rate)
    occluded = np.array([f.occluded for f in frames])  # (n, 2, M)
    assert 0.6 * rate < occluded.mean() < 1.5 * rate
    handish = np.array([n in GLOVE_MARKERS or n in HAND_SUIT_MARKERS for n in MARKER_NAMES])
    assert occluded[:, :, handish].sum() / occluded.sum() > 0.8
    assert occluded[:, :, ~handish].any()  # occasionally the others too
    # bursts: from a frame or two to about a second
    durations = []
    for p in (0, 1):
        for m in range(len(MARKER_NAMES)):
            edges = np.diff(np.r_[0, occluded[:, p, m].astype(int), 0])
            durations += list((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)) / FPS)
    assert 0.03 <= np.median(durations) <= 0.5 and np.percentile(durations, 95) < 1.5
    # the labeled list leaves them out (Motive 2.0+); the marker set carries the solved position
    for f in frames[::50]:
        lm = f.labeled_markers
        for p, sid in enumerate(perf.ids):
            seen = set(lm.marker_id[lm.model_id == sid].tolist())
            assert seen == set((np.flatnonzero(~f.occluded[p]) + 1).tolist())
            hidden = f.occluded[p]
            assert np.allclose(f.marker_sets[p].positions[hidden], f.markers[p, hidden], atol=1e-6)


def test_occlusions_are_deterministic_and_switchable():
    _, a = _occlusion_run(0.05, seconds=10.0)
    _, b = _occlusion_run(0.05, seconds=10.0)
    assert all(np.array_equal(x.occluded, y.occluded) for x, y in zip(a, b))
    _, none = _occlusion_run(0.0, seconds=10.0)
    assert not any(f.occluded.any() for f in none)
    assert all(len(f.labeled_markers) == 2 * len(MARKER_NAMES) for f in none)


def test_occluded_markers_can_be_flagged_and_marker_sets_zeroed():
    perf, frames = _occlusion_run(0.08, seconds=20.0, occluded="flag", solver_replaces_occlusion=False)
    flagged = 0
    for f in frames:
        lm = f.labeled_markers
        assert len(lm) == 2 * len(MARKER_NAMES)
        occluded_rows = np.concatenate([f.occluded[p] for p in (0, 1)])
        assert np.array_equal(lm.occluded, occluded_rows)
        hidden = lm.params[occluded_rows]
        assert (hidden == (MarkerParams.OCCLUDED | MarkerParams.MODEL_SOLVED | MarkerParams.HAS_MODEL)).all()
        assert (lm.size[occluded_rows] == 0).all()
        for p in (0, 1):
            assert (f.marker_sets[p].positions[f.occluded[p]] == 0).all()
        flagged += occluded_rows.sum()
    assert flagged > 0


# --------------------------------------------------------------------------- speed


def test_frame_time_sanity_bound(performers):
    performers.frame(0, 0.0)
    start = time.perf_counter()
    n = 300
    for k in range(1, n + 1):
        performers.frame(k, k / 360)
    per_frame = (time.perf_counter() - start) / n
    assert per_frame < 0.005, f"{per_frame * 1e3:.2f} ms per frame"
