"""Motive's full-body skeleton with fingers, per-participant body geometry, and the suit and glove markers.

The skeleton is the one Motive streams for a "full body + fingers" asset: the 21
body bones exactly as the captured model definitions name, number and parent
them (``modeldef_packet_v2.bin``, ``modeldef_packet_skeleton_v3.bin``), then 15
finger bones per hand (``LThumb1`` … ``LPinky3``, ``RThumb1`` … ``RPinky3``,
ids 22..51; the first segment of every finger is parented to the hand)::

    >>> [b.name for b in SKELETON[:5]], SKELETON[19].name, SKELETON[19].id
    (['Hip', 'Ab', 'Chest', 'Neck', 'Head'], 'LToe', 17)
    >>> b = SKELETON[bone_index("LIndex1")]
    >>> b.id, b.parent, SKELETON[-1].name, SKELETON[-1].id
    (25, 'LHand', 'RPinky3', 51)

Note the order: the description (and every frame) lists the bones
``Hip … RHand, LThigh, LShin, LFoot, RThigh, RShin, RFoot, LToe, RToe`` while
the ids are ``… LFoot 16, LToe 17, RThigh 18 …``; so the streamed order is not
the id order. Arrays in this package are always in the streamed (description)
order; :data:`BONE_IDS` gives the id of each row.

Coordinate frames (Motive's): metres, Y up, right-handed. A skeleton's own
frame faces **+Z** (toes point +Z), so the performer's **left is +X** (the
Motive 2.x model definition ``modeldef_packet_skeleton_v3.bin`` and the 1.10
frame data agree on this; the 1.10 model definition has its X offsets mirrored).
The rest pose is the T-pose: arms along ±X with the palms down and the thumbs
forward (+Z), fingers along the arm; in the rest pose every bone's local frame
is parallel to the skeleton frame, so a bone's offset is simply the vector
from its parent's joint to its own joint.

Bone lengths are keyed the way Motive's model definition carries them: the
*length of bone B* is ``|offset(B)|``, the distance from B's parent's joint to
B's joint. So ``lengths={"LFArm": 0.30}`` sets the left shoulder→elbow distance
(the upper arm), ``"LHand"`` is the forearm (elbow→wrist), ``"LShin"`` the
thigh (hip→knee), ``"LIndex2"`` the proximal phalanx of the index finger. The
calibration measures exactly these distances back from the solved joints.
The root ``Hip`` has the hip height as its offset; it is derived from the legs
(thigh + shin + ankle height) so that the feet stand on the floor, and cannot
be set. Segments that end in no joint (the head above the head joint, the
distal phalanges, the toes) have :meth:`Body.tip_lengths`, used to place the
head-top and fingertip markers::

    >>> body = Body(height=1.80, lengths={"LFArm": 0.33}, scale={"Shin": 1.02})
    >>> round(body.bone_lengths()["LFArm"], 3), round(body.bone_lengths()["RFArm"], 3)
    (0.33, 0.324)
    >>> offsets = body.offsets()          # (51, 3), rows in SKELETON order
    >>> offsets.shape
    (51, 3)

Markers: Motive's conventional 37-marker "Baseline" suit with the names of the
captured model definitions (``WaistLFront`` … ``RToeIn``, in that order), then
16 glove markers per hand (``LHandIn`` on the index-side back of the hand,
then for every finger ``<F>Knuckle`` over the first joint, ``<F>Mid`` over the
second and ``<F>Tip`` at the fingertip; a dense glove layout in the spirit of
Han et al. 2018, which the paper's capture followed). Each marker sits on one
bone with an offset in that bone's frame (see :meth:`Body.marker_offsets`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rig.natnet import MarkerSetDescription, RigidBodyDescription, SkeletonDescription

# --------------------------------------------------------------------------- bones

#: The 21 body bones in Motive's description order, with their ids and parents
#: (checked against ``modeldef_packet_v2.bin`` and ``modeldef_packet_skeleton_v3.bin``).
_BODY = (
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
FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _finger_bones():
    out = []
    next_id = 22
    for side in "LR":
        for finger in FINGERS:
            for j in (1, 2, 3):
                parent = f"{side}Hand" if j == 1 else f"{side}{finger}{j - 1}"
                out.append((f"{side}{finger}{j}", next_id, parent))
                next_id += 1
    return tuple(out)


@dataclass(frozen=True)
class Bone:
    name: str
    id: int
    parent: str | None  # None for the root

    @property
    def side(self) -> str:
        """'L', 'R' or '' (the spine and head)."""
        return self.name[0] if self.name[0] in "LR" and self.name[1].isupper() else ""


SKELETON: tuple[Bone, ...] = tuple(Bone(n, i, p) for n, i, p in _BODY + _finger_bones())
BONE_NAMES: tuple[str, ...] = tuple(b.name for b in SKELETON)
BONE_IDS: np.ndarray = np.array([b.id for b in SKELETON], dtype=np.int32)
N_BONES = len(SKELETON)
N_BODY_BONES = len(_BODY)
_INDEX = {name: i for i, name in enumerate(BONE_NAMES)}
#: Row of each bone's parent (-1 for the root).
PARENTS: np.ndarray = np.array([-1 if b.parent is None else _INDEX[b.parent] for b in SKELETON], dtype=np.intp)
#: Parent *ids* as Motive writes them in the description (0 for the root).
PARENT_IDS: np.ndarray = np.array([0 if b.parent is None else SKELETON[_INDEX[b.parent]].id for b in SKELETON], dtype=np.int32)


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


DEPTH = _depths()
#: Bones grouped by depth below the root: forward kinematics runs level by level.
LEVELS: tuple[np.ndarray, ...] = tuple(np.flatnonzero(DEPTH == d) for d in range(1, DEPTH.max() + 1))

# --------------------------------------------------------------------------- proportions

_MIRROR = np.array([-1.0, 1.0, 1.0])

#: Offset of each left-side / central bone from its parent in the T-pose, as a
#: fraction of body height (Winter's segment proportions, laid out like Motive's
#: skeletons in the fixtures). Right-side bones mirror their left twin in X.
#: Finger entries are scaled by ``hand_scale`` as well. Hip is derived.
_PROPORTIONS: dict[str, tuple[float, float, float]] = {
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
_THUMB_DIR = np.array([0.55, -0.20, 0.81]) / np.linalg.norm([0.55, -0.20, 0.81])
_FINGER_DIR = {  # direction of the phalanges of each left finger in the T-pose (slightly splayed)
    "Thumb": _THUMB_DIR,
    "Index": np.array([np.cos(0.07), 0.0, np.sin(0.07)]),
    "Middle": np.array([1.0, 0.0, 0.0]),
    "Ring": np.array([np.cos(-0.06), 0.0, np.sin(-0.06)]),
    "Pinky": np.array([np.cos(-0.14), 0.0, np.sin(-0.14)]),
}
#: Phalanx lengths as fractions of height: (bone 1→2, bone 2→3, bone 3→tip). For the
#: thumb, bone 1 is the metacarpal (from the carpometacarpal joint).
_PHALANGES = {
    "Thumb": (0.0257, 0.0183, 0.0154),
    "Index": (0.0245, 0.0143, 0.0114),
    "Middle": (0.0274, 0.0166, 0.0126),
    "Ring": (0.0257, 0.0160, 0.0126),
    "Pinky": (0.0200, 0.0114, 0.0109),
}
_HEAD_TIP = 0.095  # head joint to the top of the head
_TOE_TIP = 0.040  # ball of the foot to the tip of the toes


def _side_less(name: str) -> str:
    return name[1:] if name[:1] in "LR" and len(name) > 1 and name[1].isupper() else name


def _template() -> dict[str, np.ndarray]:
    """T-pose offsets (fractions of height) of every bone but the Hip, left side then mirrored."""
    proportions = dict(_PROPORTIONS)
    for finger in FINGERS:
        direction = _FINGER_DIR[finger]
        p1, p2, _ = _PHALANGES[finger]
        proportions[f"L{finger}2"] = tuple(direction * p1)
        proportions[f"L{finger}3"] = tuple(direction * p2)
    out: dict[str, np.ndarray] = {}
    for bone in SKELETON[1:]:
        left = bone.name if bone.side != "R" else "L" + bone.name[1:]
        vector = np.array(proportions[left], dtype=float)
        out[bone.name] = vector * _MIRROR if bone.side == "R" else vector
    return out


_TEMPLATE = _template()
_HAND_BONES = frozenset(b.name for b in SKELETON if any(f in b.name for f in FINGERS))

#: Where the headset microphone sits, in the ``Head`` bone's frame (metres, for a 1.75 m
#: participant; :meth:`Body.mic_offset` scales it with height). The head joint (the top
#: of the neck) is at about mouth height, the lips ~9.5 cm in front of it; a headset's
#: boom puts the capsule ~3 cm in front of the mouth and 1.5 cm to the side (the
#: performer's left, +X). The audio simulation (clap travel times) and the ground
#: truth use this point; the latency calibration needs it to subtract the acoustic
#: travel from the clap's contact point to the mic.
MIC_OFFSET = np.array([0.015, 0.0, 0.125])
#: Half the thickness of the hand (metres, for a 1.75 m participant with ``hand_scale`` 1):
#: the palm's surface lies this far below the hand bone's axis (towards -Y, the palm side).
PALM_HALF_THICKNESS = 0.012


@dataclass(frozen=True)
class Body:
    """One participant's body: height and the deviations of their bones from the average.

    ``scale`` multiplies the length of a bone (keyed by bone name, e.g. ``"LFArm"``, or
    by the side-less name, e.g. ``"FArm"``, for both sides). ``lengths`` sets lengths in
    metres outright (same keys; wins over ``scale``). ``hand_scale`` sizes both hands
    (every finger offset and phalanx) relative to the height. See the module docstring
    for what the length of a bone means: ``"LFArm"`` is the upper arm.
    """

    height: float = 1.75
    hand_scale: float = 1.0
    scale: Mapping[str, float] = field(default_factory=dict)
    lengths: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        if not 1.0 <= self.height <= 2.3:
            raise ValueError(f"height {self.height} m is not a plausible adult height (1.0..2.3 m)")
        known = set(BONE_NAMES) | {_side_less(n) for n in BONE_NAMES}
        for what, mapping in (("scale", self.scale), ("lengths", self.lengths)):
            for key, value in mapping.items():
                if key in ("Hip",):
                    raise ValueError("the Hip offset (hip height) is derived from the legs and cannot be set")
                if key not in known:
                    raise ValueError(f"{what}: no bone {key!r}")
                if not 0 < value < (3.0 if what == "scale" else 1.0):
                    raise ValueError(f"{what}[{key!r}] = {value} is out of range")

    @classmethod
    def random(cls, seed: int, height: float | None = None, spread: float = 0.03) -> "Body":
        """A plausible participant: height ~ N(1.72, 0.09) m, each bone ±``spread`` (1 σ), symmetric."""
        rng = np.random.default_rng([seed, 0x5EED])
        h = float(np.clip(rng.normal(1.72, 0.09), 1.5, 2.0)) if height is None else height
        names = sorted({_side_less(b.name) for b in SKELETON[1:]})
        scale = {n: float(np.clip(rng.normal(1.0, spread), 0.85, 1.15)) for n in names}
        return cls(height=h, hand_scale=float(np.clip(rng.normal(1.0, 0.04), 0.85, 1.15)), scale=scale)

    # ------------------------------------------------------------------ geometry

    def _factor(self, name: str) -> float:
        f = self.scale.get(name, self.scale.get(_side_less(name), 1.0))
        return f * self.hand_scale if name in _HAND_BONES else f

    def _length_override(self, name: str) -> float | None:
        value = self.lengths.get(name, self.lengths.get(_side_less(name)))
        return None if value is None else float(value)

    def offsets(self) -> np.ndarray:
        """Every bone's T-pose offset from its parent joint (metres, skeleton frame), (51, 3)."""
        out = np.zeros((N_BONES, 3))
        for i, bone in enumerate(SKELETON[1:], start=1):
            vector = _TEMPLATE[bone.name] * self.height * self._factor(bone.name)
            override = self._length_override(bone.name)
            if override is not None:
                vector = vector / np.linalg.norm(vector) * override
            out[i] = vector
        out[0] = (0.0, self._hip_height(out), 0.0)
        return out

    def _hip_height(self, offsets: np.ndarray) -> float:
        legs = []
        for side in "LR":
            shin, foot, toe = (offsets[_INDEX[f"{side}{n}"]] for n in ("Shin", "Foot", "Toe"))
            legs.append(-(shin[1] + foot[1] + toe[1]))
        return float(np.mean(legs))

    def bone_lengths(self) -> dict[str, float]:
        """The true length of every bone: ``|offset|`` (for ``Hip``, the hip height)."""
        return dict(zip(BONE_NAMES, np.linalg.norm(self.offsets(), axis=1).tolist()))

    def mic_offset(self) -> np.ndarray:
        """The headset microphone's position in the ``Head`` bone's frame (m): :data:`MIC_OFFSET` × height/1.75."""
        return MIC_OFFSET * (self.height / 1.75)

    def palm_point(self, side: str) -> np.ndarray:
        """The centre of the palm's surface of hand ``side`` (``"L"``/``"R"``) in that hand bone's frame (m).

        Midway between the wrist and the middle finger's knuckle (a little past it:
        0.55 of the way), :data:`PALM_HALF_THICKNESS` (scaled) towards the palm side.
        Two clapping hands touch here.
        """
        if side not in ("L", "R"):
            raise ValueError("side is 'L' or 'R'")
        knuckle = self.offsets()[_INDEX[f"{side}Middle1"]]
        return 0.55 * knuckle + np.array([0.0, -PALM_HALF_THICKNESS * self.height / 1.75 * self.hand_scale, 0.0])

    def tip_lengths(self) -> dict[str, float]:
        """Lengths of the segments that end in no joint: the head top, the toes, the distal phalanges."""
        h = self.height
        out = {"Head": _HEAD_TIP * h * self._factor("Head")}
        for side in "LR":
            out[f"{side}Toe"] = _TOE_TIP * h * self._factor(f"{side}Toe")
            for finger in FINGERS:
                name = f"{side}{finger}3"
                out[name] = _PHALANGES[finger][2] * h * self._factor(name)
        return out

    def marker_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """(bone row of each marker (M,), offset in that bone's frame (M, 3)), in :data:`MARKER_NAMES` order."""
        off = self.offsets()
        tips = self.tip_lengths()
        s = self.height / 1.75  # girth scales with size
        length = np.linalg.norm(off, axis=1)

        def L(name):
            return length[_INDEX[name]]

        rows: list[tuple[str, tuple[float, float, float]]] = []
        neck = off[_INDEX["Neck"]][1]
        spec = {
            "WaistLFront": ("Hip", (0.11 * s, 0.05 * s, 0.07 * s)),
            "WaistRFront": ("Hip", (-0.11 * s, 0.05 * s, 0.07 * s)),
            "WaistLBack": ("Hip", (0.07 * s, 0.07 * s, -0.11 * s)),
            "WaistRBack": ("Hip", (-0.07 * s, 0.07 * s, -0.11 * s)),
            "BackTop": ("Chest", (0.0, 0.85 * neck, -0.10 * s)),
            "Chest": ("Chest", (0.0, 0.50 * neck, 0.11 * s)),
            "BackLeft": ("Chest", (0.08 * s, 0.35 * neck, -0.10 * s)),
            "BackRight": ("Chest", (-0.08 * s, 0.10 * neck, -0.11 * s)),  # lower than BackLeft: breaks the symmetry
            "HeadTop": ("Head", (0.0, tips["Head"] + 0.008 * s, -0.01 * s)),
            "HeadFront": ("Head", (0.0, 0.70 * tips["Head"], 0.105 * s)),
            "HeadSide": ("Head", (0.085 * s, 0.60 * tips["Head"], -0.01 * s)),
        }
        for side, sx in (("L", 1.0), ("R", -1.0)):
            clav, upper, fore = L(f"{side}UArm"), L(f"{side}FArm"), L(f"{side}Hand")
            spec |= {
                f"{side}ShoulderBack": (f"{side}Shoulder", (sx * 0.5 * clav, 0.01 * s, -0.09 * s)),
                f"{side}ShoulderTop": (f"{side}Shoulder", (sx * 0.95 * clav, 0.05 * s, -0.01 * s)),
                f"{side}ElbowOut": (f"{side}UArm", (sx * upper, 0.035 * s, 0.0)),  # lateral epicondyle: up in the T-pose
                f"{side}UArmHigh": (f"{side}UArm", (sx * 0.55 * upper, 0.02 * s, -0.045 * s)),
                f"{side}HandOut": (f"{side}Hand", (sx * 0.055 * s * self.hand_scale, 0.015 * s, -0.03 * s)),
                f"{side}WristOut": (f"{side}FArm", (sx * fore, 0.005 * s, -0.03 * s)),
                f"{side}WristIn": (f"{side}FArm", (sx * fore, 0.005 * s, 0.03 * s)),
            }
        for side, sx in (("L", 1.0), ("R", -1.0)):
            thigh, shin = L(f"{side}Shin"), L(f"{side}Foot")
            spec |= {
                f"{side}KneeOut": (f"{side}Thigh", (sx * 0.05 * s, -thigh, 0.0)),
                f"{side}Thigh": (f"{side}Thigh", (sx * 0.07 * s, -0.55 * thigh, 0.03 * s)),
                f"{side}AnkleOut": (f"{side}Shin", (sx * 0.04 * s, -shin, -0.005 * s)),
                f"{side}Shin": (f"{side}Shin", (sx * 0.04 * s, -0.45 * shin, 0.05 * s)),
                f"{side}ToeOut": (f"{side}Toe", (sx * 0.04 * s, 0.015 * s, 0.0)),
                f"{side}ToeIn": (f"{side}Toe", (-sx * 0.03 * s, 0.02 * s, 0.02 * s)),
            }
        for side, sx in (("L", 1.0), ("R", -1.0)):
            hs = s * self.hand_scale
            spec[f"{side}HandIn"] = (f"{side}Hand", (sx * 0.055 * hs, 0.015 * hs, 0.025 * hs))
            for finger in FINGERS:
                direction = _FINGER_DIR[finger] * _MIRROR if side == "R" else _FINGER_DIR[finger]
                dorsal = np.array([0.0, 1.0, 0.0])
                first = 2 if finger == "Thumb" else 1  # the thumb's knuckle is its MCP joint (bone 2)
                spec[f"{side}{finger}Knuckle"] = (f"{side}{finger}{first}", tuple(dorsal * 0.011 * hs))
                spec[f"{side}{finger}Mid"] = (f"{side}{finger}{first + 1}", tuple(dorsal * 0.009 * hs + direction * 0.004 * hs))
                tip = tips[f"{side}{finger}3"]
                spec[f"{side}{finger}Tip"] = (f"{side}{finger}3", tuple(direction * 0.9 * tip + dorsal * 0.006 * hs))
        for name in MARKER_NAMES:
            rows.append(spec[name])
        bones = np.array([_INDEX[b] for b, _ in rows], dtype=np.intp)
        offsets = np.array([o for _, o in rows], dtype=float)
        return bones, offsets


# --------------------------------------------------------------------------- markers

#: Motive's 37-marker Baseline suit, in the order of the captured model definitions.
SUIT_MARKERS: tuple[str, ...] = (
    "WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack", "BackTop", "Chest", "BackLeft", "BackRight",
    "HeadTop", "HeadFront", "HeadSide",
    "LShoulderBack", "LShoulderTop", "LElbowOut", "LUArmHigh", "LHandOut", "LWristOut", "LWristIn",
    "RShoulderBack", "RShoulderTop", "RElbowOut", "RUArmHigh", "RHandOut", "RWristOut", "RWristIn",
    "LKneeOut", "LThigh", "LAnkleOut", "LShin", "LToeOut", "LToeIn",
    "RKneeOut", "RThigh", "RAnkleOut", "RShin", "RToeOut", "RToeIn",
)  # fmt: skip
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


# --------------------------------------------------------------------------- descriptions


def skeleton_description(asset: str, asset_id: int, body: Body) -> SkeletonDescription:
    """The skeleton as Motive describes it: bones ``<asset>_<Bone>``, parent ids, T-pose offsets."""
    offsets = body.offsets()
    identity = np.array([0.0, 0.0, 0.0, 1.0])  # the T-pose: every bone frame parallel to the skeleton's
    bones = [
        RigidBodyDescription(f"{asset}_{b.name}", b.id, int(PARENT_IDS[i]), offsets[i], orientation_offset=identity)
        for i, b in enumerate(SKELETON)
    ]
    return SkeletonDescription(asset, asset_id, bones)


def marker_set_description(asset: str) -> MarkerSetDescription:
    """The asset's marker set: names without the asset prefix, as Motive 2.x and later send them."""
    return MarkerSetDescription(asset, MARKER_NAMES)


# --------------------------------------------------------------------------- kinematics


def forward_kinematics(local_rotations: np.ndarray, root_position: np.ndarray, offsets: np.ndarray):
    """World rotations (…, 51, 3, 3) and joint positions (…, 51, 3) from local rotations.

    ``local_rotations[..., 0]`` is the root's world rotation, ``root_position`` (…, 3) its
    world position; every other bone's rotation is relative to its parent and its joint
    sits at ``offsets[b]`` in the parent's frame (Motive's convention for streamed bones).
    ``offsets`` is (51, 3) or (…, 51, 3).
    """
    world_r = np.empty_like(local_rotations)
    world_p = np.empty(local_rotations.shape[:-1])
    world_r[..., 0, :, :] = local_rotations[..., 0, :, :]
    world_p[..., 0, :] = root_position
    off = np.broadcast_to(offsets, world_p.shape)
    for level in LEVELS:
        parents = PARENTS[level]
        pr = world_r[..., parents, :, :]
        world_r[..., level, :, :] = pr @ local_rotations[..., level, :, :]
        world_p[..., level, :] = world_p[..., parents, :] + (pr @ off[..., level, :, None])[..., 0]
    return world_r, world_p
