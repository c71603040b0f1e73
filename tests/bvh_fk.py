"""Reading a BVH back for the tests, independently of rig.export: the ``bvh`` package parses it,
forward kinematics is computed here with standard BVH semantics (a joint's translation is its
position channel), so the writer's conventions are checked, not restated."""

from __future__ import annotations

from pathlib import Path

import bvh as bvhlib
import numpy as np
from scipy.spatial.transform import Rotation


def read_bvh(path: Path):
    """Joint names, parents, values (F, J, 6) via the ``bvh`` package."""
    mocap = bvhlib.Bvh(path.read_text())
    names = mocap.get_joints_names()
    parents = [names.index(mocap.joint_parent(n).name) if mocap.joint_parent(n) is not None else -1 for n in names]
    values = np.array([[float(v) for v in frame] for frame in mocap.frames]).reshape(mocap.nframes, len(names), 6)
    return mocap, names, parents, values


def bvh_positions(names, parents, values, *, rotations: bool = False):
    """World joint positions (F, J, 3) with standard BVH semantics: translation = position channel
    (and with ``rotations`` the joints' world rotations, a list of scipy Rotations)."""
    F, J, _ = values.shape
    world = [None] * J
    pos = np.zeros((F, J, 3))
    for j in range(J):
        rot = Rotation.from_euler("ZXY", values[:, j, 3:], degrees=True)
        p = parents[j]
        if p < 0:
            world[j], pos[:, j] = rot, values[:, j, :3]
        else:
            pos[:, j] = pos[:, p] + world[p].apply(values[:, j, :3])
            world[j] = world[p] * rot
    return (pos, world) if rotations else pos


def end_site(path: Path, joint: str) -> np.ndarray:
    """The OFFSET of ``joint``'s End Site, read from the file's text."""
    text = path.read_text()
    block = text[text.index(f"JOINT {joint}\n"):]
    block = block[block.index("End Site"):]
    line = next(ln for ln in block.splitlines() if ln.strip().startswith("OFFSET"))
    return np.array([float(v) for v in line.split()[1:4]])


def feet_heights(path: Path) -> dict[str, np.ndarray]:
    """Per frame, the height (cm) of each ankle (``b_<s>_foot``) and ball of the foot (its End Site)."""
    mocap, names, parents, values = read_bvh(path)
    pos, world = bvh_positions(names, parents, values, rotations=True)
    out = {}
    for s in "lr":
        j = names.index(f"b_{s}_foot")
        out[f"{s}_ankle"] = pos[:, j, 1]
        out[f"{s}_ball"] = (pos[:, j] + world[j].apply(end_site(path, f"b_{s}_foot")))[:, 1]
    return out
