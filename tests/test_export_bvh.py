"""rig.export.bvh and rig.export.skeleton on synthetic motion (no rig needed).

The motion is Motive's skeleton (rig.sim.skeleton) in random poses, as Motive streams it
(root in world, other bones relative to their parent) and in world coordinates. The BVH is
read back with an independent parser from the package index (``bvh``) and its forward
kinematics computed here with standard BVH semantics (a joint's translation is its position
channel), so the writer's conventions are checked, not restated.
"""

from __future__ import annotations

import csv
from pathlib import Path

import bvh as bvhlib
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rig.devices.skeleton import BONE_IDS, BONE_NAMES, PARENTS
from rig.export.bvh import bone_frame, motive_offsets, read_bvh_header, write_bvh
from rig.export.skeleton import (CHANNELS, JOINT_MAP, JOINT_NAMES, TEMPLATE_OFFSETS, TEMPLATE_REST_ZXY, UNMAPPED,
                                 offsets_from_profile, retarget)  # fmt: skip
from rig.export.twh_template import TWH_TEMPLATE
from rig.sim.skeleton import Body, forward_kinematics
from rig.take.aligned import PerformerMotion

from bvh_fk import bvh_positions, end_site, read_bvh

TWH = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "twh"
FPS = 90.0


def _motion(n: int = 40, *, seed: int = 1, frame: str = "local", body: Body | None = None, spread: float = 0.6) -> tuple[PerformerMotion, np.ndarray]:
    """A performer in ``n`` random poses; also the true world joint positions (n, 51, 3) m."""
    rng = np.random.default_rng(seed)
    body = body or Body.random(seed)
    offsets = body.offsets()
    rotvec = rng.normal(0.0, spread, (n, len(BONE_NAMES), 3))
    rotvec[:, 0] = rng.normal(0.0, 1.5, (n, 3))  # any facing
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(n, -1, 3, 3)
    root = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0.8, 1.0, n), rng.uniform(-1, 1, n)])
    world_r, world_p = forward_kinematics(local, root, offsets)
    if frame == "local":
        quats = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_quat().reshape(n, -1, 4)
        positions = np.broadcast_to(offsets, (n,) + offsets.shape).copy()
        positions[:, 0] = root
    else:
        quats = Rotation.from_matrix(world_r.reshape(-1, 3, 3)).as_quat().reshape(n, -1, 4)
        positions = world_p.copy()
    fn = np.arange(1000, 1000 + n, dtype=np.int64)
    motion = PerformerMotion(asset="Performer1", participant="P01", frame_number=fn, run=np.zeros(n, np.int64),
                             rows=np.arange(n, dtype=np.int64), times=(fn - fn[0]) / FPS, positions=positions,
                             orientations=quats, valid=np.ones((n, len(BONE_NAMES)), bool),
                             bone_names=[f"Performer1_{b}" for b in BONE_NAMES], bone_ids=BONE_IDS.astype(np.int64),
                             parents=PARENTS.astype(np.int64))  # fmt: skip
    return motion, world_p


def test_the_embedded_template_is_the_fixture():
    path = TWH / "skeleton.bvh"
    if not path.exists():
        pytest.skip("shared/fixtures/twh is not beside the checkout")
    mocap = bvhlib.Bvh(path.read_text())
    assert mocap.get_joints_names() == list(JOINT_NAMES)
    for name, _, offset, rest, _ in TWH_TEMPLATE:
        assert np.allclose(mocap.joint_offset(name), offset)
        assert np.allclose(mocap.frame_joint_channels(0, name, ["Zrotation", "Xrotation", "Yrotation"]), rest)
    with open(TWH / "twh_joint_list.tsv") as f:
        rows = [r for r in csv.DictReader(f, delimiter="\t") if r["n_channels"] == "6"]
    assert [r["name"] for r in rows] == list(JOINT_NAMES)


def test_the_mapping_covers_motive_and_names_every_unmapped_joint():
    assert len(JOINT_NAMES) == 83 and len(JOINT_MAP) == 49 and len(UNMAPPED) == 33
    assert set(JOINT_MAP.values()) == set(BONE_NAMES) - {"LToe", "RToe"}
    assert set(JOINT_MAP) | set(UNMAPPED) == set(JOINT_NAMES[1:])
    for unmapped in ("rest", "identity"):
        retarget(unmapped)  # checks every mapped joint hangs from its Motive parent's image


def test_the_canonical_directions_match_motives_t_pose():
    """The T-pose directions the rest frames are built on agree with Motive's T-pose skeleton (the sim's)."""
    from rig.export.skeleton import ALIGN

    off = dict(zip(BONE_NAMES, Body().offsets()))
    worst = 0.0
    for twh, (_target, direction, _sec, _sdir) in ALIGN.items():
        bone = JOINT_MAP[twh]
        child = {"Hip": "Ab", "Ab": "Chest", "Chest": "Neck", "Neck": "Head"}.get(bone)
        if child is None:
            kids = [b for b, p in zip(BONE_NAMES, PARENTS) if p >= 0 and BONE_NAMES[p] == bone]
            child = next((k for k in kids if "Middle" in k), kids[0] if kids else None)
        if child is None or bone == "Head":
            continue  # leaves: their continuation
        v = off["LToe" if bone == "LFoot" else "RToe" if bone == "RFoot" else child]
        worst = max(worst, np.degrees(np.arccos(np.clip(np.dot(v / np.linalg.norm(v), direction), -1, 1))))
    assert worst < 10.0


@pytest.mark.parametrize("frame", ["local", "world"])
@pytest.mark.parametrize("unmapped", ["rest", "identity"])
def test_forward_kinematics_of_the_bvh_puts_every_mapped_joint_where_motive_has_it(tmp_path, frame, unmapped):
    body = Body.random(7)
    motion, truth = _motion(30, seed=7, frame=frame, body=body)
    assert bone_frame(motion) == frame
    bones = {b: {"offset_m": list(o), "length_m": float(np.linalg.norm(o))} for b, o in zip(BONE_NAMES, body.offsets())}
    offsets = offsets_from_profile({"bones": bones}, unmapped=unmapped)
    info = write_bvh(tmp_path / "p.bvh", motion, bone_offsets_cm=offsets, fps=FPS, unmapped=unmapped)
    assert info.offsets == "calibrated" and info.bone_frame == frame and info.frames == 30
    mocap, names, parents, values = read_bvh(info.path)
    pos = bvh_positions(names, parents, values)
    errors = {}
    for twh, bone in JOINT_MAP.items():
        errors[twh] = np.abs(pos[:, names.index(twh)] - truth[:, BONE_NAMES.index(bone)] * 100).max()
    assert max(errors.values()) < 0.01, sorted(errors.items(), key=lambda e: -e[1])[:5]  # cm
    for twh in ("b_l_wrist", "b_r_wrist", "b_l_index3", "b_r_thumb3"):
        assert errors[twh] < 0.005
    # Motive's toe bones place the feet's End Sites on the balls of the feet
    pos, world = bvh_positions(names, parents, values, rotations=True)
    for s, S in (("l", "L"), ("r", "R")):
        j = names.index(f"b_{s}_foot")
        ball = pos[:, j] + world[j].apply(end_site(info.path, f"b_{s}_foot"))
        assert np.abs(ball - truth[:, BONE_NAMES.index(f"{S}Toe")] * 100).max() < 0.01


def test_the_streamed_skeleton_gives_the_same_offsets_as_the_model(tmp_path):
    body = Body.random(3)
    motion, _ = _motion(5, seed=3, body=body)
    got = motive_offsets(motion)
    for b, o in zip(BONE_NAMES[1:], body.offsets()[1:]):
        assert np.allclose(got[b]["offset_m"], o)
    world, _ = _motion(5, seed=3, body=body, frame="world")
    got_w = motive_offsets(world)
    for b, o in zip(BONE_NAMES[1:], body.offsets()[1:]):
        assert np.allclose(got_w[b]["offset_m"], o, atol=1e-9)


def test_the_header_is_the_twh_layout_and_the_template_is_the_default(tmp_path):
    motion, _ = _motion(12)
    info = write_bvh(tmp_path / "t.bvh", motion, fps=FPS)
    mocap, names, parents, values = read_bvh(info.path)
    assert names == list(JOINT_NAMES)
    assert mocap.get_joints_names()[0] == "body_world"
    for n in names:
        assert mocap.joint_channels(n) == list(CHANNELS)
    assert mocap.nframes == 12 and mocap.frame_time == pytest.approx(0.0111111, abs=1e-9)
    assert "Frame Time: 0.0111111\n" in info.path.read_text()
    header = read_bvh_header(info.path)
    assert np.allclose(header["offsets"], TEMPLATE_OFFSETS) and len(header["end_sites"]) == 27
    # position channels equal the OFFSET on every joint but the root (the TWH layout PyMO doubles)
    assert np.allclose(values[:, 1:, :3], TEMPLATE_OFFSETS[None, 1:], atol=1e-4)
    assert np.allclose(values[:, 0, 3:], 0.0)
    assert np.isfinite(values).all()


def test_the_rest_frames_make_motives_t_pose_a_t_pose(tmp_path):
    """All identity rotations (Motive's T-pose) drawn with the template's offsets: arms out level, legs down, fingers along the arm."""
    motion, _ = _motion(1, spread=0.0)
    motion.orientations[:] = [0.0, 0.0, 0.0, 1.0]
    info = write_bvh(tmp_path / "t.bvh", motion, fps=FPS)
    _, names, parents, values = read_bvh(info.path)
    pos = bvh_positions(names, parents, values)[0]
    P = {n: pos[names.index(n)] for n in names}
    for s, sx in (("l", 1), ("r", -1)):
        arm = P[f"b_{s}_wrist"] - P[f"b_{s}_arm"]
        assert sx * arm[0] > 0.97 * np.linalg.norm(arm)  # along ±X
        finger = P[f"b_{s}_middle3"] - P[f"b_{s}_middle1"]
        assert sx * finger[0] > 0.97 * np.linalg.norm(finger)
        leg = P[f"b_{s}_foot"] - P[f"b_{s}_upleg"]
        assert -leg[1] > 0.97 * np.linalg.norm(leg)
        assert P[f"b_{s}_thumb3"][2] > P[f"b_{s}_wrist"][2] + 3  # thumbs forward
    spine = P["b_neck0"] - P["b_root"]
    assert spine[1] > 0.97 * np.linalg.norm(spine)
    # the joints without a Motive counterpart keep the template's rest rotation
    for n in ("b_spine1", "p_l_scap", "b_l_thumb0", "b_jaw"):
        assert _angle(values[0, names.index(n), 3:], TEMPLATE_REST_ZXY[JOINT_NAMES.index(n)]) < 1e-3


def _angle(zxy_a, zxy_b) -> float:
    """Degrees between two ZXY rotations (Euler triples can differ by 360° and still agree)."""
    a, b = (Rotation.from_euler("ZXY", v, degrees=True) for v in (zxy_a, zxy_b))
    return float(np.degrees((a * b.inv()).magnitude()))


def test_dropped_frames_and_dropouts_are_held_never_nan(tmp_path):
    motion, _ = _motion(20, seed=5)
    hand = BONE_NAMES.index("LHand")
    motion.valid[:4, hand] = False  # not tracked from the start: at rest
    motion.valid[10:12, hand] = False  # lost for two frames: held
    motion.orientations[12, BONE_NAMES.index("RHand")] = np.nan  # a garbage value: held
    keep = np.ones(20, bool)
    keep[[7, 8, 9]] = False  # three frames Motive never sent
    for name in ("frame_number", "run", "rows", "times", "positions", "orientations", "valid"):
        setattr(motion, name, getattr(motion, name)[keep])
    info = write_bvh(tmp_path / "g.bvh", motion, fps=FPS)
    assert info.frames == 20 and info.grid_frames_filled == 3 and info.bone_frames_filled == 4 + 2 + 1
    _, names, _, values = read_bvh(info.path)
    assert np.isfinite(values).all()
    assert np.array_equal(values[7], values[6]) and np.array_equal(values[9], values[6])  # held through the gap
    w = names.index("b_l_wrist")
    assert np.allclose(values[10, w], values[9, w]) and np.allclose(values[11, w], values[9, w])
    rest = write_bvh(tmp_path / "r.bvh", _identity(motion), fps=FPS)
    _, _, _, rv = read_bvh(rest.path)
    assert np.allclose(values[0, w, 3:], rv[0, w, 3:], atol=1e-3)  # the hand at rest before it was first seen
    r = names.index("b_r_wrist")
    assert np.allclose(values[12, r], values[11, r])


def _identity(motion: PerformerMotion) -> PerformerMotion:
    import copy

    m = copy.deepcopy(motion)
    m.orientations[:] = [0.0, 0.0, 0.0, 1.0]
    return m


def test_frames_and_start_time_place_the_grid(tmp_path):
    motion, _ = _motion(10)
    info = write_bvh(tmp_path / "s.bvh", motion, fps=FPS, start_time=-2 / FPS, frames=15)
    _, _, _, values = read_bvh(info.path)
    assert info.frames == 15 and info.first_frame_number is None and info.grid_frames_filled == 5
    assert np.array_equal(values[14], values[11])  # after the last frame: held
    assert np.array_equal(values[0, 0, :3], values[2, 0, :3])  # before the first: the root where it is first seen ...
    rest = write_bvh(tmp_path / "r.bvh", _identity(motion), fps=FPS, start_time=-2 / FPS, frames=15)
    _, _, _, rv = read_bvh(rest.path)
    assert np.array_equal(values[0, 1:], rv[0, 1:])  # ... in the rest pose
    with pytest.raises(ValueError):
        write_bvh(tmp_path / "x.bvh", motion, fps=FPS, frames=-1)


def test_offsets_from_a_profile_replace_scale_or_keep_the_template():
    body = Body.random(2)
    off = dict(zip(BONE_NAMES, body.offsets()))
    got = offsets_from_profile({"bones": {"LUArm": {"offset_m": list(off["LUArm"])}, "LFArm": {"length_m": 0.40},
                                          "LToe": {"offset_m": [0, 0, 0.1]}, "Hip": {"length_m": 0.95, "offset_m": [0, 0.95, 0]}}})  # fmt: skip
    assert set(got) == {"p_l_scap", "b_l_arm", "b_l_arm_twist", "b_l_forearm", "b_root", "b_l_foot_Nub"}  # LToe: the foot's End Site
    assert np.linalg.norm(got["b_l_foot_Nub"]) == pytest.approx(10.0)
    assert np.allclose(got["b_root"], [0, 95, 0])
    forearm_chain = np.linalg.norm(np.add(got["b_l_arm_twist"], got["b_l_forearm"]))
    assert forearm_chain == pytest.approx(40.0)
    assert offsets_from_profile(None) == {} and offsets_from_profile({"bones": {}}) == {}
    with pytest.raises(KeyError):
        write_bvh("/dev/null", _motion(2)[0], bone_offsets_cm={"not_a_joint": (0, 0, 0)})


def test_rotations_are_written_as_intrinsic_zxy(tmp_path):
    """One bone turned about a single axis shows up in that axis's channel of its joint."""
    motion, _ = _motion(1, spread=0.0)
    motion.orientations[:] = [0.0, 0.0, 0.0, 1.0]
    base = write_bvh(tmp_path / "a.bvh", motion, fps=FPS)
    turned = _identity(motion)
    turned.orientations[0, 0] = Rotation.from_euler("y", 30, degrees=True).as_quat()  # the pelvis turns left 30° about world Y
    info = write_bvh(tmp_path / "b.bvh", turned, fps=FPS)
    _, names, parents, v0 = read_bvh(base.path)
    _, _, _, v1 = read_bvh(info.path)
    r = names.index("b_root")
    before = Rotation.from_euler("ZXY", v0[0, r, 3:], degrees=True)
    after = Rotation.from_euler("ZXY", v1[0, r, 3:], degrees=True)
    assert np.degrees((after * before.inv()).magnitude()) == pytest.approx(30, abs=1e-3)
    assert np.allclose((after * before.inv()).as_rotvec(degrees=True), [0, 30, 0], atol=1e-3)
    assert np.allclose(v1[0, r + 1 :, 3:], v0[0, r + 1 :, 3:], atol=1e-3)  # everything below moves with it, locally unchanged


def test_the_bone_frame_is_recognised_with_noise_and_without_motion():
    rng = np.random.default_rng(4)
    local, _ = _motion(50, seed=4)
    local.positions[:, 1:] += rng.normal(0, 2e-4, local.positions[:, 1:].shape)  # a solver's jitter on the offsets
    assert bone_frame(local) == "local"
    world, _ = _motion(50, seed=4, frame="world")
    world.positions += rng.normal(0, 2e-4, world.positions.shape)
    assert bone_frame(world) == "world"
    still, _ = _motion(1, seed=4, frame="world")
    assert bone_frame(still) == "world"
    still_local, _ = _motion(1, seed=4)
    assert bone_frame(still_local) == "local"
