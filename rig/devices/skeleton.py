"""Motive's full-body + fingers skeleton and the lab's suit and glove marker layout.

The one home of what the simulator, the calibration, the exports and the features must
agree on about the tracked body: bone names, ids and parents, the finger names, the
marker names and the segment each marker rides on, and the average T-pose offsets::

    >>> from rig.devices.skeleton import SKELETON, BONE_NAMES, MARKER_SEGMENT, bone_index
    >>> [b.name for b in SKELETON[:5]], SKELETON[19].name, SKELETON[19].id
    (['Hip', 'Ab', 'Chest', 'Neck', 'Head'], 'LToe', 17)
    >>> b = SKELETON[bone_index("LIndex1")]
    >>> b.id, b.parent, SKELETON[-1].name, SKELETON[-1].id
    (25, 'LHand', 'RPinky3', 51)
    >>> MARKER_SEGMENT["LIndexMid"], MARKER_SEGMENT["LThumbKnuckle"]
    ('LIndex2', 'LThumb2')

**Bones.** The skeleton is the one Motive streams for a "full body + fingers" asset: the
21 body bones exactly as the captured model definitions name, number and parent them
(``modeldef_packet_v2.bin``, ``modeldef_packet_skeleton_v3.bin``), then 15 finger bones per
hand (``LThumb1`` … ``LPinky3``, ``RThumb1`` … ``RPinky3``, ids 22..51; the first segment of
every finger is parented to the hand). The description (and every frame) lists the bones
``Hip … RHand, LThigh, LShin, LFoot, RThigh, RShin, RFoot, LToe, RToe`` while the ids are
``… LFoot 16, LToe 17, RThigh 18 …``: the streamed order is not the id order. Arrays are
always in the streamed (description) order; :data:`BONE_IDS` gives the id of each row.

**Frames** (Motive's): metres, Y up, right-handed. A skeleton's own frame faces **+Z**
(toes point +Z), so the performer's **left is +X**. The rest pose is the T-pose: arms along
±X with the palms down and the thumbs forward (+Z), fingers along the arm; in the rest pose
every bone's local frame is parallel to the skeleton frame, so a bone's offset is the vector
from its parent's joint to its own joint, and the *length of bone B* is ``|offset(B)|``
(``"LFArm"`` is the upper arm, ``"LHand"`` the forearm, ``"LShin"`` the thigh).

**Markers.** Motive's conventional 37-marker "Baseline" suit with the names of the captured
model definitions (``WaistLFront`` … ``RToeIn``, in the order of Motive's marker set), then
16 glove markers per hand: ``<S>HandIn`` on the back of the hand, index side, then per finger
``<S><F>Knuckle`` over the first joint, ``<S><F>Mid`` over the second and ``<S><F>Tip`` on the
nail (a dense glove layout in the spirit of Han et al. 2018). Each marker rides on one
segment; note the segments *without* markers (``Ab``, ``Neck``, ``<S>Foot``, ``<S>Thumb1``)::

    ====================  =====================================================
    segment               markers
    ====================  =====================================================
    Hip                   WaistLFront WaistRFront WaistLBack WaistRBack
    Chest                 BackTop Chest BackLeft BackRight
    Head                  HeadTop HeadFront HeadSide
    <S>Shoulder           <S>ShoulderBack <S>ShoulderTop
    <S>UArm               <S>ElbowOut (lateral epicondyle) <S>UArmHigh
    <S>FArm               <S>WristOut <S>WristIn (the styloids)
    <S>Hand               <S>HandOut <S>HandIn
    <S>Thigh              <S>KneeOut <S>Thigh
    <S>Shin               <S>AnkleOut <S>Shin
    <S>Toe                <S>ToeOut <S>ToeIn
    <S><F>1 (not thumb)   <S><F>Knuckle
    <S><F>2               <S><F>Mid (thumb: <S>ThumbKnuckle)
    <S><F>3               <S><F>Tip (thumb: <S>ThumbMid and <S>ThumbTip)
    ====================  =====================================================

**Average offsets.** :func:`default_offset` is a bone's T-pose offset as a fraction of body
height (Winter's segment proportions, laid out like Motive's skeletons): the simulator scales
it into a participant's body, the calibration starts its fits from it.

Imports only numpy (a floor-1 room: ``rig.sim`` and every floor above may use it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "BODY_BONES",
    "BONE_IDS",
    "BONE_NAMES",
    "Bone",
    "DEPTH",
    "FINGERS",
    "FINGER_BONES",
    "FINGER_DIRECTIONS",
    "GLOVE_MARKERS",
    "GLOVE_MARKER_SIZE",
    "HAND_SUIT_MARKERS",
    "HEAD_TIP",
    "HIP_HEIGHT",
    "LEVELS",
    "MARKER_NAMES",
    "MARKER_SEGMENT",
    "MIRROR_X",
    "N_BODY_BONES",
    "N_BONES",
    "N_MARKERS",
    "PARENT",
    "PARENTS",
    "PARENT_IDS",
    "PHALANGES",
    "PROPORTIONS",
    "SKELETON",
    "SUIT_MARKERS",
    "SUIT_MARKER_SIZE",
    "THUMB_AXIS",
    "TOE_TIP",
    "bone_index",
    "default_offset",
    "side_less",
    "side_of",
]

# --------------------------------------------------------------------------- bones

#: The 21 body bones in Motive's description order as ``(name, id, parent)``
#: (checked against ``modeldef_packet_v2.bin`` and ``modeldef_packet_skeleton_v3.bin``).
BODY_BONES: tuple[tuple[str, int, str | None], ...] = (
    ("Hip", 1, None),
    ("Ab", 2, "Hip"),
    ("Chest", 3, "Ab"),
    ("Neck", 4, "Chest"),
    ("Head", 5, "Neck"),
    ("LShoulder", 6, "Chest"),
    ("LUArm", 7, "LShoulder"),
    ("LFArm", 8, "LUArm"),
    ("LHand", 9, "LFArm"),
    ("RShoulder", 10, "Chest"),
    ("RUArm", 11, "RShoulder"),
    ("RFArm", 12, "RUArm"),
    ("RHand", 13, "RFArm"),
    ("LThigh", 14, "Hip"),
    ("LShin", 15, "LThigh"),
    ("LFoot", 16, "LShin"),
    ("RThigh", 18, "Hip"),
    ("RShin", 19, "RThigh"),
    ("RFoot", 20, "RShin"),
    ("LToe", 17, "LFoot"),
    ("RToe", 21, "RFoot"),
)
#: The five fingers, thumb first, as Motive names their bones (``<S><Finger><1..3>``).
FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _finger_bones() -> tuple[tuple[str, int, str], ...]:
    out = []
    next_id = 22
    for side in "LR":
        for finger in FINGERS:
            for j in (1, 2, 3):
                parent = f"{side}Hand" if j == 1 else f"{side}{finger}{j - 1}"
                out.append((f"{side}{finger}{j}", next_id, parent))
                next_id += 1
    return tuple(out)


def side_of(name: str) -> str:
    """``"L"``, ``"R"`` or ``""`` (the spine, the head, and marker names like ``"Chest"``) of a bone or marker."""
    return name[0] if name[:1] in ("L", "R") and name[1:2].isupper() else ""


def side_less(name: str) -> str:
    """The name without its side: ``"FArm"`` for ``"LFArm"``; names without a side unchanged."""
    return name[1:] if side_of(name) else name


@dataclass(frozen=True)
class Bone:
    """One bone of the skeleton: its name (without the asset prefix), Motive's id and its parent's name."""

    name: str
    id: int
    parent: str | None  # None for the root

    @property
    def side(self) -> str:
        """'L', 'R' or '' (the spine and head)."""
        return side_of(self.name)


SKELETON: tuple[Bone, ...] = tuple(Bone(n, i, p) for n, i, p in BODY_BONES + _finger_bones())
BONE_NAMES: tuple[str, ...] = tuple(b.name for b in SKELETON)
BONE_IDS: np.ndarray = np.array([b.id for b in SKELETON], dtype=np.int32)
N_BONES = len(SKELETON)
N_BODY_BONES = len(BODY_BONES)
#: Every bone's parent by name (None for the root).
PARENT: dict[str, str | None] = {b.name: b.parent for b in SKELETON}
#: The 15 finger bones per hand, left hand first: ``LThumb1, LThumb2, LThumb3, LIndex1, …, RPinky3``.
FINGER_BONES: tuple[str, ...] = tuple(f"{s}{f}{j}" for s in "LR" for f in FINGERS for j in (1, 2, 3))
_INDEX = {name: i for i, name in enumerate(BONE_NAMES)}
#: Row of each bone's parent (-1 for the root).
PARENTS: np.ndarray = np.array([-1 if b.parent is None else _INDEX[b.parent] for b in SKELETON], dtype=np.intp)
#: Parent *ids* as Motive writes them in the description (0 for the root).
PARENT_IDS: np.ndarray = np.array(
    [0 if b.parent is None else SKELETON[_INDEX[b.parent]].id for b in SKELETON], dtype=np.int32
)


def bone_index(name: str) -> int:
    """Row of the bone called ``name`` (without the asset prefix)."""
    try:
        return _INDEX[name]
    except KeyError:
        raise KeyError(f"no bone {name!r}; bones are {', '.join(BONE_NAMES)}") from None


def _depths() -> np.ndarray:
    depth = np.zeros(N_BONES, dtype=int)
    for i, p in enumerate(PARENTS):
        depth[i] = 0 if p < 0 else depth[p] + 1
    return depth


#: Each bone's depth below the root (the root is 0).
DEPTH = _depths()
#: Bones grouped by depth below the root: forward kinematics runs level by level.
LEVELS: tuple[np.ndarray, ...] = tuple(np.flatnonzero(DEPTH == d) for d in range(1, DEPTH.max() + 1))

# --------------------------------------------------------------------------- markers

#: Motive's 37-marker Baseline suit, in the order of Motive's marker set.
SUIT_MARKERS: tuple[str, ...] = tuple(
    """
    WaistLFront WaistRFront WaistLBack WaistRBack BackTop Chest BackLeft BackRight
    HeadTop HeadFront HeadSide
    LShoulderBack LShoulderTop LElbowOut LUArmHigh LHandOut LWristOut LWristIn
    RShoulderBack RShoulderTop RElbowOut RUArmHigh RHandOut RWristOut RWristIn
    LKneeOut LThigh LAnkleOut LShin LToeOut LToeIn
    RKneeOut RThigh RAnkleOut RShin RToeOut RToeIn
    """.split()
)
#: The 16 glove markers per hand, left hand first.
GLOVE_MARKERS: tuple[str, ...] = tuple(
    name
    for side in "LR"
    for name in (f"{side}HandIn",) + tuple(f"{side}{f}{part}" for f in FINGERS for part in ("Knuckle", "Mid", "Tip"))
)
MARKER_NAMES: tuple[str, ...] = SUIT_MARKERS + GLOVE_MARKERS
N_MARKERS = len(MARKER_NAMES)
#: The hand and wrist markers of the suit (occlusion-prone like the glove's).
HAND_SUIT_MARKERS = frozenset(n for n in SUIT_MARKERS if any(k in n for k in ("Hand", "Wrist")))
#: Nominal marker diameters (m): 14 mm suit markers, 9.5 mm glove markers.
SUIT_MARKER_SIZE = 0.014
GLOVE_MARKER_SIZE = 0.0095


#: The suit's markers on the central segments, segment by segment.
_CENTRAL_MARKERS = (
    ("Hip", "WaistLFront WaistRFront WaistLBack WaistRBack"),
    ("Chest", "BackTop Chest BackLeft BackRight"),
    ("Head", "HeadTop HeadFront HeadSide"),
)
#: The suit's and the glove's markers on each side's limb segments (both prefixed with the side).
_LIMB_MARKERS = (
    ("Shoulder", "ShoulderBack ShoulderTop"),
    ("UArm", "ElbowOut UArmHigh"),
    ("FArm", "WristOut WristIn"),
    ("Hand", "HandOut HandIn"),
    ("Thigh", "KneeOut Thigh"),
    ("Shin", "AnkleOut Shin"),
    ("Toe", "ToeOut ToeIn"),
)


def _segments() -> dict[str, str]:
    seg = {marker: segment for segment, markers in _CENTRAL_MARKERS for marker in markers.split()}
    for s in "LR":
        seg |= {s + marker: s + segment for segment, markers in _LIMB_MARKERS for marker in markers.split()}
        for f in FINGERS:
            first = 2 if f == "Thumb" else 1  # the thumb's knuckle marker is over its MCP joint (bone 2)
            seg[f"{s}{f}Knuckle"] = f"{s}{f}{first}"
            seg[f"{s}{f}Mid"] = f"{s}{f}{first + 1}"
            seg[f"{s}{f}Tip"] = f"{s}{f}3"
    return {name: seg[name] for name in MARKER_NAMES}


#: The segment (bone) every marker rides on, in :data:`MARKER_NAMES` order.
MARKER_SEGMENT: dict[str, str] = _segments()

# --------------------------------------------------------------------------- average T-pose offsets

#: Mirrors a left-side vector onto the right side (the skeleton frame's X is the performer's left).
MIRROR_X = np.array([-1.0, 1.0, 1.0])
#: Offset of each left-side / central bone from its parent in the T-pose, as a fraction of
#: body height (Winter's segment proportions, laid out like Motive's skeletons in the
#: fixtures). Right-side bones mirror their left twin in X; the fingers' second and third
#: bones follow :data:`FINGER_DIRECTIONS` and :data:`PHALANGES`. The Hip's offset (the hip
#: height) is derived from the legs, :data:`HIP_HEIGHT` on average.
PROPORTIONS: dict[str, tuple[float, float, float]] = {
    "Ab": (0.0, 0.045, 0.0),
    "Chest": (0.0, 0.120, 0.0),
    "Neck": (0.0, 0.122, 0.008),
    "Head": (0.0, 0.085, 0.006),
    "LShoulder": (0.020, 0.105, -0.003),
    "LUArm": (0.070, 0.0, 0.0),  # the clavicle: sternoclavicular to glenohumeral joint
    "LFArm": (0.180, 0.0, 0.0),  # upper arm
    "LHand": (0.146, 0.0, 0.0),  # forearm
    "LThigh": (0.053, 0.0, 0.0),  # half the hip-joint spacing
    "LShin": (0.0, -0.245, 0.0),  # thigh
    "LFoot": (0.0, -0.246, 0.0),  # shin
    "LToe": (0.0, -0.039, 0.078),  # ankle to the ball of the foot; its -y is the ankle height
    # fingers (left hand: along +X, palm -Y, thumb side +Z)
    "LThumb1": (0.014, -0.007, 0.014),
    "LIndex1": (0.052, 0.0, 0.013),
    "LMiddle1": (0.054, 0.0, 0.004),
    "LRing1": (0.051, -0.001, -0.006),
    "LPinky1": (0.046, -0.002, -0.015),
}
#: The hip height (pelvis centre above the floor) as a fraction of body height: thigh + shin + ankle height.
HIP_HEIGHT = 0.53
#: The left thumb's direction in the T-pose, not normalised: forward and out, a little down (palms down).
THUMB_AXIS = (0.55, -0.20, 0.81)
#: Unit direction of the phalanges of each left finger in the T-pose (slightly splayed).
FINGER_DIRECTIONS: dict[str, np.ndarray] = {
    "Thumb": np.array(THUMB_AXIS) / np.linalg.norm(THUMB_AXIS),
    "Index": np.array([np.cos(0.07), 0.0, np.sin(0.07)]),
    "Middle": np.array([1.0, 0.0, 0.0]),
    "Ring": np.array([np.cos(-0.06), 0.0, np.sin(-0.06)]),
    "Pinky": np.array([np.cos(-0.14), 0.0, np.sin(-0.14)]),
}
#: Phalanx lengths as fractions of height: (bone 1→2, bone 2→3, bone 3→tip). For the
#: thumb, bone 1 is the metacarpal (from the carpometacarpal joint).
PHALANGES: dict[str, tuple[float, float, float]] = {
    "Thumb": (0.0257, 0.0183, 0.0154),
    "Index": (0.0245, 0.0143, 0.0114),
    "Middle": (0.0274, 0.0166, 0.0126),
    "Ring": (0.0257, 0.0160, 0.0126),
    "Pinky": (0.0200, 0.0114, 0.0109),
}
#: Head joint to the top of the head, as a fraction of height.
HEAD_TIP = 0.095
#: Ball of the foot to the tip of the toes, as a fraction of height.
TOE_TIP = 0.040


def default_offset(bone: str) -> np.ndarray:
    """The average T-pose offset (3,) of ``bone`` from its parent's joint, as a fraction of body height.

    Every bone but the ``Hip`` (whose offset is the hip height, derived from the legs)::

        >>> default_offset("RFArm")
        array([-0.18,  0.  ,  0.  ])
    """
    if bone == "Hip" or bone not in _INDEX:
        raise KeyError(f"no average offset for {bone!r}: every bone but the Hip has one")
    left = "L" + bone[1:] if side_of(bone) == "R" else bone
    if left in PROPORTIONS:
        vector = np.array(PROPORTIONS[left], dtype=float)
    else:  # a finger's second or third bone: along the finger by the phalanx before it
        finger, j = left[1:-1], int(left[-1])
        vector = np.array(tuple(FINGER_DIRECTIONS[finger] * PHALANGES[finger][j - 2]), dtype=float)
    return vector * MIRROR_X if side_of(bone) == "R" else vector
