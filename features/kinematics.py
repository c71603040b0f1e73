"""Forward kinematics over a bone tree, and velocities that never difference across a gap.

:func:`forward_kinematics` chains local rotations and offsets into world poses;
:func:`contiguous_frames` says which frames follow their predecessor directly;
:func:`angular_velocity` and :func:`linear_velocity` take central differences inside a
contiguous run, one-sided at its ends, NaN for a frame with no contiguous neighbour.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .quaternions import qconj, qlog, qmul, qrot

__all__ = ["angular_velocity", "contiguous_frames", "forward_kinematics", "linear_velocity"]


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
    """Velocities (n, …, 3) of positions ``x`` (n, …, 3): the differencing rules of :func:`angular_velocity`."""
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
