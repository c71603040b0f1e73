"""Per-participant body geometry on Motive's skeleton, and the skeleton and marker set as Motive describes them.

The skeleton itself (bones, ids, parents, fingers, the suit and glove markers and the
segment each rides on, the average T-pose offsets) is :mod:`rig.devices.skeleton`, shared
with the software the simulator feeds; this module scales it into one participant's body.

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

Each marker of :data:`rig.devices.skeleton.MARKER_NAMES` sits on its segment
(:data:`rig.devices.skeleton.MARKER_SEGMENT`) with an offset in that bone's frame that
scales with the participant (:meth:`Body.marker_offsets`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rig.devices.skeleton import (
    BONE_NAMES,
    FINGER_BONES,
    FINGER_DIRECTIONS,
    FINGERS,
    HEAD_TIP,
    LEVELS,
    MARKER_NAMES,
    MARKER_SEGMENT,
    MIRROR_X,
    N_BONES,
    PARENT_IDS,
    PARENTS,
    PHALANGES,
    SKELETON,
    TOE_TIP,
    bone_index,
    default_offset,
    side_less,
)
from rig.natnet import MarkerSetDescription, RigidBodyDescription, SkeletonDescription

__all__ = [
    "Body",
    "MIC_OFFSET",
    "PALM_HALF_THICKNESS",
    "forward_kinematics",
    "marker_set_description",
    "skeleton_description",
]

#: T-pose offsets (fractions of height) of every bone but the Hip.
_TEMPLATE = {name: default_offset(name) for name in BONE_NAMES[1:]}
_HAND_BONES = frozenset(FINGER_BONES)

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
        known = set(BONE_NAMES) | {side_less(n) for n in BONE_NAMES}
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
        names = sorted({side_less(b.name) for b in SKELETON[1:]})
        scale = {n: float(np.clip(rng.normal(1.0, spread), 0.85, 1.15)) for n in names}
        return cls(height=h, hand_scale=float(np.clip(rng.normal(1.0, 0.04), 0.85, 1.15)), scale=scale)

    # ------------------------------------------------------------------ geometry

    def _factor(self, name: str) -> float:
        f = self.scale.get(name, self.scale.get(side_less(name), 1.0))
        return f * self.hand_scale if name in _HAND_BONES else f

    def _length_override(self, name: str) -> float | None:
        value = self.lengths.get(name, self.lengths.get(side_less(name)))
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
            shin, foot, toe = (offsets[bone_index(f"{side}{n}")] for n in ("Shin", "Foot", "Toe"))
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
        knuckle = self.offsets()[bone_index(f"{side}Middle1")]
        return 0.55 * knuckle + np.array([0.0, -PALM_HALF_THICKNESS * self.height / 1.75 * self.hand_scale, 0.0])

    def tip_lengths(self) -> dict[str, float]:
        """Lengths of the segments that end in no joint: the head top, the toes, the distal phalanges."""
        h = self.height
        out = {"Head": HEAD_TIP * h * self._factor("Head")}
        for side in "LR":
            out[f"{side}Toe"] = TOE_TIP * h * self._factor(f"{side}Toe")
            for finger in FINGERS:
                name = f"{side}{finger}3"
                out[name] = PHALANGES[finger][2] * h * self._factor(name)
        return out

    def marker_offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """(bone row of each marker (M,), offset in that bone's frame (M, 3)), in :data:`MARKER_NAMES` order.

        The bone is the marker's segment (:data:`rig.devices.skeleton.MARKER_SEGMENT`); the
        offsets scale with the participant: girth with height, the glove with ``hand_scale``.
        """
        offsets = {**self._torso_marker_offsets(), **self._limb_marker_offsets(), **self._glove_marker_offsets()}
        bones = np.array([bone_index(MARKER_SEGMENT[name]) for name in MARKER_NAMES], dtype=np.intp)
        return bones, np.array([offsets[name] for name in MARKER_NAMES], dtype=float)

    def _torso_marker_offsets(self) -> dict[str, tuple[float, float, float]]:
        s = self.height / 1.75  # girth scales with size
        neck = self.offsets()[bone_index("Neck")][1]
        head = self.tip_lengths()["Head"]
        return {
            "WaistLFront": (0.11 * s, 0.05 * s, 0.07 * s),
            "WaistRFront": (-0.11 * s, 0.05 * s, 0.07 * s),
            "WaistLBack": (0.07 * s, 0.07 * s, -0.11 * s),
            "WaistRBack": (-0.07 * s, 0.07 * s, -0.11 * s),
            "BackTop": (0.0, 0.85 * neck, -0.10 * s),
            "Chest": (0.0, 0.50 * neck, 0.11 * s),
            "BackLeft": (0.08 * s, 0.35 * neck, -0.10 * s),
            "BackRight": (-0.08 * s, 0.10 * neck, -0.11 * s),  # lower than BackLeft: breaks the symmetry
            "HeadTop": (0.0, head + 0.008 * s, -0.01 * s),
            "HeadFront": (0.0, 0.70 * head, 0.105 * s),
            "HeadSide": (0.085 * s, 0.60 * head, -0.01 * s),
        }

    def _limb_marker_offsets(self) -> dict[str, tuple[float, float, float]]:
        s = self.height / 1.75
        length = dict(zip(BONE_NAMES, np.linalg.norm(self.offsets(), axis=1)))
        out: dict[str, tuple[float, float, float]] = {}
        for side, sx in (("L", 1.0), ("R", -1.0)):
            clav, upper, fore = length[f"{side}UArm"], length[f"{side}FArm"], length[f"{side}Hand"]
            thigh, shin = length[f"{side}Shin"], length[f"{side}Foot"]
            out |= {
                f"{side}ShoulderBack": (sx * 0.5 * clav, 0.01 * s, -0.09 * s),
                f"{side}ShoulderTop": (sx * 0.95 * clav, 0.05 * s, -0.01 * s),
                f"{side}ElbowOut": (sx * upper, 0.035 * s, 0.0),  # lateral epicondyle: up in the T-pose
                f"{side}UArmHigh": (sx * 0.55 * upper, 0.02 * s, -0.045 * s),
                f"{side}HandOut": (sx * 0.055 * s * self.hand_scale, 0.015 * s, -0.03 * s),
                f"{side}WristOut": (sx * fore, 0.005 * s, -0.03 * s),
                f"{side}WristIn": (sx * fore, 0.005 * s, 0.03 * s),
                f"{side}KneeOut": (sx * 0.05 * s, -thigh, 0.0),
                f"{side}Thigh": (sx * 0.07 * s, -0.55 * thigh, 0.03 * s),
                f"{side}AnkleOut": (sx * 0.04 * s, -shin, -0.005 * s),
                f"{side}Shin": (sx * 0.04 * s, -0.45 * shin, 0.05 * s),
                f"{side}ToeOut": (sx * 0.04 * s, 0.015 * s, 0.0),
                f"{side}ToeIn": (-sx * 0.03 * s, 0.02 * s, 0.02 * s),
            }
        return out

    def _glove_marker_offsets(self) -> dict[str, tuple[float, ...]]:
        hs = self.height / 1.75 * self.hand_scale
        tips = self.tip_lengths()
        dorsal = np.array([0.0, 1.0, 0.0])
        out: dict[str, tuple[float, ...]] = {}
        for side, sx in (("L", 1.0), ("R", -1.0)):
            out[f"{side}HandIn"] = (sx * 0.055 * hs, 0.015 * hs, 0.025 * hs)
            for finger in FINGERS:
                direction = FINGER_DIRECTIONS[finger] * MIRROR_X if side == "R" else FINGER_DIRECTIONS[finger]
                out[f"{side}{finger}Knuckle"] = tuple(dorsal * 0.011 * hs)
                out[f"{side}{finger}Mid"] = tuple(dorsal * 0.009 * hs + direction * 0.004 * hs)
                tip = tips[f"{side}{finger}3"]
                out[f"{side}{finger}Tip"] = tuple(direction * 0.9 * tip + dorsal * 0.006 * hs)
        return out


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
