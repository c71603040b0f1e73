"""The suit and glove marker layout, and dense marker trajectories read from a take.

::

    from calibration.markers import dense_markers, MARKER_SEGMENT, BONES
    traj = dense_markers(take_dir, "Performer1")       # take dir, its mocap/ dir, or motion.npz
    traj.positions.shape                               # (n frames, M markers, 3), NaN where not seen
    traj.names[:3], MARKER_SEGMENT["LIndexMid"]        # ('WaistLFront', 'WaistRFront', 'WaistLBack'), 'LIndex2'

The layout is a table of its own, not imported from :mod:`rig.sim` (production code
never imports the simulator; ARCHITECTURE "floors"); it is the layout the simulator
and the lab use, so a test can check one against the other.

**Skeleton** (Motive's "full body + fingers" asset, description order; bone length of B
is the distance from B's parent's joint to B's joint, the way the model definition
carries offsets): the 21 body bones ``Hip … RToe`` then 15 finger bones per hand, the
first segment of every finger parented to the hand. :data:`BONES` lists
``(name, parent)``.

**Markers**: Motive's 37-marker Baseline suit (names as Motive 2.x sends them, in the
order of its marker set) and a 16-marker glove per hand: ``<S>HandIn`` on the back of the
hand, index side, then per finger ``<S><F>Knuckle`` over the first joint, ``<S><F>Mid``
over the second and ``<S><F>Tip`` on the nail. Each marker rides on one segment (bone);
:data:`MARKER_SEGMENT` says which. Note the segments *without* markers (``Ab``,
``Neck``, ``<S>Foot``, ``<S>Thumb1``): the calibration has to see through them.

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
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.natnet.decode import decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.messages import MarkerParams, ModelDefinitions
from rig.natnet.version import Version
from rig.store.records import RecordFileError, RecordReader

log = logging.getLogger(__name__)

__all__ = ["BONES", "BONE_NAMES", "PARENT", "FINGERS", "SUIT_MARKERS", "GLOVE_MARKERS", "MARKER_NAMES", "MARKER_SEGMENT",
           "MarkerTrajectories", "MarkerLayoutError", "dense_markers"]  # fmt: skip

FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")

_BODY = (
    ("Hip", None), ("Ab", "Hip"), ("Chest", "Ab"), ("Neck", "Chest"), ("Head", "Neck"),
    ("LShoulder", "Chest"), ("LUArm", "LShoulder"), ("LFArm", "LUArm"), ("LHand", "LFArm"),
    ("RShoulder", "Chest"), ("RUArm", "RShoulder"), ("RFArm", "RUArm"), ("RHand", "RFArm"),
    ("LThigh", "Hip"), ("LShin", "LThigh"), ("LFoot", "LShin"),
    ("RThigh", "Hip"), ("RShin", "RThigh"), ("RFoot", "RShin"),
    ("LToe", "LFoot"), ("RToe", "RFoot"),
)  # fmt: skip
#: ``(bone, parent)`` in Motive's description order (the parent of the root is None).
BONES: tuple[tuple[str, str | None], ...] = _BODY + tuple(
    (f"{s}{f}{j}", f"{s}Hand" if j == 1 else f"{s}{f}{j - 1}") for s in "LR" for f in FINGERS for j in (1, 2, 3)
)
BONE_NAMES: tuple[str, ...] = tuple(b for b, _ in BONES)
PARENT: dict[str, str | None] = dict(BONES)

#: Motive's 37-marker Baseline suit, in the order of Motive's marker set.
SUIT_MARKERS: tuple[str, ...] = (
    "WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack", "BackTop", "Chest", "BackLeft", "BackRight",
    "HeadTop", "HeadFront", "HeadSide",
    "LShoulderBack", "LShoulderTop", "LElbowOut", "LUArmHigh", "LHandOut", "LWristOut", "LWristIn",
    "RShoulderBack", "RShoulderTop", "RElbowOut", "RUArmHigh", "RHandOut", "RWristOut", "RWristIn",
    "LKneeOut", "LThigh", "LAnkleOut", "LShin", "LToeOut", "LToeIn",
    "RKneeOut", "RThigh", "RAnkleOut", "RShin", "RToeOut", "RToeIn",
)  # fmt: skip
#: The 16 glove markers per hand, left hand first.
GLOVE_MARKERS: tuple[str, ...] = tuple(
    name for s in "LR" for name in (f"{s}HandIn",) + tuple(f"{s}{f}{p}" for f in FINGERS for p in ("Knuckle", "Mid", "Tip"))
)
MARKER_NAMES: tuple[str, ...] = SUIT_MARKERS + GLOVE_MARKERS


def _segments() -> dict[str, str]:
    seg = {
        "WaistLFront": "Hip", "WaistRFront": "Hip", "WaistLBack": "Hip", "WaistRBack": "Hip",
        "BackTop": "Chest", "Chest": "Chest", "BackLeft": "Chest", "BackRight": "Chest",
        "HeadTop": "Head", "HeadFront": "Head", "HeadSide": "Head",
    }  # fmt: skip
    for s in "LR":
        seg |= {
            f"{s}ShoulderBack": f"{s}Shoulder", f"{s}ShoulderTop": f"{s}Shoulder",
            f"{s}ElbowOut": f"{s}UArm", f"{s}UArmHigh": f"{s}UArm",
            f"{s}WristOut": f"{s}FArm", f"{s}WristIn": f"{s}FArm",
            f"{s}HandOut": f"{s}Hand", f"{s}HandIn": f"{s}Hand",
            f"{s}KneeOut": f"{s}Thigh", f"{s}Thigh": f"{s}Thigh",
            f"{s}AnkleOut": f"{s}Shin", f"{s}Shin": f"{s}Shin",
            f"{s}ToeOut": f"{s}Toe", f"{s}ToeIn": f"{s}Toe",
        }  # fmt: skip
        for f in FINGERS:
            first = 2 if f == "Thumb" else 1  # the thumb's knuckle marker is over its MCP joint (bone 2)
            seg[f"{s}{f}Knuckle"] = f"{s}{f}{first}"
            seg[f"{s}{f}Mid"] = f"{s}{f}{first + 1}"
            seg[f"{s}{f}Tip"] = f"{s}{f}3"
    return {name: seg[name] for name in MARKER_NAMES}


#: The segment (bone) every marker rides on.
MARKER_SEGMENT: dict[str, str] = _segments()


class MarkerLayoutError(ValueError):
    """The take cannot give this performer's markers (no such asset, no marker set, no motion.npz)."""


@dataclass
class MarkerTrajectories:
    """One performer's labeled markers, dense: ``positions[i, j]`` is marker ``names[j]`` in frame ``frame_number[i]``.

    Metres, Motive's world frame (Y up), float64, NaN where the marker was not seen
    (occluded, dropped, or reported as occluded/model-solved). ``fps`` is the nominal
    rate if known (None otherwise).
    """

    frame_number: np.ndarray  # (n,) int64
    positions: np.ndarray  # (n, M, 3) float64
    names: tuple[str, ...]
    asset: str = ""
    fps: float | None = None

    def __post_init__(self):
        self.frame_number = np.asarray(self.frame_number, np.int64)
        self.positions = np.asarray(self.positions, np.float64)
        self.names = tuple(self.names)
        n, m = self.frame_number.shape[0], len(self.names)
        if self.positions.shape != (n, m, 3):
            raise ValueError(f"positions has shape {self.positions.shape}, expected ({n}, {m}, 3)")

    def column(self, name: str) -> np.ndarray:
        """(n, 3) positions of one marker."""
        return self.positions[:, self.names.index(name)]

    def seen(self) -> np.ndarray:
        """(n, M) bool: where a marker was seen."""
        return np.isfinite(self.positions).all(axis=-1)


def _find_paths(source: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(motion.npz, the mocap directory holding modeldef.rec) from a take dir, a mocap dir or motion.npz."""
    p = Path(source)
    if p.is_file():
        return p, p.parent
    for mocap in (p / "mocap", p):
        if (mocap / "motion.npz").is_file():
            return mocap / "motion.npz", mocap
    raise MarkerLayoutError(f"{p}: no mocap/motion.npz (was the take finalized?)")


def _model_definitions(mocap: Path) -> list[ModelDefinitions]:
    """Every model definition in ``modeldef.rec`` of the mocap directory and its segments, in file order."""
    out: list[ModelDefinitions] = []
    dirs = [mocap] + sorted((d for d in mocap.glob("segment-*") if d.is_dir()), key=lambda d: d.name)
    for d in dirs:
        path = d / "modeldef.rec"
        if not path.exists():
            continue
        version = None
        stream = d / "stream.json"
        if stream.exists():
            v = json.loads(stream.read_text(encoding="utf-8")).get("natnet_version")
            version = Version.parse(v) if v else None
        try:
            with RecordReader(path, resync=True) as reader:
                records = list(reader)
        except RecordFileError as exc:
            log.warning("%s", exc)
            continue
        for rec in records:
            try:
                message = decode(rec.payload, version)
            except NatNetDecodeError as exc:
                log.warning("%s: a model definition at byte %d does not decode: %s", path, rec.offset, exc)
                continue
            if isinstance(message, ModelDefinitions):
                out.append(message)
    return out


def dense_markers(source: str | os.PathLike[str], performer_asset: str) -> MarkerTrajectories:
    """The labeled markers of ``performer_asset`` from a finalized take, as dense arrays.

    ``source``: the take directory, its ``mocap/`` directory, or ``motion.npz`` itself. The
    marker names come from the asset's marker set in ``mocap/modeldef.rec``: a labeled
    marker's id is ``model_id << 16 | k`` with ``model_id`` the asset's skeleton (streaming)
    id and ``k`` (1-based) the index into the marker set named like the asset (Motive 1.10's
    ``<asset>_`` name prefix is stripped). Markers flagged occluded are treated as not seen.
    Frames are those of the labeled-marker table (every frame of the take).
    """
    npz_path, mocap = _find_paths(source)
    defs = _model_definitions(mocap)
    if not defs:
        raise MarkerLayoutError(f"{mocap}: no model definitions in modeldef.rec: the marker names are unknown")
    model_id = marker_names = None
    for d in reversed(defs):  # the newest definition that has the asset
        sk = next((s for s in d.skeletons if s.name == performer_asset), None)
        ms = next((m for m in d.marker_sets if m.name == performer_asset), None)
        if sk is not None and ms is not None:
            model_id, marker_names = sk.id, ms.marker_names
            break
    if model_id is None:
        known = sorted({s.name for d in defs for s in d.skeletons})
        raise MarkerLayoutError(f"{mocap}: no skeleton with a marker set named {performer_asset!r} (the take has {', '.join(known) or 'none'})")
    prefix = performer_asset + "_"
    names = tuple(n[len(prefix):] if n.startswith(prefix) else n for n in marker_names)
    with np.load(npz_path, allow_pickle=False) as z:
        frame_number = z["markers/frame_number"].astype(np.int64)
        offsets = z["markers/offsets"].astype(np.int64)
        ids = z["markers/id"].astype(np.int32)
        pos = z["markers/position"].astype(np.float64)
        params = z["markers/params"].astype(np.int64) if "markers/params" in z.files else np.zeros(ids.size, np.int64)
    unsigned = ids.view(np.uint32)
    model, index = (unsigned >> 16).astype(np.int64), (unsigned & 0xFFFF).astype(np.int64)
    frame_of = np.repeat(np.arange(frame_number.size), np.diff(offsets))
    keep = (model == model_id) & (index >= 1) & (index <= len(names)) & ((params & int(MarkerParams.OCCLUDED)) == 0)
    keep &= np.isfinite(pos).all(axis=1)
    positions = np.full((frame_number.size, len(names), 3), np.nan)
    positions[frame_of[keep], index[keep] - 1] = pos[keep]
    fps = None
    stream = mocap / "stream.json"
    if stream.exists():
        info = json.loads(stream.read_text(encoding="utf-8")).get("server_info") or {}
        fps = info.get("fps")
    return MarkerTrajectories(frame_number, positions, names, asset=performer_asset, fps=fps)
