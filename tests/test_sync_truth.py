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
