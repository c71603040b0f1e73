"""A CI-sized part of ``bench/sync_truth.py``: real lab takes under faults, every verdict checked against the truth.

The simulated lab runs as its own process (``rig sim --truth``) and ``rig record`` records it
through real device URLs (:mod:`rig.sim.lab`); the judge (:mod:`rig.sim.judge`) finds the true
position of every frame from the recorded audio's content and the simulator's truth, never
from the sync map. Each take is judged with every method (the evidence of the others taken
away), so one take checks four promises.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

from sync_truth import judge_cells  # noqa: E402

from rig.sim.judge import Judge  # noqa: E402
from rig.sim.lab import record_lab_take  # noqa: E402
from rig.take import info  # noqa: E402

pytestmark = pytest.mark.timeout(240) if hasattr(pytest.mark, "timeout") else []

# Fault times are the simulator's: the take starts 3-8 s after it does (rig record brings up its recorders),
# so they sit in the middle of a 20-s take.
CELLS = {
    # two faults in one take at 360 fps: blocks lost with no flag (the pulse train sees them modulo
    # a period: only the frames and LTC can count the periods), then Motive restarts
    "drop2+restart@360": (360.0, "overflow@12:2,restart@16"),
    # a real JACK xrun (flagged, nothing lost), the pulse box unplugged for 3 s, and the JACK server gone for 3 s
    # (the audio recorder closes its segment, a fresh one records the next when the server is back)
    "xrun+disconnect+jack@90": (90.0, "xrun@11,disconnect@12:3,jack-restart@15:3"),
}


@pytest.fixture(scope="module", params=list(CELLS))
def judged(request, tmp_path_factory):
    fps, faults = CELLS[request.param]
    take = record_lab_take(tmp_path_factory.mktemp(request.param.replace("@", "-").replace("+", "-")) / "lab", fps, faults, seconds=20)
    return request.param, {c.method: c for c in judge_cells(take, request.param, fps, faults)}


def test_no_mapped_frame_is_outside_its_bound(judged):
    name, cells = judged
    assert set(cells) == {"sync", "sync+ltc", "ltc", "box", "box*"}, cells
    for method, c in cells.items():
        assert c.outside == 0, (name, method, c)
        assert c.rows > 0 and c.mapped > 0, (name, method, c)


def test_the_sync_channel_promises_a_microsecond_and_maps_the_untouched_frames(judged):
    name, cells = judged
    for method in ("sync", "sync+ltc", "ltc"):
        c = cells[method]
        assert c.used in ("sync_channel", "ltc"), (name, method, c)
        assert c.bound_s <= (1e-6 if c.used == "sync_channel" else 1 / 48_000), (name, method, c)
        assert c.untouched_share >= 0.99, (name, method, c)
        assert c.max_error_s <= c.bound_s


def recorded_span_s(take: Path) -> tuple[float, float]:
    """The genlock seconds the take's audio covers, from the truth (the simulator's clock, as the faults are timed)."""
    truth = take.parents[2] / "truth"
    judge = Judge.load(truth, take)
    fs = json.loads((truth / "meta.json").read_text())["sample_rate"]
    return min(p.signal for p in judge.pieces) / fs, max(p.signal + p.length for p in judge.pieces) / fs


def test_the_take_tells_what_happened(judged):
    """Every fault that fell inside the take is in its warnings (rig take info shows them): the operator is told."""
    name, cells = judged
    take = Path(cells["sync"].take)
    summary = info(take)
    assert summary["state"] == "ready" and summary["verdict"] in ("locked", "degraded") and summary["bound_s"] == 1e-6
    t0, t1 = recorded_span_s(take)
    expected = {  # fault → what the take must say when the fault fell inside it (the take starts when rig record is up)
        "overflow": lambda w: "lost" in w and "without an overflow flag" in w,
        "restart": lambda w: "Motive restarted" in w,
        "disconnect": lambda w: "pulse box disconnect" in w,
        "jack-restart": lambda w: "audio" in w and ("stopped" in w or "no audio" in w),
    }  # fmt: skip
    checked = 0
    for item in CELLS[name][1].split(","):
        key, _, when = item.partition("@")
        at = float(when.split(":")[0])
        if key in expected and t0 + 1.0 < at < t1 - 1.0:
            assert any(expected[key](w) for w in summary["warnings"]), (item, summary["warnings"])
            checked += 1
    assert checked >= 1, f"no fault fell inside the take ({t0:.1f}..{t1:.1f} s): the machine was too slow to start rig record"
    if "jack" in name and t0 + 1.0 < 15.0 < t1 - 1.0:
        assert summary["recorder_restarts"]["audio"] >= 1  # the device came back into a new segment


def test_ltc_aligns_within_a_sample_without_the_pulse(judged):
    name, cells = judged
    c = cells["ltc"]
    assert c.used == "ltc" and c.max_error_s < 1 / 48_000, (name, c)
    assert c.untouched_share >= 0.99 and np.isfinite(c.max_error_s)


def test_the_time_of_day_is_the_timecode_motive_stamped(judged):
    """sync.json's time of day (genlock + offset) puts every frame where the simulator's LTC says, to a frame."""
    from rig.sim.rig import LTC_START
    from rig.take.syncmap import SyncMap

    name, cells = judged
    take = Path(cells["sync"].take)
    sm = SyncMap.load(take)
    tod = sm.stats["time_of_day"]
    assert tod["timecode_rate"] == "30" and tod["drop_frame"] is False and tod["frames"] > 0
    judge = Judge.load(take.parents[2] / "truth", take)
    hh, mm, ss, ff = (int(x) for x in LTC_START.split(":"))
    truth = hh * 3600 + mm * 60 + ss + ff / 30 + judge.genlock_of(sm.frame_number, sm.mocap_segment)  # sim genlock 0 = LTC_START
    ours = sm.genlock_time + tod["offset_s"]
    ok = np.isfinite(truth) & np.isfinite(ours)
    assert ok.sum() > 0.9 * len(ok)
    assert np.max(np.abs(ours[ok] - truth[ok])) <= 1.0 / CELLS[name][0] + 1e-6, name


def sim_origin(take, judged) -> float:
    """The simulator's genlock time of the take's genlock 0, from the judge (the truth of every frame)."""
    name, cells = judged
    judge = Judge.load(take.path.parents[2] / "truth", take.path)
    truth = judge.genlock_of(take.sync.frame_number, take.sync.mocap_segment)
    return float(np.nanmedian(truth - take.sync.genlock_time))


def _xdf_chunks(path: Path) -> list[tuple[int, int | None, bytes]]:
    """(tag, stream id, content) of every chunk, read here from the XDF 1.0 specification, not by the writer."""
    import struct

    data = path.read_bytes()
    assert data[:4] == b"XDF:"
    at, out = 4, []
    while at < len(data):
        width = data[at]
        length = int.from_bytes(data[at + 1 : at + 1 + width], "little")
        body = data[at + 1 + width : at + 1 + width + length]
        tag = struct.unpack("<H", body[:2])[0]
        sid = struct.unpack("<I", body[2:6])[0] if tag in (2, 3, 4, 6) else None
        out.append((tag, sid, body[6:] if sid is not None else body[2:]))
        at += 1 + width + length
    return out


def test_the_xdf_export_is_interleaved_snapped_and_says_every_gap_and_restart(judged, tmp_path, caplog):
    """pyxdf loads it without a warning; the pulses sit on the grid where the simulator sent them; the markers say
    the audio gap and Motive's restart where the sync map has them; chunks come in time order with Boundary and
    ClockOffset chunks between, as LabRecorder writes them."""
    import csv
    import logging

    import pyxdf

    from rig.export.xdf import write_xdf
    from rig.take.aligned import open_aligned

    name, cells = judged
    take = open_aligned(Path(cells["sync"].take))
    take.cast = {"P01": {"asset": "Performer1", "channel": 1}}  # the lab's takes name no one: a headset to export
    path = tmp_path / "take.xdf"
    write_xdf(path, take)
    with caplog.at_level(logging.WARNING, logger="pyxdf"):
        streams, _ = pyxdf.load_xdf(str(path))
    assert not [r for r in caplog.records if r.name.startswith("pyxdf")], caplog.records
    by = {s["info"]["name"][0]: s for s in streams}
    fps = CELLS[name][0]
    # the pulses: on the grid, and each where the simulator's box sent it (its truth, on the take's genlock)
    pulses = by["pulses"]
    k = pulses["time_stamps"] * fps
    truth = {int(r["box_us"]): float(r["genlock_time"]) for r in csv.DictReader(open(take.path.parents[2] / "truth" / "pulsebox.csv")) if r["kind"] == "pulse"}
    sim = np.array([truth.get(int(us), np.nan) for us in pulses["time_series"][:, 1]])
    origin = sim - pulses["time_stamps"]
    assert np.nanmax(origin) - np.nanmin(origin) < 1e-9  # counted: one origin for every pulse
    timing = pulses["info"]["desc"][0]["timing"][0]
    if fps <= 120:  # the host clock's phase is good to ~1 ms: a quarter period at 90 fps
        assert np.abs(k - np.round(k)).max() < 1e-6 and "snapped_by_s" in timing, timing
        assert abs(np.nanmedian(origin) - sim_origin(take, judged)) < 1e-9  # and on the right grid point
    else:  # at 360 fps it may not be: then the stream says so, with the phase it kept
        assert "snapped_by_s" in timing or "not_snapped" in timing, timing
    labels = [row[0] for row in by["markers"]["time_series"]]
    stamps = by["markers"]["time_stamps"]
    if "jack" in name:
        gap = next(i for i, label in enumerate(labels) if label.startswith("audio gap"))
        at = next(g for g in take.sync.gaps if g["stream"] == "audio")["at_sample"]
        a, t = take.sync.audio_sample, take.sync.genlock_time
        before = np.flatnonzero(np.isfinite(a) & np.isfinite(t) & (a < at))[-1]  # the last frame heard before it
        assert abs(stamps[gap] - (t[before] + (at - a[before]) / 48_000)) < 1e-3
        # the headset stream stays regular across the gap (zeros there, as in the WAV): 48 kHz exactly
        headset = by["P01 headset"]
        n_gap = int(labels[gap].split()[2])
        assert headset["info"]["effective_srate"] == pytest.approx(48_000, abs=1e-6)
        assert len(headset["time_stamps"]) == take.audio_length + n_gap
        inside = (headset["time_stamps"] > stamps[gap] + 1e-3) & (headset["time_stamps"] < stamps[gap] + n_gap / 48_000 - 1e-3)
        assert inside.sum() > 0.99 * n_gap and not headset["time_series"][inside].any()
    if "restart" in name:
        restart = stamps[labels.index("motive restart (run 1)")]
        first = take.sync.genlock_time[np.flatnonzero(take.sync.mocap_segment == 1)[0]]
        assert restart == first
    chunks = _xdf_chunks(path)
    tags = [c[0] for c in chunks]
    assert tags[0] == 1 and set(tags[1 : 1 + len(streams)]) == {2}  # the file header, then every stream header
    assert 5 in tags and 4 in tags and tags[-len(streams):] == [6] * len(streams)  # boundaries, offsets, footers
    firsts = []
    for tag, sid, content in chunks:
        if tag == 3:  # Samples: the first sample's stamp follows the count and its stamp-length byte
            width = content[0]
            assert content[1 + width] == 8
            firsts.append(np.frombuffer(content[2 + width : 10 + width], "<f8")[0])
    assert len({sid for tag, sid, _ in chunks if tag == 3}) == len(streams)
    assert np.all(np.diff(firsts) >= 0)  # interleaved in time, whatever the stream
