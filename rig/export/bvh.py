"""BVH in the Talking With Hands layout, from one performer's motion of a take.

::

    from rig.take.aligned import open_aligned
    from rig.export.bvh import write_bvh, read_bvh_header
    from rig.export.skeleton import offsets_from_profile

    take = open_aligned(take_dir)
    info = write_bvh("P01.bvh", take.motion("P01"), fps=take.fps,
                     bone_offsets_cm=offsets_from_profile(profile["skeleton"]))
    info.frames, info.duration_s, info.start_time     # frame 0 is at genlock time start_time
    read_bvh_header("P01.bvh")["joints"][:3]          # ['body_world', 'b_root', 'b_spine0']

The file (TWH conventions, ``shared/reference/dataset-format.md`` §1.2 and §6):

* ``ROOT body_world`` and the 83 joints of the TWH hierarchy in the dataset's order
  (:data:`rig.export.skeleton.JOINT_NAMES`), 27 End Sites;
* every joint has 6 channels ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``:
  rotations intrinsic ZXY in degrees (``R = Rz·Rx·Ry``, scipy ``Rotation.from_euler("ZXY")``),
  continuous across frames by default (:func:`unwrap_zxy`: a channel never jumps a turn or
  flips branch where the rotation barely moves; ``euler="wrapped"`` gives scipy's principal
  angles, which jump at ±180° as the released TWH files do),
  positions in cm, Y up (Motive's world axes: +Z is where the performers' skeletons face in
  the T-pose, +X their left);
* ``body_world`` carries the translation: its position channels put ``b_root`` on Motive's
  ``Hip`` joint, its rotation channels are zero; ``b_root`` carries the pelvis rotation;
* **the position channels of every other joint equal its OFFSET**, as in the released TWH
  files. Standard BVH semantics (a joint's translation *is* the position channel when there
  is one) give the right skeleton; PyMO's ``MocapParameterizer('position')`` adds channel and
  OFFSET and so draws every bone twice as long (the known TWH/GENEA quirk) — use a reader
  that follows the standard, or subtract the OFFSETs first;
* ``Frame Time: 0.0111111`` at 90 fps (``1/fps`` to 7 decimals, as TWH writes it);
  ``Frames`` is the number of frames on the exact ``1/fps`` grid from BVH frame 0 (the
  first frame of the motion, or ``start_time``) to the last frame.

Rotations: Motive's bones (world rotations; the take stores them as streamed, the root in
world and every other bone relative to its parent, and both are accepted: see
``bone_frame``) are mapped onto the TWH joints and turned into the TWH joints' frames by
:mod:`rig.export.skeleton` (the mapping table is there); each joint's channel is its local
rotation ``W_parent⁻¹ · W_joint``. Joints with no Motive counterpart hold a constant
rotation (``unmapped``). With ``bone_offsets_cm`` from the participant's calibration
(:func:`rig.export.skeleton.offsets_from_profile`), BVH forward kinematics puts every mapped
joint where Motive's solve has it (to the precision of the 4-decimal channels); with the
template's OFFSETs (the default) the proportions are the template's.

Gaps and dropouts, never NaN: frames are placed on the grid by their genlock time; a frame
the take does not have (a dropped frame, a frame the sync map could not time) holds the
previous frame's pose, and a bone that is not tracked (``valid`` false, or a non-finite
value) holds its last tracked rotation; before a bone's first tracked frame it is at rest
(Motive's T-pose: the identity local rotation), and before the first tracked root position
the root is where it is first seen. :class:`BvhInfo` counts what was filled.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from rig.devices.skeleton import FINGER_BONES

from .skeleton import (
    CHANNELS,
    END_SITES,
    JOINT_MAP,
    JOINT_NAMES,
    JOINT_PARENTS,
    TEMPLATE_OFFSETS,
    offsets_from_motive,
    offsets_from_profile,
    retarget,
)

__all__ = [
    "BvhInfo",
    "bone_frame",
    "frame_time_text",
    "motive_bone_names",
    "motive_offsets",
    "offsets_from_motive",
    "offsets_from_profile",
    "read_bvh_header",
    "world_pose",
    "write_bvh",
]

log = logging.getLogger(__name__)

_CHUNK = 4096  # frames converted and written at a time (bounds the memory of long takes)
_DECIMALS = 4  # channel values: 1e-4 cm, 1e-4 degree
#: How the Euler channels run: continuous across frames (default), or scipy's principal angles (the TWH files').
EULER_MODES = ("continuous", "wrapped")
_STANDARD_RATES = (24.0, 25.0, 29.97, 30.0, 50.0, 59.94, 60.0, 89.91, 90.0, 100.0, 119.88, 120.0, 180.0, 240.0, 360.0)


@dataclass
class BvhInfo:
    """What :func:`write_bvh` wrote."""

    path: Path
    frames: int
    fps: float
    frame_time: float  # as written in the file (7 decimals)
    start_time: float  # genlock seconds of BVH frame 0
    duration_s: float  # frames / fps
    joints: tuple[str, ...]
    first_frame_number: int | None  # Motive's number of BVH frame 0 (None if the take has no frame there)
    has_fingers: bool
    bone_frame: str  # how the motion's rotations came: "local" (as streamed) or "world"
    offsets: str  # "template", "calibrated" (every mapped joint's chain replaced) or "partly calibrated"
    replaced_offsets: tuple[str, ...] = ()
    unmapped: str = "rest"
    euler: str = "continuous"
    grid_frames_filled: int = 0  # grid frames with no motion frame (held)
    bone_frames_filled: int = 0  # (frame, bone) entries not tracked (held or rest)
    missing_bones: tuple[str, ...] = ()  # mapped Motive bones the motion does not have (at rest)
    warnings: list[str] = field(default_factory=list)


def frame_time_text(fps: float) -> str:
    """The ``Frame Time`` as TWH writes it: ``0.0111111`` for 90 fps."""
    return f"{1.0 / fps:.7f}"


def motive_bone_names(motion) -> list[str]:
    """The motion's bone names without the asset prefix (``Performer1_LHand`` -> ``LHand``)."""
    out = []
    prefix = f"{motion.asset}_"
    for name in motion.bone_names:
        if name.startswith(prefix):
            out.append(name[len(prefix) :])
        else:
            out.append(name.rsplit("_", 1)[-1] if "_" in name else name)  # e.g. an older Motive's "Skeleton:LHand"
    return [n.rsplit(":", 1)[-1] for n in out]


def bone_frame(motion) -> str:
    """``"local"`` if the motion is Motive's streamed bone data (root in world, the others relative to their
    parent), ``"world"`` if every bone is in world coordinates.

    Under the right hypothesis a bone is rigid: local data carry each non-root bone's
    constant offset as its position, world data keep ``R_parent⁻¹ (p_bone − p_parent)``
    constant. The hypothesis whose bones vary less over the frames wins; a motion that does
    not move at all (or has one frame) is judged by which hypothesis makes the bones shorter.
    """
    pos = np.asarray(motion.positions, dtype=float)
    parents = np.asarray(motion.parents)
    valid = np.asarray(motion.valid, dtype=bool) & np.isfinite(pos).all(-1)
    child = np.flatnonzero(parents >= 0)
    if not len(child) or not len(pos):
        return "local"
    frames = np.flatnonzero(valid.all(1))
    if len(frames) > 200:
        frames = frames[np.linspace(0, len(frames) - 1, 200).astype(int)]
    if len(frames) >= 2:
        p = pos[frames]
        mats, _ = _rotations(np.asarray(motion.orientations)[frames])
        rel = (np.swapaxes(mats[:, parents[child]], -1, -2) @ (p[:, child] - p[:, parents[child]])[..., None])[..., 0]
        as_local = float(np.median(np.ptp(p[:, child], axis=0).max(-1)))
        as_world = float(np.median(np.ptp(rel, axis=0).max(-1)))
        if max(as_local, as_world) > 1e-4:  # something moved
            return "local" if as_local <= as_world else "world"
    i = int(np.argmax(valid.sum(1)))
    as_local = np.linalg.norm(pos[i, child], axis=1).sum()
    as_world = np.linalg.norm(pos[i, child] - pos[i, parents[child]], axis=1).sum()
    return "local" if as_local <= as_world else "world"


def _rotations(quats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(…, 4) x y z w -> rotation matrices (…, 3, 3) and which were usable (finite, non-zero)."""
    q = np.asarray(quats, dtype=float)
    norm = np.linalg.norm(q, axis=-1)
    ok = np.isfinite(q).all(-1) & (norm > 1e-6)
    safe = np.where(ok[..., None], q, [0.0, 0.0, 0.0, 1.0])
    mats = Rotation.from_quat(safe.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))
    return mats, ok


def _motive_local(motion, rows: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Motive local rotations (r, B, 4) and their usability (r, B), root world positions (r, 3) m and theirs (r,),
    of the motion's frames ``rows``."""
    q = np.asarray(motion.orientations, dtype=float)[rows]
    pos = np.asarray(motion.positions, dtype=float)[rows]
    parents = np.asarray(motion.parents)
    norm = np.linalg.norm(q, axis=-1)
    ok = np.isfinite(q).all(-1) & (norm > 1e-6) & np.asarray(motion.valid, dtype=bool)[rows]
    q = np.where(ok[..., None], q / np.where(norm > 1e-6, norm, 1.0)[..., None], [0.0, 0.0, 0.0, 1.0])
    roots = np.flatnonzero(parents < 0)
    r0 = int(roots[0]) if len(roots) else 0
    root_ok = ok[:, r0] & np.isfinite(pos[:, r0]).all(-1)
    root_pos = np.where(root_ok[:, None], pos[:, r0], 0.0)
    if kind == "local":
        return q, ok, root_pos, root_ok
    if kind != "world":
        raise ValueError(f"bone frame must be 'auto', 'local' or 'world', not {kind!r}")
    child = np.flatnonzero(parents >= 0)
    out = q.copy()
    if len(rows) and len(child):
        rp = Rotation.from_quat(q[:, parents[child]].reshape(-1, 4))
        rc = Rotation.from_quat(q[:, child].reshape(-1, 4))
        out[:, child] = (rp.inv() * rc).as_quat().reshape(len(rows), len(child), 4)
    ok_local = ok.copy()
    ok_local[:, child] &= ok[:, parents[child]]
    return out, ok_local, root_pos, root_ok


def _levels(parents: np.ndarray) -> list[np.ndarray]:
    depth = np.zeros(len(parents), dtype=int)
    for i in range(len(parents)):  # Motive lists parents before children
        p = parents[i]
        depth[i] = 0 if p < 0 else depth[p] + 1
    if len(parents) and any(parents[i] >= i for i in range(len(parents)) if parents[i] >= 0):
        for _ in range(len(parents)):  # any order: settle the depths
            depth = np.array([0 if p < 0 else depth[p] + 1 for p in parents])
    return [np.flatnonzero(depth == d) for d in range(1, int(depth.max(initial=0)) + 1)]


def world_pose(motion, *, frame: str = "auto", rows=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World rotations (n, B, 3, 3), world joint positions (n, B, 3) m and usable (n, B) of a motion.

    ``frame`` is how the motion holds its bones (:func:`bone_frame`; ``"auto"`` detects it);
    ``rows`` selects frames (a slice or indices; default all). A bone is usable where it is
    tracked (``valid``), finite and, for local data, so is every bone above it. Unusable
    entries hold NaN.
    """
    kind = bone_frame(motion) if frame == "auto" else frame
    sel = slice(None) if rows is None else rows
    mats, ok = _rotations(np.asarray(motion.orientations)[sel])
    pos = np.asarray(motion.positions, dtype=float)[sel]
    ok &= np.asarray(motion.valid, dtype=bool)[sel] & np.isfinite(pos).all(-1)
    parents = np.asarray(motion.parents)
    if kind == "world":
        world_r, world_p, usable = mats, pos.copy(), ok
    elif kind == "local":
        world_r = np.empty_like(mats)
        world_p = np.empty_like(pos)
        usable = ok.copy()
        roots = np.flatnonzero(parents < 0)
        world_r[:, roots] = mats[:, roots]
        world_p[:, roots] = pos[:, roots]
        for level in _levels(parents):
            par = parents[level]
            world_r[:, level] = world_r[:, par] @ mats[:, level]
            world_p[:, level] = world_p[:, par] + (world_r[:, par] @ pos[:, level, :, None])[..., 0]
            usable[:, level] &= usable[:, par]
    else:
        raise ValueError(f"frame must be 'auto', 'local' or 'world', not {frame!r}")
    world_r[~usable] = np.nan
    world_p[~usable] = np.nan
    return world_r, world_p, usable


def motive_offsets(motion, *, frame: str = "auto") -> dict[str, dict[str, list[float]]]:
    """The motion's own skeleton: ``{bone: {"offset_m": [x, y, z], "length_m": l}}`` like a profile's ``bones``.

    Each non-root bone's offset from its parent's joint in the parent's frame (Motive's
    model definition, as the streamed local bone data carry it; for world data the median
    of ``R_parent⁻¹ (p_bone − p_parent)`` over the tracked frames). For
    :func:`rig.export.skeleton.offsets_from_motive` when no calibration is at hand. The root
    (``Hip``) is left out: the root's height is not in the streamed data.
    """
    kind = bone_frame(motion) if frame == "auto" else frame
    names = motive_bone_names(motion)
    parents = np.asarray(motion.parents)
    pos = np.asarray(motion.positions, dtype=float)
    out: dict[str, dict[str, list[float]]] = {}
    if kind == "local":
        ok = np.asarray(motion.valid, dtype=bool) & np.isfinite(pos).all(-1)
        rel = pos
    else:
        world_r, world_p, ok = world_pose(motion, frame="world")
        rel = np.full_like(pos, np.nan)
        child = np.flatnonzero(parents >= 0)
        parent_r = np.swapaxes(world_r[:, parents[child]], -1, -2)
        rel[:, child] = (parent_r @ (world_p[:, child] - world_p[:, parents[child]])[..., None])[..., 0]
        ok = ok & np.isfinite(rel).all(-1)
    for b in np.flatnonzero(parents >= 0):
        if ok[:, b].any():
            v = np.median(rel[ok[:, b], b], axis=0)
            out[names[b]] = {"offset_m": [float(x) for x in v], "length_m": float(np.linalg.norm(v))}
    return out


def _fps_of(motion) -> float:
    t = np.asarray(motion.times, dtype=float)
    fn = np.asarray(motion.frame_number, dtype=np.int64)
    ok = np.isfinite(t)
    if ok.sum() < 2:
        return 90.0
    dt = np.diff(t[ok]) / np.maximum(np.diff(fn[ok]), 1)
    fps = 1.0 / float(np.median(dt[dt > 0])) if np.any(dt > 0) else 90.0
    best = min(_STANDARD_RATES, key=lambda r: abs(r - fps))
    return best if abs(best - fps) <= 1e-3 * best else round(fps, 3)


def _grid_index(times: np.ndarray, start: float, fps: float) -> tuple[np.ndarray, float]:
    k = np.full(len(times), -1, dtype=np.int64)
    ok = np.isfinite(times)
    exact = (times[ok] - start) * fps
    k[ok] = np.round(exact).astype(np.int64)
    worst = float(np.max(np.abs(exact - k[ok]))) if ok.any() else 0.0
    return k, worst


def _hold(values: np.ndarray, have: np.ndarray, initial: np.ndarray | None) -> np.ndarray:
    """Fill rows where ``have`` is false with the last row where it is true (per column); before any, ``initial``
    (or, with ``initial=None``, the first row that has one). ``values`` (F, C, ...) and ``have`` (F, C)."""
    F = len(values)
    idx = np.where(have, np.arange(F)[:, None], -1)
    idx = np.maximum.accumulate(idx, axis=0)
    out = np.take_along_axis(values, np.maximum(idx, 0).reshape(idx.shape + (1,) * (values.ndim - 2)), axis=0)
    before = idx < 0
    if before.any():
        if initial is None:
            first = np.where(have.any(0), np.argmax(have, axis=0), -1)
            for c in np.flatnonzero(before.any(0)):
                out[before[:, c], c] = values[first[c], c] if first[c] >= 0 else 0.0
        else:
            out[before] = initial
    return out


def _offsets(
    bone_offsets_cm: Mapping[str, tuple[float, float, float]] | None,
) -> tuple[np.ndarray, dict[int, np.ndarray], tuple[str, ...]]:
    """The OFFSETs of the joints and of the End Sites (``<joint>_Nub`` keys), and the names replaced."""
    offsets = TEMPLATE_OFFSETS.copy()
    ends = dict(END_SITES)
    nubs = {f"{JOINT_NAMES[j]}_Nub": j for j in END_SITES}
    replaced: list[str] = []
    for name, vec in (bone_offsets_cm or {}).items():
        if name not in JOINT_NAMES and name not in nubs:
            raise KeyError(
                f"bone_offsets_cm: {name!r} is not a TWH joint or End Site (they are {', '.join(JOINT_NAMES)} "
                "and <joint>_Nub for a joint's End Site)"
            )
        v = np.asarray(vec, dtype=float)
        if v.shape != (3,) or not np.isfinite(v).all():
            raise ValueError(f"bone_offsets_cm[{name!r}] = {vec!r} is not a finite 3-vector (cm)")
        if name in nubs:
            ends[nubs[name]] = v
        else:
            offsets[JOINT_NAMES.index(name)] = v
        replaced.append(name)
    return offsets, ends, tuple(replaced)


def _num(v: float) -> str:
    """An OFFSET number: 10 significant digits (the template's own values exactly), no exponent for PyMO's tokenizer."""
    v = float(v)
    if v == 0 or abs(v) < 1e-9:
        return "0"
    s = np.format_float_positional(v, precision=10, unique=True, fractional=False, trim="-")
    return s


def _hierarchy(offsets: np.ndarray, ends: Mapping[int, np.ndarray]) -> list[str]:
    children: dict[int, list[int]] = {i: [] for i in range(len(JOINT_NAMES))}
    for j, p in enumerate(JOINT_PARENTS):
        if p >= 0:
            children[int(p)].append(j)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(_num(v) for v in offsets[j])}")
        lines.append(f"{pad}  CHANNELS 6 {' '.join(CHANNELS)}")
        for c in children[j]:
            emit(c, depth + 1)
        if j in ends:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {' '.join(_num(v) for v in ends[j])}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    return lines


def write_bvh(
    path: str | os.PathLike[str],
    motion,
    *,
    bone_offsets_cm: Mapping[str, tuple[float, float, float]] | None = None,
    fps: float | None = None,
    frames: int | None = None,
    start_time: float | None = None,
    unmapped: str = "rest",
    bone_frame_of_motion: str = "auto",
    euler: str = "continuous",
) -> BvhInfo:
    """Write ``motion`` (a :class:`rig.take.aligned.PerformerMotion`) as a TWH-layout BVH (module docstring).

    ``fps``: the grid's rate (default: from the motion's times, snapped to a standard rate).
    ``start_time``: the genlock time of BVH frame 0 (default: the motion's first timed frame;
    the take exporter gives every participant the same). ``frames``: how many frames to
    write (default: up to the motion's last frame; more are held, fewer cut). ``euler``:
    ``"continuous"`` (each frame's angles the equivalent set nearest the previous frame's) or
    ``"wrapped"`` (scipy's principal angles, as the released TWH files have them). Raises
    :class:`ValueError` for a motion with no timed frame and no ``start_time``/``frames``, or
    another ``euler``.
    """
    if euler not in EULER_MODES:
        raise ValueError(f"euler must be one of {', '.join(EULER_MODES)}, got {euler!r}")
    path = Path(path)
    fps = float(fps) if fps else _fps_of(motion)
    times = np.asarray(motion.times, dtype=float)
    warn: list[str] = []
    if start_time is None:
        if not np.isfinite(times).any():
            raise ValueError(f"{motion.asset}: no frame of the motion has a genlock time: nothing to place on the grid")
        start_time = float(np.nanmin(times))
    k, worst = _grid_index(times, float(start_time), fps)
    if worst > 0.25:
        warn.append(
            f"frame times are up to {worst:.2f} frames off the 1/{fps:g} s grid (unlocked sync?): "
            "rounded to the nearest frame"
        )
    if frames is None:
        frames = int(k.max()) + 1 if (k >= 0).any() else 0
    frames = int(frames)
    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")

    names = motive_bone_names(motion)
    index = {n: i for i, n in enumerate(names)}
    kind = bone_frame(motion) if bone_frame_of_motion == "auto" else bone_frame_of_motion
    parents = np.asarray(motion.parents)
    B = len(names)

    # Motive local rotations (quaternions) on the grid; rows placed by genlock time, the first of a duplicate kept
    keep = (k >= 0) & (k < frames)
    order = np.flatnonzero(keep)
    _, first = np.unique(k[order], return_index=True)
    src = order[first]
    dst = k[src]
    local_q, ok_local, root_pos, root_ok = _motive_local(motion, src, kind)
    local = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (frames, B, 1))
    have = np.zeros((frames, B), dtype=bool)
    grid_root = np.zeros((frames, 3))
    root_have = np.zeros(frames, dtype=bool)
    local[dst] = local_q
    have[dst] = ok_local
    grid_root[dst] = root_pos
    root_have[dst] = root_ok
    grid_filled = frames - len(dst)
    bone_filled = int((~have).sum()) - grid_filled * B if frames else 0
    local = _hold(local, have, np.array([0.0, 0.0, 0.0, 1.0]))
    if frames and not root_have.any():
        warn.append("the root (Hip) is never tracked: the skeleton stays at the origin")
    root_pos = _hold(grid_root[:, None], root_have[:, None], None)[:, 0] if frames else grid_root

    r = retarget(unmapped)
    offsets, ends, replaced = _offsets(bone_offsets_cm)
    motive_of, missing = _motive_rows(index)
    has_fingers = all(b in index for b in FINGER_BONES)
    if missing:
        warn.append(f"the motion has no {', '.join(missing)}: those joints stay at rest (Motive's T-pose)")
    root_offset = offsets[JOINT_NAMES.index("b_root")]

    frame_time = frame_time_text(fps)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(_hierarchy(offsets, ends)) + "\n")
        f.write(f"MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n")
        _write_frames(f, local, parents, root_pos, motive_of, r, (offsets, root_offset), euler)

    offsets_kind = "template"
    if replaced:
        chains = {JOINT_NAMES[x] for c in r.chain.values() for x in c}
        offsets_kind = "calibrated" if chains <= set(replaced) else "partly calibrated"
    first_fn = None
    at0 = np.flatnonzero(keep & (k == 0))
    if len(at0):
        first_fn = int(np.asarray(motion.frame_number)[at0[0]])
    for w in warn:
        log.warning("%s: %s", path, w)
    return BvhInfo(
        path=path,
        frames=frames,
        fps=fps,
        frame_time=float(frame_time),
        start_time=float(start_time),
        duration_s=frames / fps,
        joints=JOINT_NAMES,
        first_frame_number=first_fn,
        has_fingers=has_fingers,
        bone_frame=kind,
        offsets=offsets_kind,
        replaced_offsets=replaced,
        unmapped=unmapped,
        euler=euler,
        grid_frames_filled=int(grid_filled),
        bone_frames_filled=int(max(bone_filled, 0)),
        missing_bones=tuple(missing),
        warnings=warn,
    )


def _write_frames(f, local, parents, root_pos, motive_of, r, offsets: tuple, euler: str) -> None:
    """The MOTION lines, :data:`_CHUNK` frames at a time (``offsets``: every joint's, the root's)."""
    frames, B = local.shape[:2]
    previous = None  # the last frame's angles, for the continuity across chunks
    for a in range(0, frames, _CHUNK):
        b = min(frames, a + _CHUNK)
        mats = Rotation.from_quat(local[a:b].reshape(-1, 4)).as_matrix().reshape(b - a, B, 3, 3)
        angles = _joint_angles(_fk(mats, parents), motive_of, r)
        if euler == "continuous":
            angles = unwrap_zxy(angles, previous)
            previous = angles[-1]
        values = _channels(angles, root_pos[a:b], *offsets)
        np.savetxt(f, values, fmt=f"%.{_DECIMALS}f", delimiter=" ")


def _motive_rows(index: Mapping[str, int]) -> tuple[np.ndarray, list[str]]:
    """(the motion's row of each TWH joint's Motive bone, -1 if unmapped or absent; the mapped bones it lacks)."""
    motive_of = np.full(len(JOINT_NAMES), -1)
    missing = []
    for j, name in enumerate(JOINT_NAMES):
        bone = JOINT_MAP.get(name)
        if bone is not None:
            if bone in index:
                motive_of[j] = index[bone]
            else:
                missing.append(bone)
    return motive_of, missing


def _fk(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    world = np.empty_like(local)
    roots = np.flatnonzero(parents < 0)
    world[:, roots] = local[:, roots]
    for level in _levels(parents):
        world[:, level] = world[:, parents[level]] @ local[:, level]
    return world


def _joint_angles(world_m: np.ndarray, motive_of: np.ndarray, r) -> np.ndarray:
    """(F, 83, 3) intrinsic ZXY angles (z, x, y; degrees, scipy's principal values) of every joint's local rotation."""
    F = len(world_m)
    J = len(JOINT_NAMES)
    W = np.empty((F, J, 3, 3))
    local = np.empty((F, J, 3, 3))
    for j in range(J):
        p = JOINT_PARENTS[j]
        if p < 0:
            W[:, j] = np.eye(3)
            local[:, j] = np.eye(3)
            continue
        if r.mapped[j]:
            m = motive_of[j]
            if m >= 0:
                W[:, j] = world_m[:, m] @ r.T[j]
            else:  # a mapped bone the motion lacks: at rest relative to its parent (Motive's T-pose)
                W[:, j] = W[:, p] @ (r.T[p].T @ r.T[j])
        else:
            W[:, j] = W[:, p] @ r.local[j]
        local[:, j] = np.swapaxes(W[:, p], -1, -2) @ W[:, j]
    with warnings.catch_warnings():
        # "Gimbal lock detected": b_root sits at X = 90° by TWH's convention; still exact
        warnings.simplefilter("ignore")
        return Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("ZXY", degrees=True).reshape(F, J, 3)


def unwrap_zxy(angles: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Intrinsic ZXY angles ``(F, J, 3)`` made continuous across frames, each frame's rotation unchanged.

    A rotation has two ZXY angle sets, ``(z, x, y)`` and ``(z + 180, 180 − x, y + 180)``, each
    up to whole turns per angle. Frame by frame (from ``previous``, the frame before, when
    given), every joint takes the set and the turns nearest the previous frame's angles, so
    a channel never jumps by a turn or flips branch where the rotation barely moves (the TWH
    root sits near the ZXY singularity, where scipy's principal angles jump by 180°).

        >>> a = np.array([[[179.0, 10.0, 0.0]], [[-179.0, 10.0, 0.0]]])
        >>> unwrap_zxy(a)[:, 0, 0].tolist()
        [179.0, 181.0]
    """
    z, x, y = angles[..., 0], angles[..., 1], angles[..., 2]
    branches = np.stack([angles, np.stack([z + 180.0, 180.0 - x, y + 180.0], axis=-1)])  # (2, F, J, 3)
    out = np.empty_like(angles)
    prev = angles[0] if previous is None else previous
    joints = np.arange(angles.shape[1])
    for f in range(angles.shape[0]):
        cand = branches[:, f]  # (2, J, 3)
        cand = cand + 360.0 * np.round((prev[None] - cand) / 360.0)
        pick = np.argmin(np.sum((cand - prev[None]) ** 2, axis=-1), axis=0)  # (J,)
        prev = out[f] = cand[pick, joints]
    return out


def _channels(angles: np.ndarray, root_pos_m: np.ndarray, offsets: np.ndarray, root_offset: np.ndarray) -> np.ndarray:
    """(F, 83*6) channel values of F frames: OFFSET positions (the root's where the Hip is) and the angles."""
    F, J = angles.shape[:2]
    out = np.empty((F, J, 6))
    out[:, :, :3] = offsets[None]
    out[:, 0, :3] = root_pos_m * 100.0 - root_offset
    out[:, :, 3:] = angles
    out[:, 0, 3:] = 0.0
    out = np.round(out, _DECIMALS)
    out[out == 0] = 0.0  # no "-0.0000"
    return out.reshape(F, J * 6)


def read_bvh_header(path: str | os.PathLike[str]) -> dict:
    """The hierarchy and timing of a BVH: ``joints``, ``parents`` (indices, -1 root), ``offsets`` (J, 3),
    ``channels`` (per joint), ``end_sites`` ({joint index: offset}), ``frames``, ``frame_time``.

    A small reader for this module's files and the TWH ones (not a general BVH parser).
    """
    joints: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    end_sites: dict[int, list[float]] = {}
    stack: list[int] = []
    pending: int | str | None = None
    frames = frame_time = None
    with open(path, encoding="ascii") as f:
        for line in f:
            tok = line.split()
            if not tok:
                continue
            head = tok[0]
            if head in ("ROOT", "JOINT"):
                joints.append(tok[1])
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                pending = len(joints) - 1
            elif head == "End":
                pending = "end"
            elif head == "{":
                stack.append(pending if isinstance(pending, int) else -2 - stack[-1])
            elif head == "}":
                stack.pop()
            elif head == "OFFSET":
                vec = [float(v) for v in tok[1:4]]
                if stack[-1] <= -2:
                    end_sites[-2 - stack[-1]] = vec
                else:
                    offsets[stack[-1]] = vec
            elif head == "CHANNELS":
                channels[stack[-1]] = tok[2:]
            elif head == "Frames:":
                frames = int(tok[1])
            elif head == "Frame" and len(tok) >= 3 and tok[1] == "Time:":
                frame_time = float(tok[2])
                break
    return {
        "joints": joints,
        "parents": np.array(parents),
        "offsets": np.array(offsets),
        "channels": channels,
        "end_sites": {k: np.array(v) for k, v in end_sites.items()},
        "frames": frames,
        "frame_time": frame_time,
    }
