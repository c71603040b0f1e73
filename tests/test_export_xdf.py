"""rig.export.xdf's writer read back by pyxdf (the reference reader), with and without its dejitter."""

from __future__ import annotations

import numpy as np
import pyxdf
import pytest

from rig.export.metadata import parse_protocol_step
from rig.export.xdf import XdfWriter


def _load(path, **kw):
    streams, header = pyxdf.load_xdf(str(path), **kw)
    return {s["info"]["name"][0]: s for s in streams}, header


def _mocap_like(w: XdfWriter, name: str, can_drop: bool) -> np.ndarray:
    """90 Hz for 30 s with 10 frames dropped at 12 s: stamps on the exact grid, as the sync map gives them."""
    k = np.arange(2700)
    k = k[(k < 1080) | (k >= 1090)]
    stamps = 0.5 + k / 90.0
    desc = {"synchronization": {"can_drop_samples": "true"}} if can_drop else {}
    sid = w.add_stream(name, "MoCap", 3, 90.0, "float32", desc=desc)
    for a in range(0, len(k), 500):
        w.samples(sid, np.column_stack([k, -k, 2 * k])[a : a + 500], stamps[a : a + 500])
    w.clock_offset(sid, stamps[0], 0.0)
    w.clock_offset(sid, stamps[-1], 0.0)
    return stamps


def test_regular_streams_keep_their_exact_stamps_with_either_dejitter_setting(tmp_path):
    path = tmp_path / "t.xdf"
    with XdfWriter(path, header={"take": "T1"}) as w:
        stamps = _mocap_like(w, "mocap", can_drop=True)
        plain = _mocap_like(w, "plain", can_drop=False)
    for dejitter in (True, False):
        streams, header = _load(path, dejitter_timestamps=dejitter)
        assert header["info"]["take"] == ["T1"]
        s = streams["mocap"]
        assert np.array_equal(s["time_stamps"], stamps)
        assert s["time_series"].dtype == np.float32 and s["time_series"].shape == (len(stamps), 3)
        assert s["time_series"][1080, 0] == 1090  # the values after the gap are the ones written there
        assert float(s["footer"]["info"]["sample_count"][0]) == len(stamps)
        assert float(s["footer"]["info"]["first_timestamp"][0]) == stamps[0]
        assert float(s["footer"]["info"]["last_timestamp"][0]) == stamps[-1]
    # why the regular streams carry can_drop_samples (and the docs say dejitter_timestamps=False):
    # pyxdf's default dejitter draws one line through a 111 ms gap (shorter than its 5.6 s break)
    smeared, _ = _load(path)
    assert np.max(np.abs(smeared["plain"]["time_stamps"] - plain)) > 0.02
    exact, _ = _load(path, dejitter_timestamps=False)
    assert np.array_equal(exact["plain"]["time_stamps"], plain)


def test_chunks_stamped_on_their_first_sample_are_reconstructed(tmp_path):
    path = tmp_path / "a.xdf"
    sr = 48000
    x = np.sin(np.arange(3 * sr) / 50.0).astype(np.float32)
    starts = {0: 0.25, sr: 1.25, 2 * sr: 2.5}  # a gap of 0.25 s before the third second: a new stamp
    with XdfWriter(path) as w:
        sid = w.add_stream("P01 headset", "Audio", 1, float(sr), "float32", desc={"synchronization": {"can_drop_samples": "true"}})
        for a, t in starts.items():
            w.samples(sid, x[a : a + sr, None], [t], stamp="first")
    for dejitter in (True, False):
        s, _ = _load(path, dejitter_timestamps=dejitter)
        s = s["P01 headset"]
        expected = np.concatenate([t + np.arange(sr) / sr for t in starts.values()])
        assert np.max(np.abs(s["time_stamps"] - expected)) < 1e-9
        assert np.array_equal(s["time_series"][:, 0], x)


def test_string_markers_round_trip(tmp_path):
    path = tmp_path / "m.xdf"
    rows = [["create", "{}"], ["laugh", '{"kind": "mark", "label": "laugh"}'], ["ünïcode", "x" * 300]]
    with XdfWriter(path) as w:
        sid = w.add_stream("markers", "Markers", 2, 0.0, "string")
        w.samples(sid, rows, [-0.01, 1.5, 3.25])
        w.boundary()
    s, _ = _load(path)
    assert s["markers"]["time_series"] == rows
    assert np.array_equal(s["markers"]["time_stamps"], [-0.01, 1.5, 3.25])
    with XdfWriter(tmp_path / "bad.xdf") as w:
        with pytest.raises(ValueError):
            w.add_stream("x", "Markers", 1, 0.0, "complex")


def test_the_protocol_step_is_parsed_as_the_runner_writes_it():
    assert parse_protocol_step("conversation: conversation1 talk (topics: What makes a good teacher?; food (and drink))") == {
        "kind": "conversation", "subsession": "conversation1", "phase": "talk",
        "topics": ["What makes a good teacher?", "food (and drink)"]}  # fmt: skip
    assert parse_protocol_step("retelling: retelling1 tell") == {"kind": "retelling", "subsession": "retelling1", "phase": "tell", "topics": []}
    assert parse_protocol_step("whatever the operator typed")["subsession"] is None
    assert parse_protocol_step(None)["topics"] == []
