"""rig.devices.skeleton: Motive's skeleton and the suit and glove layout, the one copy every room uses."""

from __future__ import annotations

import numpy as np
import pytest

from rig.devices import acoustics, skeleton
from rig.devices.skeleton import (
    BONE_IDS,
    BONE_NAMES,
    FINGER_BONES,
    FINGER_DIRECTIONS,
    FINGERS,
    GLOVE_MARKERS,
    HIP_HEIGHT,
    MARKER_NAMES,
    MARKER_SEGMENT,
    N_BODY_BONES,
    N_BONES,
    PARENT,
    PARENT_IDS,
    PARENTS,
    SKELETON,
    SUIT_MARKERS,
    bone_index,
    default_offset,
    side_less,
    side_of,
)


def test_bones_ids_and_parents_are_motives():
    assert N_BONES == 51 and N_BODY_BONES == 21
    assert sorted(BONE_IDS.tolist()) == list(range(1, 52))
    assert BONE_NAMES[:5] == ("Hip", "Ab", "Chest", "Neck", "Head") and BONE_NAMES[19:21] == ("LToe", "RToe")
    for i, bone in enumerate(SKELETON):
        assert PARENT[bone.name] == bone.parent
        if bone.parent is None:
            assert PARENTS[i] == -1 and PARENT_IDS[i] == 0
        else:
            assert PARENTS[i] < i, "a parent is listed before its children"
            assert PARENT_IDS[i] == SKELETON[PARENTS[i]].id
    assert FINGER_BONES == BONE_NAMES[N_BODY_BONES:]
    assert all(PARENT[f"{s}{f}1"] == f"{s}Hand" for s in "LR" for f in FINGERS)
    with pytest.raises(KeyError, match="no bone 'LWrist'"):
        bone_index("LWrist")


def test_every_marker_rides_on_a_bone_of_its_side():
    assert len(SUIT_MARKERS) == 37 and len(GLOVE_MARKERS) == 32 and len(set(MARKER_NAMES)) == 69
    assert list(MARKER_SEGMENT) == list(MARKER_NAMES)
    for marker, segment in MARKER_SEGMENT.items():
        assert segment in PARENT
        assert side_of(marker) == side_of(segment), marker
    unmarked = set(BONE_NAMES) - set(MARKER_SEGMENT.values())
    assert unmarked == {"Ab", "Neck", "LFoot", "RFoot", "LThumb1", "RThumb1"}


def test_average_offsets_mirror_and_stand_on_the_floor():
    for bone in BONE_NAMES[1:]:
        if side_of(bone) == "R":
            assert np.array_equal(default_offset(bone), default_offset("L" + side_less(bone)) * [-1.0, 1.0, 1.0])
    legs = sum(default_offset(f"L{b}")[1] for b in ("Shin", "Foot", "Toe"))
    assert -legs == pytest.approx(HIP_HEIGHT)
    for finger, direction in FINGER_DIRECTIONS.items():
        assert np.linalg.norm(direction) == pytest.approx(1.0), finger
    with pytest.raises(KeyError):
        default_offset("Hip")


def test_the_rooms_share_the_one_copy():
    import calibration.chain
    import features.motion
    import rig.export.skeleton
    import rig.sim.headsets
    import rig.sim.skeleton

    assert features.motion.FINGERS is skeleton.FINGERS and features.motion.FINGER_BONES is skeleton.FINGER_BONES
    assert rig.export.skeleton.MOTIVE_FINGER_BONES == frozenset(FINGER_BONES)
    assert calibration.chain.PARENT is skeleton.PARENT and rig.sim.skeleton.MARKER_SEGMENT is skeleton.MARKER_SEGMENT
    assert rig.sim.headsets.SPEED_OF_SOUND is acoustics.SPEED_OF_SOUND


def test_the_docstring_examples_run():
    import doctest

    import calibration.rotations
    import rig.sim.counter_noise
    import rig.sim.pose
    import rig.sim.skeleton

    for module in (skeleton, acoustics, rig.sim.skeleton, rig.sim.pose, rig.sim.counter_noise, calibration.rotations):
        assert doctest.testmod(module, raise_on_error=False).failed == 0, module.__name__
