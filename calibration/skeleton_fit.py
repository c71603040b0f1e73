"""The fitting stages of the skeleton calibration, one method each, on one performer's markers.

::

    fit = SkeletonFit(trajectories)                 # the markers in the layout's order; raises if unusable
    fit.find_tpose()                                # the T-pose rows and the T-pose frame
    fit.fit_clusters()                              # pelvis and thorax poses in every frame
    failed = fit.fit_body(max_frames=200)           # spine, legs and arms: {chain: why it failed}
    failed |= fit.fit_hands(max_frames=200)         # each hand and its fingers, from the solved forearm
    fit.fits["Larm"].G                              # a chain's solved geometry

:mod:`calibration.skeleton` describes the method and runs these stages;
:mod:`calibration.skeleton_assembly` turns the chain fits into bones.
"""

from __future__ import annotations

import logging
import time
import warnings

import numpy as np

from rig.devices.skeleton import (
    BONE_NAMES,
    FINGER_DIRECTIONS,
    FINGERS,
    GLOVE_MARKERS,
    HIP_HEIGHT,
    MARKER_NAMES,
    MARKER_SEGMENT,
    MIRROR_X,
    SUIT_MARKERS,
    default_offset,
)

from .bundle import fit_chain, refine_frames
from .chain import ChainFit, KinematicChain, initial_rotations
from .markers import MarkerTrajectories
from .rotations import kabsch
from .skeleton_result import SIDE_WORDS, CalibrationError
from .tpose import TPoseFrame, find_tpose

log = logging.getLogger(__name__)

__all__ = ["SkeletonFit"]

_OFFSET_PRIOR_SIGMA = 0.03  # m: the anthropometric prior on every joint offset
_HIP_MARKERS = ("WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack")
_CHEST_MARKERS = ("BackTop", "Chest", "BackLeft", "BackRight")


class SkeletonFit:
    """One performer's markers and the chain fits made from them (see the module docstring).

    Made from :class:`MarkerTrajectories`: the markers are put in
    :data:`rig.devices.skeleton.MARKER_NAMES` order, and a take that cannot be calibrated at
    all (not the suit + gloves layout, the participant out of view, a hand never seen)
    raises :class:`CalibrationError` here, before any fitting.
    """

    def __init__(self, trajectories: MarkerTrajectories, fps: float | None = None):
        self.fps = fps or trajectories.fps or 90.0
        self.P, self.idx = _layout_markers(trajectories)
        self.n = self.P.shape[0]
        self.seen = np.isfinite(self.P).all(axis=-1)
        self._check_view()
        self._check_gloves()
        #: markers the take never saw
        self.never = [m for m in MARKER_NAMES if not self.seen[:, self.idx[m]].any()]
        self.fits: dict[str, ChainFit] = {}

    def _check_view(self) -> None:
        suit = np.array([self.idx[m] for m in SUIT_MARKERS])
        in_view = self.seen[:, suit].mean(axis=1) >= 0.5
        if in_view.sum() < max(int(5 * self.fps), 30):
            raise CalibrationError(
                f"the participant was in view in only {int(in_view.sum())} frames ({in_view.sum() / self.fps:.1f} s) "
                f"of {self.n}: too few to calibrate",
                "make sure the participant stands inside the capture volume with the suit "
                "markers visible, then redo the T-pose and the range-of-motion take",
            )

    def _check_gloves(self) -> None:
        for s in "LR":
            glove = np.array([self.idx[m] for m in GLOVE_MARKERS if m.startswith(s)])
            frac = self.seen[:, glove].any(axis=1).mean()
            if frac < 0.02:
                hand = SIDE_WORDS[s]
                raise CalibrationError(
                    f"the {hand} hand's glove markers were never seen"
                    if frac == 0
                    else f"the {hand} hand's glove markers were seen in only {frac:.1%} of the frames",
                    f"check the {hand} glove (worn, markers on, labeled in Motive) and redo the range-of-motion take",
                )

    # ------------------------------------------------------------------ the T-pose and the clusters

    def find_tpose(self, tpose_frames=None) -> None:
        """The T-pose rows (``tpose_frames``, or found: the first still T-pose) and the T-pose frame.

        Sets :attr:`tpose` (rows), :attr:`frame` (:class:`TPoseFrame`), :attr:`height` and the
        anthropometric :attr:`prior` of every offset scaled to that height.
        """
        if tpose_frames is None:
            tpose = find_tpose(self.P, self.idx, self.fps)
            if tpose.size == 0:
                raise CalibrationError(
                    "no T-pose found (arms out level, still for a moment) in the take",
                    "start the calibration take with a 2-second T-pose, then the range of motion",
                )
        elif isinstance(tpose_frames, slice):
            tpose = np.arange(self.n)[tpose_frames]
        else:
            tpose = np.asarray(tpose_frames, np.int64)
        self.tpose = tpose
        self.frame = TPoseFrame.measure(self.P, self.idx, tpose)
        self.height = self.frame.height
        self.prior = {b: default_offset(b) * self.height for b in BONE_NAMES[1:]}
        # the prior pelvis centre, in the T-pose frame
        self.hip_joint_T = np.array([0.0, self.frame.floor + HIP_HEIGHT * self.height - self.frame.origin[1], 0.0])

    def cluster(self, markers) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per frame, the rigid pose (R (n, 3, 3), t (n, 3)) of ``markers``' T-pose template; where >= 3 were seen."""
        j = [self.idx[m] for m in markers]
        tmpl = self.frame.markers[j]
        have = np.isfinite(tmpl).all(axis=1)
        w = (self.seen[:, j] & have[None]).astype(float)
        ok = w.sum(axis=1) >= 3
        R, t = kabsch(np.nan_to_num(tmpl), np.nan_to_num(self.P[:, j]), w)
        return R, t, ok

    def fit_clusters(self) -> None:
        """The pelvis (:attr:`hip_root`) and thorax (:attr:`chest_root`) poses in every frame, by weighted Kabsch."""
        self.R_hip, self.t_hip, self.ok_hip = self.cluster(_HIP_MARKERS)
        R_chest, t_chest, ok_chest = self.cluster(_CHEST_MARKERS)
        # cluster origin -> T-pose frame
        self.chest_centroid = np.nanmean(self.frame.markers[[self.idx[m] for m in _CHEST_MARKERS]], axis=0)
        # the cluster fit returns t such that x = R tmpl + t, i.e. the T-pose-frame origin; re-origin the thorax at its
        # centroid
        t_chest = t_chest + np.einsum("nij,j->ni", R_chest, self.chest_centroid)
        self.R_chest, self.t_chest, self.ok_chest = R_chest, t_chest, ok_chest
        self.hip_root = (self.R_hip, self.t_hip, self.ok_hip)
        self.chest_root = (R_chest, t_chest, ok_chest)
        self.rom_rows = np.setdiff1d(np.arange(self.n), self.tpose)
        self.t_pick = self.tpose[np.linspace(0, self.tpose.size - 1, min(5, self.tpose.size)).astype(int)]

    def pick(self, valid: np.ndarray, budget: int, feat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """T-pose rows and up to ``budget`` ROM rows: half spread evenly in time, half spread over the chain's poses.

        ``feat`` (n, F): the chain's markers in its root frame. A joint often moves in only a short part of the
        routine (the fingers in a fifth of it); rows picked evenly in time alone would leave its motion a few
        dozen frames, so the other half is a farthest-point sample of the poses (every pose the take visits).
        Returns the rows and, per row, whether it is a T-pose row.
        """
        rows = self.rom_rows[valid[self.rom_rows]]
        if rows.size > budget:
            even = rows[np.linspace(0, rows.size - 1, budget - budget // 2).astype(int)]
            if feat is None:
                rows = rows[np.linspace(0, rows.size - 1, budget).astype(int)]
            else:
                rows = np.union1d(even, rows[_farthest_poses(feat[rows], np.isin(rows, even), budget // 2)])
        t_rows = self.t_pick[valid[self.t_pick]]
        return np.concatenate([t_rows, rows]), np.r_[np.ones(t_rows.size, bool), np.zeros(rows.size, bool)]

    # ------------------------------------------------------------------ chains

    def chain_markers(self, bones) -> list[str]:
        """The markers riding on ``bones``, in the layout's order."""
        return [m for m in MARKER_NAMES if MARKER_SEGMENT[m] in bones]

    def run_chain(
        self, name, bones, kinds, root, budget, first_prior, usable=None
    ) -> tuple[ChainFit | None, str | None]:
        """Fit one chain: (its fit, None), or (None, why it could not be fitted). The fit is kept in :attr:`fits`.

        root: (R0 (n,3,3), p0 (n,3), ok (n,)); first_prior: the first bone's prior offset in the root frame;
        usable (n, the chain's markers): which markers count in which rows (default: :meth:`_usable_rows`).
        """
        R0a, p0a, oka = root
        markers = self.chain_markers(bones)
        chain = KinematicChain(name, bones, kinds, markers)
        mj = np.array([self.idx[m] for m in markers])
        if usable is None:
            usable, valid = self._usable_rows(chain, mj, oka, budget)
        else:
            valid = oka & usable.any(axis=1)
        local = np.einsum("nji,nmj->nmi", R0a, self.P[:, mj] - p0a[:, None])  # the chain's markers in the root frame
        frames, tp = self.pick(valid, budget, local.reshape(self.n, -1))
        if (~tp).sum() < 30:
            shown = ", ".join(markers[:4])
            return None, f"its markers ({shown}...) were seen together in only {int((~tp).sum())} frames"
        G0, sig = self._prior_globals(chain, first_prior)
        unseen = self._tpose_marker_offsets(chain, mj, root, G0)
        R0, p0 = R0a[frames], p0a[frames]
        obs, sn = self.P[frames][:, mj], usable[frames]
        t0 = time.perf_counter()
        P0 = self._initial_frames(chain, R0, p0, obs, sn, G0, tp, unseen)
        Pf, Gf, cov, rms = fit_chain(chain, R0, p0, obs, sn, P0, G0, sig, tp)
        Rw, pw = chain.frames(R0, p0, Pf, Gf)
        self.fits[name] = ChainFit(chain, Gf, Pf, cov, frames, ~tp, Rw, pw, rms, sn)
        elapsed = time.perf_counter() - t0
        log.info("chain %s: %d frames, marker rms %.2f mm, %.2f s", name, frames.size, rms * 1000, elapsed)
        return self.fits[name], None

    def _usable_rows(self, chain: KinematicChain, mj: np.ndarray, oka: np.ndarray, budget: int):
        """(usable (n, markers), valid (n,)): which markers count where, and the rows the chain may use.

        Frames with all of the chain's markers are preferred (a two-marker segment missing one is free
        to spin about its joint, which can drag a frame into a wrong basin); if the take has too few
        of those, a frame counts when every marked segment shows at least one marker and most are seen.
        """
        seen = self.seen
        usable = seen[:, mj]
        valid = oka & seen[:, mj].all(axis=1)
        if valid[self.rom_rows].sum() < min(budget, 150):
            valid = oka & (seen[:, mj].mean(axis=1) >= 0.6)
            for i in range(len(chain.bones)):
                own = mj[chain.marker_bone == i]
                if own.size:
                    valid &= seen[:, own].any(axis=1)
        return usable, valid

    def _prior_globals(self, chain: KinematicChain, first_prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G0, sigma): the globals' prior (offsets from :attr:`prior`, hinge axes across the finger or the foot)."""
        G0 = np.zeros(chain.ng)
        sig = np.full(chain.ng, np.inf)
        for i, b in enumerate(chain.bones):
            G0[chain.g_off[i]] = first_prior if i == 0 else self.prior[b]
            sig[chain.g_off[i]] = _OFFSET_PRIOR_SIGMA
        for k, i in enumerate(chain.hinges):
            b = chain.bones[i]
            if "Toe" in b:
                a = np.array([1.0, 0, 0])
            else:
                finger = b[1:-1]
                d = FINGER_DIRECTIONS[finger] * (MIRROR_X if b[0] == "R" else 1)
                a = np.cross(d, [0, 1.0, 0])
                a /= np.linalg.norm(a)
            G0[chain.g_axis[k]] = a
            sig[chain.g_axis[k]] = 1.0
        return G0, sig

    def _tpose_marker_offsets(self, chain: KinematicChain, mj: np.ndarray, root, G0: np.ndarray) -> np.ndarray:
        """Set the markers' offsets in ``G0`` from the T-pose frames (all that have the root); returns the unseen ones.

        A marker's offset is its T-pose position in the root frame minus its bone's prior joint.
        """
        R0a, p0a, oka = root
        rest = np.zeros((len(chain.bones), 3))
        for i in range(len(chain.bones)):
            rest[i] = (0 if chain.parent[i] < 0 else rest[chain.parent[i]]) + G0[chain.g_off[i]]
        t_rows = self.tpose[oka[self.tpose]]
        tp_local = np.einsum("nji,nmj->nmi", R0a[t_rows], self.P[t_rows][:, mj] - p0a[t_rows][:, None])
        tp_local[~self.seen[t_rows][:, mj]] = np.nan
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column: the T-pose never saw that marker
            m_T = np.nanmedian(tp_local, axis=0) if t_rows.size else np.full((len(chain.markers), 3), np.nan)
        unseen = ~np.isfinite(m_T).all(axis=1)
        for k in np.flatnonzero(~unseen):
            G0[chain.g_mark[k]] = m_T[k] - rest[chain.marker_bone[k]]
        return unseen

    @staticmethod
    def _initial_frames(chain: KinematicChain, R0, p0, obs, sn, G0, tp, unseen) -> np.ndarray:
        """The per-frame rotations to start the bundle adjustment from (and the unseen markers' offsets in ``G0``)."""
        obs0 = np.where(sn[..., None], obs, 0.0)
        P0 = initial_rotations(chain, R0, p0, obs, sn & ~unseen, G0, tp)
        P0, _ = refine_frames(chain, R0, p0, obs0, sn & ~unseen, P0, G0, tp)
        if unseen.any():
            # a marker the T-pose never saw: its offset from the frames that do, once the others have placed its segment
            Rw, pw = chain.frames(R0, p0, P0, G0)
            for k in np.flatnonzero(unseen):
                b = chain.marker_bone[k]
                loc = np.einsum("nji,nj->ni", Rw[:, b], obs[:, k] - pw[:, b])[sn[:, k]]
                G0[chain.g_mark[k]] = np.median(loc, axis=0) if loc.size else 0.0
            P0, _ = refine_frames(chain, R0, p0, obs0, sn, P0, G0, tp)
        return P0

    # ------------------------------------------------------------------ the body and the hands

    def body_chains(self) -> list[tuple]:
        """(name, bones, kinds, root, first bone's prior offset) of the spine, each leg and each arm."""
        prior, hip_joint_T = self.prior, self.hip_joint_T
        chains = [("spine", ["Ab", "Chest", "Neck", "Head"], ["ball"] * 4, self.hip_root, prior["Ab"] + hip_joint_T)]
        for s in "LR":
            leg = [f"{s}Thigh", f"{s}Shin", f"{s}Foot", f"{s}Toe"]
            chains.append((f"{s}leg", leg, ["ball"] * 3 + ["hinge"], self.hip_root, prior[f"{s}Thigh"] + hip_joint_T))
            chest_joint_T = hip_joint_T + prior["Ab"] + prior["Chest"]
            arm = [f"{s}Shoulder", f"{s}UArm", f"{s}FArm", f"{s}Hand"]
            first = chest_joint_T + prior[f"{s}Shoulder"] - self.chest_centroid
            chains.append((f"{s}arm", arm, ["ball"] * 4, self.chest_root, first))
        return chains

    def fit_body(self, max_frames: int) -> dict[str, str]:
        """Fit the spine, the legs and the arms; returns ``{chain: why}`` for those that could not be fitted."""
        failed: dict[str, str] = {}
        for name, bones, kinds, root, first in self.body_chains():
            fit, why = self.run_chain(name, bones, kinds, root, max_frames, first)
            if fit is None:
                failed[name] = why
        return failed

    def fit_hands(self, max_frames: int) -> dict[str, str]:
        """Fit each hand with its fingers from its solved forearm; returns ``{<S><Finger>: why}`` where that failed."""
        failed: dict[str, str] = {}
        for s in "LR":
            arm = self.fits.get(f"{s}arm")
            if arm is None:
                failed |= {f"{s}{f}": "the arm could not be solved" for f in FINGERS}
                continue
            forearm = self.forearm_frames(s, arm, max_frames)
            # The hand and its five fingers are one tree hanging from the forearm: two hand markers alone leave
            # the hand's rotation a few tenths of a degree off in every frame, as much at the knuckles as the
            # markers' noise, which a finger fitted on a fixed hand frame cannot absorb (biased, over-confident
            # lengths, wrong basins); fitted together, the knuckles and fingers hold the hand too.
            bones_h = [f"{s}Hand"] + [f"{s}{f}{j}" for f in FINGERS for j in (1, 2, 3)]
            kinds = ["ball"] + ["ball", "hinge", "hinge"] * len(FINGERS)
            hm = self.chain_markers(bones_h)
            usable = self.seen[:, [self.idx[m] for m in hm]] & forearm[2][:, None]
            for f in FINGERS:
                # a finger counts in a frame only with all three of its markers: one phalanx unseen is free to spin
                k = [j for j, m in enumerate(hm) if m.startswith(s + f)]
                usable[:, k] &= usable[:, k].all(axis=1, keepdims=True)
            wrist = arm.G[arm.chain.g_off[3]]
            fit, why = self.run_chain(f"{s}hand", bones_h, kinds, forearm, 3 * max_frames, wrist, usable)
            if fit is None:
                failed |= {f"{s}{f}": why for f in FINGERS}
        return failed

    def forearm_frames(self, s: str, arm: ChainFit, max_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The forearm frame (rotation, elbow joint, where solved) of side ``s`` in more frames than the arm chain used.

        Chosen to cover the fingers' poses (they move in a fifth of the routine): the arm's geometry fixed,
        its rotations solved frame by frame; frames it does not fit are left out.
        """
        seen, idx, n = self.seen, self.idx, self.n
        ch = arm.chain
        mj = np.array([idx[m] for m in ch.markers])
        wrist_seen = seen[:, idx[f"{s}WristOut"]] | seen[:, idx[f"{s}WristIn"]]
        hand_seen = seen[:, idx[f"{s}HandOut"]] & seen[:, idx[f"{s}HandIn"]] & wrist_seen
        # the hand's own markers fix its rotation
        valid = self.ok_chest & hand_seen & (seen[:, mj].mean(axis=1) >= 0.75)
        rows, tp = self.pick(valid, 3 * max_frames, self.finger_poses(s))
        obs, sn = self.P[rows][:, mj], seen[rows][:, mj]
        obs0 = np.where(sn[..., None], obs, 0.0)
        R0, p0 = self.R_chest[rows], self.t_chest[rows]
        Pa = initial_rotations(ch, R0, p0, obs, sn, arm.G, tp)
        Pa, _ = refine_frames(ch, R0, p0, obs0, sn, Pa, arm.G, tp, iterations=12)
        residual = np.where(sn, np.linalg.norm(ch.predict(R0, p0, Pa, arm.G) - obs0, axis=-1), 0)
        e = residual.sum(axis=1) / np.maximum(sn.sum(axis=1), 1)
        good = e < max(0.001, 4 * np.median(e))
        Rw, pw = ch.frames(R0, p0, Pa, arm.G)
        Rf = np.tile(np.eye(3), (n, 1, 1))
        pf = np.zeros((n, 3))
        okf = np.zeros(n, bool)
        Rf[rows[good]], pf[rows[good]], okf[rows[good]] = Rw[good, 2], pw[good, 2], True
        return Rf, pf, okf

    def finger_poses(self, s: str) -> np.ndarray:
        """(n, F): the glove's finger markers in a rough hand frame (a rigid fit of the hand and knuckle markers)."""
        Rr, tr, _ = self.cluster((f"{s}HandOut", f"{s}HandIn") + tuple(f"{s}{f}Knuckle" for f in FINGERS[1:]))
        fm = [self.idx[f"{s}{f}{p}"] for f in FINGERS for p in ("Knuckle", "Mid", "Tip")]
        return np.einsum("nji,nmj->nmi", Rr, self.P[:, fm] - tr[:, None]).reshape(self.n, -1)


def _layout_markers(trajectories: MarkerTrajectories) -> tuple[np.ndarray, dict[str, int]]:
    """(P (n, M, 3) in :data:`MARKER_NAMES` order, NaN where absent or not seen; each marker's column)."""
    names = trajectories.names
    pos = trajectories.positions
    idx = {name: names.index(name) for name in MARKER_NAMES if name in names}
    lacking = [m for m in MARKER_NAMES if m not in idx]
    if len(lacking) > 20:
        raise CalibrationError(
            f"the marker set of {trajectories.asset or 'the performer'} lacks {len(lacking)} of the suit and glove "
            f"markers ({', '.join(lacking[:6])}, ...): it is not the Baseline + gloves layout",
            "load the Baseline 37 + gloves marker set for the participant in Motive and redo the take",
        )
    P = np.full((pos.shape[0], len(MARKER_NAMES), 3), np.nan)
    for j, m in enumerate(MARKER_NAMES):
        if m in idx:
            P[:, j] = pos[:, idx[m]]
    return P, {m: j for j, m in enumerate(MARKER_NAMES)}


def _farthest_poses(f: np.ndarray, chosen_already: np.ndarray, count: int) -> list[int]:
    """Up to ``count`` rows of poses ``f`` (rows, F) farthest from the rows already chosen and from each other.

    Greedy farthest points, starting from the distances to the ``chosen_already`` rows; stops early
    once every pose has a chosen row on it.
    """
    f = np.where(np.isfinite(f), f - np.nanmedian(f, axis=0), 0.0)
    sq = (f * f).sum(axis=1)  # squared distances as |a|^2 + |b|^2 - 2 a.b: matrix products
    e = chosen_already
    d = np.maximum((sq[:, None] + sq[e][None, :] - 2.0 * f @ f[e].T).min(axis=1), 0.0)
    chosen = []
    for _ in range(count):
        k = int(np.argmax(d))
        if not d[k] > 1e-12:  # (1 um)^2: every pose already has a chosen row on it
            break
        chosen.append(k)
        d = np.minimum(d, sq + sq[k] - 2.0 * f @ f[k])
    return chosen
