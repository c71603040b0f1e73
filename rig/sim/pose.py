"""The simulated performers' pose model: slot angles per bone, anatomical degrees of freedom, limits, kinematics.

Every bone's local rotation is the product of four rotations ("slots") about fixed axes
(:data:`N_SLOTS`), written in the left side's anatomical sense; a right bone mirrors its axes
in X and negates its angles. A pose is a vector of :data:`POSE_SIZE` numbers: the slot angles
of every bone, then the root's translation in the performer's frame (from :data:`ROOT_T`)::

    >>> v = pose_vector({"Lelbow.flex": 1.2, "knee.flex": 0.1})   # side-less DOFs set both sides
    >>> v.shape, float(v[dof_index("elbow.flex", "L")])
    ((207,), -1.2)

:data:`DOF` names the anatomical degrees of freedom (``"elbow.flex"`` is slot 0 of
``<S>FArm``, flexion negative about its axis); :func:`soft_limit` keeps them in human ranges;
:func:`slot_quaternions` and :func:`forward_transforms` turn slot angles into local
quaternions and local transforms into world ones.
"""

from __future__ import annotations

import numpy as np

from rig.devices.skeleton import FINGER_DIRECTIONS, FINGERS, LEVELS, N_BONES, PARENTS, SKELETON, bone_index

__all__ = [
    "DOF",
    "HALF_SIGN",
    "LIMITS",
    "N_SLOTS",
    "POSE_SIZE",
    "ROOT_T",
    "SLOT_COEFFICIENTS",
    "dof_index",
    "forward_transforms",
    "pose_vector",
    "qmul",
    "quaternion_matrices",
    "slot_quaternions",
    "soft_limit",
]

N_SLOTS = 4  # every bone's local rotation is R(slot0) R(slot1) R(slot2) R(slot3), each about a fixed axis
POSE_SIZE = N_BONES * N_SLOTS + 3  # the pose vector: slot angles, then the root translation (performer frame)
ROOT_T = N_BONES * N_SLOTS
_X, _Y, _Z = np.eye(3)
_PALM = -_Y
_THUMB_DIR = FINGER_DIRECTIONS["Thumb"]
_THUMB_FLEX = np.cross(_THUMB_DIR, _PALM) / np.linalg.norm(np.cross(_THUMB_DIR, _PALM))  # curls the thumb into the palm

_SLOT_AXES = {  # left-side / central bones; right bones use the mirror image
    "spine": (_Y, _X, _Z, _X),  # yaw, pitch (forward +), roll
    "Shoulder": (_Z, _Y, _X, _X),
    "UArm": (_Y, _X, _Z, _X),  # R_y(lateral) R_x(-flexion) R_z(-down) R_x(twist)
    "FArm": (_Y, _X, _Z, _X),  # elbow flexion, pronation (about the forearm)
    "Hand": (_Z, _Y, _X, _X),
    "finger": (_Z, _Y, _X, _X),
    "Thumb": (_THUMB_FLEX, _PALM, _X, _X),
    "Thigh": (_X, _Z, _Y, _X),
    "Shin": (_X, _Y, _Z, _X),
    "Foot": (_X, _Z, _Y, _X),
    "Toe": (_X, _Z, _Y, _X),
}


def _axis_kind(name: str) -> str:
    if name in ("Hip", "Ab", "Chest", "Neck", "Head"):
        return "spine"
    core = name[1:]
    if core.startswith("Thumb"):
        return "Thumb"
    if any(core.startswith(f) for f in FINGERS):
        return "finger"
    return core


_RIGHT = np.array([b.side == "R" for b in SKELETON])
_AXES = np.empty((N_BONES, N_SLOTS, 3))
for _i, _b in enumerate(SKELETON):
    _AXES[_i] = np.array(_SLOT_AXES[_axis_kind(_b.name)]) * (np.array([-1.0, 1.0, 1.0]) if _RIGHT[_i] else 1.0)
#: Slot angles are written in the left side's anatomical sense; a right bone mirrors
#: its axis in X and negates its angle, which is the mirror image of the same motion.
_SIGN = np.where(_RIGHT, -1.0, 1.0)[:, None].repeat(N_SLOTS, 1)
HALF_SIGN = 0.5 * _SIGN


def _slot_product_coefficients() -> np.ndarray:
    """(51, 16, 4): the local quaternion as a multilinear form of the slots' (sin, cos) of half angles.

    Slot k's quaternion is ``sin(a_k/2)·(u_k, 0) + cos(a_k/2)·(0, 0, 0, 1)``, so the
    product of the four is a sum of 16 products of one sin-or-cos per slot, each
    times a fixed quaternion per bone; evaluating that sum is one small matmul.
    """
    coef = np.zeros((N_BONES, 16, 4))
    for b in range(N_BONES):
        for combo in range(16):
            q = np.array([0.0, 0.0, 0.0, 1.0])
            for k in range(N_SLOTS):
                use_sin = not (combo >> (N_SLOTS - 1 - k)) & 1  # bit 0 = sin, 1 = cos (matches the outer products)
                e = np.append(_AXES[b, k], 0.0) if use_sin else np.array([0.0, 0.0, 0.0, 1.0])
                q = qmul(q, e)
            coef[b, combo] = q
    return coef


#: Anatomical degrees of freedom of the spine, head and limbs, per bone (``{s}`` is the side):
#: ``(bone template, ((dof name, slot, sign), ...))``; the fingers' are added below.
_BONE_DOFS = (
    ("Hip", (("hip.yaw", 0, 1), ("hip.pitch", 1, 1), ("hip.roll", 2, 1))),
    ("Ab", (("ab.yaw", 0, 1), ("ab.pitch", 1, 1), ("ab.roll", 2, 1))),
    ("Chest", (("chest.yaw", 0, 1), ("chest.pitch", 1, 1), ("chest.roll", 2, 1))),
    ("Neck", (("neck.yaw", 0, 1), ("neck.pitch", 1, 1), ("neck.roll", 2, 1))),
    ("Head", (("head.yaw", 0, 1), ("head.pitch", 1, 1), ("head.roll", 2, 1))),
    ("{s}Shoulder", (("clav.elev", 0, 1), ("clav.prot", 1, -1))),
    ("{s}UArm", (("uarm.lat", 0, 1), ("uarm.flex", 1, -1), ("uarm.down", 2, -1), ("uarm.twist", 3, 1))),
    ("{s}FArm", (("elbow.flex", 0, -1), ("elbow.pron", 1, 1))),
    ("{s}Hand", (("wrist.flex", 0, -1), ("wrist.dev", 1, 1))),
    ("{s}Thigh", (("hipj.flex", 0, -1), ("hipj.abd", 1, 1), ("hipj.rot", 2, 1))),
    ("{s}Shin", (("knee.flex", 0, 1),)),
    ("{s}Foot", (("ankle.dorsi", 0, -1), ("ankle.inv", 1, 1))),
)
#: Anatomical degrees of freedom: name -> (bone template, slot, sign); {s} is the side.
DOF: dict[str, tuple[str, int, int]] = {
    name: (bone, slot, sign) for bone, dofs in _BONE_DOFS for name, slot, sign in dofs
}
for _f in FINGERS:
    for _j in (1, 2, 3):
        DOF[f"{_f}{_j}.flex"] = (f"{{s}}{_f}{_j}", 0, 1 if _f == "Thumb" else -1)
        DOF[f"{_f}{_j}.spread"] = (f"{{s}}{_f}{_j}", 1, 1)

#: Human ranges (anatomical sense, radians) that the pose is softly limited to.
LIMITS = {
    "elbow.flex": (0.03, 2.3),
    "uarm.down": (-0.3, 1.62),
    "uarm.flex": (-0.6, 2.2),
    "wrist.flex": (-0.9, 1.1),
    "wrist.dev": (-0.4, 0.5),
    "elbow.pron": (-0.8, 1.4),
    "neck.pitch": (-0.5, 0.6),
    "head.pitch": (-0.5, 0.6),
    "knee.flex": (0.0, 0.5),
    "Thumb1.flex": (-0.3, 1.0),
    "Thumb2.flex": (-0.3, 1.0),
    "Thumb3.flex": (-0.2, 1.2),
}
for _f in FINGERS[1:]:
    LIMITS |= {f"{_f}1.flex": (-0.2, 1.5), f"{_f}2.flex": (-0.05, 1.75), f"{_f}3.flex": (-0.05, 1.25)}


def dof_index(dof: str, side: str = "") -> int:
    bone, slot, _ = DOF[dof]
    return bone_index(bone.format(s=side)) * N_SLOTS + slot


def pose_vector(values: dict[str, float], sides: str = "LR") -> np.ndarray:
    """A (POSE_SIZE,) pose vector from anatomical values; side-less DOFs are set on every side in ``sides``."""
    out = np.zeros(POSE_SIZE)
    for key, value in values.items():
        if key.startswith("root."):
            out[ROOT_T + "xyz".index(key[-1])] += value
            continue
        side, dof = (key[0], key[1:]) if key[:1] in "LR" and key[1:] in DOF else ("", key)
        bone, slot, sign = DOF[dof]
        targets = [side] if side or "{s}" not in bone else list(sides)
        for s in targets:
            out[dof_index(dof, s)] += sign * value
    return out


def _limit_arrays() -> tuple[np.ndarray, np.ndarray]:
    lo = np.full((N_BONES, N_SLOTS), -10.0)
    hi = np.full((N_BONES, N_SLOTS), 10.0)
    for dof, (a, b) in LIMITS.items():
        _, _, sign = DOF[dof]
        for side in ("L", "R") if "{s}" in DOF[dof][0] else ("",):
            i = dof_index(dof, side)
            lo.flat[i], hi.flat[i] = (a, b) if sign > 0 else (-b, -a)
    return lo, hi


_LO, _HI = _limit_arrays()
_LIMITED = np.flatnonzero((_LO > -10) | (_HI < 10))
_LIMIT_LO, _LIMIT_HI = _LO.flat[_LIMITED], _HI.flat[_LIMITED]
_SOFT = 30.0  # sharpness of the soft limits (1/rad)


def soft_limit(flat: np.ndarray) -> None:
    """Softly limit the slot angles ``flat`` (…, 51·4) to human ranges, in place."""
    x = flat[..., _LIMITED]
    below, above = np.logaddexp(0.0, _SOFT * (_LIMIT_LO - x)), np.logaddexp(0.0, _SOFT * (x - _LIMIT_HI))
    flat[..., _LIMITED] = x + (below - above) / _SOFT


# --------------------------------------------------------------------------- quaternions


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (…, 4) quaternions stored (x, y, z, w)."""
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


def _quaternion_to_matrix_table() -> np.ndarray:
    """(16, 9): a rotation matrix is linear in the outer product of its unit quaternion with itself."""
    table = np.zeros((4, 4, 3, 3))
    x, y, z, w = range(4)

    def put(i, j, terms):
        for (a, b), c in terms:
            table[a, b, i, j] += c

    put(0, 0, [((w, w), 1), ((x, x), 1), ((y, y), -1), ((z, z), -1)])
    put(1, 1, [((w, w), 1), ((x, x), -1), ((y, y), 1), ((z, z), -1)])
    put(2, 2, [((w, w), 1), ((x, x), -1), ((y, y), -1), ((z, z), 1)])
    put(0, 1, [((x, y), 2), ((w, z), -2)])
    put(1, 0, [((x, y), 2), ((w, z), 2)])
    put(0, 2, [((x, z), 2), ((w, y), 2)])
    put(2, 0, [((x, z), 2), ((w, y), -2)])
    put(1, 2, [((y, z), 2), ((w, x), -2)])
    put(2, 1, [((y, z), 2), ((w, x), 2)])
    return table.reshape(16, 9)


_Q2M = _quaternion_to_matrix_table()


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of unit quaternions (…, 4) (x, y, z, w)."""
    outer = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    return (outer @ _Q2M).reshape(q.shape[:-1] + (3, 3))


SLOT_COEFFICIENTS = _slot_product_coefficients()


def _as_index(rows: np.ndarray):
    """A slice for evenly spaced rows (a view, no gather), else the rows themselves."""
    if len(rows) == 1 or (len(rows) > 1 and len(set(np.diff(rows).tolist())) == 1 and rows[1] > rows[0]):
        step = int(rows[1] - rows[0]) if len(rows) > 1 else 1
        return slice(int(rows[0]), int(rows[-1]) + 1, step)
    return rows


_FK_LEVELS = [(_as_index(level), _as_index(PARENTS[level])) for level in LEVELS]


def forward_transforms(local: np.ndarray) -> np.ndarray:
    """World transforms (…, 51, 4, 4) from local ones (the root's is already in world), level by level."""
    world = np.empty_like(local)
    world[..., 0, :, :] = local[..., 0, :, :]
    for level, parents in _FK_LEVELS:
        world[..., level, :, :] = np.matmul(world[..., parents, :, :], local[..., level, :, :])
    return world


def slot_quaternions(half: np.ndarray) -> np.ndarray:
    """Local quaternions (…, 51, 4) (x, y, z, w) from half slot angles (…, 51, 4), the signs applied.

    The half angles are the slot angles times :data:`HALF_SIGN`.
    """
    sc = np.empty(half.shape + (2,))  # (…, 51, 4 slots, sin|cos)
    np.sin(half, out=sc[..., 0])
    np.cos(half, out=sc[..., 1])
    lead = half.shape[:-1]
    prod = (sc[..., 0, :, None] * sc[..., 1, None, :]).reshape(lead + (4,))
    prod = (prod[..., :, None] * sc[..., 2, None, :]).reshape(lead + (8,))
    prod = (prod[..., :, None] * sc[..., 3, None, :]).reshape(lead + (1, 16))
    return (prod @ SLOT_COEFFICIENTS)[..., 0, :]
