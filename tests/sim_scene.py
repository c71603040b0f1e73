"""A small scene for the simulated Motive's protocol tests (the performers have their own tests)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.natnet import LabeledMarkers, MarkerSetData, MarkerSetDescription, RigidBodies, RigidBodyDescription, SkeletonData, SkeletonDescription


@dataclass
class SceneFrame:
    marker_sets: list = field(default_factory=list)
    skeletons: list = field(default_factory=list)
    labeled_markers: LabeledMarkers = field(default_factory=LabeledMarkers)
    rigid_bodies: RigidBodies | None = None


class TinyScene:
    """One skeleton of ``n_bones`` swaying in x, two labeled markers."""

    def __init__(self, n_bones: int = 4):
        self.n_bones = n_bones

    def model_definitions(self):
        bones = [RigidBodyDescription(f"Tiny_Bone{k}", k, k - 1 if k > 1 else 0, [0, 0.1, 0]) for k in range(1, self.n_bones + 1)]
        return [MarkerSetDescription("Tiny", ("M1", "M2")), SkeletonDescription("Tiny", 1, bones)]

    def frame(self, k: int, T: float) -> SceneFrame:
        n = self.n_bones
        positions = np.zeros((n, 3))
        positions[:, 0] = np.sin(T)
        bones = RigidBodies.from_columns((1 << 16) | np.arange(1, n + 1), positions, np.tile([0, 0, 0, 1.0], (n, 1)))
        markers = LabeledMarkers.from_columns(LabeledMarkers.make_id(1, [1, 2]), np.full((2, 3), T))
        return SceneFrame([MarkerSetData("Tiny", np.full((2, 3), T))], [SkeletonData(1, bones)], markers)
