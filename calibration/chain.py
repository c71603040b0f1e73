"""Kinematic chains of the skeleton calibration: the model each chain's bundle adjustment fits.

A :class:`KinematicChain` is a few bones hanging from a root whose pose is known in every
frame (the pelvis or thorax cluster, or a solved forearm), with the markers those bones
carry. Its unknowns are split the way the bundle adjustment (:mod:`calibration.bundle`)
needs them: the globals ``G`` (every joint's offset, every hinge's axis, every marker's
offset in its bone's frame) and per frame ``P`` (a rotation vector per ball joint, an angle
per hinge)::

    chain = KinematicChain("Lleg", ["LThigh", "LShin", "LFoot", "LToe"], ["ball"] * 3 + ["hinge"], markers)
    chain.predict(R0, p0, P, G)        # (N, M, 3) marker positions
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.devices.skeleton import MARKER_SEGMENT, PARENT

from .rotations import kabsch, rotation_from_vector, skew, vector_from_rotation

__all__ = ["ChainFit", "KinematicChain", "initial_rotations"]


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


class KinematicChain:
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
            bones_in = [i for i in range(B) if self.steps_up(i, j) >= 0]
            hinge_params = [self.pslice[i].start for i in bones_in if kinds[i] == "hinge"]
            self.branches.append((np.concatenate([params[i] for i in bones_in]), self.moves[j], hinge_params))

    def steps_up(self, i: int, ancestor: int) -> int:
        """How many parent steps lead from bone ``i`` up to ``ancestor`` (0: itself), -1 if it is not one."""
        steps = 0
        while i >= 0:
            if i == ancestor:
                return steps
            i = self.parent[i]
            steps += 1
        return -1

    def local_one(self, i: int, P: np.ndarray, G: np.ndarray) -> np.ndarray:
        """Bone ``i``'s local rotations (N, 3, 3)."""
        if self.kinds[i] == "ball":
            return rotation_from_vector(P[:, self.pslice[i]])
        a = G[self.g_axis[self.hinges.index(i)]]
        K = skew(a / np.linalg.norm(a))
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
class ChainFit:
    """A chain's solved geometry ``G`` (covariance ``cov``) and per-frame rotations ``P`` over trajectory ``frames``."""

    chain: KinematicChain
    G: np.ndarray
    P: np.ndarray
    cov: np.ndarray
    frames: np.ndarray  # trajectory rows used
    rom: np.ndarray  # bool over `frames`: not a T-pose frame
    Rw: np.ndarray
    pw: np.ndarray
    rms_m: float
    seen: np.ndarray  # (N, M) markers used


def initial_rotations(chain: KinematicChain, R0, p0, obs, seen, G, tpose) -> np.ndarray:
    """Per-frame rotations from the markers, bone by bone.

    Each bone's rotation is a rigid fit of its (and its descendants') markers about its joint.
    """
    N = R0.shape[0]
    P = np.zeros((N, chain.np))
    B = len(chain.bones)
    rest = np.zeros((B, 3))  # joint positions at rest, in the chain root frame
    for i in range(B):
        rest[i] = (0 if chain.parent[i] < 0 else rest[chain.parent[i]]) + G[chain.g_off[i]]
    mo = G[chain.g_mark]
    rest_m = rest[chain.marker_bone] + mo
    # a bone's own markers pull hardest on its rotation, its descendants' less the further down they ride
    weight_by_steps = (0.0, 1.0, 0.3, 0.1, 0.05)
    Rw, pw = [None] * B, [None] * B
    for i in range(B):
        pi = chain.parent[i]
        Rp, pp = (R0, p0) if pi < 0 else (Rw[pi], pw[pi])
        joint = pp + Rp @ G[chain.g_off[i]]
        steps = [chain.steps_up(int(mb), i) for mb in chain.marker_bone]
        wts = np.array([weight_by_steps[min(k + 1, 4)] if k >= 0 else 0.0 for k in steps])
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
                Rl = rotation_from_vector(th[:, None] * a)
            else:
                Rl, _ = kabsch(model, obs_local, w, about_origin=True)
                loc = vector_from_rotation(Rl)
                loc[~ok] = 0.0
                loc[tpose] = 0.0
                # one-marker Kabsch is ill-posed about the marker's own ray: keep the smallest rotation
                P[:, chain.pslice[i]] = loc
                Rl = rotation_from_vector(loc)
            Rb = Rp @ Rl
        Rw[i], pw[i] = Rb, joint
    return P
