"""Claps in the motion: hand impacts, and where the headset mic is, from the labelled markers.

The motion side of the clap test (:mod:`calibration.latency`, whose docstring gives the method):
each hand's marker centroid (:func:`hand_centroid`), the impacts of the two hands
(:func:`hand_impacts`), and the mic carried rigidly with the head markers (:func:`head_frame`,
:func:`head_mic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "HAND_MARKERS",
    "HEAD_MARKERS",
    "MIC_OFFSET_M",
    "Impacts",
    "hand_centroid",
    "hand_impacts",
    "head_frame",
    "head_mic",
    "interp_rows",
]

#: The mic in the head frame of :func:`head_frame` (forward, up, left), metres from HeadFront.
MIC_OFFSET_M = (0.020, -0.0665, 0.015)
#: Markers whose centroid is a hand (left, right): the hand bone's suit and glove markers.
HAND_MARKERS = (("LHandOut", "LHandIn"), ("RHandOut", "RHandIn"))
HEAD_MARKERS = ("HeadTop", "HeadFront", "HeadSide")


def hand_centroid(positions: np.ndarray, cols: list[int]) -> np.ndarray:
    """(n, 3) the centroid of a hand's markers, steady through the loss of some of them.

    Where a marker is missing, the mean of the others is corrected by what the missing
    ones added at the nearest frame that saw them all (a hand is rigid over a few frames),
    so an occluded marker does not make the centroid jump.
    """
    p = positions[:, cols, :]
    seen = np.all(np.isfinite(p), axis=2)  # (n, k)
    full = np.flatnonzero(seen.all(axis=1))
    out = np.full((len(p), 3), np.nan)
    out[full] = p[full].mean(axis=1)
    if not len(full):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(p, axis=1)
    masks = seen @ (1 << np.arange(seen.shape[1]))
    for mask in np.unique(masks[seen.any(axis=1) & ~seen.all(axis=1)]):
        rows = np.flatnonzero(masks == mask)
        keep = np.flatnonzero(seen[rows[0]])
        near = full[np.clip(np.searchsorted(full, rows), 0, len(full) - 1)]
        before = full[np.clip(np.searchsorted(full, rows) - 1, 0, len(full) - 1)]
        near = np.where(np.abs(before - rows) < np.abs(near - rows), before, near)
        correction = p[near].mean(axis=1) - p[near][:, keep].mean(axis=1)
        out[rows] = p[rows][:, keep].mean(axis=1) + correction
    return out


@dataclass
class Impacts:
    """Hand impacts: fractional frame positions (on the given frame axis), contact points (k, 3), speeds (m/s)."""

    frames: np.ndarray
    contact: np.ndarray
    speed: np.ndarray
    distance: np.ndarray  # the contact distance between the hand centroids (m)


def interp_rows(frames: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(k, D) each column of ``values`` (n, D) on ``frames`` linearly interpolated at ``at`` (NaN-missing left out)."""
    out = np.empty((len(at),) + values.shape[1:])
    for d in range(values.shape[1]):
        ok = np.isfinite(values[:, d])
        out[:, d] = np.interp(at, frames[ok], values[ok, d]) if ok.sum() >= 2 else np.nan
    return out


def _approach_root(t: np.ndarray, d: np.ndarray, last: int, level: float, frames: int):
    """Where a quadratic (linear with < 4 frames) through the approach up to frame ``last`` falls to ``level``.

    ``(time or None, coefficients in t - t[last])``; the first downward crossing after
    ``t[last] - 0.25`` frame, within 1.25 frames.
    """
    a = last
    while a > 0 and last - a + 1 < frames and np.isfinite(d[a - 1]) and d[a - 1] > d[a]:
        a -= 1
    if last - a < 1:
        return None, None
    x0 = t[last]
    coef = np.polyfit(t[a : last + 1] - x0, d[a : last + 1], 2 if last - a + 1 >= 4 else 1)
    span = t[last + 1] - x0 if last + 1 < len(t) else 1.0
    roots = np.roots(np.polyadd(coef, [-level]))
    roots = roots[np.abs(roots.imag) < 1e-9].real
    falling = np.polyval(np.polyder(coef), roots) < 0
    roots = np.sort(roots[falling & (roots >= -0.25 * span) & (roots <= 1.25 * span)])
    return (x0 + float(roots[0]) if len(roots) else None), coef


def hand_impacts(
    frames: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    fps: float,
    *,
    max_contact_m: float = 0.15,
    min_speed: float = 0.3,
    contact_tol_m: float = 0.002,
    approach_frames: int = 5,
    min_separation_s: float = 0.2,
) -> Impacts:
    """Impacts of two hands (see the module docstring). ``frames`` (n,) frame positions, ``left``/``right`` (n, 3) m."""
    t = np.asarray(frames, float)
    L, R = np.asarray(left, float), np.asarray(right, float)
    d = np.linalg.norm(L - R, axis=1)
    n = len(d)
    found, speeds, dists = [], [], []
    last = -np.inf
    f = 2
    while f < n - 1:
        # f: the first frame of contact; the hands were still closing at f - 1 (and before)
        window = d[f - 2 : f + 2]
        if not (np.all(np.isfinite(window)) and d[f] < max_contact_m and t[f] - last >= min_separation_s * fps):
            f += 1
            continue
        closing = (d[f - 2] - d[f - 1]) / (t[f - 1] - t[f - 2])  # m per frame-unit
        if closing * fps < min_speed or d[f - 1] - d[f] <= contact_tol_m:
            f += 1
            continue
        g = f
        while g + 1 < n and np.isfinite(d[g + 1]) and abs(d[g + 1] - d[f]) <= contact_tol_m:
            g += 1
        x0 = t[f - 1]
        if g > f:  # at rest in contact: the approach reaches the contact distance near frame f
            level = float(np.median(d[f + 1 : g + 1]))
            r1, q1 = _approach_root(t, d, f - 1, level, approach_frames)
            span = t[f] - t[f - 1]
            if r1 is not None and r1 <= t[f]:
                tc = r1
            elif q1 is not None and abs(d[f] - np.polyval(q1, t[f] - t[f - 1])) < abs(d[f] - level):
                r2, _ = _approach_root(t, d, f, level, approach_frames)  # frame f was still closing
                tc = t[f] if r2 is None else min(r2, t[f + 1])
            else:  # the contact came just before frame f
                tc = t[f] if r1 is None else min(r1, t[f])
            tc = float(max(tc, t[f - 1] - 0.25 * span))
            end = g
        else:  # no rest: where the approach meets the departure (the moment of closest approach)
            if f + 2 >= n or not np.all(np.isfinite(d[f + 1 : f + 3])) or d[f + 1] <= d[f]:
                f += 1
                continue
            app = np.polyfit(t[f - 2 : f] - x0, d[f - 2 : f], 1)
            dep = np.polyfit(t[f + 1 : f + 3] - x0, d[f + 1 : f + 3], 1)
            tc = x0 + float((dep[1] - app[1]) / (app[0] - dep[0])) if app[0] != dep[0] else t[f]
            tc = float(np.clip(tc, t[f - 1], t[f + 1]))
            level = float(np.polyval(app, tc - x0))
            end = f
        found.append(tc)
        speeds.append(closing * fps)
        dists.append(level)
        last = tc
        f = end + 1
    at = np.array(found, float)
    contact = interp_rows(t, 0.5 * (L + R), at) if len(at) else np.zeros((0, 3))
    return Impacts(at, contact, np.array(speeds, float), np.array(dists, float))


# ---------------------------------------------------------------------------- the headset mic


def head_frame(top: np.ndarray, front: np.ndarray, side: np.ndarray) -> np.ndarray:
    """(n, 3, 3) a rigid orthonormal frame (rows) on the three head markers (each (n, 3)).

    Row 0 along ``HeadFront − HeadTop``, row 1 ``HeadSide − HeadTop`` made perpendicular
    to it, row 2 their cross product: it nods and turns with the head, so a point fixed
    to the head has fixed coordinates in it.
    """
    top, front, side = (np.atleast_2d(np.asarray(a, float)) for a in (top, front, side))
    e1 = front - top
    e1 = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    s = side - top
    e2 = s - np.sum(s * e1, axis=1, keepdims=True) * e1
    e2 = e2 / np.linalg.norm(e2, axis=1, keepdims=True)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def head_mic(
    top: np.ndarray,
    front: np.ndarray,
    side: np.ndarray,
    offset_m=MIC_OFFSET_M,
    *,
    up=(0.0, 1.0, 0.0),
    reference: int | str = "median",
) -> np.ndarray:
    """(n, 3) the headset mic on a head's markers: ``HeadFront`` + ``offset_m`` (forward, up, left).

    The directions are those of the head in its ``reference`` pose (a row, or ``"median"``:
    the median of each marker over the frames): ``up`` the world's up (Motive: +Y),
    forward the horizontal part of ``HeadFront − HeadTop``, left = up × forward. The offset
    is carried into :func:`head_frame` there and so follows the head rigidly from frame to
    frame (a nod moves the mic with the mouth).
    """
    top, front, side = (np.atleast_2d(np.asarray(a, float)) for a in (top, front, side))
    if reference == "median":
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = [np.nanmedian(m, axis=0) for m in (top, front, side)]
    else:
        ref = [m[int(reference)] for m in (top, front, side)]
    u = np.asarray(up, float) / np.linalg.norm(up)
    fwd = ref[1] - ref[0]
    fwd = fwd - np.dot(fwd, u) * u
    fwd /= np.linalg.norm(fwd)
    left = np.cross(u, fwd)
    world = np.asarray(offset_m, float) @ np.stack([fwd, u, left])
    local = head_frame(*ref)[0] @ world  # the offset's coordinates in the rigid frame
    return front + np.einsum("i,nij->nj", local, head_frame(top, front, side))
