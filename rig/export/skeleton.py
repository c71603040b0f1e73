"""Motive's skeleton on the TWH hierarchy: the joint mapping, the rest frames and the BVH offsets.

The BVH files keep the Talking With Hands layout exactly (:mod:`rig.export.twh_template`:
``ROOT body_world``, 83 joints, 6 channels each, the template's joint frames, in which every
bone lies along its parent joint's local ±X). Motive streams a 51-bone skeleton (21 body
bones, 15 finger bones per hand; :mod:`rig.devices.skeleton`). This module says which TWH joint
moves with which Motive bone, and how a Motive bone's frame turns into the TWH joint's frame.

The mapping (:data:`JOINT_MAP`; ``<s>``/``<S>`` = ``l``/``L`` and ``r``/``R``)::

    TWH joint                 Motive bone   what the joint is
    b_root                    Hip           pelvis (body_world carries the translation)
    b_spine0                  Ab            lower spine
    b_spine3                  Chest         upper spine (the shoulders hang from it in both)
    b_neck0                   Neck
    b_head                    Head
    b_<s>_shoulder            <S>Shoulder   sternoclavicular joint: the clavicle
    b_<s>_arm                 <S>UArm       glenohumeral joint: the upper arm
    b_<s>_forearm             <S>FArm       elbow: the forearm
    b_<s>_wrist               <S>Hand       wrist: the hand
    b_<s>_thumb1..3           <S>Thumb1..3  CMC, MCP, IP joints (thumb0 is a carpal root in TWH)
    b_<s>_<finger>1..3        <S><Finger>1..3   MCP, PIP, DIP (index, middle, ring, pinky)
    b_<s>_upleg               <S>Thigh      hip joint: the thigh
    b_<s>_leg                 <S>Shin       knee: the shin
    b_<s>_foot                <S>Foot       ankle: the foot

49 of Motive's 51 bones are mapped; ``LToe``/``RToe`` (ankle → ball of the foot) have no TWH
joint: the TWH foot ends in an End Site, which their offsets place (:func:`offsets_from_motive`).
The other 33 TWH joints have no Motive counterpart (:data:`UNMAPPED`): ``b_spine1``, ``b_spine2``, ``p_navel``, the face
(``b_head_null``, eyes, jaw, teeth, tongue), ``p_<s>_scap``, ``p_l_delt``,
``b_<s>_arm_twist``, ``b_<s>_wrist_twist``, ``b_<s>_thumb0``, ``b_<s>_foot_twist``. They move
rigidly with their parent: their local rotation is a constant, by default the template's rest
rotation (``unmapped="rest"``: zero for the spine and the arm twists, a few degrees for the
wrist and foot twists, large for the scapulae and ``thumb0``), or the identity
(``unmapped="identity"``, zero channels). "rest" is the default because it keeps every mapped
joint's *parent frame* where TWH has it, so the mapped joints' rotation channels stay in the
ranges of the released data (with the identity, ``b_<s>_thumb1`` would carry ``thumb0``'s
≈90° rest rotation in its own channels); positions are exact either way.

Rest frames. Motive's rest pose is the T-pose with every bone frame parallel to the skeleton
frame (+Y up, +Z forward, +X the performer's left), so a Motive bone's world rotation ``M`` is
its rotation away from the T-pose. The TWH joint ``j`` mapped to it gets the world rotation
``W_j = M · T_j``, with ``T_j`` the TWH joint's frame when the TWH skeleton stands in Motive's
T-pose. From the root outwards, each joint is first carried along with its parent as it
sits in the template's rest pose (an A-pose: arms 45° down, elbows bent, fingers relaxed),
then turned by the least rotation that brings its segment onto the canonical T-pose
direction (:data:`ALIGN`): the spine, neck and head up, the arms and fingers along ±X, the
thumbs forward and out, the legs down, the feet forward and down. The least rotation keeps
the template's roll of every bone about its own axis. The pelvis, the chest, the head and
the hands are also turned about that direction so that their left-right (hands:
pinky→index, towards the thumb) axis matches. The template's segment is the vector to the
joint's child (or End Site), except for ``b_root``, ``b_spine0`` and ``b_spine3``, where it is
the joint's own bone axis (local +X): TWH hangs ``b_spine0`` 58° and ``b_neck0`` 25° off
those axes, and an upright Motive spine is an upright TWH spine. The local rotation written
to the BVH is ``W_parent⁻¹ · W_j``. These frames are fixed, the same for every participant,
so a rotation channel means the same for everyone. At Motive's T-pose the channels differ
from the template's rest values where the two rest postures differ: the template's neck
leans forward (19°) with the head back, its arms hang 45° down with bent elbows, its wrists
and fingers are flexed; elsewhere they agree to a few degrees.

Offsets. Without a calibration the BVH keeps the template's OFFSETs (the TWH "_scale"
convention: every participant on one skeleton). With one, :func:`offsets_from_profile`
turns Motive's bone offsets (the T-pose vector from the parent joint, metres) into TWH
OFFSETs: the chain of TWH joints between two mapped joints (e.g. ``b_l_shoulder →
p_l_scap → b_l_arm``) is scaled and turned rigidly so that, in the T-pose, it spans exactly
Motive's offset; forward kinematics of the BVH then puts every mapped joint where Motive
has it. A bone with only a length scales the template chain to that length.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from rig.devices.skeleton import FINGER_BONES, FINGERS, PARENT, THUMB_AXIS

from .twh_template import TWH_TEMPLATE

__all__ = [
    "ALIGN",
    "CHANNELS",
    "END_SITES",
    "JOINT_MAP",
    "JOINT_NAMES",
    "JOINT_PARENTS",
    "MOTIVE_FINGER_BONES",
    "Retarget",
    "TEMPLATE_OFFSETS",
    "TEMPLATE_REST_ZXY",
    "UNMAPPED",
    "offsets_from_motive",
    "offsets_from_profile",
    "retarget",
    "template_positions",
]

#: The six channels of every joint, in the TWH order.
CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_NAMES: tuple[str, ...] = tuple(j[0] for j in TWH_TEMPLATE)
_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}
#: Index of each joint's parent (-1 for body_world).
JOINT_PARENTS: np.ndarray = np.array([-1 if p is None else _INDEX[p] for _, p, _, _, _ in TWH_TEMPLATE], dtype=np.intp)
TEMPLATE_OFFSETS: np.ndarray = np.array([j[2] for j in TWH_TEMPLATE], dtype=float)  # (83, 3) cm
TEMPLATE_REST_ZXY: np.ndarray = np.array([j[3] for j in TWH_TEMPLATE], dtype=float)  # (83, 3) degrees
#: End Site offsets (cm, in the leaf's frame), by joint index.
END_SITES: dict[int, np.ndarray] = {
    i: np.array(j[4], dtype=float) for i, j in enumerate(TWH_TEMPLATE) if j[4] is not None
}

#: Motive's 30 finger bones, as a set (a skeleton has fingers when it has them all).
MOTIVE_FINGER_BONES = frozenset(FINGER_BONES)


def _joint_map() -> dict[str, str]:
    out = {"b_root": "Hip", "b_spine0": "Ab", "b_spine3": "Chest", "b_neck0": "Neck", "b_head": "Head"}
    for s, S in (("l", "L"), ("r", "R")):
        out |= {
            f"b_{s}_shoulder": f"{S}Shoulder",
            f"b_{s}_arm": f"{S}UArm",
            f"b_{s}_forearm": f"{S}FArm",
            f"b_{s}_wrist": f"{S}Hand",
            f"b_{s}_upleg": f"{S}Thigh",
            f"b_{s}_leg": f"{S}Shin",
            f"b_{s}_foot": f"{S}Foot",
        }
        for f in FINGERS:
            for k in (1, 2, 3):
                out[f"b_{s}_{f.lower()}{k}"] = f"{S}{f}{k}"
    return out


#: TWH joint -> Motive bone (the module docstring has the table).
JOINT_MAP: dict[str, str] = _joint_map()
#: TWH joints with no Motive counterpart (constant local rotation), in BVH order; body_world excluded.
UNMAPPED: tuple[str, ...] = tuple(n for n in JOINT_NAMES[1:] if n not in JOINT_MAP)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


_FOOT = (0.0, -0.45, 0.89)  # ankle to the ball of the foot: forward and down


def _align_table() -> dict[str, tuple[str, np.ndarray, tuple[str, str] | None, np.ndarray | None]]:
    """Per mapped joint: (target point, canonical T-pose direction, secondary (from, to) points, its direction).

    Points are TWH joints or ``<joint>_Nub`` (the joint's End Site); a target ``"+X"`` is the
    joint's own local X axis (the TWH bone axis). Directions are in Motive's skeleton frame
    (+X left, +Y up, +Z forward).
    """
    X, Y, Z = np.eye(3)
    out = {
        # the spine by its joints' own axes: TWH's first spine and neck offsets leave them at 58° and 25°
        "b_root": ("+X", Y, ("b_r_upleg", "b_l_upleg"), X),
        "b_spine0": ("+X", Y, None, None),
        "b_spine3": ("+X", Y, ("b_r_shoulder", "b_l_shoulder"), X),
        "b_neck0": ("b_head", Y, None, None),
        "b_head": ("b_head_null", Y, ("b_r_eye", "b_l_eye"), X),
    }
    for s, sx in (("l", 1.0), ("r", -1.0)):
        side = np.array([sx, 1.0, 1.0])
        out |= {
            f"b_{s}_shoulder": (f"b_{s}_arm", sx * X, None, None),
            f"b_{s}_arm": (f"b_{s}_forearm", sx * X, None, None),
            f"b_{s}_forearm": (f"b_{s}_wrist", sx * X, None, None),
            f"b_{s}_wrist": (f"b_{s}_middle1", sx * X, (f"b_{s}_pinky1", f"b_{s}_index1"), Z),
            f"b_{s}_upleg": (f"b_{s}_leg", -Y, None, None),
            f"b_{s}_leg": (f"b_{s}_foot", -Y, None, None),
            f"b_{s}_foot": (f"b_{s}_foot_Nub", _unit(_FOOT), None, None),
        }
        for f in FINGERS:
            direction = _unit(np.array(THUMB_AXIS) * side) if f == "Thumb" else sx * X
            for k in (1, 2, 3):
                name = f"b_{s}_{f.lower()}{k}"
                out[name] = (f"b_{s}_{f.lower()}{k + 1}" if k < 3 else f"{name}_Nub", direction, None, None)
    return out


#: How each mapped joint's rest frame is set (see the module docstring).
ALIGN = _align_table()


def template_positions(unmapped: str = "rest") -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The template in its rest pose: world rotations (83, 3, 3), joint positions (83, 3) cm, End Sites
    (``<joint>_Nub``).

    Mapped joints take the template's rest rotations; unmapped ones the rotation ``unmapped``
    gives them relative to their parent (``"rest"``: the template's, ``"identity"``).
    """
    return _template_positions(_check_unmapped(unmapped))


def _check_unmapped(unmapped: str) -> str:
    if unmapped not in ("rest", "identity"):
        raise ValueError(f"unmapped must be 'rest' or 'identity', not {unmapped!r}")
    return unmapped


@lru_cache(maxsize=2)
def _template_positions(unmapped: str):
    rest = Rotation.from_euler("ZXY", TEMPLATE_REST_ZXY, degrees=True).as_matrix()
    world = np.empty((len(JOINT_NAMES), 3, 3))
    pos = np.zeros((len(JOINT_NAMES), 3))
    world_rest = np.empty_like(world)
    for j, p in enumerate(JOINT_PARENTS):
        if p < 0:
            world[j] = world_rest[j] = rest[j]
            continue
        world_rest[j] = world_rest[p] @ rest[j]
        pos[j] = pos[p] + world[p] @ TEMPLATE_OFFSETS[j]
        name = JOINT_NAMES[j]
        if name in JOINT_MAP:
            world[j] = world_rest[j]
        else:
            world[j] = world[p] @ (rest[j] if unmapped == "rest" else np.eye(3))
    ends = {f"{JOINT_NAMES[j]}_Nub": pos[j] + world[j] @ off for j, off in END_SITES.items()}
    return world, pos, ends


def _swing(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``u`` onto ``v`` (3x3)."""
    u, v = _unit(u), _unit(v)
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.dot(u, v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        other = np.eye(3)[np.argmin(np.abs(u))]  # opposite: half a turn about any perpendicular axis
        return Rotation.from_rotvec(np.pi * _unit(np.cross(u, other))).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    e1 = _unit(primary)
    e2 = _unit(secondary - np.dot(secondary, e1) * e1)
    return np.column_stack([e1, e2, np.cross(e1, e2)])


@dataclass(frozen=True)
class Retarget:
    """The fixed frames: ``T[j]`` (83, 3, 3) every TWH joint's world frame in Motive's T-pose, ``local[j]`` the
    constant local rotation of each unmapped joint, ``anchor[j]`` the nearest mapped ancestor of each
    mapped joint (body_world for b_root), ``chain[j]`` the TWH joints from that anchor (exclusive) to j."""

    unmapped: str
    T: np.ndarray
    local: np.ndarray
    mapped: np.ndarray  # (83,) bool
    anchor: dict[int, int]
    chain: dict[int, tuple[int, ...]]


def retarget(unmapped: str = "rest") -> Retarget:
    """The rest frames of the TWH joints in Motive's T-pose (see the module docstring)."""
    return _retarget(_check_unmapped(unmapped))


@lru_cache(maxsize=2)
def _retarget(unmapped: str) -> Retarget:
    world0, pos0, ends0 = _template_positions(unmapped)
    points = {**{n: pos0[i] for i, n in enumerate(JOINT_NAMES)}, **ends0}
    rest = Rotation.from_euler("ZXY", TEMPLATE_REST_ZXY, degrees=True).as_matrix()
    n = len(JOINT_NAMES)
    T = np.empty((n, 3, 3))
    local = np.tile(np.eye(3), (n, 1, 1))
    mapped = np.array([name in JOINT_MAP for name in JOINT_NAMES])
    for j, p in enumerate(JOINT_PARENTS):
        name = JOINT_NAMES[j]
        if p < 0:
            T[j] = np.eye(3)  # body_world: the world itself
        elif mapped[j]:
            # first carried along with its (already placed) parent as in the template's rest pose,
            # then turned the least that brings the segment onto its T-pose direction
            carried = T[p] @ world0[p].T @ world0[j]
            to_world = carried @ world0[j].T  # template world -> carried
            target, direction, secondary, sdir = ALIGN[name]
            u = to_world @ (world0[j][:, 0] if target == "+X" else points[target] - pos0[j])
            if secondary is None:
                S = _swing(u, direction)
            else:
                s = to_world @ (points[secondary[1]] - points[secondary[0]])
                S = _frame(direction, sdir) @ _frame(u, s).T
            T[j] = S @ carried
        else:
            local[j] = rest[j] if unmapped == "rest" else np.eye(3)
            T[j] = T[p] @ local[j]
    anchor: dict[int, int] = {}
    chain: dict[int, tuple[int, ...]] = {}
    for j in np.flatnonzero(mapped):
        path = []
        a = JOINT_PARENTS[j]
        while a > 0 and not mapped[a]:
            path.append(int(a))
            a = JOINT_PARENTS[a]
        anchor[int(j)] = int(a)
        chain[int(j)] = tuple(reversed(path)) + (int(j),)
    _check_map(anchor)
    return Retarget(unmapped, T, local, mapped, anchor, chain)


def _check_map(anchor: dict[int, int]) -> None:
    """Every mapped joint's nearest mapped ancestor is the image of its Motive bone's parent (else the table errs)."""
    for j, a in anchor.items():
        bone = JOINT_MAP[JOINT_NAMES[j]]
        expected = PARENT[bone]
        got = JOINT_MAP.get(JOINT_NAMES[a]) if a > 0 else None
        if got != expected:
            raise AssertionError(
                f"mapping: {JOINT_NAMES[j]} ({bone}) hangs from {JOINT_NAMES[a]} ({got}), Motive's parent is {expected}"
            )


def offsets_from_motive(
    bones: Mapping[str, Mapping], *, unmapped: str = "rest"
) -> dict[str, tuple[float, float, float]]:
    """TWH OFFSETs (cm) from Motive bone offsets ``{bone: {"offset_m": [x, y, z]} or {"length_m": l}}``.

    ``offset_m`` is the vector from the parent's joint to the bone's joint in the T-pose
    skeleton frame (as Motive's model definition and the calibration profile give it); a
    bone with only ``length_m`` scales the template chain to that length. ``LToe``/``RToe`` (no
    TWH joint) set the foot's End Site (key ``b_<s>_foot_Nub``), so that it lands on Motive's
    ball of the foot. Bones that are missing leave the template. Every joint of a replaced chain
    is in the result (e.g. ``p_l_scap`` and ``b_l_arm`` for ``LUArm``); ``Hip`` sets
    ``b_root``'s OFFSET (its length is the hip height above the floor).
    """
    r = retarget(unmapped)
    by_bone = {b: j for j, b in ((JOINT_NAMES.index(t), b) for t, b in JOINT_MAP.items())}
    out: dict[str, tuple[float, float, float]] = {}
    for bone, entry in bones.items():
        j = by_bone.get(bone)
        if bone in _TOE_ENDS and isinstance(entry, Mapping):
            nub = _toe_end_site(r, bone, entry)
            if nub is not None:
                out[f"{JOINT_NAMES[_TOE_ENDS[bone]]}_Nub"] = nub
            continue
        if j is None or not isinstance(entry, Mapping):
            continue
        offset = entry.get("offset_m")
        length = entry.get("length_m")
        chain = r.chain[j]
        a = r.anchor[j]
        # the chain's span in the anchor's frame with the template's offsets and the fixed local rotations
        rot = np.eye(3)
        span = np.zeros(3)
        frames = []
        for k in chain:
            frames.append(rot.copy())  # frame of k's parent, relative to the anchor
            span += rot @ TEMPLATE_OFFSETS[k]
            rot = rot @ r.local[k]
        if offset is not None:
            target = r.T[a].T @ (np.asarray(offset, dtype=float) * 100.0)  # in the anchor's frame
        elif length is not None:
            if np.linalg.norm(span) == 0:
                continue
            target = span / np.linalg.norm(span) * float(length) * 100.0
        else:
            continue
        norm = np.linalg.norm(span)
        if norm == 0:  # cannot happen in the TWH template; keep it well defined anyway
            out[JOINT_NAMES[chain[-1]]] = tuple(map(float, target))
            continue
        Q = _swing(span, target) * (np.linalg.norm(target) / norm)
        for k, f in zip(chain, frames):
            out[JOINT_NAMES[k]] = tuple(map(float, f.T @ Q @ f @ TEMPLATE_OFFSETS[k]))
    return out


#: Motive's toe bones (ankle -> ball of the foot) end the TWH foot: its End Site.
_TOE_ENDS = {f"{S}Toe": JOINT_NAMES.index(f"b_{s}_foot") for s, S in (("l", "L"), ("r", "R"))}


def _toe_end_site(r: Retarget, bone: str, entry: Mapping) -> tuple[float, float, float] | None:
    """The foot's End Site OFFSET (cm, in the TWH foot's frame) on Motive's toe joint (the ball of the foot)."""
    j = _TOE_ENDS[bone]
    offset, length = entry.get("offset_m"), entry.get("length_m")
    if offset is not None:
        return tuple(map(float, r.T[j].T @ (np.asarray(offset, dtype=float) * 100.0)))
    if length is not None and np.linalg.norm(END_SITES[j]) > 0:
        return tuple(map(float, END_SITES[j] / np.linalg.norm(END_SITES[j]) * float(length) * 100.0))
    return None


def offsets_from_profile(
    profile_skeleton: Mapping | None, *, unmapped: str = "rest"
) -> dict[str, tuple[float, float, float]]:
    """``bone_offsets_cm`` for :func:`rig.export.bvh.write_bvh` from a calibration profile's ``skeleton`` section.

    ``profile_skeleton`` is the plain JSON dict (``{"bones": {Motive bone: {"offset_m": [x,y,z],
    "length_m": l, ...}}, "missing": {...}}``); ``None`` or no bones gives ``{}`` (the template).
    See :func:`offsets_from_motive`.
    """
    if not profile_skeleton:
        return {}
    return offsets_from_motive(profile_skeleton.get("bones") or {}, unmapped=unmapped)
