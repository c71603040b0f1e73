"""The sync map container: storage, and the consumer API (audio of frames, frame at a sample)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.take.syncmap import Segment, SyncMap


def make_map(n=100, gap_after=None):
    frames = np.arange(1000, 1000 + n, dtype=np.int64)
    if gap_after is not None:
        frames[gap_after:] += 5  # five frames never arrived
    k = frames - 1000
    return SyncMap(
        frame_number=frames, mocap_segment=np.zeros(n, np.int64), genlock_time=k / 90.0,
        audio_sample=100.25 + k * 1600 / 3, audio_segment=np.zeros(n, np.int64), fps=90.0, sample_rate=48_000,
        method="sync_channel", verdict="locked", segments=[Segment("audio", 0, 10**6, "locked", phase=100.25, slope=1600 / 3)],
        warnings=["example"], stats={"x": float("nan")},
    )  # fmt: skip


def test_save_and_load_round_trip(tmp_path):
    sm = make_map()
    npz, js = sm.save(tmp_path)
    assert npz.exists() and js.exists()
    meta = json.loads(js.read_text())  # strict JSON: NaN became null
    assert meta["verdict"] == "locked" and meta["stats"]["x"] is None
    back = SyncMap.load(tmp_path)
    assert np.array_equal(back.audio_sample, sm.audio_sample) and back.audio_sample.dtype == np.float64
    assert back.frame_number.dtype == np.int64 and back.segments[0].phase == 100.25


def test_audio_range_tiles_the_audio():
    sm = make_map()
    a = sm.audio_range(0, 9)
    b = sm.audio_range(10, 19)
    assert a[1] == b[0]  # consecutive frames own consecutive samples
    assert abs((b[1] - b[0]) - 10 * 1600 / 3) <= 1
    with pytest.raises(IndexError):
        sm.audio_range(5, 200)


def test_frame_at_sample_and_gaps():
    sm = make_map(gap_after=50)
    assert sm.frame_at_sample(100.25) == 0
    assert sm.frame_at_sample(100.25 + 10 * 1600 / 3 + 200) == 10
    row = sm.row_of(1060)
    assert sm.frame_at_sample(sm.audio_sample[row]) == row
    with pytest.raises(KeyError, match="no mocap frame"):
        sm.frame_at_sample(100.25 + 52 * 1600 / 3)  # inside the five missing frames
    with pytest.raises(KeyError, match="not in the take"):
        sm.row_of(1052)


def test_bad_maps_are_refused():
    with pytest.raises(ValueError, match="verdict"):
        SyncMap(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(1), np.zeros(1, np.int64), 90.0, 48_000,
                "sync_channel", "great")
    with pytest.raises(ValueError, match="rows"):
        SyncMap(np.zeros(2, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(1), np.zeros(1, np.int64), 90.0, 48_000,
                "sync_channel", "locked")
