"""Motion features of one performer of a finished take: what the analysis and the synthesis data read.

::

    from rig.take.aligned import open_aligned
    from features.motion import motion_features

    take = open_aligned("takes/S01/conversation1-talk-pair")
    mf = motion_features(take, "P01")            # the participant's profile is found under the take's root
    mf.joint_names, mf.joint_rotvec.shape        # upper-body joints, (n, 12, 3) rad
    mf.joint_angvel                              # (n, 12, 3) rad/s, NaN where no neighbour frame is contiguous
    mf.wrist_position, mf.wrist_quat             # (n, 2, 3) m, (n, 2, 4): LHand, RHand in the Hip's frame
    mf.finger_quats, mf.fingertips_hand          # (n, 30, 4) local; (n, 10, 3) m in the wrist's frame (FK)
    mf.wrist_above_pelvis                        # (n,) bool: the paper's training mask (§5)
    mf.warnings                                  # e.g. which bones fell back to the take's own offsets

Conventions
-----------

* Quaternions are ``(x, y, z, w)`` (Motive's order), Hamilton products, unit length, and
  ``q ⊗ v ⊗ q*`` rotates a vector from the bone's frame into its parent's. Along time they
  are made sign-continuous (``qfix``, as QuaterNet does) within each contiguous run of frames.
* **Bone data as streamed.** Motive streams skeletons in "local" form by default: the root
  (``Hip``) in the world, every other bone relative to its parent: its position is its
  constant offset in the parent's frame, its orientation the local rotation. That is what
  ``mocap/motion.npz`` holds (:mod:`rig.take.motion`), whatever a docstring upstream says
  about world coordinates. :func:`bone_convention` tells the two forms apart from the data
  (offsets are constant over frames, world positions are not) and :func:`motion_features`
  accepts both: local data are turned into world poses by :func:`forward_kinematics`, world
  data into local rotations by ``q_local = q_parent* ⊗ q_bone``.
* **Joint angles** are the bones' local rotations as **rotation vectors** (axis × angle,
  radians, in the parent's frame; the angle is in ``[0, π]``), relative to the T-pose
  (where every local rotation is the identity). Rotation vectors are the minimal, unambiguous
  form of a 3-DoF joint; Euler angles would need a per-joint order and have gimbal lock.
  Upper-body joints (:data:`UPPER_BODY`): ``Ab Chest Neck Head``, and per side ``Shoulder``
  (the clavicle), ``UArm`` (the shoulder joint), ``FArm`` (the elbow) and ``Hand`` (the wrist),
  each named by its bone (Motive's bone ``B`` rotates about the joint at its start).
* **Angular velocities** (rad/s) come from quaternion differences on the genlock times:
  ``ω_k = log(q_{k+1} ⊗ q_{k-1}*) / (t_{k+1} - t_{k-1})`` (central), one-sided at the ends
  of a run, NaN for a frame with no contiguous neighbour. Frames are contiguous when they
  are consecutive Motive frame numbers of one run with finite genlock times and the bone
  tracked in both; a difference is **never** taken across a gap. ``q_{k+1} ⊗ q_k*`` puts
  ``ω`` in the parent's frame (the joint's angular velocity relative to its parent); its
  norm, the angular speed, does not depend on the frame.
* **Wrist transforms**: each hand joint's position and rotation in the ``Hip`` bone's frame
  (``p = q_hip* ⊗ (p_hand - p_hip)``, ``q = q_hip* ⊗ q_hand``), from the take's own skeleton.
* **Fingers**: the 15 bones per hand (``Thumb1..3`` … ``Pinky1..3``), local rotations.
* **Fingertips** by forward kinematics of the **calibrated** skeleton: the participant's
  profile offsets (:mod:`calibration.profile`, ``skeleton.bones[B].offset_m``, T-pose skeleton
  frame, which is every bone's frame in the T-pose); a bone missing from the profile (or no
  profile) falls back to the offset measured from the take's own bone data, and
  :attr:`MotionFeatures.warnings` says which. A fingertip sits past the last finger joint
  along the distal phalanx (the direction of ``offset[F3]``), at the profile's ``tips[F3]``
  (measured to the tip marker: a slight underestimate) or else at :data:`TIP_RATIO` × the
  middle phalanx. ``fingertips_hand`` are in the wrist's (hand bone's) frame and depend only on
  the finger rotations: the IK loss of §4.1; ``fingertips_world`` chain the whole calibrated
  skeleton from the hip's world pose.
* **Wrist above the pelvis** (§5's training mask): either hand joint's world height (Y up)
  above the ``Hip`` joint's.

Invalid bones (Motive's tracking-valid flag off) become NaN, and so does everything
computed from them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from rig.devices.skeleton import FINGER_BONES, FINGERS

from .kinematics import angular_velocity, contiguous_frames, forward_kinematics, linear_velocity
from .quaternions import (
    qconj,
    qexp,
    qfix,
    qlog,
    qmul,
    qnormalize,
    qrot,
    quat_to_6d,
    quat_to_matrix,
    sixd_to_quat,
)

__all__ = [
    "FINGERS",
    "FINGER_BONES",
    "MotionFeatures",
    "TIP_NAMES",
    "TIP_RATIO",
    "UPPER_BODY",
    "WRISTS",
    "angular_velocity",
    "bone_convention",
    "contiguous_frames",
    "forward_kinematics",
    "hand_fk_bones",
    "linear_velocity",
    "load_profile",
    "motion_features",
    "qconj",
    "qfix",
    "qlog",
    "qexp",
    "qmul",
    "qnormalize",
    "qrot",
    "quat_to_matrix",
    "quat_to_6d",
    "sixd_to_quat",
]

log = logging.getLogger(__name__)

UPPER_BODY = (
    "Ab",
    "Chest",
    "Neck",
    "Head",
    "LShoulder",
    "LUArm",
    "LFArm",
    "LHand",
    "RShoulder",
    "RUArm",
    "RFArm",
    "RHand",
)
WRISTS = ("LHand", "RHand")
TIP_NAMES = tuple(f"{s}{f}Tip" for s in "LR" for f in FINGERS)
#: Distal phalanx / middle phalanx (for the thumb: distal / proximal) length: typical adult
#: proportions (:data:`rig.devices.skeleton.PHALANGES`, rounded), for when the profile has no tip length.
TIP_RATIO = {"Thumb": 0.84, "Index": 0.80, "Middle": 0.76, "Ring": 0.79, "Pinky": 0.96}
ROOT = "Hip"

# --------------------------------------------------------------------------- the take's bone data


def _strip(name: str, asset: str) -> str:
    prefix = f"{asset}_"
    return name[len(prefix) :] if name.startswith(prefix) else name


def bone_convention(positions: np.ndarray, parents: np.ndarray, valid: np.ndarray | None = None) -> str:
    """``"local"`` (root in the world, other bones' positions = constant offsets) or ``"world"``.

    Local bone data repeat each bone's offset in every frame; world positions move. With a
    single frame, offsets are told by their size (every non-root bone within 0.7 m of its
    parent's origin and the root elsewhere).
    """
    pos = np.asarray(positions, float)
    nonroot = np.flatnonzero(np.asarray(parents) >= 0)
    if len(pos) == 0 or len(nonroot) == 0:
        return "local"
    p = pos[:, nonroot]
    if valid is not None:
        p = np.where(np.asarray(valid, bool)[:, nonroot, None], p, np.nan)
    if len(pos) >= 2:
        with np.errstate(invalid="ignore"):
            spread = np.nanmax(np.nanstd(p, axis=0))
        if np.isfinite(spread):
            return "local" if spread < 1e-5 else "world"
    return "local" if np.nanmax(np.abs(p)) < 0.7 else "world"


def _take_offsets(
    pos: np.ndarray, world_q: np.ndarray | None, parents: np.ndarray, convention: str, valid: np.ndarray
) -> np.ndarray:
    """(B, 3): each bone's offset in its parent's frame, the median over the frames where both are tracked."""
    B = len(parents)
    out = np.zeros((B, 3))
    for b in range(B):
        p = parents[b]
        if p < 0:
            continue
        if convention == "local":
            v = pos[:, b]
            ok = valid[:, b]
        else:
            v = qrot(qconj(world_q[:, p]), pos[:, b] - pos[:, p])
            ok = valid[:, b] & valid[:, p]
        v = v[ok & np.all(np.isfinite(v), axis=-1)]
        out[b] = np.median(v, axis=0) if len(v) else np.nan
    return out


# --------------------------------------------------------------------------- profiles


def load_profile(take: Any, participant: str | None):
    """The participant's newest profile under the take's storage root (``<root>/<session>/<take>``), or None."""
    if not participant:
        return None
    try:
        from calibration.profile import ProfileStore

        root = Path(take.path).resolve().parents[1]
        store = ProfileStore(root)
        if not store.versions(participant):
            return None
        return store.load(participant)
    except Exception as exc:  # a broken profile must not stop feature extraction: the take's offsets still work
        log.warning("%s: could not load %s's profile: %s", getattr(take, "path", "?"), participant, exc)
        return None


def _profile_skeleton(profile: Any) -> dict:
    if profile is None or profile is False:
        return {}
    if isinstance(profile, Mapping):
        sk = profile.get("skeleton", profile)
    else:
        sk = getattr(profile, "skeleton", None)
    return dict(sk or {})


# --------------------------------------------------------------------------- the features


@dataclass
class MotionFeatures:
    """One performer's motion features over the frames of a take (see the module docstring)."""

    participant: str | None
    asset: str
    take: str
    convention: str  # "local" or "world": the form the bone data were in
    bone_names: list[str]  # without the asset prefix
    parents: np.ndarray  # (B,)
    frame_number: np.ndarray  # (n,) int64
    rows: np.ndarray  # (n,) int64: sync-map rows (-1: not in the map)
    times: np.ndarray  # (n,) float64 genlock s
    contiguous: np.ndarray  # (n,) bool: frame k follows k-1 without a gap
    valid: np.ndarray  # (n, B) bool
    local_quats: np.ndarray  # (n, B, 4) local rotations (the root's: its world rotation), sign-continuous
    world_quats: np.ndarray  # (n, B, 4)
    world_positions: np.ndarray  # (n, B, 3) m: the take's own skeleton
    take_offsets: np.ndarray  # (B, 3) m: offsets measured from the take's bone data
    offsets: np.ndarray  # (B, 3) m: the calibrated offsets (profile, else the take's)
    offset_source: list[str]  # (B,) "profile" or "take"
    joint_names: list[str]  # UPPER_BODY
    joint_rotvec: np.ndarray  # (n, J, 3) rad
    joint_angvel: np.ndarray  # (n, J, 3) rad/s
    wrist_names: list[str]  # WRISTS
    wrist_position: np.ndarray  # (n, 2, 3) m in the Hip's frame
    wrist_quat: np.ndarray  # (n, 2, 4) in the Hip's frame
    finger_names: list[str]  # FINGER_BONES
    finger_quats: np.ndarray  # (n, 30, 4) local
    finger_rotvec: np.ndarray  # (n, 30, 3) rad
    finger_angvel: np.ndarray  # (n, 30, 3) rad/s
    tip_names: list[str]  # TIP_NAMES
    tip_offsets: np.ndarray  # (10, 3) m: each tip in its distal bone's frame
    tip_source: list[str]  # (10,) "profile" or "ratio"
    fingertips_hand: np.ndarray  # (n, 10, 3) m in the wrist's frame (calibrated FK)
    fingertips_world: np.ndarray  # (n, 10, 3) m world (calibrated FK from the hip)
    wrist_height_above_pelvis: np.ndarray  # (n, 2) m
    wrist_above_pelvis: np.ndarray  # (n,) bool
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frame_number)

    @property
    def fps(self) -> float:
        dt = np.diff(self.times)[self.contiguous[1:]]
        return float(1.0 / np.median(dt)) if len(dt) else float("nan")

    def bone(self, name: str) -> int:
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise KeyError(f"{self.asset} has no bone {name!r}") from None


def motion_features(take: Any, who: str, *, profile: Any = None, convention: str = "auto") -> MotionFeatures:
    """The motion features of participant (or skeleton asset) ``who`` of an :class:`~rig.take.aligned.AlignedTake`.

    ``profile``: a :class:`calibration.profile.ParticipantProfile` (or its JSON dict); ``None``
    looks up the participant's newest profile under the take's storage root; ``False`` uses the
    take's own offsets only. ``convention``: ``"auto"`` (:func:`bone_convention`), ``"local"``
    or ``"world"``: the form of the take's bone data.
    """
    warnings: list[str] = []
    pose = _TakePose.of(take, who, convention, warnings)
    pm, names, parents, index, root = pose.motion, pose.names, pose.parents, pose.index, pose.root
    cont, local, wq, wp = pose.contiguous, pose.local, pose.world_quats, pose.world_positions
    sk, offsets, source = _calibrated_offsets(take, pm, profile, names, parents, index, pose.take_offsets, warnings)
    tip_off, tip_source = _tip_offsets(sk.get("tips") or {}, offsets, index)
    fingertips_world, tips_hand = _fingertips(pose, offsets, tip_off)

    ji = [index[b] for b in UPPER_BODY]
    fi = [index[b] for b in FINGER_BONES]
    wi = [index[b] for b in WRISTS]
    jointvel = angular_velocity(local[:, ji], pm.times, cont)
    fingervel = angular_velocity(local[:, fi], pm.times, cont)
    hip_q = wq[:, root : root + 1]
    wrist_pos = qrot(qconj(hip_q), wp[:, wi] - wp[:, root : root + 1])
    wrist_q = qfix(qmul(qconj(hip_q), wq[:, wi]), cont)
    height = wp[:, wi, 1] - wp[:, root : root + 1, 1]
    with np.errstate(invalid="ignore"):
        above = np.any(height > 0, axis=1)

    return MotionFeatures(
        participant=pm.participant,
        asset=pm.asset,
        take=str(take.path),
        convention=pose.convention,
        bone_names=names,
        parents=parents,
        frame_number=np.asarray(pm.frame_number, np.int64),
        rows=np.asarray(pm.rows, np.int64),
        times=np.asarray(pm.times, float),
        contiguous=cont,
        valid=pose.valid,
        local_quats=local,
        world_quats=wq,
        world_positions=wp,
        take_offsets=pose.take_offsets,
        offsets=offsets,
        offset_source=source,
        joint_names=list(UPPER_BODY),
        joint_rotvec=qlog(local[:, ji]),
        joint_angvel=jointvel,
        wrist_names=list(WRISTS),
        wrist_position=wrist_pos,
        wrist_quat=wrist_q,
        finger_names=list(FINGER_BONES),
        finger_quats=local[:, fi],
        finger_rotvec=qlog(local[:, fi]),
        finger_angvel=fingervel,
        tip_names=list(TIP_NAMES),
        tip_offsets=tip_off,
        tip_source=tip_source,
        fingertips_hand=tips_hand,
        fingertips_world=fingertips_world,
        wrist_height_above_pelvis=height,
        wrist_above_pelvis=above,
        warnings=warnings,
    )


@dataclass
class _TakePose:
    """One performer's bones as the take holds them, in both forms: local rotations and world poses (NaN: invalid)."""

    motion: Any  # the take's performer motion (rig.take.aligned)
    names: list[str]  # bone names without the asset prefix
    parents: np.ndarray  # (B,) int64, -1 for the root
    index: dict[str, int]
    root: int
    convention: str  # "local" or "world": the form of the take's data
    valid: np.ndarray  # (n, B) bool
    contiguous: np.ndarray  # (n,) bool
    local: np.ndarray  # (n, B, 4) sign-continuous local rotations
    world_quats: np.ndarray  # (n, B, 4) sign-continuous
    world_positions: np.ndarray  # (n, B, 3) m
    take_offsets: np.ndarray  # (B, 3) m, measured from the take's bone data

    @classmethod
    def of(cls, take: Any, who: str, convention: str, warnings: list[str]) -> "_TakePose":
        """Read ``who``'s bones from the take; untracked samples and gaps add a warning."""
        pm = take.motion(who)
        names = [_strip(b, pm.asset) for b in pm.bone_names]
        parents = np.asarray(pm.parents, np.int64)
        index = {b: i for i, b in enumerate(names)}
        missing = [b for b in (ROOT, *UPPER_BODY, *FINGER_BONES) if b not in index]
        if missing:
            raise KeyError(
                f"{take.path}: {pm.asset} lacks the bones {', '.join(missing)} "
                f"(a full-body + fingers skeleton is needed)"
            )
        n = len(pm)
        pos = np.asarray(pm.positions, float)
        ori = qnormalize(np.asarray(pm.orientations, float))
        valid = np.asarray(pm.valid, bool) & np.all(np.isfinite(ori), axis=-1) & np.all(np.isfinite(pos), axis=-1)
        if n and not valid.all():
            warnings.append(f"{pm.asset}: {int((~valid).sum())} bone samples not tracked (NaN in the features)")
        conv = bone_convention(pos, parents, valid) if convention == "auto" else convention
        if conv not in ("local", "world"):
            raise ValueError(f"convention {convention!r} is not 'auto', 'local' or 'world'")
        root = index[ROOT]
        cont = contiguous_frames(pm.frame_number, getattr(pm, "run", None), pm.times)
        gaps = int(np.sum(~cont[1:])) if n > 1 else 0
        if gaps:
            warnings.append(f"{pm.asset}: {gaps} gap(s) in the frames: velocities are not taken across them")
        ori_nan = np.where(valid[..., None], ori, np.nan)
        if conv == "local":  # world poses by FK of the take's own offsets
            local = ori_nan
            take_off = _take_offsets(pos, None, parents, conv, valid)
            root_pos = np.where(valid[:, root, None], pos[:, root], np.nan)
            wp, wq = forward_kinematics(local, take_off, parents, root_pos, local[:, root])
        else:  # local rotations: q_local = q_parent* ⊗ q_bone
            wq = ori_nan
            wp = np.where(valid[..., None], pos, np.nan)
            local = np.empty_like(wq)
            for b in range(len(parents)):
                p = parents[b]
                local[:, b] = wq[:, b] if p < 0 else qmul(qconj(wq[:, p]), wq[:, b])
            take_off = _take_offsets(pos, wq, parents, conv, valid)
        return cls(pm, names, parents, index, root, conv, valid, cont, qfix(local, cont), qfix(wq, cont), wp, take_off)


def _calibrated_offsets(
    take: Any,
    pm: Any,
    profile: Any,
    names: list[str],
    parents: np.ndarray,
    index: dict[str, int],
    take_off: np.ndarray,
    warnings: list[str],
) -> tuple[dict, np.ndarray, list[str]]:
    """``(profile skeleton, offsets (B, 3), source per bone)``: the profile's where it has the bone, else the take's."""
    take_profile = load_profile(take, pm.participant) if profile is None else profile
    sk = _profile_skeleton(take_profile)
    bones_json = sk.get("bones") or {}
    offsets = take_off.copy()
    source = ["take"] * len(names)
    for b, name in enumerate(names):
        entry = bones_json.get(name)
        if parents[b] >= 0 and isinstance(entry, Mapping) and entry.get("offset_m") is not None:
            v = np.asarray(entry["offset_m"], float)
            if v.shape == (3,) and np.all(np.isfinite(v)):
                offsets[b] = v
                source[b] = "profile"
    needed = [names[b] for b in range(len(names)) if parents[b] >= 0]
    fallback = [b for b in needed if source[index[b]] == "take"]
    who = pm.participant or pm.asset
    if take_profile in (None, False) or not bones_json:
        why = "no profile" if take_profile in (None, False) else "the profile has no skeleton"
        warnings.append(f"{who}: {why}: FK uses the offsets measured from the take's own bone data")
    elif fallback:
        warnings.append(
            f"{who}: bones missing from the profile ({', '.join(fallback)}): "
            "their offsets are measured from the take's own bone data"
        )
    return sk, offsets, source


def _tip_offsets(tips: Mapping, offsets: np.ndarray, index: dict[str, int]) -> tuple[np.ndarray, list[str]]:
    """``(offsets (10, 3), source per tip)``: each fingertip past its distal joint, along the distal phalanx."""
    tip_off = np.zeros((len(TIP_NAMES), 3))
    tip_source = []
    for i, tip in enumerate(TIP_NAMES):
        side, finger = tip[0], tip[1:-3]
        distal = index[f"{side}{finger}3"]
        d = offsets[distal]
        unit = d / np.linalg.norm(d)
        length = tips.get(f"{side}{finger}3")
        if isinstance(length, (int, float)) and 0 < length < 0.1:
            tip_source.append("profile")
        else:
            length = TIP_RATIO[finger] * float(np.linalg.norm(d))
            tip_source.append("ratio")
        tip_off[i] = unit * float(length)
    return tip_off, tip_source


def _fingertips(pose: _TakePose, offsets: np.ndarray, tip_off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(world (n, 10, 3), in the wrist's frame (n, 10, 3))``: the fingertips by FK of the calibrated skeleton."""
    n, B = len(pose.motion), len(pose.names)
    fk_parents = np.concatenate([pose.parents, [pose.index[f"{t[0]}{t[1:-3]}3"] for t in TIP_NAMES]])
    fk_offsets = np.concatenate([offsets, tip_off])
    ident = np.zeros((n, len(TIP_NAMES), 4))
    ident[..., 3] = 1.0
    fk_local = np.concatenate([pose.local, ident], axis=1)
    root = pose.root
    cal_p, _ = forward_kinematics(
        fk_local, fk_offsets, fk_parents, pose.world_positions[:, root], pose.world_quats[:, root]
    )
    tips_hand = np.empty((n, len(TIP_NAMES), 3))
    for s, side in enumerate("LR"):
        hb = hand_fk_bones(pose.names, pose.parents, side)
        sub_par = _sub_parents(hb, fk_parents)
        p, _ = forward_kinematics(fk_local[:, hb], fk_offsets[hb], sub_par)
        tips_hand[:, 5 * s : 5 * s + 5] = p[:, -5:]
    return cal_p[:, B:], tips_hand


def hand_fk_bones(names: Sequence[str], parents: np.ndarray, side: str) -> list[int]:
    """Indices of a hand's FK tree: the wrist, its 15 finger bones and its 5 tips.

    Indices count the skeleton's bones, then the 10 appended tips.
    """
    index = {b: i for i, b in enumerate(names)}
    B = len(names)
    bones = [index[f"{side}Hand"]] + [index[f"{side}{f}{j}"] for f in FINGERS for j in (1, 2, 3)]
    tips = [B + TIP_NAMES.index(f"{side}{f}Tip") for f in FINGERS]
    return bones + tips


def _sub_parents(subset: Sequence[int], parents: np.ndarray) -> np.ndarray:
    where = {b: i for i, b in enumerate(subset)}
    return np.array([where.get(int(parents[b]), -1) for b in subset], np.int64)
