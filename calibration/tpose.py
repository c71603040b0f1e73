"""The calibration take's T-pose: where it is, and the frame, floor and height it gives.

::

    rows = find_tpose(P, index, fps)          # the first still T-pose of >= 0.25 s (empty: none)
    frame = TPoseFrame.measure(P, index, rows)
    frame.height, frame.floor, frame.markers  # m; the T-pose marker positions in the T-pose frame

``P`` (n, M, 3) holds the markers in :data:`rig.devices.skeleton.MARKER_NAMES` order (NaN
where not seen) and ``index`` maps a marker name to its column.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skeleton_result import CalibrationError

__all__ = ["TPoseFrame", "find_tpose"]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def find_tpose(P: np.ndarray, idx: dict[str, int], fps: float) -> np.ndarray:
    """Rows of the first T-pose (arms out level, hands still) of at least 0.25 s; empty if there is none."""
    lw, rw = P[:, idx["LWristOut"]], P[:, idx["RWristOut"]]
    ls, rs = P[:, idx["LShoulderTop"]], P[:, idx["RShoulderTop"]]
    span = np.linalg.norm((lw - rw)[:, [0, 2]], axis=1)
    level = np.maximum(np.abs(lw[:, 1] - ls[:, 1]), np.abs(rw[:, 1] - rs[:, 1]))
    # the hands' speed over 0.1 s: from one frame to the next, the markers' noise alone (0.15 mm) reads as 5 cm/s
    k = max(1, int(round(0.05 * fps)))
    speed = np.zeros(len(P))
    hands = np.concatenate([lw, rw], axis=1)
    speed[k:-k] = np.linalg.norm(hands[2 * k :] - hands[: -2 * k], axis=1) * fps / (2 * k)
    good = np.isfinite(span) & np.isfinite(level)
    if not good.any():
        return np.zeros(0, np.int64)
    top = np.nanmax(span[good])
    cand = good & (span > 0.95 * top) & (level < 0.12) & (np.nan_to_num(speed, nan=0.0) < 0.08)
    # a wrist or shoulder marker occluded for a moment does not end the T-pose: frames that cannot be judged
    # (a marker missing) inside a run of T-pose frames belong to it
    runs = []
    for a, b in _runs(cand | ~good):
        inside = np.flatnonzero(cand[a:b])
        if inside.size:
            a, b = a + inside[0], a + inside[-1] + 1
            if cand[a:b].sum() >= max(5, int(0.25 * fps)):
                runs.append((a, b))
    if not runs:
        return np.zeros(0, np.int64)
    a, b = runs[0]
    return np.arange(a, b)


@dataclass
class TPoseFrame:
    """The T-pose frame: Y up, X from the right to the left waist markers (level), origin at the waist's centre.

    ``markers`` (M, 3) are the median T-pose marker positions in that frame (NaN for markers
    the T-pose never saw); ``floor`` is the world height of the floor under the feet, ``height``
    the participant's height (m), both estimated from the toe and head-top markers.
    """

    rows: np.ndarray  # the T-pose rows of the take
    origin: np.ndarray  # (3,) world position of the frame's origin
    floor: float
    height: float
    markers: np.ndarray  # (M, 3)

    @classmethod
    def measure(cls, P: np.ndarray, idx: dict[str, int], rows: np.ndarray) -> "TPoseFrame":
        """The frame of the T-pose ``rows``; :class:`CalibrationError` if the waist markers were not seen in it."""
        T = np.nanmedian(P[rows], axis=0)  # (M, 3), NaN for markers never seen in the T-pose
        waist = [idx[m] for m in ("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack")]
        left = np.nanmean(T[[waist[0], waist[2]]], axis=0) - np.nanmean(T[[waist[1], waist[3]]], axis=0)
        if not np.isfinite(left).all():
            raise CalibrationError(
                "the waist markers were not seen in the T-pose", "check the waist markers and redo the T-pose"
            )
        x = np.array([left[0], 0.0, left[2]])
        x /= np.linalg.norm(x)
        y = np.array([0.0, 1.0, 0.0])
        RT = np.stack([x, y, np.cross(x, y)], axis=1)  # columns: the skeleton axes in the world
        feet = [idx[m] for m in ("LToeOut", "LToeIn", "RToeOut", "RToeIn")]
        floor = np.nanmin(T[feet, 1]) - 0.015 if np.isfinite(T[feet, 1]).any() else 0.0
        head_top = T[idx["HeadTop"], 1]
        height = float(np.clip(head_top - floor - 0.012, 1.2, 2.2)) if np.isfinite(head_top) else 1.72
        origin = np.nanmean(T[waist], axis=0)
        return cls(rows, origin, floor, height, (T - origin) @ RT)
