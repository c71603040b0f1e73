"""The simulated performers' movement vocabulary: a rest pose and the pose patterns their channels drive.

A performer's pose at time t is ``rest + Σ activation_c(t) × pattern_c`` (pose vectors of
:mod:`rig.sim.pose`). The channels are sinusoids (breathing, idle sway, finger drift, drawn
from the seed) and then the script's channels per hand (gesture space, beat, point, pointing
direction, syllable beats; :data:`rig.sim.script_arrays.SCRIPT_CHANNELS`) and the nod::

    patterns = build_patterns(seed, offsets)     # offsets: (2, 51, 3), the two bodies
    patterns.base.shape, patterns.patterns.shape # (2, POSE_SIZE), (2, C, POSE_SIZE)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.devices.skeleton import FINGERS, bone_index

from .pose import DOF, POSE_SIZE, ROOT_T, dof_index, pose_vector
from .script_arrays import SCRIPT_CHANNELS

__all__ = ["PosePatterns", "build_patterns"]

#: The rest pose (anatomical values, radians): arms down and a little forward, fingers relaxed.
_REST = {
    "ab.pitch": 0.02,
    "chest.pitch": 0.01,
    "neck.pitch": -0.04,
    "head.pitch": 0.03,
    "uarm.down": 1.45,
    "uarm.flex": 0.08,
    "uarm.lat": -0.05,
    "elbow.flex": 0.25,
    "elbow.pron": 0.15,
    "wrist.flex": 0.08,
    "Index1.flex": 0.30,
    "Index2.flex": 0.40,
    "Index3.flex": 0.25,
    "Middle1.flex": 0.35,
    "Middle2.flex": 0.45,
    "Middle3.flex": 0.30,
    "Ring1.flex": 0.40,
    "Ring2.flex": 0.50,
    "Ring3.flex": 0.30,
    "Pinky1.flex": 0.45,
    "Pinky2.flex": 0.55,
    "Pinky3.flex": 0.35,
    "Thumb1.flex": 0.20,
    "Thumb2.flex": 0.20,
    "Thumb3.flex": 0.15,
    "hipj.flex": 0.03,
    "hipj.abd": 0.04,
    "hipj.rot": 0.10,
    "knee.flex": 0.06,
    "ankle.dorsi": 0.03,
}
#: RMS of the idle sway per degree of freedom (radians; metres for the root).
_IDLE_RMS = {
    "root.x": 0.010,
    "root.z": 0.008,
    "hip.yaw": 0.03,
    "hip.pitch": 0.008,
    "hip.roll": 0.008,
    "ab.pitch": 0.012,
    "ab.roll": 0.008,
    "ab.yaw": 0.012,
    "chest.pitch": 0.012,
    "chest.roll": 0.008,
    "chest.yaw": 0.012,
    "neck.yaw": 0.04,
    "neck.pitch": 0.014,
    "neck.roll": 0.012,
    "head.yaw": 0.05,
    "head.pitch": 0.018,
    "head.roll": 0.015,
    "clav.elev": 0.01,
    "uarm.down": 0.03,
    "uarm.flex": 0.03,
    "uarm.lat": 0.02,
    "uarm.twist": 0.03,
    "elbow.flex": 0.05,
    "elbow.pron": 0.05,
    "wrist.flex": 0.05,
    "wrist.dev": 0.03,
}
_N_IDLE, _N_FINGER = 16, 20


def _hand_patterns() -> dict[str, dict[str, float]]:
    """The script channels' poses of one hand (anatomical values at full activation)."""
    fingers = FINGERS[1:]
    return {
        "space": {
            "uarm.down": -0.15,
            "uarm.flex": 0.32,
            "uarm.lat": -0.05,
            "uarm.twist": 0.3,
            "clav.elev": 0.02,
            "elbow.flex": 1.05,
            "elbow.pron": 0.35,
            "wrist.flex": -0.15,
            **{f"{f}{j}.flex": v for f in fingers for j, v in ((1, -0.2), (2, -0.2), (3, -0.1))},
            "Thumb2.flex": -0.1,
            "chest.pitch": 0.01,
        },
        "beat": {
            "elbow.flex": 0.35,
            "uarm.flex": 0.10,
            "uarm.down": -0.05,
            "wrist.flex": -0.35,
            **{f"{f}{j}.flex": v for f in fingers for j, v in ((1, -0.25), (2, -0.2), (3, -0.1))},
            **{f"{f}1.spread": v for f, v in (("Index", 0.06), ("Ring", -0.04), ("Pinky", -0.08))},
            "Thumb1.flex": -0.15,
            "Thumb2.flex": -0.1,
        },
        "point": {
            "uarm.down": -0.15,
            "uarm.flex": 1.0,
            "uarm.lat": -0.1,
            "uarm.twist": -0.3,
            "elbow.flex": -0.9,
            "elbow.pron": 0.3,
            "wrist.flex": -0.1,
            "Index1.flex": -0.15,
            "Index2.flex": -0.25,
            "Index3.flex": -0.2,
            **{f"{f}{j}.flex": v for f in ("Middle", "Ring", "Pinky") for j, v in ((1, 1.0), (2, 1.2), (3, 0.7))},
            "Thumb1.flex": 0.3,
            "Thumb2.flex": 0.4,
            "Thumb3.flex": 0.3,
        },
        "pdir": {"uarm.lat": 1.0},
        "micro": {
            "elbow.flex": 0.12,
            "uarm.flex": 0.03,
            "wrist.flex": -0.10,
            **{f"{f}{j}.flex": v for f in fingers for j, v in ((1, -0.08), (2, -0.06))},
        },
    }


@dataclass
class PosePatterns:
    """Both performers' rest pose ``base`` (2, D), sinusoid angular rates ``omega`` and ``phase`` (2, NS), and
    ``patterns`` (2, C, D): the NS sinusoid channels, then the script channels (per hand, then the nod)."""

    base: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    patterns: np.ndarray

    @property
    def n_sin(self) -> int:
        """How many of the channels are sinusoids (they come first)."""
        return self.omega.shape[1]


def build_patterns(seed: int, offsets: np.ndarray) -> PosePatterns:
    """The patterns of two performers with bone ``offsets`` (2, 51, 3), drawn from ``seed``."""
    rng = np.random.default_rng([seed, 0xB0D1])
    rest_vec = pose_vector(_REST)
    rest_vec[dof_index("ankle.inv", "L")] -= 0.04  # feet flat despite the hip abduction
    rest_vec[dof_index("ankle.inv", "R")] -= 0.04
    leg = offsets[:, bone_index("LShin"), 1] + offsets[:, bone_index("LFoot"), 1]  # negative
    freqs, phases, patterns = [], [], []
    for p in (0, 1):
        f, pat = _sinusoid_channels(rng, leg[p])
        freqs.append(f)
        phases.append(rng.uniform(0, 2 * np.pi, len(f)))
        patterns.append(pat)
    sin_patterns = np.array(patterns)  # (2, NS, D)
    style = rng.uniform(0.85, 1.15, size=2)  # how expansive each performer gestures
    all_patterns = np.concatenate([sin_patterns, _script_patterns(style)], axis=1)  # (2, C, D)
    return PosePatterns(np.stack([rest_vec, rest_vec]), 2 * np.pi * np.array(freqs), np.array(phases), all_patterns)


def _sinusoid_channels(rng: np.random.Generator, leg: float) -> tuple[list[float], np.ndarray]:
    """One performer's sinusoid channels: (frequencies (Hz), patterns (NS, D)): breathing, idle sway, finger drift.

    ``leg`` is the (negative) height of the hip joint above the ankle: the legs lean with the pelvis's sway.
    """
    f = [rng.uniform(0.21, 0.28)]  # breathing
    pat = [pose_vector({"chest.pitch": -0.012, "ab.pitch": -0.004, "clav.elev": 0.012})]
    for _ in range(_N_IDLE):
        f.append(float(np.exp(rng.uniform(np.log(0.04), np.log(0.5)))))
        pat.append(_idle_pattern(rng, leg))
    for side in "LR":
        for finger in FINGERS:
            for _ in range(_N_FINGER // 10):
                f.append(float(np.exp(rng.uniform(np.log(0.15), np.log(0.9)))))
                a = rng.normal(0.0, 0.045)
                drift = {f"{side}{finger}{j}.flex": gain * a for j, gain in ((1, 1.0), (2, 1.2), (3, 0.8))}
                pat.append(pose_vector(drift))
    pat = np.array(pat)
    # tenodesis: as the wrist extends the fingers flex, so even idle fingers follow their own wrist
    for side in "LR":
        wrist = pat[:, dof_index("wrist.flex", side)] * DOF["wrist.flex"][2]  # anatomical
        for finger in FINGERS[1:]:
            for j, gain in ((1, 0.45), (2, 0.35), (3, 0.2)):
                pat[:, dof_index(f"{finger}{j}.flex", side)] += DOF[f"{finger}{j}.flex"][2] * -gain * wrist
    return f, pat


def _idle_pattern(rng: np.random.Generator, leg: float) -> np.ndarray:
    """One idle-sway pattern: every DOF of :data:`_IDLE_RMS` at random, the arms independently."""
    values = {}
    for dof, rms in _IDLE_RMS.items():
        values[dof] = rms * rng.normal() * math.sqrt(2.0 / _N_IDLE)
    for side in "LR":  # the two arms drift independently
        for dof in ("uarm.down", "uarm.flex", "elbow.flex", "wrist.flex"):
            values[side + dof] = _IDLE_RMS[dof] * rng.normal() * math.sqrt(2.0 / _N_IDLE)
    vec = pose_vector({k: v for k, v in values.items() if k[0] not in "LR" or k[1:] not in DOF})
    vec += pose_vector({k: v for k, v in values.items() if k[0] in "LR" and k[1:] in DOF})
    # the feet stay put while the pelvis sways: the legs lean, the ankles compensate
    dx, dz = vec[ROOT_T], vec[ROOT_T + 2]
    lean_x, lean_z = dx / -leg, dz / -leg
    lean = {"Lhipj.abd": -lean_x, "Rhipj.abd": lean_x, "Lankle.inv": lean_x, "Rankle.inv": -lean_x}
    vec += pose_vector({**lean, "hipj.flex": -lean_z, "ankle.dorsi": lean_z})
    return vec


def _script_patterns(style: np.ndarray) -> np.ndarray:
    """(2, 2 × channels + 1, D): per performer the script channels of each hand, then the nod."""
    hand_patterns = _hand_patterns()
    ns = len(SCRIPT_CHANNELS)
    out = np.zeros((2, 2 * ns + 1, POSE_SIZE))
    for p in (0, 1):
        for h, side in enumerate("LR"):
            for c, name in enumerate(SCRIPT_CHANNELS):
                values = hand_patterns[name]
                scale = 1.0 if name in ("pdir",) else style[p]
                vec = pose_vector({k: v * scale for k, v in values.items() if "{s}" in DOF[k][0]}, sides=side)
                vec += 0.5 * pose_vector({k: v for k, v in values.items() if "{s}" not in DOF[k][0]})
                out[p, h * ns + c] = vec
        out[p, -1] = pose_vector({"neck.pitch": 0.35, "head.pitch": 0.65})  # × the nod amplitude
    # pointing turns the chest a little towards the target (direction + = the performer's left)
    for p in (0, 1):
        for h in (0, 1):
            out[p, h * ns + 3, dof_index("chest.yaw")] = 0.25 if h == 0 else -0.25
    return out
