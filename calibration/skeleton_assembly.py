"""The last stage of the skeleton calibration: bones, in Motive's terms, from the fitted chains.

::

    result = assemble_skeleton(fit, failed)       # fit: a SkeletonFit whose chains are fitted
    result.bones["LShin"].length_m, result.missing, result.problems

Each bone's offset comes from the chain that holds it, re-expressed where Motive's bone starts
elsewhere than the chain's root (the thighs and the ``Ab`` from the hip joint centres, the
shoulders from the chest bone); its standard error from the chain's covariance. A bone whose
joint did not move (range below 3 deg), whose length is too uncertain (standard error above
3 mm) or implausible for the participant's height is missing with the reason, and that is a
problem of the take. The toes are missing by design (:data:`UNOBSERVABLE`).
"""

from __future__ import annotations

import numpy as np

from rig.devices.skeleton import BONE_NAMES, FINGERS, default_offset

from .chain import ChainFit
from .rotations import kabsch
from .skeleton_fit import SkeletonFit
from .skeleton_result import UNOBSERVABLE, BoneEstimate, SkeletonCalibration, joint_name

__all__ = ["assemble_skeleton"]

_MIN_RANGE_DEG = 3.0
_MAX_SE_M = 0.003
_HIP_METHOD = "hip height: pelvis centre (midway between the hip joint centres) above the floor (y = 0) in the T-pose"


def assemble_skeleton(fit: SkeletonFit, failed: dict[str, str]) -> SkeletonCalibration:
    """The calibration from ``fit``'s chains; ``failed``: the chains (or fingers) that could not be fitted, and why."""
    return _Assembly(fit).run(failed)


def _off_cov(fit: ChainFit, i: int) -> tuple[np.ndarray, np.ndarray]:
    g = fit.chain.g_off[i]
    return fit.G[g], fit.cov[np.ix_(g, g)]


def _motion_range(fit: ChainFit, i: int) -> float:
    p = fit.P[fit.rom][:, fit.chain.pslice[i]]
    if p.shape[0] < 3:
        return 0.0
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False) / np.sqrt(p.shape[0])
    return float(np.degrees(sv[0]))


def _frames_used(fit: ChainFit, i: int) -> int:
    own = np.flatnonzero(fit.chain.moves[i])
    return int((fit.seen[fit.rom][:, own].any(axis=1)).sum()) if own.size else 0


def _bounds(bone: str, height: float) -> tuple[float, float]:
    """Anatomically plausible lengths: 0.6x .. 1.5x the prior (in height), plus a few mm of slack for the tiny bones."""
    n = float(np.linalg.norm(default_offset(bone) * height))
    return 0.6 * n - 0.004, 1.5 * n + 0.004


class _Assembly:
    """The bones, the missing bones and the problems, filled chain by chain."""

    def __init__(self, fit: SkeletonFit):
        self.fit = fit
        self.fits = fit.fits
        self.height = fit.height
        self.bones: dict[str, BoneEstimate] = {}
        self.missing: dict[str, str] = {}
        self.problems: list[str] = []

    def run(self, failed: dict[str, str]) -> SkeletonCalibration:
        self.legs()
        self.spine()
        self.toes()
        self.hip_height()
        self.arms_and_fingers()
        self.failures(failed)
        tips = self.tips()
        if self.fit.never:
            self.problems.append(f"markers never seen: {', '.join(self.fit.never)}")
        return SkeletonCalibration(self.bones, self.missing, self.problems, tips, self.height, self.fit.tpose)

    def put(self, bone, offset, cov, fit, i, method, extra_var=0.0, range_from=None) -> None:
        """Keep ``bone`` if its joint moved, its length is sure enough and plausible; else it is missing, and why."""
        height = self.height
        length = float(np.linalg.norm(offset))
        u = offset / max(length, 1e-9)
        se = float(np.sqrt(max(u @ cov @ u + extra_var, 0.0)))
        used = _frames_used(fit, i)
        rng = _motion_range(*(range_from or (fit, i)))
        conf = 1.0 / (1.0 + (se / 0.001) ** 2) * min(1.0, used / 150)
        lo, hi = _bounds(bone, height)
        if rng < _MIN_RANGE_DEG:
            joint = joint_name(range_from[0].chain.bones[range_from[1]] if range_from else bone)
            self.missing[bone] = f"the {joint} moved only {rng:.0f} deg in the take: its centre cannot be located"
        elif se > _MAX_SE_M:
            self.missing[bone] = (
                f"too uncertain (standard error {se * 1000:.1f} mm): "
                f"the {joint_name(bone)} did not move enough in enough directions"
            )
        elif not lo <= length <= hi:
            self.missing[bone] = (
                f"implausible length {length * 1000:.0f} mm "
                f"(expected {lo * 1000:.0f}-{hi * 1000:.0f} mm for a {height:.2f} m participant)"
            )
        else:
            self.bones[bone] = BoneEstimate(length, offset, conf, used, method, se, rng)
            return
        self.problems.append(f"{bone}: {self.missing[bone]}")

    def legs(self) -> None:
        """The hip joint centres (the pelvis centre midway), the thighs from it, then the shins, feet and toes."""
        self.hip_joint = None
        legs = {s: self.fits.get(f"{s}leg") for s in "LR"}
        if all(legs.values()):
            oL, cL = _off_cov(legs["L"], 0)
            oR, cR = _off_cov(legs["R"], 0)
            self.hip_joint = (oL + oR) / 2
            self.hip_cov = (cL + cR) / 4
        for s in "LR":
            fit = legs[s]
            if fit is None:
                continue
            o, c = _off_cov(fit, 0)
            if self.hip_joint is not None:
                other = cL if s == "R" else cR
                method = "hip joint centres (leg chains), half their spacing"
                self.put(f"{s}Thigh", o - self.hip_joint, (c + other) / 4, fit, 0, method)
            for i in (1, 2, 3):
                o, c = _off_cov(fit, i)
                method = "leg chain bundle adjustment" + (" (hinge)" if i == 3 else "")
                self.put(fit.chain.bones[i], o, c, fit, i, method)

    def spine(self) -> None:
        spine = self.fits.get("spine")
        if spine is None:
            return
        o, c = _off_cov(spine, 0)
        if self.hip_joint is not None:
            method = "spine chain through the unmarked Ab segment"
            self.put("Ab", o - self.hip_joint, c + self.hip_cov, spine, 0, method)
        for i in (1, 2, 3):
            o, c = _off_cov(spine, i)
            method = "spine chain bundle adjustment" + (" (unmarked Neck)" if i >= 2 else "")
            self.put(spine.chain.bones[i], o, c, spine, i, method)

    def toes(self) -> None:
        """Not observable from this layout: absent with the reason, not a failure of the take."""
        for s in "LR":
            bone = f"{s}Toe"
            self.bones.pop(bone, None)
            if f"{s}Toe: {self.missing.get(bone)}" in self.problems:
                self.problems.remove(f"{s}Toe: {self.missing.get(bone)}")
            self.missing[bone] = UNOBSERVABLE[bone]

    def hip_height(self) -> None:
        """The hip height: the pelvis centre above Motive's floor (y = 0, its ground plane) in the T-pose."""
        fit, height = self.fit, self.height
        if self.hip_joint is None:
            self.missing["Hip"] = "the hip height needs both legs"
            self.problems.append("Hip: the hip height needs both legs")
            return
        tp_rows = fit.tpose[fit.ok_hip[fit.tpose]]
        ys = (fit.t_hip[tp_rows] + np.einsum("nij,j->ni", fit.R_hip[tp_rows], self.hip_joint))[:, 1]
        hh = float(np.median(ys))
        se = float(np.sqrt(self.hip_cov[1, 1] + (np.std(ys) / np.sqrt(max(len(ys), 1))) ** 2))
        used = int(tp_rows.size)
        if 0.35 * height <= hh <= 0.7 * height:
            confidence = 1.0 / (1.0 + (se / 0.001) ** 2)
            self.bones["Hip"] = BoneEstimate(hh, np.array([0.0, hh, 0.0]), confidence, used, _HIP_METHOD, se, None)
        else:
            self.missing["Hip"] = (
                f"implausible hip height {hh * 1000:.0f} mm for a {height:.2f} m participant (is the floor at y = 0?)"
            )
            self.problems.append(f"Hip: {self.missing['Hip']}")

    def chest_joint(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The chest bone's frame (joint, rotation) in the thorax cluster frame, from the spine's chest-bone markers."""
        spine = self.fits.get("spine")
        if spine is None:
            return None
        fit = self.fit
        k = [j for j, b in enumerate(spine.chain.marker_bone) if b == 1]
        m_bone = spine.G[spine.chain.g_mark[k]].reshape(-1, 3)
        tmpl = fit.frame.markers[[fit.idx[spine.chain.markers[j]] for j in k]] - fit.chest_centroid
        have = np.isfinite(tmpl).all(axis=1)
        Rg, tg = kabsch(m_bone[have][None], tmpl[have][None], np.ones((1, int(have.sum()))))
        return tg[0], Rg[0]

    def arms_and_fingers(self) -> None:
        chest = self.chest_joint()
        for s in "LR":
            arm = self.fits.get(f"{s}arm")
            if arm is None:
                continue
            o, c = _off_cov(arm, 0)
            if chest is not None:
                chest_joint, chest_rot = chest
                method = "arm chain from the thorax cluster, sternoclavicular centre"
                self.put(f"{s}Shoulder", chest_rot.T @ (o - chest_joint), c, arm, 0, method)
            for i in (1, 2, 3):
                o, c = _off_cov(arm, i)
                self.put(arm.chain.bones[i], o, c, arm, i, "arm chain bundle adjustment")
            self.fingers(s, arm)

    def fingers(self, s: str, arm: ChainFit) -> None:
        """The fingers of side ``s`` from its hand tree.

        The hand tree takes the forearm frames as exact; where along the forearm the wrist sits is as uncertain
        as the arm chain's forearm length, and every knuckle's offset from the wrist shares that.
        """
        oH, cH = _off_cov(arm, 3)
        uH = oH / np.linalg.norm(oH)
        for f in FINGERS:
            fit = self.fits.get(f"{s}hand")
            if fit is None:
                continue
            for j in range(3):
                i = fit.chain.bones.index(f"{s}{f}{j + 1}")
                o, c = _off_cov(fit, i)
                joint = " (ball MCP/CMC)" if j == 0 else " (hinge)"
                method = "hand and fingers bundle adjustment from the forearm" + joint
                if f == "Thumb" and j == 0:
                    method += ", unmarked metacarpal"
                wrist = (o @ uH / np.linalg.norm(o)) ** 2 * (uH @ cH @ uH) if j == 0 else 0.0
                self.put(fit.chain.bones[i], o, c, fit, i, method, extra_var=wrist)

    def failures(self, failed: dict[str, str]) -> None:
        """The chains that failed are problems; every bone still unaccounted for is missing, with why."""
        for name, why in failed.items():
            self.problems.append(f"{name}: {why}")
        for bone in BONE_NAMES:
            if bone not in self.bones and bone not in self.missing:
                chain = next((c for c in failed if _chain_holds(c, bone)), None)
                if chain:
                    self.missing[bone] = failed.get(chain, "not estimated")
                else:
                    self.missing[bone] = "depends on a bone that could not be estimated"
                    self.problems.append(f"{bone}: {self.missing[bone]}")

    def tips(self) -> dict[str, float]:
        """The last joint to the tip marker: the head top and every fingertip (a lower bound of the segment)."""
        tips = {}
        spine = self.fits.get("spine")
        if spine is not None:
            j = spine.chain.markers.index("HeadTop")
            tips["Head"] = float(np.linalg.norm(spine.G[spine.chain.g_mark[j]]))
        for s in "LR":
            for f in FINGERS:
                fit = self.fits.get(f"{s}hand")
                if fit is not None:
                    j = fit.chain.markers.index(f"{s}{f}Tip")
                    tips[f"{s}{f}3"] = float(np.linalg.norm(fit.G[fit.chain.g_mark[j]]))
        return tips


def _chain_holds(chain: str, bone: str) -> bool:
    """Whether the failed ``chain`` (a chain's name, or ``<S><Finger>`` of a hand) held ``bone``."""
    return bool(
        bone.startswith(chain)
        or (chain == "spine" and bone in ("Ab", "Chest", "Neck", "Head"))
        or (chain.endswith("leg") and bone[0] == chain[0] and bone[1:] in ("Thigh", "Shin", "Foot", "Toe"))
        or (chain.endswith("arm") and bone[0] == chain[0] and bone[1:] in ("Shoulder", "UArm", "FArm", "Hand"))
    )
