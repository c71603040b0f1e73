"""Motion features and synthesis data: forward kinematics against the simulator's ground truth,
angular velocities that never cross a gap, the wrist-above-pelvis mask, the synthesis ``.npz``
round trip and its validation, and a take without audio.

The takes here are built in memory from the simulated performers (the same bone data Motive
streams and ``mocap/motion.npz`` stores: the root in the world, the other bones as constant
offsets and local rotations, float32), so each test runs in well under a second.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from calibration.profile import ParticipantProfile, ProfileStore
from rig.devices.skeleton import BONE_IDS, BONE_NAMES, FINGER_BONES, PARENTS, bone_index
from features.kinematics import angular_velocity, forward_kinematics
from features.motion import TIP_NAMES, UPPER_BODY, bone_convention, motion_features
from features.quaternions import qconj, qexp, qfix, qlog, qmul, quat_to_6d, sixd_to_quat
from features.synthesis import FORMAT, SynthesisFormatError, chain_fingertips, load_synthesis, write_synthesis
from rig.sim.conversation import Conversation
from rig.sim.performers import Performers
from rig.sim.skeleton import Body
from rig.take.aligned import AlignedTake, PerformerMotion
from rig.take.syncmap import SyncMap

FPS = 90.0


def _take(tmp_path: Path, orientations: np.ndarray, positions: np.ndarray, frame_number=None, *, valid=None, name="take1") -> AlignedTake:
    """An in-memory ready take of one performer ``P01`` (asset Performer1), no audio."""
    n = len(orientations)
    fn = np.arange(n, dtype=np.int64) if frame_number is None else np.asarray(frame_number, np.int64)
    times = fn / FPS
    path = tmp_path / "S01" / name
    path.mkdir(parents=True, exist_ok=True)
    sync = SyncMap(frame_number=fn, mocap_segment=np.zeros(n, np.int64), genlock_time=times, audio_sample=np.full(n, np.nan),
                   audio_segment=np.full(n, -1, np.int64), fps=FPS, sample_rate=48_000, method="sync_channel", verdict="locked")  # fmt: skip
    pm = PerformerMotion(
        asset="Performer1", participant="P01", frame_number=fn, run=np.zeros(n, np.int64), rows=np.arange(n, dtype=np.int64),
        times=times, positions=positions.astype(np.float32).astype(float), orientations=orientations.astype(np.float32).astype(float),
        valid=np.ones(orientations.shape[:2], bool) if valid is None else valid, bone_names=[f"Performer1_{b}" for b in BONE_NAMES],
        bone_ids=BONE_IDS.astype(np.int64), parents=PARENTS.astype(np.int64),
    )  # fmt: skip
    manifest = {"session": "S01", "take": name, "participants": ["P01"], "state": "ready", "protocol_step": "conversation: test"}
    return AlignedTake(path, manifest, sync, {"Performer1": pm}, {"P01": {"asset": "Performer1", "channel": 1}})


@pytest.fixture(scope="module")
def truth():
    """Ten seconds of the simulated performer 1: local quaternions, true world joints, the body's offsets."""
    perf = Performers(Conversation(seed=11), seed=11)
    t = np.arange(0, 900) / FPS
    m = perf.motion(t)
    return {"t": t, "local": m.local_quaternions[:, 0], "joints": m.joints[:, 0], "offsets": perf.offsets[0], "body": perf.bodies[0]}


def _streamed(truth) -> tuple[np.ndarray, np.ndarray]:
    """What Motive streams for performer 1: local rotations; the root's world position, the others' offsets."""
    n = len(truth["t"])
    pos = np.repeat(truth["offsets"][None], n, axis=0)
    pos[:, 0] = truth["joints"][:, 0]
    return truth["local"], pos


# --------------------------------------------------------------------------- forward kinematics


def test_fk_reproduces_the_simulated_world_positions_within_a_millimetre(truth, tmp_path):
    q, pos = _streamed(truth)
    # the bare function, on the float32 data of the stream
    q32, off32 = q.astype(np.float32).astype(float), truth["offsets"].astype(np.float32).astype(float)
    wp, wq = forward_kinematics(q32, off32, PARENTS, pos[:, 0].astype(np.float32), q32[:, 0])
    assert np.max(np.linalg.norm(wp - truth["joints"], axis=-1)) < 1e-3
    # and through a take: the features' world positions are the true joints
    mf = motion_features(_take(tmp_path, q, pos), "P01", profile=False)
    assert mf.convention == "local"
    err = np.linalg.norm(mf.world_positions - truth["joints"], axis=-1)
    assert err.max() < 1e-3, f"FK off by {err.max() * 1000:.3f} mm"
    assert np.allclose(mf.take_offsets[1:], truth["offsets"][1:], atol=1e-6)


def test_world_bone_data_give_the_same_features_as_local(truth, tmp_path):
    q, pos = _streamed(truth)
    local = motion_features(_take(tmp_path, q, pos, name="local"), "P01", profile=False)
    world = motion_features(_take(tmp_path, local.world_quats, local.world_positions, name="world"), "P01", profile=False)
    assert world.convention == "world" and bone_convention(local.world_positions, PARENTS) == "world"
    assert np.allclose(world.world_positions, local.world_positions, atol=1e-5)
    assert np.allclose(world.take_offsets[1:], local.take_offsets[1:], atol=1e-4)
    dots = np.abs(np.sum(world.finger_quats * local.finger_quats, axis=-1))
    assert dots.min() > 1 - 1e-5
    assert np.allclose(world.fingertips_hand, local.fingertips_hand, atol=1e-4)


def test_fk_handles_a_sub_chain_and_batches():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(7, 5, 3, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    offsets = np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.02, 0]])
    p, w = forward_kinematics(q, offsets, [-1, 0, 1])
    assert p.shape == (7, 5, 3, 3) and w.shape == (7, 5, 3, 4)
    assert np.allclose(p[..., 0, :], 0) and np.allclose(w[..., 0, :], [0, 0, 0, 1])
    assert np.allclose(np.linalg.norm(p[..., 1, :], axis=-1), 0.1)
    with pytest.raises(ValueError, match="cycle"):
        forward_kinematics(q, offsets, [-1, 2, 1])


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    assert np.allclose(np.abs(np.sum(qexp(qlog(q)) * q, axis=-1)), 1.0)
    assert np.allclose(np.abs(np.sum(sixd_to_quat(quat_to_6d(q)) * q, axis=-1)), 1.0)
    smooth = qfix(np.cumsum(np.r_[[[0, 0, 0, 1.0]], 0.01 * rng.normal(size=(99, 4))], axis=0))
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=-1) > 0)


# --------------------------------------------------------------------------- angular velocity


def test_angular_velocity_of_a_constant_rotation_and_never_across_a_gap():
    axis = np.array([0.3, -0.5, 0.81])
    axis /= np.linalg.norm(axis)
    omega = 1.7  # rad/s
    fn = np.r_[np.arange(0, 40), np.arange(45, 80), [90], np.arange(100, 130)]  # two gaps and an isolated frame
    t = fn / FPS
    q = qexp(omega * t[:, None] * axis)
    q[fn >= 45] = qmul(qexp(np.array([0.0, 2.0, 0.0])), q[fn >= 45])  # a big jump across the first gap: must not show
    from features.kinematics import contiguous_frames

    cont = contiguous_frames(fn, None, t)
    w = angular_velocity(q, t, cont)
    isolated = fn == 90
    assert np.all(np.isnan(w[isolated]))
    good = ~isolated
    # after the jump the rotation is R_jump·R(t): its angular velocity in the parent frame is R_jump·ω, same speed
    assert np.allclose(np.linalg.norm(w[good], axis=-1), omega, rtol=1e-9, atol=1e-9)
    assert np.allclose(w[fn < 40], omega * axis, atol=1e-9)  # including the one-sided ends of the run
    assert np.allclose(w[(fn >= 100)], w[fn == 100][0], atol=1e-9)
    # the rotation speed in a take: local rotations of a joint turning at a constant rate
    wv = angular_velocity(qconj(q), t, cont)
    assert np.allclose(np.linalg.norm(wv[good], axis=-1), omega)


def test_angular_velocity_in_the_features_respects_the_take_gaps(truth, tmp_path):
    q, pos = _streamed(truth)
    keep = np.ones(len(q), bool)
    keep[300:310] = False  # ten frames lost
    fn = np.flatnonzero(keep)
    mf = motion_features(_take(tmp_path, q[keep], pos[keep], fn), "P01", profile=False)
    assert mf.contiguous.sum() == len(fn) - 2  # the first frame and the one after the gap
    assert any("gap" in w for w in mf.warnings)
    at = int(np.searchsorted(fn, 310))  # first frame after the gap: a forward difference
    dt = 1 / FPS
    j = UPPER_BODY.index("LFArm")
    b = bone_index("LFArm")
    qq = qfix(q[:, b])
    expect = qlog(qmul(qq[311], qconj(qq[310]))) / dt
    assert np.allclose(mf.joint_angvel[at, j], expect, atol=1e-3)
    assert np.all(np.isfinite(mf.joint_angvel))


# --------------------------------------------------------------------------- wrist above the pelvis


def test_wrist_above_pelvis_mask_on_crafted_poses(tmp_path):
    body = Body(height=1.75)
    off = body.offsets()
    n = 5
    q = np.zeros((n, len(BONE_NAMES), 4))
    q[..., 3] = 1.0  # the T-pose: arms out at shoulder height, far above the pelvis
    down_l = qexp(np.array([0.0, 0.0, -np.pi / 2]))  # left arm (+X) turned to point down
    down_r = qexp(np.array([0.0, 0.0, np.pi / 2]))
    L, R = bone_index("LUArm"), bone_index("RUArm")
    q[0, L], q[0, R] = down_l, down_r  # both hands hang: below the hip? no, at the thighs
    q[1, R] = down_r  # left up
    q[2, L] = down_l  # right up
    # frame 3: the T-pose, both up; frame 4: both hang and the elbows bend the hands up to the chest
    q[4, L], q[4, R] = down_l, down_r
    q[4, bone_index("LFArm")] = qexp(np.array([0.0, 0.0, np.pi * 0.9]))
    q[4, bone_index("RFArm")] = qexp(np.array([0.0, 0.0, -np.pi * 0.9]))
    pos = np.repeat(off[None], n, axis=0)
    pos[:, 0] = [0.0, off[0, 1], 0.0]
    mf = motion_features(_take(tmp_path, q, pos), "P01", profile=False)
    assert mf.wrist_above_pelvis.tolist() == [False, True, True, True, True]
    h = mf.wrist_height_above_pelvis
    assert h[0].max() < -0.05 and h[3].min() > 0.3
    assert h[1, 0] > 0 > h[1, 1] and h[2, 1] > 0 > h[2, 0]


# --------------------------------------------------------------------------- profiles


def test_calibrated_offsets_from_the_profile_and_the_fallback(truth, tmp_path):
    q, pos = _streamed(truth)
    take = _take(tmp_path, q, pos)
    bones = {}
    for b in BONE_NAMES[1:]:
        if b.startswith("L"):  # a profile that calibrated the left side only, 5 % longer
            off = truth["offsets"][bone_index(b)] * 1.05
            bones[b] = {"length_m": float(np.linalg.norm(off)), "offset_m": off.tolist(), "confidence": 0.9}
    ProfileStore(tmp_path).save(ParticipantProfile.new("P01", skeleton={"bones": bones, "tips": {"LIndex3": 0.02}}))
    mf = motion_features(take, "P01")  # found under the take's root (tmp_path/S01/take1)
    assert mf.offset_source[bone_index("LIndex2")] == "profile" and mf.offset_source[bone_index("RIndex2")] == "take"
    assert any("missing from the profile" in w and "RHand" in w for w in mf.warnings)
    assert mf.tip_source[TIP_NAMES.index("LIndexTip")] == "profile" and mf.tip_source[TIP_NAMES.index("RIndexTip")] == "ratio"
    plain = motion_features(take, "P01", profile=False)
    assert any("no profile" in w for w in plain.warnings)
    right = slice(5, 10)
    assert np.allclose(mf.fingertips_hand[:, right], plain.fingertips_hand[:, right])
    ratio = np.linalg.norm(mf.fingertips_hand[:, 2], axis=-1) / np.linalg.norm(plain.fingertips_hand[:, 2], axis=-1)
    assert np.allclose(ratio, 1.05, atol=0.01)  # the left middle finger, scaled with its bones
    assert abs(np.linalg.norm(mf.tip_offsets[TIP_NAMES.index("LIndexTip")]) - 0.02) < 1e-12


# --------------------------------------------------------------------------- synthesis data


class _Voice:
    """Acoustic features as :mod:`features.acoustic` gives them: columns over every sync-map row."""

    def __init__(self, n: int):
        t = np.arange(n) / FPS
        self.names = ("loudness", "alpha_ratio", "f0_semitone", "voiced")
        self.values = np.stack([0.5 + 0.4 * np.sin(t), -12 + np.cos(t), np.full(n, 30.0), np.ones(n)], axis=1)
        self.values[:20] = np.nan  # before the audio starts

    def __getitem__(self, name):
        return self.values[:, self.names.index(name)]


def test_synthesis_npz_round_trip_and_layout(truth, tmp_path):
    q, pos = _streamed(truth)
    take = _take(tmp_path, q, pos)
    (tmp_path / "out").mkdir()
    summary = write_synthesis(take, "P01", tmp_path / "out", profile=False, acoustic=_Voice(len(q)))
    path = Path(summary["path"])
    assert path.name == "take1-P01.npz" and summary["acoustic"] == ["loudness", "alpha_ratio"]
    data = load_synthesis(path)
    n = len(q)
    assert data["format"].item() == FORMAT and data.frames == n
    assert data["joint_names"].tolist() == list(UPPER_BODY) and data["finger_names"].tolist() == list(FINGER_BONES)
    assert data["inputs"].shape == (n, 6 * len(UPPER_BODY) + 18 + 2) and data["inputs"].dtype == np.float32
    assert data.input_names[-2:] == ["loudness", "alpha_ratio"]
    assert data["finger_quat"].shape == (n, 30, 4) and data["finger_rot6d"].shape == (n, 30, 6)
    assert data["chains"].shape == (10, 5) and data["fk_offsets"].shape == (len(BONE_NAMES) + 10, 3)
    assert not data["valid"][:20].any() and data["valid"][20:].all()  # no audio before frame 20
    assert np.array_equal(data["mask"], data["valid"] & data["wrist_above_pelvis"])
    assert summary["mask_frames"] == int(data["mask"].sum()) > 0
    # the IK loss's FK from the file reproduces the fingertip targets
    tips = chain_fingertips(data["finger_quat"], data["fk_offsets"], data["chains"], data["finger_fk_index"])
    assert np.allclose(tips, data["fingertip_position"], atol=1e-5)
    mf = motion_features(take, "P01", profile=False)
    assert np.allclose(data["fingertip_position"], mf.fingertips_hand, atol=1e-6)
    assert np.allclose(data["joint_rotvec"], mf.joint_rotvec, atol=1e-6)
    for c, name in zip(data["chains"], data["chain_names"]):
        assert [data["fk_names"][i] for i in c] == [f"{name[0]}Hand", f"{name}1", f"{name}2", f"{name}3", f"{name}Tip"]
    assert data.inputs(masked=True).shape[0] == data.targets(masked=True).shape[0] == summary["mask_frames"]
    with pytest.raises(FileExistsError):
        write_synthesis(take, "P01", path, profile=False, acoustic=_Voice(len(q)))


def _corrupt(src: Path, dst: Path, **changes) -> Path:
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(dst, **arrays)
    return dst


def test_synthesis_validation_names_what_is_wrong(truth, tmp_path):
    q, pos = _streamed(truth)
    good = Path(write_synthesis(_take(tmp_path, q[:200], pos[:200]), "P01", tmp_path / "good.npz", profile=False, acoustic=False)["path"])
    with np.load(good) as npz:
        mask, chains, fq = npz["mask"], npz["chains"], npz["finger_quat"]
    cases = {
        "missing": ({"finger_quat": None}, "finger_quat: missing"),
        "format": ({"format": np.array("something-else/9")}, "format"),
        "shape": ({"finger_quat": fq[:, :29]}, "finger_quat: shape"),
        "frames": ({"times": np.arange(150.0)}, "n = 150"),
        "mask": ({"mask": ~mask}, "mask: is not"),
        "chain": ({"chains": chains[:, ::-1].copy()}, "chains"),
        "dtype": ({"inputs": np.zeros((200, 90))}, "inputs: dtype"),
        "unit": ({"finger_quat": fq * 2}, "not unit quaternions"),
    }
    for name, (change, message) in cases.items():
        bad = _corrupt(good, tmp_path / f"bad-{name}.npz", **change)
        with pytest.raises(SynthesisFormatError, match=message):
            load_synthesis(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SynthesisFormatError, match="not a readable"):
        load_synthesis(tmp_path / "junk.npz")


def test_a_take_without_audio_gives_motion_features_and_synthesis_without_acoustic_columns(truth, tmp_path, caplog):
    q, pos = _streamed(truth)
    take = _take(tmp_path, q, pos)
    assert not take.has_audio
    mf = motion_features(take, "P01", profile=False)
    assert mf.joint_rotvec.shape == (len(q), len(UPPER_BODY), 3) and np.isfinite(mf.finger_quats).all()
    with caplog.at_level(logging.WARNING, logger="features.synthesis"):
        summary = write_synthesis(take, "P01", tmp_path / "noaudio.npz", profile=False)
    assert summary["acoustic"] == [] and any("no audio" in w for w in summary["warnings"])
    assert any("no audio" in r.getMessage() for r in caplog.records)
    data = load_synthesis(summary["path"])
    assert data["acoustic"].shape == (len(q), 0) and data["acoustic_names"].size == 0
    assert data["inputs"].shape[1] == 6 * len(UPPER_BODY) + 18
    assert data["valid"].all() and data["mask"].sum() == summary["mask_frames"]
