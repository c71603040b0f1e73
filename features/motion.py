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

# --------------------------------------------------------------------------- quaternions (x, y, z, w)


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (…, 4) quaternions (x, y, z, w), broadcasting."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def qconj(q: np.ndarray) -> np.ndarray:
    """The conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors (…, 3) by unit quaternions (…, 4): ``v + 2w(u×v) + 2u×(u×v)``."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    u, w = q[..., :3], q[..., 3:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def qnormalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return q / np.linalg.norm(q, axis=-1, keepdims=True)


def qlog(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (…, 3) (axis × angle, angle in [0, π]) of unit quaternions."""
    q = np.asarray(q, float)
    q = np.where(q[..., 3:] < 0, -q, q)  # the shorter way round
    u, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(u, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.where(w == 0, 1.0, w))
    return u * factor[..., None]


def qexp(r: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors (…, 3)."""
    r = np.asarray(r, float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5 - angle**2 / 48.0)
    return np.concatenate([r * k, np.cos(half)], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of unit quaternions (…, 4)."""
    x, y, z, w = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_to_6d(q: np.ndarray) -> np.ndarray:
    """The continuous 6D rotation representation (Zhou et al. 2019): the matrix's first two columns, (…, 6)."""
    m = quat_to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def sixd_to_quat(d: np.ndarray) -> np.ndarray:
    """Unit quaternions (w ≥ 0) from 6D vectors (Gram-Schmidt on the two columns)."""
    d = np.asarray(d, float)
    a, b = d[..., :3], d[..., 3:]
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=-1, keepdims=True)
    z = np.cross(x, y)
    m = np.stack([x, y, z], axis=-1)
    return _matrix_to_quat(m)


def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, float)
    t = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack(
        [
            np.stack(
                [
                    1 + 2 * m[..., 0, 0] - t,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - t,
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - t,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + t], -1
            ),
        ],
        -2,
    )
    diag = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], t], -1)
    best = np.where(t > np.max(diag[..., :3], axis=-1), 3, np.argmax(diag[..., :3], axis=-1))
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = qnormalize(q)
    return np.where(q[..., 3:] < 0, -q, q)


def qfix(q: np.ndarray, contiguous: np.ndarray | None = None) -> np.ndarray:
    """Sign-continuous quaternions along axis 0 (QuaterNet's ``qfix``), restarting at every non-contiguous frame.

    ``q`` (n, …, 4); ``contiguous`` (n,) or (n, …) bool, True where sample k continues k-1
    (a per-bone mask may say where a bone was not tracked). A run starts with ``w ≥ 0``; each
    later sample takes the sign nearer its predecessor's. Non-finite samples restart the run.
    """
    q = np.array(q, float, copy=True)
    n = len(q)
    if n == 0:
        return q
    shape = q.shape[:-1]
    if contiguous is None:
        cont = np.ones(shape, bool)
    else:
        c = np.asarray(contiguous, bool)
        cont = np.array(np.broadcast_to(c.reshape(c.shape + (1,) * (len(shape) - c.ndim)), shape))
    finite = np.all(np.isfinite(q), axis=-1)
    cont[1:] &= finite[1:] & finite[:-1]
    cont[0] = False
    flip = np.zeros(shape, bool)
    flip[1:] = np.sum(q[1:] * q[:-1], axis=-1) < 0
    flip[~cont] = q[..., 3][~cont] < 0  # a run starts from the canonical sign
    csum = np.cumsum(flip, axis=0)
    at = np.arange(n).reshape((n,) + (1,) * (len(shape) - 1))
    last_start = np.maximum.accumulate(np.where(~cont, at, 0), axis=0)
    before = np.take_along_axis(csum - flip, last_start, axis=0)  # flips counted before the run began
    parity = (csum - before) % 2
    return np.where(parity[..., None] == 1, -q, q)


# --------------------------------------------------------------------------- kinematics


def _levels(parents: np.ndarray) -> list[np.ndarray]:
    parents = np.asarray(parents, np.int64)
    depth = np.full(len(parents), -1)
    for _ in range(len(parents) + 1):
        done = True
        for b, p in enumerate(parents):
            if depth[b] >= 0:
                continue
            if p < 0:
                depth[b] = 0
            elif depth[p] >= 0:
                depth[b] = depth[p] + 1
            else:
                done = False
        if done:
            break
    if (depth < 0).any():
        raise ValueError(f"parents {parents.tolist()} has a cycle or an index out of range")
    return [np.flatnonzero(depth == d) for d in range(depth.max() + 1)]


def forward_kinematics(
    local_quats: np.ndarray,
    offsets: np.ndarray,
    parents: Sequence[int] | np.ndarray,
    root_pos: np.ndarray | None = None,
    root_quat: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions (…, B, 3) and rotations (…, B, 4) from local rotations (QuaterNet-style FK).

    ``local_quats`` (…, B, 4) (x, y, z, w): each bone's rotation relative to its parent;
    ``offsets`` (B, 3) or (…, B, 3): each bone's joint in its parent's frame; ``parents`` (B,)
    with -1 for a root. A root bone is placed at ``root_pos`` (…, 3) with rotation
    ``root_quat`` (…, 4) (defaults: the origin, the identity); its own ``local_quats`` and
    ``offsets`` entries are ignored. For a take's local bone data that is
    ``forward_kinematics(q, offsets, parents, positions[:, hip], q[:, hip])``; for a finger chain
    hanging from the wrist, the defaults give positions in the wrist's frame. Then, level by
    level over the tree: ``p[b] = p[parent] + q_world[parent] ⊗ offset[b]``,
    ``q_world[b] = q_world[parent] ⊗ q_local[b]``.
    """
    local = np.asarray(local_quats, float)
    parents = np.asarray(parents, np.int64)
    B = local.shape[-2]
    if local.shape[-1] != 4 or len(parents) != B:
        raise ValueError(
            f"local_quats {local.shape} and parents ({len(parents)},) disagree: expected (…, {len(parents)}, 4)"
        )
    batch = local.shape[:-2]
    off = np.broadcast_to(np.asarray(offsets, float), batch + (B, 3))
    world_q = np.empty(batch + (B, 4))
    world_p = np.empty(batch + (B, 3))
    rp = np.zeros(batch + (3,)) if root_pos is None else np.broadcast_to(np.asarray(root_pos, float), batch + (3,))
    rq = (
        np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), batch + (4,))
        if root_quat is None
        else np.broadcast_to(np.asarray(root_quat, float), batch + (4,))
    )
    levels = _levels(parents)
    roots = levels[0]
    world_q[..., roots, :] = rq[..., None, :]
    world_p[..., roots, :] = rp[..., None, :]
    for level in levels[1:]:
        par = parents[level]
        pq = world_q[..., par, :]
        world_p[..., level, :] = world_p[..., par, :] + qrot(pq, off[..., level, :])
        world_q[..., level, :] = qmul(pq, local[..., level, :])
    return world_p, world_q


def contiguous_frames(frame_number: np.ndarray, run: np.ndarray | None, times: np.ndarray) -> np.ndarray:
    """(n,) bool: frame k directly follows frame k-1 (same run, next frame number, both times finite)."""
    fn = np.asarray(frame_number, np.int64)
    n = len(fn)
    out = np.zeros(n, bool)
    if n < 2:
        return out
    t = np.asarray(times, float)
    ok = (np.diff(fn) == 1) & np.isfinite(t[1:]) & np.isfinite(t[:-1]) & (np.diff(t) > 0)
    if run is not None:
        ok &= np.diff(np.asarray(run, np.int64)) == 0
    out[1:] = ok
    return out


def angular_velocity(
    quats: np.ndarray, times: np.ndarray, contiguous: np.ndarray | None = None, valid: np.ndarray | None = None
) -> np.ndarray:
    """Angular velocities (n, …, 3) rad/s of rotations ``quats`` (n, …, 4) sampled at ``times`` (n,) s.

    Central differences ``log(q_{k+1} ⊗ q_{k-1}*) / (t_{k+1} - t_{k-1})`` where both neighbours
    are contiguous, one-sided at the ends of a run, NaN with neither: never across a gap
    (``contiguous`` (n,): frame k follows k-1; default: all) or an invalid sample (``valid``
    (n, …) bool, and non-finite quaternions). ``ω`` is in the frame ``quats`` rotate into
    (the parent's, for local rotations).
    """
    q = np.asarray(quats, float)
    t = np.asarray(times, float)
    n = len(q)
    out = np.full(q.shape[:-1] + (3,), np.nan)
    if n < 2:
        return out
    cont = np.ones(n, bool) if contiguous is None else np.asarray(contiguous, bool).copy()
    cont[0] = False
    ok = np.all(np.isfinite(q), axis=-1)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    extra = (1,) * (q.ndim - 2)
    link = cont[1:].reshape((-1,) + extra) & ok[1:] & ok[:-1]  # (n-1, …): k -> k+1 usable
    dt = np.diff(t).reshape((-1,) + extra)
    with np.errstate(invalid="ignore", divide="ignore"):
        fwd = qlog(qmul(q[1:], qconj(q[:-1]))) / dt[..., None]  # (n-1, …, 3), at the interval k -> k+1
    fwd[~link] = np.nan
    both = np.zeros(q.shape[:-1], bool)
    both[1:-1] = link[:-1] & link[1:]
    if n >= 3:
        span = (t[2:] - t[:-2]).reshape((-1,) + extra)
        with np.errstate(invalid="ignore", divide="ignore"):
            central = qlog(qmul(q[2:], qconj(q[:-2]))) / span[..., None]
        out[1:-1] = np.where(both[1:-1, ..., None], central, np.nan)
    after = np.zeros(q.shape[:-1], bool)  # a forward difference exists
    after[:-1] = link
    before = np.zeros(q.shape[:-1], bool)
    before[1:] = link
    use_fwd = ~both & after
    use_bwd = ~both & ~after & before
    fwd_at = np.concatenate([fwd, np.full((1,) + fwd.shape[1:], np.nan)])
    bwd_at = np.concatenate([np.full((1,) + fwd.shape[1:], np.nan), fwd])
    out = np.where(use_fwd[..., None], fwd_at, out)
    out = np.where(use_bwd[..., None], bwd_at, out)
    return out


def linear_velocity(x: np.ndarray, times: np.ndarray, contiguous: np.ndarray | None = None) -> np.ndarray:
    """Velocities (n, …, 3) of positions ``x`` (n, …, 3): the same differencing rules as :func:`angular_velocity`."""
    x = np.asarray(x, float)
    t = np.asarray(times, float)
    n = len(x)
    out = np.full(x.shape, np.nan)
    if n < 2:
        return out
    cont = np.ones(n, bool) if contiguous is None else np.asarray(contiguous, bool).copy()
    cont[0] = False
    extra = (1,) * (x.ndim - 1)
    ok = np.all(np.isfinite(x), axis=-1)
    link = cont[1:].reshape((-1,) + extra[:-1]) & ok[1:] & ok[:-1]
    dt = np.diff(t).reshape((-1,) + extra)
    with np.errstate(invalid="ignore", divide="ignore"):
        fwd = np.diff(x, axis=0) / dt
    fwd[~link] = np.nan
    both = np.zeros(x.shape[:-1], bool)
    both[1:-1] = link[:-1] & link[1:]
    if n >= 3:
        with np.errstate(invalid="ignore", divide="ignore"):
            central = (x[2:] - x[:-2]) / (t[2:] - t[:-2]).reshape((-1,) + extra)
        out[1:-1] = np.where(both[1:-1, ..., None], central, np.nan)
    after = np.zeros(x.shape[:-1], bool)
    after[:-1] = link
    before = np.zeros(x.shape[:-1], bool)
    before[1:] = link
    nanrow = np.full((1,) + fwd.shape[1:], np.nan)
    out = np.where((~both & after)[..., None], np.concatenate([fwd, nanrow]), out)
    out = np.where((~both & ~after & before)[..., None], np.concatenate([nanrow, fwd]), out)
    return out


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
    """Indices (into the skeleton + the 10 appended tips) of a hand's FK tree: the wrist, its 15 finger bones, its 5 tips."""
    index = {b: i for i, b in enumerate(names)}
    B = len(names)
    bones = [index[f"{side}Hand"]] + [index[f"{side}{f}{j}"] for f in FINGERS for j in (1, 2, 3)]
    tips = [B + TIP_NAMES.index(f"{side}{f}Tip") for f in FINGERS]
    return bones + tips


def _sub_parents(subset: Sequence[int], parents: np.ndarray) -> np.ndarray:
    where = {b: i for i, b in enumerate(subset)}
    return np.array([where.get(int(parents[b]), -1) for b in subset], np.int64)
