"""Participant profiles: versioned, exclusive, validated on load."""

from __future__ import annotations

import json
import threading

import pytest

from calibration.profile import ParticipantProfile, ProfileError, ProfileStore


def _profile(name="P01", length=0.31):
    return ParticipantProfile.new(name, skeleton={"method": "test", "bones": {"LFArm": {"length_m": length, "offset_m": [length, 0, 0],
                                                                                       "confidence": 0.9, "frames_used": 100}}})  # fmt: skip


def test_versions_are_kept_and_the_newest_loads(tmp_path):
    store = ProfileStore(tmp_path)
    first = store.save(_profile(length=0.30))
    second = store.save(_profile(length=0.31))
    assert first.name == "v0001.json" and second.name == "v0002.json"
    assert store.versions("P01") == [1, 2] and store.participants() == ["P01"]
    latest = store.load("P01")
    assert latest.version == 2 and latest.supersedes == 1 and latest.bone_lengths() == {"LFArm": 0.31}
    assert store.load("P01", version=1).bone_lengths() == {"LFArm": 0.30}
    ref = store.reference("P01")
    assert ref["version"] == 2 and ref["path"] == "profiles/P01/v0002.json" and len(ref["sha256"]) == 64


def test_concurrent_saves_get_distinct_versions(tmp_path):
    store = ProfileStore(tmp_path)
    threads = [threading.Thread(target=store.save, args=(_profile(),)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert store.versions("P01") == list(range(1, 9))


def test_errors_name_the_file_and_field(tmp_path):
    store = ProfileStore(tmp_path)
    with pytest.raises(ProfileError, match="rig calibrate --participant P09"):
        store.load("P09")
    path = store.save(_profile())
    obj = json.loads(path.read_text())
    obj["skeleton"]["bones"]["LFArm"]["length_m"] = 31.0
    path.write_text(json.dumps(obj))
    with pytest.raises(ProfileError, match=r"v0001.json: skeleton.bones.LFArm.length_m: 31.0"):
        store.load("P01")
    with pytest.raises(ProfileError, match="has no profile version 7"):
        store.load("P01", version=7)
    with pytest.raises(ValueError):
        ParticipantProfile.new("../etc")
