"""Small rotation geometry for the skeleton calibration: rotation vectors, rigid fits.

::

    >>> import numpy as np
    >>> R = rotation_from_vector(np.array([0.0, 0.0, np.pi / 2]))   # a quarter turn about Z
    >>> np.round(R @ [1.0, 0.0, 0.0], 6)
    array([0., 1., 0.])

Everything is batched over leading axes and float64.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["kabsch", "right_jacobian", "rotation_from_vector", "skew", "vector_from_rotation"]


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrices (..., 3, 3) of vectors (..., 3): ``skew(v) @ u == cross(v, u)``."""
    o = np.zeros(v.shape[:-1] + (3, 3))
    o[..., 0, 1], o[..., 0, 2], o[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    o[..., 1, 0], o[..., 2, 0], o[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return o


def rotation_from_vector(v: np.ndarray) -> np.ndarray:
    """Rotation matrices from rotation vectors (..., 3) -> (..., 3, 3)."""
    th2 = np.einsum("...i,...i->...", v, v)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    K = skew(v)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def vector_from_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices (..., 3, 3)."""
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))


def kabsch(
    model: np.ndarray, obs: np.ndarray, w: np.ndarray, about_origin: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Batched weighted rigid fit obs ~ R model + t: model (N, K, 3) or (K, 3), obs (N, K, 3), w (N, K).

    Returns R (N, 3, 3) and t (N, 3).
    """
    model = np.broadcast_to(model, obs.shape)
    obs = np.where(w[..., None] > 0, obs, 0.0)
    ws = w.sum(axis=1)[:, None]
    ws = np.where(ws > 0, ws, 1.0)
    if about_origin:
        mc = np.zeros((obs.shape[0], 3))
        oc = np.zeros((obs.shape[0], 3))
    else:
        mc = (w[..., None] * model).sum(axis=1) / ws
        oc = (w[..., None] * obs).sum(axis=1) / ws
    H = np.einsum("nk,nki,nkj->nij", w, model - mc[:, None], obs - oc[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0], D[:, 1, 1], D[:, 2, 2] = 1, 1, d
    R = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)
    t = oc - np.einsum("nij,nj->ni", R, mc)
    return R, t


def right_jacobian(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3): exp(v + d) = exp(v) exp(J d) for small d."""
    th2 = np.einsum("ni,ni->n", v, v)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths * ths * ths))
    K = skew(v)
    return np.eye(3) - a[:, None, None] * K + b[:, None, None] * (K @ K)
