"""Unit quaternions ``(x, y, z, w)`` (Motive's order) as numpy arrays: products, rotation, log/exp, matrices.

Hamilton products; ``q ⊗ v ⊗ q*`` rotates a vector from a bone's frame into its parent's. Every
function broadcasts over leading axes. :func:`quat_to_6d` / :func:`sixd_to_quat` convert to and
from the continuous 6D representation the synthesis data use; :func:`qfix` makes a sequence
sign-continuous along time.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "qconj",
    "qexp",
    "qfix",
    "qlog",
    "qmul",
    "qnormalize",
    "qrot",
    "quat_to_6d",
    "quat_to_matrix",
    "sixd_to_quat",
]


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
