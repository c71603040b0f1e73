"""Bone lengths and offsets of one participant from a calibration (T-pose + range-of-motion) take.

::

    from calibration.markers import dense_markers
    from calibration.skeleton import estimate_skeleton, CalibrationError

    traj = dense_markers(take_dir, "Performer1")
    try:
        cal = estimate_skeleton(traj)                  # strict: raises on anything it cannot stand behind
    except CalibrationError as exc:
        print(exc, "->", exc.what_to_redo)
    cal.bones["LFArm"].length_m, cal.bones["LFArm"].confidence
    cal.to_json()                                     # {"method", "bones": {...}, "missing": {...}, "problems": [...]}

What is estimated, in Motive's bone names (length of B = distance from B's parent's joint
to B's joint; ``offset_m`` that vector in the skeleton frame of the T-pose, where every
bone frame is parallel to the skeleton's: +Y up, +Z forward, +X the participant's left):
every bone of the 51-bone full-body + fingers skeleton. ``Hip`` is the hip height: the
vertical distance from the pelvis centre (midway between the hip joint centres) down to the
floor (Motive's ground plane, y = 0, where the balls of the feet stand) in the T-pose.
``LToe``/``RToe`` (ankle -> ball of the foot) are *not* estimated: the two toe markers lie
nearly along the toe joint's axis, so the ball joint is unobservable from them; they are in
``missing`` with that reason (:data:`UNOBSERVABLE`) and do not make the take fail. Tips (the head above the head joint, fingertips, toes) are not bones of the
model definition; :attr:`SkeletonCalibration.tips` gives the distance from the last joint to
the tip marker, a lower bound (the marker sits on the nail or the scalp, short of the tip).

Method (why not per-joint SCoRE + sphere fits): the suit leaves whole segments without
markers (``Ab``, ``Neck``, ``<S>Foot``, ``<S>Thumb1``) and most segments with only two
(one per phalanx on the glove), so most joints cannot be reached by a rigid fit of their
own segment's cluster. Instead the body is split into chains hanging from a segment that
*can* be fitted rigidly, and each chain is calibrated by **bundle adjustment** of a
kinematic model to the markers over a few hundred frames spread over the take:

1. T-pose (found automatically, or ``tpose_frames``): its median marker positions give the
   cluster templates of the pelvis (4 waist markers) and the thorax (4 back/chest markers)
   in the T-pose frame (Y up, X from the right to the left waist markers, level).
2. Per frame, the pelvis and thorax poses by weighted Kabsch (SVD) on their visible
   markers (>= 3).
3. Chains, each a tiny forward-kinematics model with unknown joint offsets, unknown marker
   offsets (each marker in its segment's frame), unknown hinge axes and per-frame joint
   rotations: spine + head (``Ab Chest Neck Head`` from the pelvis), each leg
   (``Thigh Shin Foot Toe`` from the pelvis), each arm (``Shoulder UArm FArm Hand`` from
   the thorax) and each hand with its five fingers as one tree (``Hand`` and 3 bones per
   finger, from the arm's solved forearm frame, in frames chosen to cover the fingers'
   poses: the two hand markers alone would leave the hand's rotation, and so every
   knuckle, off by as much as the markers' noise). Ball joints
   have 3 rotational DoF; the finger/thumb IP joints (and the thumb MCP) and the toes are
   hinges about an estimated axis: with one marker per phalanx a ball joint there would
   leave the phalanx lengths unobservable, and anatomically they are hinges.
   Solved by Levenberg-Marquardt with the Schur complement (per-frame blocks eliminated),
   the per-marker residuals reweighted each iteration (Cauchy, so swaps and ghost markers
   lose their pull), missing markers simply absent (dropout robustness: a frame is used
   by whatever it shows; a finger counts in a frame only with all three of its markers).
   A finger's two hinges reach the same tip bent either way, so once the geometry has
   settled every frame is also tried the other way (and badly fitting ones from a grid of
   angles), finger by finger, and the fit repeated. The T-pose frames carry a weak prior "every local rotation is
   zero", which fixes the frames of hidden segments (and the offsets' directions) without
   biasing any length; offsets have a weak anthropometric prior (3 cm), only felt along
   directions the data leave undetermined: a joint that did not move.
4. Lengths = |offset|; the standard error of each length from the Gauss-Newton covariance
   (residual scale from the fit). ``confidence = 1 / (1 + (se / 1 mm)^2)``, scaled down when
   fewer than 150 frames saw the bone's markers.

Every joint's range of motion is measured from the solved rotations; a joint that moved
less than 8 deg (or whose length's standard error exceeds 1.5 mm), or a length outside
anatomical bounds, makes the bone "missing" with the reason, and (default ``strict=True``)
a :class:`CalibrationError` telling the operator what to redo. Participant out of view or a
hand never seen fail early, before any fitting. A 60 s take of one participant takes a
few seconds.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from .markers import BONE_NAMES, FINGERS, GLOVE_MARKERS, MARKER_SEGMENT, PARENT, SUIT_MARKERS, MarkerTrajectories

log = logging.getLogger(__name__)

__all__ = ["CalibrationError", "BoneEstimate", "SkeletonCalibration", "estimate_skeleton", "METHOD"]

METHOD = "chain bundle adjustment (Kabsch pelvis/thorax, LM + Schur, Cauchy IRLS, T-pose gauge)"

_SIGMA = 0.0005  # nominal marker residual (m) the residuals are scaled by
_TPOSE_ROT_SIGMA = 0.05  # rad: how firmly the T-pose frames hold the rotations at zero
_OFFSET_PRIOR_SIGMA = 0.03  # m
#: m: where along its own axis a hinge joint sits no marker can tell (any point of the axis turns the same way), and
#: a length's standard error that counted the 3 cm of _OFFSET_PRIOR_SIGMA there would be millimetres of a slanted
#: finger's offset wandering on no evidence; anatomically the joint lies on the finger's line, within about half a
#: finger's width, which is what the prior says
_ALONG_AXIS_SIGMA = 0.005
_MIN_RANGE_DEG = 3.0
_MAX_SE_M = 0.003
#: Bones this marker layout cannot locate: the two toe markers lie nearly along the toe joint's
#: axis, so the ball of the foot (the Toe joint) is not observable from them.
UNOBSERVABLE = {s + "Toe": "the two toe markers lie almost along the toe joint's axis: the ball of the foot cannot be located from them" for s in "LR"}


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
    length_m: float
    offset_m: np.ndarray  # (3,) in the T-pose skeleton frame
    confidence: float
    frames_used: int
    method: str
    se_m: float = 0.0
    range_deg: float | None = None  # motion of the bone's own joint over the take (largest principal std)

    def to_json(self) -> dict:
        return {"length_m": float(self.length_m), "offset_m": [float(v) for v in self.offset_m], "confidence": float(self.confidence),
                "frames_used": int(self.frames_used), "method": self.method, "se_m": float(self.se_m),
                "range_deg": None if self.range_deg is None else float(self.range_deg)}  # fmt: skip


@dataclass
class SkeletonCalibration:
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
        return {"method": self.method, "bones": {b: e.to_json() for b, e in self.bones.items()}, "missing": dict(self.missing),
                "problems": list(self.problems), "tips": {k: float(v) for k, v in self.tips.items()}, "height_m": float(self.height_m)}  # fmt: skip


# --------------------------------------------------------------------------- anthropometric prior

#: T-pose offsets as fractions of body height (Winter's segment proportions), left side;
#: only to start the fits and to hold directions the data leave free.
_PRIOR = {
    "Ab": (0.0, 0.045, 0.0), "Chest": (0.0, 0.120, 0.0), "Neck": (0.0, 0.122, 0.008), "Head": (0.0, 0.085, 0.006),
    "LShoulder": (0.020, 0.105, -0.003), "LUArm": (0.070, 0.0, 0.0), "LFArm": (0.180, 0.0, 0.0), "LHand": (0.146, 0.0, 0.0),
    "LThigh": (0.053, 0.0, 0.0), "LShin": (0.0, -0.245, 0.0), "LFoot": (0.0, -0.246, 0.0), "LToe": (0.0, -0.039, 0.078),
    "LThumb1": (0.014, -0.007, 0.014), "LIndex1": (0.052, 0.0, 0.013), "LMiddle1": (0.054, 0.0, 0.004),
    "LRing1": (0.051, -0.001, -0.006), "LPinky1": (0.046, -0.002, -0.015),
}  # fmt: skip
_PHALANX = {"Thumb": (0.0257, 0.0183), "Index": (0.0245, 0.0143), "Middle": (0.0274, 0.0166), "Ring": (0.0257, 0.0160),
            "Pinky": (0.0200, 0.0114)}  # fmt: skip
_THUMB_DIR = np.array([0.55, -0.20, 0.81]) / np.linalg.norm([0.55, -0.20, 0.81])
_FINGER_DIR = {"Thumb": _THUMB_DIR, "Index": np.array([np.cos(0.07), 0, np.sin(0.07)]), "Middle": np.array([1.0, 0, 0]),
               "Ring": np.array([np.cos(-0.06), 0, np.sin(-0.06)]), "Pinky": np.array([np.cos(-0.14), 0, np.sin(-0.14)])}  # fmt: skip
_HIP_HEIGHT = 0.53  # fraction of height


def _prior_offset(bone: str, height: float) -> np.ndarray:
    side = bone[0] if bone[0] in "LR" and bone[1].isupper() else ""
    left = "L" + bone[1:] if side == "R" else bone
    if left in _PRIOR:
        v = np.array(_PRIOR[left], float)
    else:  # a finger's second or third bone
        finger, j = left[1:-1], int(left[-1])
        v = _FINGER_DIR[finger] * _PHALANX[finger][j - 2]
    if side == "R":
        v = v * np.array([-1.0, 1.0, 1.0])
    return v * height


def _bounds(bone: str, height: float) -> tuple[float, float]:
    """Anatomically plausible lengths: 0.6x .. 1.5x the prior (in height), plus a few mm of slack for the tiny bones."""
    n = float(np.linalg.norm(_prior_offset(bone, height)))
    return 0.6 * n - 0.004, 1.5 * n + 0.004


_SIDE_WORD = {"L": "left", "R": "right"}
_JOINT = {"Ab": "lower back", "Chest": "mid back", "Neck": "base of the neck", "Head": "neck (head nod/turn)",
          "Shoulder": "shoulder girdle (shrug)", "UArm": "shoulder", "FArm": "elbow", "Hand": "wrist", "Thigh": "hip",
          "Shin": "knee", "Foot": "ankle", "Toe": "toes"}  # fmt: skip


def joint_name(bone: str) -> str:
    """What an operator calls the joint at the start of ``bone`` ("left knee" for LShin)."""
    side = bone[0] if bone[0] in "LR" and bone[1:2].isupper() else ""
    rest = bone[1:] if side else bone
    words = _SIDE_WORD.get(side, "")
    if rest in _JOINT:
        return f"{words} {_JOINT[rest]}".strip()
    finger, j = rest[:-1], int(rest[-1])
    part = {"Thumb": ("base (CMC)", "knuckle (MCP)", "end joint (IP)")}.get(finger, ("knuckle (MCP)", "middle joint (PIP)", "end joint (DIP)"))
    return f"{words} {finger.lower()} {part[j - 1]}"


# --------------------------------------------------------------------------- small geometry


def _skew(v: np.ndarray) -> np.ndarray:
    o = np.zeros(v.shape[:-1] + (3, 3))
    o[..., 0, 1], o[..., 0, 2], o[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    o[..., 1, 0], o[..., 2, 0], o[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return o


def _exp(v: np.ndarray) -> np.ndarray:
    """Rotation matrices from rotation vectors (..., 3) -> (..., 3, 3)."""
    th2 = np.einsum("...i,...i->...", v, v)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    K = _skew(v)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))


def _kabsch(model: np.ndarray, obs: np.ndarray, w: np.ndarray, about_origin: bool = False):
    """Batched weighted rigid fit obs ~ R model + t: model (N, K, 3) or (K, 3), obs (N, K, 3), w (N, K). Returns R, t."""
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


# --------------------------------------------------------------------------- chains


def _disjoint_groups(items: list[int], touches) -> list[list[int]]:
    """Greedy colouring: groups of ``items`` whose ``touches(item)`` (bool masks) do not overlap."""
    groups: list[tuple[list[int], np.ndarray]] = []
    for j in items:
        m = touches(j)
        for members, used in groups:
            if not (used & m).any():
                members.append(j)
                used |= m
                break
        else:
            groups.append(([j], m.copy()))
    return [members for members, _ in groups]


class _Chain:
    """A kinematic chain hanging from a known per-frame root frame, with its markers."""

    def __init__(self, name: str, bones: list[str], kinds: list[str], markers: list[str]):
        self.name = name
        self.bones = bones
        self.kinds = kinds
        self.parent = [bones.index(PARENT[b]) if PARENT[b] in bones else -1 for b in bones]
        self.markers = markers
        self.marker_bone = np.array([bones.index(MARKER_SEGMENT[m]) for m in markers])
        self.pslice = []
        at = 0
        for k in kinds:
            n = 3 if k == "ball" else 1
            self.pslice.append(slice(at, at + n))
            at += n
        self.np = at
        self.hinges = [i for i, k in enumerate(kinds) if k == "hinge"]
        B, H, M = len(bones), len(self.hinges), len(markers)
        self.g_off = np.arange(3 * B).reshape(B, 3)
        self.g_axis = 3 * B + np.arange(3 * H).reshape(H, 3) if H else np.zeros((0, 3), int)
        self.g_mark = 3 * B + 3 * H + np.arange(3 * M).reshape(M, 3)
        self.ng = 3 * (B + H + M)
        # which markers each bone moves (its subtree's): in a tree (the hand and its fingers) the axes of
        # different fingers touch disjoint markers and share one finite-difference evaluation
        self.moves = np.zeros((B, M), bool)
        for k, b in enumerate(self.marker_bone):
            i = int(b)
            while i >= 0:
                self.moves[i, k] = True
                i = self.parent[i]
        # the markers a bone carries, as a slice where they are contiguous (the fingers' are): cheaper to index
        self.carried = []
        for i in range(B):
            ks = np.flatnonzero(self.moves[i])
            contiguous = ks.size > 0 and ks[-1] - ks[0] + 1 == ks.size
            self.carried.append(slice(ks[0], ks[-1] + 1) if contiguous else ks)
        self.axis_groups = _disjoint_groups(list(range(H)), lambda k: self.moves[self.hinges[k]])
        # the globals that move each marker: its own offset, the joints from the root, the hinge axes on the way;
        # and the per-frame parameters that do (its bone's and the ancestors')
        self.marker_hinges = [[h for h in range(H) if self.moves[self.hinges[h], k]] for k in range(M)]
        params = [np.arange(sl.start, sl.stop) for sl in self.pslice]
        self.p_cols = [np.concatenate([params[i] for i in range(B) if self.moves[i, k]]) for k in range(M)]
        self.g_cols = []
        for k in range(M):
            cols, i = [self.g_mark[k]], int(self.marker_bone[k])
            while i >= 0:
                cols.append(self.g_off[i])
                i = self.parent[i]
            self.g_cols.append(np.concatenate(cols + [self.g_axis[h] for h in self.marker_hinges[k]]))
        # branches: the subtrees of a tree's fork (the fingers of the hand), re-seated frame by frame on their own
        # (a finger in a wrong basin is a small part of its frame's error); a plain chain is one branch
        heads = [j for j in range(B) if self.parent[j] >= 0 and self.parent.count(self.parent[j]) > 1] or [0]
        self.branches = []
        for j in heads:
            bones_in = [i for i in range(B) if self._descends(i, j)]
            hinge_params = [self.pslice[i].start for i in bones_in if kinds[i] == "hinge"]
            self.branches.append((np.concatenate([params[i] for i in bones_in]), self.moves[j], hinge_params))

    def _descends(self, i: int, j: int) -> bool:
        while i >= 0 and i != j:
            i = self.parent[i]
        return i == j

    def local_one(self, i: int, P: np.ndarray, G: np.ndarray) -> np.ndarray:
        """Bone ``i``'s local rotations (N, 3, 3)."""
        if self.kinds[i] == "ball":
            return _exp(P[:, self.pslice[i]])
        a = G[self.g_axis[self.hinges.index(i)]]
        K = _skew(a / np.linalg.norm(a))
        th = P[:, self.pslice[i].start][:, None, None]
        return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)  # Rodrigues about the fixed axis

    def local(self, P: np.ndarray, G: np.ndarray) -> list[np.ndarray]:
        return [self.local_one(i, P, G) for i in range(len(self.bones))]

    def frames(self, R0, p0, P, G):
        """World rotations (N, B, 3, 3) and joint positions (N, B, 3)."""
        loc = self.local(P, G)
        Rw, pw = [], []
        for i in range(len(self.bones)):
            pi = self.parent[i]
            Rp, pp = (R0, p0) if pi < 0 else (Rw[pi], pw[pi])
            pw.append(pp + Rp @ G[self.g_off[i]])
            Rw.append(Rp @ loc[i])
        return np.stack(Rw, axis=1), np.stack(pw, axis=1)

    def predict(self, R0, p0, P, G) -> np.ndarray:
        Rw, pw = self.frames(R0, p0, P, G)
        mo = G[self.g_mark]  # (M, 3)
        return pw[:, self.marker_bone] + (Rw[:, self.marker_bone] @ mo[None, :, :, None])[..., 0]


@dataclass
class _ChainFit:
    chain: _Chain
    G: np.ndarray
    P: np.ndarray
    cov: np.ndarray
    frames: np.ndarray  # trajectory rows used
    rom: np.ndarray  # bool over `frames`: not a T-pose frame
    Rw: np.ndarray
    pw: np.ndarray
    rms_m: float
    seen: np.ndarray  # (N, M) markers used


def _fit_chain(chain: _Chain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations=30, restarts=2) -> tuple:
    """Bundle adjustment, then (``restarts`` times) the frames re-seated from the refined geometry (see :func:`_reseat`;
    the first time every frame is also tried the other way along the two-hinge ambiguity)."""
    P, G, cov, rms = _fit_chain_once(chain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations)
    for attempt in range(restarts):
        Pn = _reseat(chain, R0, p0, obs, seen, P, G, tpose, swaps=attempt == 0)
        if Pn is None:
            break  # every frame sits in its basin
        P, G, cov, rms = _fit_chain_once(chain, R0, p0, obs, seen, Pn, G0, Gprior_sigma, tpose, iterations, G_start=G)
    return P, G, cov, rms


#: Start angles (rad) for the hinges of a branch that fits badly: two hinges in a row (a finger's middle and end
#: joints) reach the same tip bent either way, and from one start a frame can settle in the wrong one.
_HINGE_STARTS = (-1.4, -0.7, 0.0, 0.7, 1.4)
#: Steps (rad) along that ambiguity, tried in every frame: the first hinge by d, the second by -2 d. A frame can sit
#: there with a small error once the geometry has bent to suit it, so the error alone does not find them all.
_HINGE_SWAPS = (-0.6, -0.3, 0.3, 0.6)


def _reseat(chain: _Chain, R0, p0, obs, seen, P, G, tpose, swaps=True):
    """New per-frame rotations, or None if no frame fits better: every frame re-initialised from the refined geometry
    and (``swaps``) moved along the two-hinge ambiguity, the frames whose branch fits badly (mean marker error above
    4x the median) also started from a grid of hinge angles (:func:`_hinge_starts`); per frame and branch the best
    fit is kept."""
    obs0 = np.where(seen[..., None], obs, 0.0)
    counts = np.stack([np.maximum(seen[:, m].sum(axis=1), 1) for _, m, _ in chain.branches], axis=1)

    def branch_errors(rows, P):
        """(rows, branches): the sum of each branch's marker errors."""
        e = np.where(seen[rows], np.linalg.norm(chain.predict(R0[rows], p0[rows], P, G) - obs0[rows], axis=-1), 0)
        return np.stack([e[:, m].sum(axis=1) for _, m, _ in chain.branches], axis=1)

    every = np.arange(P.shape[0])
    now = branch_errors(every, P)
    mean = now / counts
    bad = mean > max(0.0005, 4 * np.median(mean[mean > 0])) if (mean > 0).any() else np.zeros_like(mean, bool)
    swaps = swaps and any(len(h) >= 2 for _, _, h in chain.branches)
    if not (bad.any() or swaps):
        return None  # every frame sits in its basin
    Pi, _ = _refine_frames(chain, R0, p0, obs0, seen, _init_rotations(chain, R0, p0, obs, seen, G, tpose), G, tpose)
    best, err = Pi, branch_errors(every, Pi)
    starts = [(every, _hinge_starts(chain, P, every, swap=True))] if swaps else []
    bad_rows = np.flatnonzero(bad.any(axis=1))
    starts.append((bad_rows, _hinge_starts(chain, P, bad_rows, swap=False)))
    for rows, Ps in starts:
        if not Ps.size:
            continue
        take = np.tile(rows, Ps.shape[0])
        # a few iterations tell the basins apart; the bundle adjustment that follows polishes the winners
        Pr, _ = _refine_frames(chain, R0[take], p0[take], obs0[take], seen[take], Ps.reshape(-1, chain.np), G, tpose[take],
                               iterations=4)  # fmt: skip
        ec = branch_errors(take, Pr).reshape(Ps.shape[0], rows.size, -1)
        Pr = Pr.reshape(Ps.shape)
        k = np.argmin(ec, axis=0)  # per frame and branch, the best start
        for b, (params, _, _) in enumerate(chain.branches):
            win = np.flatnonzero(ec[k[:, b], np.arange(rows.size), b] < err[rows, b])
            best[np.ix_(rows[win], params)] = Pr[k[win, b], win][:, params]
            err[rows[win], b] = ec[k[win, b], win, b]
    Pn = P.copy()
    changed = False
    for b, (params, _, _) in enumerate(chain.branches):
        better = np.flatnonzero(err[:, b] < now[:, b] - 1e-4)
        Pn[np.ix_(better, params)] = best[np.ix_(better, params)]
        changed |= better.size > 0
    return Pn if changed else None


def _hinge_starts(chain: _Chain, P, rows, swap: bool) -> np.ndarray:
    """(C, rows, np): ``P[rows]`` with every branch's first two hinges moved along their ambiguity (``swap``: the first
    by d, the second by -2 d, d in :data:`_HINGE_SWAPS`), or with all its hinges set to every combination of
    :data:`_HINGE_STARTS`. Empty if no branch has the hinges for it."""
    n_h = max(len(h) for _, _, h in chain.branches)
    if not rows.size or n_h < (2 if swap else 1):
        return np.zeros((0, rows.size, chain.np))
    if swap:
        steps = np.array(_HINGE_SWAPS)[:, None]
        Ps = np.repeat(P[rows][None], len(_HINGE_SWAPS), axis=0)
        for _, _, h in chain.branches:
            if len(h) >= 2:
                Ps[:, :, h[0]] += steps
                Ps[:, :, h[1]] -= 2 * steps
        return Ps
    combos = np.array(np.meshgrid(*[_HINGE_STARTS] * n_h, indexing="ij")).reshape(n_h, -1).T  # (C, n_h)
    Ps = np.repeat(P[rows][None], len(combos), axis=0)
    for _, _, h in chain.branches:
        Ps[:, :, h] = combos[:, None, : len(h)]
    return Ps


def _refine_frames(chain: _Chain, R0, p0, obs0, seen, P, G, tpose, iterations=8):
    """Gauss-Newton on the per-frame rotations only (the geometry fixed), frame by frame in one batch."""
    N = P.shape[0]
    lam = np.full(N, 1e-3)
    wp = np.where(tpose, 1.0 / _TPOSE_ROT_SIGMA**2, 0.0)

    def res(P):
        return np.where(seen[..., None], (chain.predict(R0, p0, P, G) - obs0) / _SIGMA, 0.0).reshape(N, -1)

    r = res(P)
    c = (r * r).sum(axis=1) + wp * (P * P).sum(axis=1)
    for _ in range(iterations):
        J = np.where(seen[..., None, None], _frame_jacobian(chain, R0, p0, P, G), 0.0).reshape(N, -1, chain.np)
        A = np.swapaxes(J, 1, 2) @ J + wp[:, None, None] * np.eye(chain.np)
        g = (np.swapaxes(J, 1, 2) @ r[..., None])[..., 0] + wp[:, None] * P
        A = A + (lam[:, None] * np.einsum("nii->ni", A) + 1e-9)[..., None] * np.eye(chain.np)
        Pn = P - np.linalg.solve(A, g[..., None])[..., 0]
        rn = res(Pn)
        cn = (rn * rn).sum(axis=1) + wp * (Pn * Pn).sum(axis=1)
        ok = cn < c
        P = np.where(ok[:, None], Pn, P)
        r = np.where(ok[:, None], rn, r)
        c = np.where(ok, cn, c)
        lam = np.where(ok, lam / 3, lam * 5)
    return P, c


def _fit_chain_once(chain: _Chain, R0, p0, obs, seen, P0, G0, Gprior_sigma, tpose, iterations=30, G_start=None) -> tuple:
    """Levenberg-Marquardt with Schur complement and Cauchy reweighting. obs (N, M, 3), seen (N, M); the globals' priors
    are centred on G0, the search starts from ``G_start`` (default G0)."""
    N, M = seen.shape
    obs0 = np.where(seen[..., None], obs, 0.0)
    P, G = P0.copy(), (G0 if G_start is None else G_start).copy()
    wprior_g = np.where(np.isfinite(Gprior_sigma), 1.0 / np.where(np.isfinite(Gprior_sigma), Gprior_sigma, 1.0) ** 2, 0.0)
    wprior_p = np.where(tpose, 1.0 / _TPOSE_ROT_SIGMA**2, 0.0)  # (N,)

    def residual(P, G):
        return (chain.predict(R0, p0, P, G) - obs0) / _SIGMA  # (N, M, 3)

    def cost(r, w, P, G):
        prior = (wprior_g * (G - G0) ** 2).sum() + (_along_axis(chain, G, G0)[0] ** 2).sum()
        return float((w[..., None] * r * r).sum() + (wprior_p[:, None] * P * P).sum() + prior)

    def weights(r):
        e = np.linalg.norm(r, axis=-1) * _SIGMA
        med = np.median(e[seen]) if seen.any() else 0.0
        c = max(0.002, 4.0 * med)
        return np.where(seen, 1.0 / (1.0 + (e / c) ** 2), 0.0)

    mu = 1e-3
    r = residual(P, G)
    w = weights(r)
    current = cost(r, w, P, G)
    h = 1e-6
    for it in range(iterations):
        JP = _frame_jacobian(chain, R0, p0, P, G)
        JG = _jac_globals(chain, R0, p0, P, G, r, residual, h)
        A, Bm, C, gP, gG = _normal_equations(chain, JP, JG, w, r)
        ra, Ja = _along_axis(chain, G, G0)
        A += wprior_p[:, None, None] * np.eye(chain.np)
        C += np.diag(wprior_g) + Ja.T @ Ja
        gP += wprior_p[:, None] * P
        gG += wprior_g * (G - G0) + Ja.T @ ra
        improved = False
        for _ in range(8):
            Ad = A + (mu * np.einsum("nii->ni", A) + 1e-9)[..., None] * np.eye(chain.np)
            Cd = C + np.diag(mu * np.diag(C) + 1e-9)
            Ai = np.linalg.inv(Ad)  # small damped blocks: the inverse times B is cheaper than a solve with many columns
            AiB = Ai @ Bm
            Aig = (Ai @ gP[..., None])[..., 0]
            S = Cd - np.tensordot(Bm, AiB, axes=([0, 1], [0, 1]))
            rhs = -gG + np.tensordot(Bm, Aig, axes=([0, 1], [0, 1]))
            dG = np.linalg.lstsq(S, rhs, rcond=1e-12)[0]
            dP = -(Aig + AiB @ dG)
            Pn, Gn = P + dP, G + dG
            for k in range(len(chain.hinges)):  # the axes are directions: keep them unit
                Gn[chain.g_axis[k]] /= np.linalg.norm(Gn[chain.g_axis[k]])
            rn = residual(Pn, Gn)
            new = cost(rn, w, Pn, Gn)
            if new < current:
                P, G, r = Pn, Gn, rn
                mu = max(mu / 3, 1e-7)
                improved = True
                break
            mu *= 4
        w = weights(r)
        prev, current = current, cost(r, w, P, G)
        log.debug("%s it %d cost %.6g mu %.2g", chain.name, it, current, mu)
        if not improved or (it > 5 and abs(prev - current) < 1e-4 * max(prev, 1.0)):
            break
    # covariance of the globals: Schur complement without damping, scaled by the residual variance
    n_obs = 3 * int(w.sum())
    dof = max(n_obs - chain.np * N - chain.ng, 1)
    s2 = float((w[..., None] * r * r).sum()) / dof
    A0 = A + 1e-9 * np.eye(chain.np)
    S0 = C - np.tensordot(Bm, np.linalg.solve(A0, Bm), axes=([0, 1], [0, 1]))
    cov = np.linalg.pinv(S0, rcond=1e-14) * s2
    e = np.linalg.norm(r, axis=-1) * _SIGMA
    rms = float(np.sqrt((e[seen] ** 2).mean())) if seen.any() else float("nan")
    return P, G, cov, rms


def _along_axis(chain: _Chain, G, G0):
    """The prior on every hinge joint's place along its own axis (:data:`_ALONG_AXIS_SIGMA`): residuals (H,) and
    their Jacobian (H, ng)."""
    H = len(chain.hinges)
    r, J = np.zeros(H), np.zeros((H, chain.ng))
    for k, i in enumerate(chain.hinges):
        a = G[chain.g_axis[k]]
        n = np.linalg.norm(a)
        u, d = a / n, G[chain.g_off[i]] - G0[chain.g_off[i]]
        r[k] = u @ d / _ALONG_AXIS_SIGMA
        J[k, chain.g_off[i]] = u / _ALONG_AXIS_SIGMA
        J[k, chain.g_axis[k]] = (d - u * (u @ d)) / (n * _ALONG_AXIS_SIGMA)
    return r, J


def _jac_globals(chain: _Chain, R0, p0, P, G, r, residual, h) -> list[np.ndarray]:
    """d residual / d globals, marker by marker over the globals that move it (``chain.g_cols[k]``): (N, 3, len)
    each; analytic for the offsets and marker offsets (linear), numeric for the hinge axes."""
    Rw, _ = chain.frames(R0, p0, P, G)
    d_axis = {}
    for group in chain.axis_groups:  # axes of different fingers move disjoint markers: one evaluation for all
        for c in range(3):
            Gj = G.copy()
            Gj[[chain.g_axis[k][c] for k in group]] += h
            d = (residual(P, Gj) - r) / h
            for k in group:
                d_axis[k, c] = d
    out = []
    for k in range(r.shape[1]):
        i = int(chain.marker_bone[k])
        rot = [Rw[:, i]]  # the marker offset, then every joint on the way from the root: R_parent(i) o_i
        while i >= 0:
            rot.append(R0 if chain.parent[i] < 0 else Rw[:, chain.parent[i]])
            i = chain.parent[i]
        axes = [np.stack([d_axis[a, c][:, k] for c in range(3)], axis=-1) for a in chain.marker_hinges[k]]
        out.append(np.concatenate([np.concatenate(rot, axis=-1) / _SIGMA] + axes, axis=-1))
    return out


def _normal_equations(chain: _Chain, JP, JG, w, r):
    """The Gauss-Newton blocks: per-frame A (N, np, np), coupling B (N, np, ng), global C (ng, ng) and the gradients."""
    N = r.shape[0]
    JPw = JP * w[..., None, None]
    JPt = np.swapaxes(JPw.reshape(N, -1, chain.np), 1, 2)
    A = JPt @ JP.reshape(N, -1, chain.np)
    gP = (JPt @ r.reshape(N, -1, 1))[..., 0]
    B = np.zeros((N, chain.np, chain.ng))
    C = np.zeros((chain.ng, chain.ng))
    gG = np.zeros(chain.ng)
    for k, (cols, pc, Jk) in enumerate(zip(chain.g_cols, chain.p_cols, JG)):  # a marker touches only its own parameters
        Jw = (Jk * w[:, k, None, None]).reshape(-1, cols.size)
        C[np.ix_(cols, cols)] += Jw.T @ Jk.reshape(-1, cols.size)
        gG[cols] += Jw.T @ r[:, k].reshape(-1)
        B[:, pc[:, None], cols[None, :]] += np.swapaxes(JPw[:, k][..., pc], 1, 2) @ Jk
    return A, B, C, gP, gG


def _right_jacobian(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3): exp(v + d) = exp(v) exp(J d) for small d."""
    th2 = np.einsum("ni,ni->n", v, v)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / (ths * ths))
    b = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / (ths * ths * ths))
    K = _skew(v)
    return np.eye(3) - a[:, None, None] * K + b[:, None, None] * (K @ K)


def _frame_jacobian(chain: _Chain, R0, p0, P, G) -> np.ndarray:
    """d residual (N, M, 3) / d per-frame parameters, analytic: turning bone i by w (in its frame) moves every marker
    it carries by (R_i w) x (x - joint_i)."""
    Rw, pw = chain.frames(R0, p0, P, G)
    mo = G[chain.g_mark]
    x = pw[:, chain.marker_bone] + (Rw[:, chain.marker_bone] @ mo[None, :, :, None])[..., 0]
    J = np.zeros(x.shape + (chain.np,))
    for i, kind in enumerate(chain.kinds):
        m = chain.carried[i]
        arm = x[:, m] - pw[:, i, None]
        j0 = chain.pslice[i].start
        if kind == "hinge":
            a = G[chain.g_axis[chain.hinges.index(i)]]
            W = (Rw[:, i] @ (a / (np.linalg.norm(a) * _SIGMA)))[..., None]  # (N, 3, 1)
        else:
            W = Rw[:, i] @ (_right_jacobian(P[:, chain.pslice[i]]) / _SIGMA)
        for c in range(W.shape[-1]):
            J[..., j0 + c][:, m] = np.cross(W[:, None, :, c], arm)
    return J


def _init_rotations(chain: _Chain, R0, p0, obs, seen, G, tpose) -> np.ndarray:
    """Per-frame rotations from the markers, bone by bone: a rigid fit of each bone's (and its descendants') markers about its joint."""
    N = R0.shape[0]
    P = np.zeros((N, chain.np))
    B = len(chain.bones)
    rest = np.zeros((B, 3))  # joint positions at rest, in the chain root frame
    for i in range(B):
        rest[i] = (0 if chain.parent[i] < 0 else rest[chain.parent[i]]) + G[chain.g_off[i]]
    mo = G[chain.g_mark]
    rest_m = rest[chain.marker_bone] + mo
    depth_of = {}
    for i in range(B):
        depth_of[i] = 0 if chain.parent[i] < 0 else depth_of[chain.parent[i]] + 1

    def descends(m_bone, i):
        j = m_bone
        steps = 0
        while j >= 0:
            if j == i:
                return steps
            j = chain.parent[j]
            steps += 1
        return -1

    Rw, pw = [None] * B, [None] * B
    for i in range(B):
        pi = chain.parent[i]
        Rp, pp = (R0, p0) if pi < 0 else (Rw[pi], pw[pi])
        joint = pp + Rp @ G[chain.g_off[i]]
        wts = np.array([[0.0, 1.0, 0.3, 0.1, 0.05][min(descends(int(mb), i) + 1, 4)] if descends(int(mb), i) >= 0 else 0.0
                        for mb in chain.marker_bone])  # fmt: skip
        model = rest_m - rest[i]
        w = seen * wts[None, :]
        ok = (w > 0).sum(axis=1) >= 1
        Rb = Rp.copy()
        if ok.any():
            # rotate the rest model (in the parent's frame) onto the observations, about the joint
            obs_local = np.nan_to_num(np.einsum("nji,nmj->nmi", Rp, obs - joint[:, None]))
            if chain.kinds[i] == "hinge":
                # the best angle about the axis in closed form (a full rotation projected on the axis can be far off)
                a = G[chain.g_axis[chain.hinges.index(i)]]
                a = a / np.linalg.norm(a)
                mp = model - np.outer(model @ a, a)
                op = obs_local - (obs_local @ a)[..., None] * a
                sin_part = (w * np.einsum("mi,nmi->nm", np.cross(a, mp), op)).sum(axis=1)
                th = np.arctan2(sin_part, (w * np.einsum("mi,nmi->nm", mp, op)).sum(axis=1))
                th[~ok | tpose] = 0.0
                P[:, chain.pslice[i]] = th[:, None]
                Rl = _exp(th[:, None] * a)
            else:
                Rl, _ = _kabsch(model, obs_local, w, about_origin=True)
                loc = _log(Rl)
                loc[~ok] = 0.0
                loc[tpose] = 0.0
                # one-marker Kabsch is ill-posed about the marker's own ray: keep the smallest rotation
                P[:, chain.pslice[i]] = loc
                Rl = _exp(loc)
            Rb = Rp @ Rl
        Rw[i], pw[i] = Rb, joint
    return P


# --------------------------------------------------------------------------- the estimate


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _find_tpose(P: np.ndarray, idx: dict[str, int], fps: float) -> np.ndarray:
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


def estimate_skeleton(trajectories: MarkerTrajectories, *, tpose_frames=None, strict: bool = True, max_frames: int = 200,
                      fps: float | None = None) -> SkeletonCalibration:  # fmt: skip
    """Bone lengths and offsets of one participant from a T-pose + range-of-motion take (see the module docstring).

    ``tpose_frames``: rows of ``trajectories`` in the T-pose (default: found, the first still
    T-pose of >= 0.25 s). ``strict`` (default): raise :class:`CalibrationError` if any bone
    cannot be estimated or is implausible; otherwise return what could be estimated, with
    ``missing`` and ``problems`` saying what could not. Out of view and a missing hand always raise.
    """
    names = trajectories.names
    pos = trajectories.positions
    n = pos.shape[0]
    fps = fps or trajectories.fps or 90.0
    idx = {name: names.index(name) for name in SUIT_MARKERS + GLOVE_MARKERS if name in names}
    lacking = [m for m in SUIT_MARKERS + GLOVE_MARKERS if m not in idx]
    if len(lacking) > 20:
        raise CalibrationError(f"the marker set of {trajectories.asset or 'the performer'} lacks {len(lacking)} of the suit and glove markers "
                               f"({', '.join(lacking[:6])}, ...): it is not the Baseline + gloves layout",
                               "load the Baseline 37 + gloves marker set for the participant in Motive and redo the take")  # fmt: skip
    P = np.full((n, len(SUIT_MARKERS) + len(GLOVE_MARKERS), 3), np.nan)
    order = SUIT_MARKERS + GLOVE_MARKERS
    for j, m in enumerate(order):
        if m in idx:
            P[:, j] = pos[:, idx[m]]
    idx = {m: j for j, m in enumerate(order)}
    seen = np.isfinite(P).all(axis=-1)
    suit = np.array([idx[m] for m in SUIT_MARKERS])
    in_view = seen[:, suit].mean(axis=1) >= 0.5
    if in_view.sum() < max(int(5 * fps), 30):
        raise CalibrationError(f"the participant was in view in only {int(in_view.sum())} frames ({in_view.sum() / fps:.1f} s) of {n}: "
                               "too few to calibrate", "make sure the participant stands inside the capture volume with the suit "
                               "markers visible, then redo the T-pose and the range-of-motion take")  # fmt: skip
    for s in "LR":
        glove = np.array([idx[m] for m in GLOVE_MARKERS if m.startswith(s)])
        frac = seen[:, glove].any(axis=1).mean()
        if frac < 0.02:
            hand = _SIDE_WORD[s]
            raise CalibrationError(f"the {hand} hand's glove markers were never seen" if frac == 0 else
                                   f"the {hand} hand's glove markers were seen in only {frac:.1%} of the frames",
                                   f"check the {hand} glove (worn, markers on, labeled in Motive) and redo the range-of-motion take")  # fmt: skip
    never = [m for m in order if not seen[:, idx[m]].any()]
    problems: list[str] = []
    missing: dict[str, str] = {}

    # ---- T-pose and its frame
    if tpose_frames is None:
        tpose = _find_tpose(P, idx, fps)
        if tpose.size == 0:
            raise CalibrationError("no T-pose found (arms out level, still for a moment) in the take",
                                   "start the calibration take with a 2-second T-pose, then the range of motion")  # fmt: skip
    else:
        tpose = np.arange(n)[tpose_frames] if isinstance(tpose_frames, slice) else np.asarray(tpose_frames, np.int64)
    T = np.nanmedian(P[tpose], axis=0)  # (M, 3), NaN for markers never seen in the T-pose
    waist = [idx[m] for m in ("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack")]
    left = np.nanmean(T[[waist[0], waist[2]]], axis=0) - np.nanmean(T[[waist[1], waist[3]]], axis=0)
    if not np.isfinite(left).all():
        raise CalibrationError("the waist markers were not seen in the T-pose", "check the waist markers and redo the T-pose")
    x = np.array([left[0], 0.0, left[2]])
    x /= np.linalg.norm(x)
    y = np.array([0.0, 1.0, 0.0])
    RT = np.stack([x, y, np.cross(x, y)], axis=1)  # columns: the skeleton axes in the world
    feet = [idx[m] for m in ("LToeOut", "LToeIn", "RToeOut", "RToeIn")]
    floor = np.nanmin(T[feet, 1]) - 0.015 if np.isfinite(T[feet, 1]).any() else 0.0
    head_top = T[idx["HeadTop"], 1]
    height = float(np.clip(head_top - floor - 0.012, 1.2, 2.2)) if np.isfinite(head_top) else 1.72
    origin = np.nanmean(T[waist], axis=0)
    Tloc = (T - origin) @ RT  # T-pose marker positions in the T-pose frame

    # ---- pelvis and thorax clusters, every frame
    def cluster(markers):
        j = [idx[m] for m in markers]
        tmpl = Tloc[j]
        have = np.isfinite(tmpl).all(axis=1)
        w = (seen[:, j] & have[None]).astype(float)
        ok = w.sum(axis=1) >= 3
        R, t = _kabsch(np.nan_to_num(tmpl), np.nan_to_num(P[:, j]), w)
        return R, t, ok

    R_hip, t_hip, ok_hip = cluster(("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack"))
    chest_m = ("BackTop", "Chest", "BackLeft", "BackRight")
    R_chest, t_chest, ok_chest = cluster(chest_m)
    chest_centroid = np.nanmean(Tloc[[idx[m] for m in chest_m]], axis=0)  # cluster origin -> T-pose frame
    # the cluster fit returns t such that x = R tmpl + t, i.e. the T-pose-frame origin; re-origin the thorax at its centroid
    t_chest = t_chest + np.einsum("nij,j->ni", R_chest, chest_centroid)

    rom_rows = np.setdiff1d(np.arange(n), tpose)
    t_pick = tpose[np.linspace(0, tpose.size - 1, min(5, tpose.size)).astype(int)]

    def pick(valid, budget, feat=None):
        """T-pose rows and up to ``budget`` ROM rows: half spread evenly in time, half spread over the chain's poses.

        ``feat`` (n, F): the chain's markers in its root frame. A joint often moves in only a short part of the
        routine (the fingers in a fifth of it); rows picked evenly in time alone would leave its motion a few
        dozen frames, so the other half is a farthest-point sample of the poses (every pose the take visits).
        """
        rows = rom_rows[valid[rom_rows]]
        if rows.size > budget:
            even = rows[np.linspace(0, rows.size - 1, budget - budget // 2).astype(int)]
            if feat is None:
                rows = rows[np.linspace(0, rows.size - 1, budget).astype(int)]
            else:
                f = feat[rows]
                f = np.where(np.isfinite(f), f - np.nanmedian(f, axis=0), 0.0)
                sq = (f * f).sum(axis=1)  # squared distances as |a|^2 + |b|^2 - 2 a.b: matrix products
                # distances to the evenly spaced rows, then greedy farthest points
                e = np.isin(rows, even)
                d = np.maximum((sq[:, None] + sq[e][None, :] - 2.0 * f @ f[e].T).min(axis=1), 0.0)
                chosen = []
                for _ in range(budget // 2):
                    k = int(np.argmax(d))
                    if not d[k] > 1e-12:  # (1 um)^2: every pose already has a chosen row on it
                        break
                    chosen.append(k)
                    d = np.minimum(d, sq + sq[k] - 2.0 * f @ f[k])
                rows = np.union1d(even, rows[chosen])
        t_rows = t_pick[valid[t_pick]]
        return np.concatenate([t_rows, rows]), np.r_[np.ones(t_rows.size, bool), np.zeros(rows.size, bool)]

    prior = {b: _prior_offset(b, height) for b in BONE_NAMES[1:]}
    hip_joint_T = np.array([0.0, floor + _HIP_HEIGHT * height - origin[1], 0.0])  # prior pelvis centre, T-pose frame

    fits: dict[str, _ChainFit] = {}

    def chain_markers(bones):
        return [m for m in order if MARKER_SEGMENT[m] in bones]

    def run_chain(name, bones, kinds, root, budget, first_prior, usable=None):
        """root: (R0 (n,3,3), p0 (n,3), ok (n,)); first_prior: the first bone's prior offset in the root frame;
        usable (n, the chain's markers): which markers count in which rows (default: the rule below)."""
        R0a, p0a, oka = root
        markers = chain_markers(bones)
        chain = _Chain(name, bones, kinds, markers)
        mj = np.array([idx[m] for m in markers])
        if usable is None:
            # Frames with all of the chain's markers are preferred (a two-marker segment missing one is free
            # to spin about its joint, which can drag a frame into a wrong basin); if the take has too few
            # of those, a frame counts when every marked segment shows at least one marker and most are seen.
            usable = seen[:, mj]
            valid = oka & seen[:, mj].all(axis=1)
            if valid[rom_rows].sum() < min(budget, 150):
                valid = oka & (seen[:, mj].mean(axis=1) >= 0.6)
                for i in range(len(bones)):
                    own = mj[chain.marker_bone == i]
                    if own.size:
                        valid &= seen[:, own].any(axis=1)
        else:
            valid = oka & usable.any(axis=1)
        local = np.einsum("nji,nmj->nmi", R0a, P[:, mj] - p0a[:, None])  # the chain's markers in the root frame
        frames, tp = pick(valid, budget, local.reshape(n, -1))
        if (~tp).sum() < 30:
            return None, f"its markers ({', '.join(markers[:4])}...) were seen together in only {int((~tp).sum())} frames"
        R0, p0 = R0a[frames], p0a[frames]
        obs, sn = P[frames][:, mj], usable[frames]
        G0 = np.zeros(chain.ng)
        sig = np.full(chain.ng, np.inf)
        for i, b in enumerate(bones):
            G0[chain.g_off[i]] = first_prior if i == 0 else prior[b]
            sig[chain.g_off[i]] = _OFFSET_PRIOR_SIGMA
        for k, i in enumerate(chain.hinges):
            b = bones[i]
            if "Toe" in b:
                a = np.array([1.0, 0, 0])
            else:
                finger = b[1:-1]
                d = _FINGER_DIR[finger] * (np.array([-1.0, 1, 1]) if b[0] == "R" else 1)
                a = np.cross(d, [0, 1.0, 0])
                a /= np.linalg.norm(a)
            G0[chain.g_axis[k]] = a
            sig[chain.g_axis[k]] = 1.0
        # marker offsets from the T-pose frames (all that have the root): observed (in the root frame) minus the prior joint
        rest = np.zeros((len(bones), 3))
        for i in range(len(bones)):
            rest[i] = (0 if chain.parent[i] < 0 else rest[chain.parent[i]]) + G0[chain.g_off[i]]
        t_rows = tpose[oka[tpose]]
        tp_local = np.einsum("nji,nmj->nmi", R0a[t_rows], P[t_rows][:, mj] - p0a[t_rows][:, None])
        tp_local[~seen[t_rows][:, mj]] = np.nan
        with np.errstate(all="ignore"), _quiet():
            m_T = np.nanmedian(tp_local, axis=0) if t_rows.size else np.full((len(markers), 3), np.nan)
        unseen = ~np.isfinite(m_T).all(axis=1)
        for k in np.flatnonzero(~unseen):
            G0[chain.g_mark[k]] = m_T[k] - rest[chain.marker_bone[k]]
        t0 = time.perf_counter()
        obs0 = np.where(sn[..., None], obs, 0.0)
        P0 = _init_rotations(chain, R0, p0, obs, sn & ~unseen, G0, tp)
        P0, _ = _refine_frames(chain, R0, p0, obs0, sn & ~unseen, P0, G0, tp)
        if unseen.any():
            # a marker the T-pose never saw: its offset from the frames that do, once the others have placed its segment
            Rw, pw = chain.frames(R0, p0, P0, G0)
            for k in np.flatnonzero(unseen):
                b = chain.marker_bone[k]
                loc = np.einsum("nji,nj->ni", Rw[:, b], obs[:, k] - pw[:, b])[sn[:, k]]
                G0[chain.g_mark[k]] = np.median(loc, axis=0) if loc.size else 0.0
            P0, _ = _refine_frames(chain, R0, p0, obs0, sn, P0, G0, tp)
        Pf, Gf, cov, rms = _fit_chain(chain, R0, p0, obs, sn, P0, G0, sig, tp)
        Rw, pw = chain.frames(R0, p0, Pf, Gf)
        fits[name] = _ChainFit(chain, Gf, Pf, cov, frames, ~tp, Rw, pw, rms, sn)
        log.info("chain %s: %d frames, marker rms %.2f mm, %.2f s", name, frames.size, rms * 1000, time.perf_counter() - t0)
        return fits[name], None

    hip_root = (R_hip, t_hip, ok_hip)
    chest_root = (R_chest, t_chest, ok_chest)
    chain_defs = [("spine", ["Ab", "Chest", "Neck", "Head"], ["ball"] * 4, hip_root, prior["Ab"] + hip_joint_T)]
    for s in "LR":
        sx = 1.0 if s == "L" else -1.0
        chain_defs.append((f"{s}leg", [f"{s}Thigh", f"{s}Shin", f"{s}Foot", f"{s}Toe"], ["ball"] * 3 + ["hinge"], hip_root,
                           prior[f"{s}Thigh"] + hip_joint_T))  # fmt: skip
        chest_joint_T = hip_joint_T + prior["Ab"] + prior["Chest"]
        chain_defs.append((f"{s}arm", [f"{s}Shoulder", f"{s}UArm", f"{s}FArm", f"{s}Hand"], ["ball"] * 4, chest_root,
                           chest_joint_T + prior[f"{s}Shoulder"] - chest_centroid))  # fmt: skip
        del sx

    def finger_poses(s):
        """(n, F): the glove's finger markers in a rough hand frame (a rigid fit of the hand and knuckle markers)."""
        Rr, tr, _ = cluster((f"{s}HandOut", f"{s}HandIn") + tuple(f"{s}{f}Knuckle" for f in FINGERS[1:]))
        fm = [idx[f"{s}{f}{p}"] for f in FINGERS for p in ("Knuckle", "Mid", "Tip")]
        return np.einsum("nji,nmj->nmi", Rr, P[:, fm] - tr[:, None]).reshape(n, -1)

    failed: dict[str, str] = {}
    for name, bones, kinds, root, first in chain_defs:
        fit, why = run_chain(name, bones, kinds, root, max_frames, first)
        if fit is None:
            failed[name] = why
    for s in "LR":
        arm = fits.get(f"{s}arm")
        if arm is None:
            failed |= {f"{s}{f}": "the arm could not be solved" for f in FINGERS}
            continue
        # the forearm frame (rotation and elbow joint) in more frames than the arm chain used, chosen to cover
        # the fingers' poses (they move in a fifth of the routine): the arm's geometry fixed, its rotations
        # solved frame by frame; frames it does not fit are left out
        ch = arm.chain
        mj = np.array([idx[m] for m in ch.markers])
        hand_seen = seen[:, idx[f"{s}HandOut"]] & seen[:, idx[f"{s}HandIn"]] & (seen[:, idx[f"{s}WristOut"]] | seen[:, idx[f"{s}WristIn"]])
        valid = ok_chest & hand_seen & (seen[:, mj].mean(axis=1) >= 0.75)  # the hand's own markers fix its rotation
        rows, tp = pick(valid, 3 * max_frames, finger_poses(s))
        obs, sn = P[rows][:, mj], seen[rows][:, mj]
        obs0 = np.where(sn[..., None], obs, 0.0)
        R0, p0 = R_chest[rows], t_chest[rows]
        Pa = _init_rotations(ch, R0, p0, obs, sn, arm.G, tp)
        Pa, _ = _refine_frames(ch, R0, p0, obs0, sn, Pa, arm.G, tp, iterations=12)
        e = np.where(sn, np.linalg.norm(ch.predict(R0, p0, Pa, arm.G) - obs0, axis=-1), 0).sum(axis=1) / np.maximum(sn.sum(axis=1), 1)
        good = e < max(0.001, 4 * np.median(e))
        Rw, pw = ch.frames(R0, p0, Pa, arm.G)
        Rf = np.tile(np.eye(3), (n, 1, 1))
        pf = np.zeros((n, 3))
        okf = np.zeros(n, bool)
        Rf[rows[good]], pf[rows[good]], okf[rows[good]] = Rw[good, 2], pw[good, 2], True
        # The hand and its five fingers are one tree hanging from the forearm: two hand markers alone leave
        # the hand's rotation a few tenths of a degree off in every frame, as much at the knuckles as the
        # markers' noise, which a finger fitted on a fixed hand frame cannot absorb (biased, over-confident
        # lengths, wrong basins); fitted together, the knuckles and fingers hold the hand too.
        bones_h = [f"{s}Hand"] + [f"{s}{f}{j}" for f in FINGERS for j in (1, 2, 3)]
        kinds = ["ball"] + ["ball", "hinge", "hinge"] * len(FINGERS)
        hm = chain_markers(bones_h)
        usable = seen[:, [idx[m] for m in hm]] & okf[:, None]
        for f in FINGERS:
            # a finger counts in a frame only with all three of its markers: one phalanx unseen is free to spin
            k = [j for j, m in enumerate(hm) if m.startswith(s + f)]
            usable[:, k] &= usable[:, k].all(axis=1, keepdims=True)
        fit, why = run_chain(f"{s}hand", bones_h, kinds, (Rf, pf, okf), 3 * max_frames, arm.G[ch.g_off[3]], usable)
        if fit is None:
            failed |= {f"{s}{f}": why for f in FINGERS}

    # ---- assemble the bones
    bones: dict[str, BoneEstimate] = {}

    def off_cov(fit: _ChainFit, i: int):
        g = fit.chain.g_off[i]
        return fit.G[g], fit.cov[np.ix_(g, g)]

    def motion_range(fit: _ChainFit, i: int) -> float:
        p = fit.P[fit.rom][:, fit.chain.pslice[i]]
        if p.shape[0] < 3:
            return 0.0
        sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(p.shape[0])
        return float(np.degrees(sv[0]))

    def frames_used(fit: _ChainFit, i: int) -> int:
        own = np.flatnonzero(fit.chain.moves[i])
        return int((fit.seen[fit.rom][:, own].any(axis=1)).sum()) if own.size else 0

    def put(bone, offset, cov, fit, i, method, extra_var=0.0, range_from=None):
        length = float(np.linalg.norm(offset))
        u = offset / max(length, 1e-9)
        se = float(np.sqrt(max(u @ cov @ u + extra_var, 0.0)))
        used = frames_used(fit, i)
        rng = motion_range(*(range_from or (fit, i)))
        conf = 1.0 / (1.0 + (se / 0.001) ** 2) * min(1.0, used / 150)
        lo, hi = _bounds(bone, height)
        if rng < _MIN_RANGE_DEG:
            missing[bone] = f"the {joint_name(range_from[0].chain.bones[range_from[1]] if range_from else bone)} moved only {rng:.0f} deg in the take: its centre cannot be located"
        elif se > _MAX_SE_M:
            missing[bone] = f"too uncertain (standard error {se * 1000:.1f} mm): the {joint_name(bone)} did not move enough in enough directions"
        elif not lo <= length <= hi:
            missing[bone] = f"implausible length {length * 1000:.0f} mm (expected {lo * 1000:.0f}-{hi * 1000:.0f} mm for a {height:.2f} m participant)"
        else:
            bones[bone] = BoneEstimate(length, offset, conf, used, method, se, rng)
            return
        problems.append(f"{bone}: {missing[bone]}")

    hip_joint = None
    legs = {s: fits.get(f"{s}leg") for s in "LR"}
    if all(legs.values()):
        oL, cL = off_cov(legs["L"], 0)
        oR, cR = off_cov(legs["R"], 0)
        hip_joint = (oL + oR) / 2
        hip_cov = (cL + cR) / 4
    for s in "LR":
        fit = legs[s]
        if fit is None:
            continue
        o, c = off_cov(fit, 0)
        if hip_joint is not None:
            put(f"{s}Thigh", o - hip_joint, (c + (cL if s == "R" else cR)) / 4, fit, 0, "hip joint centres (leg chains), half their spacing")
        for i in (1, 2, 3):
            o, c = off_cov(fit, i)
            put(fit.chain.bones[i], o, c, fit, i, "leg chain bundle adjustment" + (" (hinge)" if i == 3 else ""))
    spine = fits.get("spine")
    if spine is not None:
        o, c = off_cov(spine, 0)
        if hip_joint is not None:
            put("Ab", o - hip_joint, c + hip_cov, spine, 0, "spine chain through the unmarked Ab segment")
        for i in (1, 2, 3):
            o, c = off_cov(spine, i)
            put(spine.chain.bones[i], o, c, spine, i, "spine chain bundle adjustment" + (" (unmarked Neck)" if i >= 2 else ""))
    for s in "LR":  # not observable from this layout: absent with the reason, not a failure of the take
        bone = f"{s}Toe"
        bones.pop(bone, None)
        if f"{s}Toe: {missing.get(bone)}" in problems:
            problems.remove(f"{s}Toe: {missing.get(bone)}")
        missing[bone] = UNOBSERVABLE[bone]
    if hip_joint is not None:
        # Motive's floor is y = 0 (ground plane calibration): the hip height is the pelvis centre above it in the T-pose
        tp_rows = tpose[ok_hip[tpose]]
        ys = (t_hip[tp_rows] + np.einsum("nij,j->ni", R_hip[tp_rows], hip_joint))[:, 1]
        hh = float(np.median(ys))
        se = float(np.sqrt(hip_cov[1, 1] + (np.std(ys) / np.sqrt(max(len(ys), 1))) ** 2))
        used = int(tp_rows.size)
        put_ok = 0.35 * height <= hh <= 0.7 * height
        if put_ok:
            bones["Hip"] = BoneEstimate(hh, np.array([0.0, hh, 0.0]), 1.0 / (1.0 + (se / 0.001) ** 2), used,
                                        "hip height: pelvis centre (midway between the hip joint centres) above the floor (y = 0) in the T-pose",
                                        se, None)  # fmt: skip
        else:
            missing["Hip"] = f"implausible hip height {hh * 1000:.0f} mm for a {height:.2f} m participant (is the floor at y = 0?)"
            problems.append(f"Hip: {missing['Hip']}")
    else:
        missing["Hip"] = "the hip height needs both legs"
        problems.append("Hip: the hip height needs both legs")
    # thorax: the chest joint in the thorax cluster frame, from the spine's chest-bone marker offsets
    chest_joint = None
    if spine is not None:
        k = [j for j, b in enumerate(spine.chain.marker_bone) if b == 1]
        m_bone = spine.G[spine.chain.g_mark[k]].reshape(-1, 3)
        tmpl = Tloc[[idx[spine.chain.markers[j]] for j in k]] - chest_centroid
        have = np.isfinite(tmpl).all(axis=1)
        Rg, tg = _kabsch(m_bone[have][None], tmpl[have][None], np.ones((1, int(have.sum()))))
        chest_joint, chest_rot = tg[0], Rg[0]  # the chest bone frame in the thorax cluster frame
    for s in "LR":
        arm = fits.get(f"{s}arm")
        if arm is None:
            continue
        o, c = off_cov(arm, 0)
        if chest_joint is not None:
            put(f"{s}Shoulder", chest_rot.T @ (o - chest_joint), c, arm, 0, "arm chain from the thorax cluster, sternoclavicular centre")
        for i in (1, 2, 3):
            o, c = off_cov(arm, i)
            put(arm.chain.bones[i], o, c, arm, i, "arm chain bundle adjustment")
        # the hand tree takes the forearm frames as exact; where along the forearm the wrist sits is as uncertain
        # as the arm chain's forearm length, and every knuckle's offset from the wrist shares that
        oH, cH = off_cov(arm, 3)
        uH = oH / np.linalg.norm(oH)
        for f in FINGERS:
            fit = fits.get(f"{s}hand")
            if fit is None:
                continue
            for j in range(3):
                i = fit.chain.bones.index(f"{s}{f}{j + 1}")
                o, c = off_cov(fit, i)
                method = "hand and fingers bundle adjustment from the forearm" + (" (ball MCP/CMC)" if j == 0 else " (hinge)")
                if f == "Thumb" and j == 0:
                    method += ", unmarked metacarpal"
                wrist = (o @ uH / np.linalg.norm(o)) ** 2 * (uH @ cH @ uH) if j == 0 else 0.0
                put(fit.chain.bones[i], o, c, fit, i, method, extra_var=wrist)
    for name, why in failed.items():
        problems.append(f"{name}: {why}")
    for bone in BONE_NAMES:
        if bone not in bones and bone not in missing:
            chain = next((c for c in failed if bone.startswith(c) or (c == "spine" and bone in ("Ab", "Chest", "Neck", "Head"))
                          or (c.endswith("leg") and bone[0] == c[0] and bone[1:] in ("Thigh", "Shin", "Foot", "Toe"))
                          or (c.endswith("arm") and bone[0] == c[0] and bone[1:] in ("Shoulder", "UArm", "FArm", "Hand"))), None)  # fmt: skip
            missing[bone] = failed.get(chain, "not estimated") if chain else "depends on a bone that could not be estimated"
            if not chain:
                problems.append(f"{bone}: {missing[bone]}")
    # tips: last joint to the tip marker
    tips = {}
    if spine is not None:
        j = spine.chain.markers.index("HeadTop")
        tips["Head"] = float(np.linalg.norm(spine.G[spine.chain.g_mark[j]]))
    for s in "LR":
        for f in FINGERS:
            fit = fits.get(f"{s}hand")
            if fit is not None:
                j = fit.chain.markers.index(f"{s}{f}Tip")
                tips[f"{s}{f}3"] = float(np.linalg.norm(fit.G[fit.chain.g_mark[j]]))
    if never:
        problems.append(f"markers never seen: {', '.join(never)}")
    result = SkeletonCalibration(bones, missing, problems, tips, height, tpose)
    if strict:
        result.check()
    return result


class _quiet:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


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
        return f"redo the range-of-motion take, moving the {', the '.join(joints)} through its full range in several directions"
    if any("implausible" in w for w in missing.values()):
        return "check the marker placement and labeling (swapped markers?) and redo the T-pose and range-of-motion take"
    return "redo the range-of-motion take with the participant fully in view"
