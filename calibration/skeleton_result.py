"""What a skeleton calibration gives: bone estimates, what is missing and why, and the error that stops a take.

::

    cal.bones["LFArm"].length_m, cal.bones["LFArm"].confidence
    cal.missing                    # {bone: why it was not estimated}
    cal.check()                    # raises CalibrationError if the take cannot be stood behind
    cal.to_json()                  # {"method", "bones": {...}, "missing": {...}, "problems": [...], "tips", "height_m"}

:func:`calibration.skeleton.estimate_skeleton` makes them (see its module for the method).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BoneEstimate",
    "CalibrationError",
    "METHOD",
    "SIDE_WORDS",
    "SkeletonCalibration",
    "UNOBSERVABLE",
    "joint_name",
]

METHOD = "chain bundle adjustment (Kabsch pelvis/thorax, LM + Schur, Cauchy IRLS, T-pose gauge)"
#: Bones this marker layout cannot locate: the two toe markers lie nearly along the toe joint's
#: axis, so the ball of the foot (the Toe joint) is not observable from them.
_TOE_UNOBSERVABLE = (
    "the two toe markers lie almost along the toe joint's axis: the ball of the foot cannot be located from them"
)
UNOBSERVABLE = {s + "Toe": _TOE_UNOBSERVABLE for s in "LR"}
#: How an operator hears a side.
SIDE_WORDS = {"L": "left", "R": "right"}


class CalibrationError(Exception):
    """The take cannot give a trustworthy skeleton; ``what_to_redo`` tells the operator what to do."""

    def __init__(self, message: str, what_to_redo: str):
        super().__init__(message)
        self.message = message
        self.what_to_redo = what_to_redo

    def __str__(self) -> str:
        return f"{self.message} (what to redo: {self.what_to_redo})"


@dataclass
class BoneEstimate:
    """One bone: its length and T-pose offset, how sure the estimate is, and how it was made."""

    length_m: float
    offset_m: np.ndarray  # (3,) in the T-pose skeleton frame
    confidence: float
    frames_used: int
    method: str
    se_m: float = 0.0
    range_deg: float | None = None  # motion of the bone's own joint over the take (largest principal std)

    def to_json(self) -> dict:
        return {
            "length_m": float(self.length_m),
            "offset_m": [float(v) for v in self.offset_m],
            "confidence": float(self.confidence),
            "frames_used": int(self.frames_used),
            "method": self.method,
            "se_m": float(self.se_m),
            "range_deg": None if self.range_deg is None else float(self.range_deg),
        }


@dataclass
class SkeletonCalibration:
    """The estimated bones, the bones that could not be estimated (with why) and the take's problems."""

    bones: dict[str, BoneEstimate]
    missing: dict[str, str] = field(default_factory=dict)  # bone -> why it was not estimated
    problems: list[str] = field(default_factory=list)
    tips: dict[str, float] = field(default_factory=dict)
    height_m: float = 0.0
    tpose_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    method: str = METHOD

    def lengths(self) -> dict[str, float]:
        return {b: e.length_m for b, e in self.bones.items()}

    def check(self) -> None:
        """Raise the :class:`CalibrationError` that ``estimate_skeleton(..., strict=True)`` raises for this result
        (a bone that could not be estimated, other than the unobservable toes, or a problem); else nothing."""
        failing = {b: why for b, why in self.missing.items() if b not in UNOBSERVABLE}
        if failing or any(not p.startswith("markers never seen") for p in self.problems):
            raise CalibrationError(_summary(failing or self.missing), _redo(failing or self.missing))

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "bones": {b: e.to_json() for b, e in self.bones.items()},
            "missing": dict(self.missing),
            "problems": list(self.problems),
            "tips": {k: float(v) for k, v in self.tips.items()},
            "height_m": float(self.height_m),
        }


_JOINT = {
    "Ab": "lower back",
    "Chest": "mid back",
    "Neck": "base of the neck",
    "Head": "neck (head nod/turn)",
    "Shoulder": "shoulder girdle (shrug)",
    "UArm": "shoulder",
    "FArm": "elbow",
    "Hand": "wrist",
    "Thigh": "hip",
    "Shin": "knee",
    "Foot": "ankle",
    "Toe": "toes",
}
_THUMB_JOINTS = ("base (CMC)", "knuckle (MCP)", "end joint (IP)")
_FINGER_JOINTS = ("knuckle (MCP)", "middle joint (PIP)", "end joint (DIP)")


def joint_name(bone: str) -> str:
    """What an operator calls the joint at the start of ``bone`` ("left knee" for LShin)."""
    side = bone[0] if bone[0] in "LR" and bone[1:2].isupper() else ""
    rest = bone[1:] if side else bone
    words = SIDE_WORDS.get(side, "")
    if rest in _JOINT:
        return f"{words} {_JOINT[rest]}".strip()
    finger, j = rest[:-1], int(rest[-1])
    part = _THUMB_JOINTS if finger == "Thumb" else _FINGER_JOINTS
    return f"{words} {finger.lower()} {part[j - 1]}"


def _summary(missing: dict[str, str]) -> str:
    items = list(missing.items())
    text = "; ".join(f"{b}: {why}" for b, why in items[:6])
    more = f" (and {len(items) - 6} more)" if len(items) > 6 else ""
    return f"{len(items)} bone(s) could not be estimated: {text}{more}"


def _redo(missing: dict[str, str]) -> str:
    joints = []
    for bone, why in missing.items():
        if "moved only" in why or "did not move" in why:
            j = why.split("the ", 1)[1].split(" moved")[0].split(" did")[0]
            if j not in joints:
                joints.append(j)
    if joints:
        moving = ", the ".join(joints)
        return f"redo the range-of-motion take, moving the {moving} through its full range in several directions"
    if any("implausible" in w for w in missing.values()):
        return "check the marker placement and labeling (swapped markers?) and redo the T-pose and range-of-motion take"
    return "redo the range-of-motion take with the participant fully in view"
