"""Offline range-of-motion takes from the simulator's own geometry, for the skeleton calibration tests.

``rom_take(Body.random(3), seed=3)`` gives a T-pose (2 s) and then ~60 s of smooth random
joint rotations of large amplitude: every ball joint off rest in all its axes, knees flexing
and twisting, ankles in three axes, the toes and the finger joints flexing 0-80 deg (the
finger IP joints and the toes as hinges, the MCP joints with abduction). Markers are the bone
world transforms times ``Body.marker_offsets()`` plus N(0, 0.15 mm) per axis, exactly the
way :mod:`rig.sim.performers` makes them.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from rig.devices.skeleton import BONE_NAMES, FINGERS, MARKER_NAMES, N_BONES, bone_index
from rig.sim.skeleton import Body, forward_kinematics

X, Y, Z = np.eye(3)

#: (axis, amplitude rad, mean rad) terms of every joint's local rotation (left side; right mirrored).
_SPINE_TERMS = {
    "Ab": [(X, 0.30, 0), (Y, 0.35, 0), (Z, 0.25, 0)],
    "Chest": [(X, 0.25, 0), (Y, 0.30, 0), (Z, 0.22, 0)],
    "Neck": [(X, 0.35, 0), (Y, 0.45, 0), (Z, 0.30, 0)],
    "Head": [(X, 0.35, 0), (Y, 0.50, 0), (Z, 0.30, 0)],
}
_BODY_TERMS = {
    "Shoulder": [(Y, 0.30, 0), (Z, 0.30, 0.05), (X, 0.10, 0)],
    "UArm": [(X, 0.9, 0), (Y, 0.8, 0.2), (Z, 0.8, -0.3)],
    "FArm": [(X, 0.8, 0), (Y, 0.7, 0.7), (Z, 0.15, 0)],
    "Hand": [(X, 0.25, 0), (Y, 0.4, 0), (Z, 0.7, 0)],
    "Thigh": [(X, 0.6, -0.2), (Z, 0.35, 0.1), (Y, 0.4, 0)],
    "Shin": [(X, 0.6, 0.7), (Y, 0.35, 0)],
    "Foot": [(X, 0.45, 0), (Z, 0.30, 0), (Y, 0.25, 0)],
    "Toe": [(X, 0.3, 0.3)],
}


def _signal(rng, t, n=4):
    """A smooth random signal of unit-ish amplitude (a sum of slow sinusoids)."""
    f = rng.uniform(0.06, 0.35, n)
    a = rng.uniform(0.5, 1.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    s = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None])).sum(axis=0)
    return s / a.sum() * 1.6


def rom_take(body: Body, seed: int = 0, *, duration: float = 60.0, fps: float = 90.0, tpose_s: float = 2.0,
             noise: float = 0.00015, freeze: tuple[str, ...] = (), yaw: float = 0.4, position=(0.3, 0.0, -0.8)):
    """(markers (n, M, 3) with noise, truth dict) of a T-pose then a range-of-motion sequence."""
    rng = np.random.default_rng([seed, 0x0A0A])
    n = int(round(duration * fps))
    t = np.arange(n) / fps
    ramp = np.clip((t - tpose_s) / 1.5, 0, 1)
    env = ramp * ramp * (3 - 2 * ramp)  # smoothstep: exactly the T-pose for the first tpose_s
    offsets = body.offsets()
    rotvec = np.zeros((n, N_BONES, 3))

    def add(bone, axis, amp, mean):
        rotvec[:, bone_index(bone)] += env[:, None] * (mean + amp * _signal(rng, t))[:, None] * axis

    for side, sx in (("L", 1.0), ("R", -1.0)):
        mirror = np.array([1.0, sx, sx])  # a left rotation about X/Y/Z mirrors to X/-Y/-Z on the right
        for seg, terms in _BODY_TERMS.items():
            for axis, amp, mean in terms:
                add(f"{side}{seg}", axis * mirror, amp, mean)
        for finger in FINGERS:
            direction = offsets[bone_index(f"{side}{finger}3")]
            direction = direction / np.linalg.norm(direction)
            hinge = np.cross(direction, Y)
            hinge /= np.linalg.norm(hinge)
            for j in (1, 2, 3):
                flex = -(0.7 + 0.7 * np.clip(_signal(rng, t), -1, 1))  # 0..80 deg of flexion
                if finger == "Thumb" and j == 1:
                    for axis in (X, Y, Z):
                        add(f"{side}Thumb1", axis, 0.3, 0.0)
                    continue
                rotvec[:, bone_index(f"{side}{finger}{j}")] += (env * flex)[:, None] * hinge
                if j == 1:
                    add(f"{side}{finger}1", Y, 0.2, 0.0)
    for bone, terms in _SPINE_TERMS.items():
        for axis, amp, mean in terms:
            add(bone, axis, amp, mean)
    for bone in freeze:
        rotvec[:, bone_index(bone)] = 0.0
    root = np.zeros((n, 3))
    root[:, 0] = yaw + env * 0.5 * _signal(rng, t)
    root_rot = Rotation.from_euler("y", root[:, :1]) * Rotation.from_rotvec(env[:, None] * np.c_[0.12 * _signal(rng, t), 0 * t, 0.08 * _signal(rng, t)])
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(n, N_BONES, 3, 3)
    local[:, 0] = root_rot.as_matrix()
    pos = np.zeros((n, 3))
    pos[:] = position
    pos[:, 1] = offsets[0, 1]
    pos[:, 0] += env * 0.05 * _signal(rng, t)
    pos[:, 2] += env * 0.05 * _signal(rng, t)
    world_r, world_p = forward_kinematics(local, pos, offsets)
    mb, mo = body.marker_offsets()
    markers = world_p[:, mb] + np.einsum("nmij,mj->nmi", world_r[:, mb], mo)
    markers = markers + rng.normal(0.0, noise, markers.shape)
    truth = {"lengths": body.bone_lengths(), "offsets": dict(zip(BONE_NAMES, offsets)), "tpose_frames": np.arange(int(tpose_s * fps)),
             "names": MARKER_NAMES, "fps": fps}  # fmt: skip
    return markers, truth


def drop_markers(markers: np.ndarray, rate: float, seed: int = 0, burst_share: float = 0.5) -> np.ndarray:
    """NaN out ``rate`` of the marker observations: part at random, part in bursts of 5-60 frames."""
    rng = np.random.default_rng([seed, 0xD0D0])
    out = markers.copy()
    n, m, _ = out.shape
    lost = rng.random((n, m)) < rate * (1 - burst_share)
    target = rate * burst_share * n * m
    done = 0
    while done < target:
        length = int(rng.integers(5, 61))
        j = int(rng.integers(m))
        a = int(rng.integers(0, n - length))
        lost[a : a + length, j] = True
        done += length
    out[lost] = np.nan
    return out
