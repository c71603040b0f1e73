"""A CI-sized part of ``bench/sync_truth.py``: real lab takes under faults, every verdict checked against the truth.

The simulated lab runs as its own process (``rig sim --truth``) and ``rig record`` records it
through real device URLs (:mod:`rig.sim.lab`); the judge (:mod:`rig.sim.judge`) finds the true
position of every frame from the recorded audio's content and the simulator's truth, never
from the sync map. Each take is judged with every method (the evidence of the others taken
away), so one take checks four promises.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

from sync_truth import judge_cells  # noqa: E402

from rig.sim.lab import record_lab_take  # noqa: E402

pytestmark = pytest.mark.timeout(240) if hasattr(pytest.mark, "timeout") else []

CELLS = {
    # two faults in one take at 360 fps: blocks lost with no flag (the pulse train sees them modulo
    # a period: only the frames and LTC can count the periods), then Motive restarts
    "drop2+restart@360": (360.0, "overflow@9:2,restart@14"),
    # a real JACK xrun (flagged, nothing lost) and the pulse box unplugged for 3 s
    "xrun+disconnect@90": (90.0, "xrun@9,disconnect@10:3"),
}


@pytest.fixture(scope="module", params=list(CELLS))
def judged(request, tmp_path_factory):
    fps, faults = CELLS[request.param]
    take = record_lab_take(tmp_path_factory.mktemp(request.param.replace("@", "-").replace("+", "-")), fps, faults, seconds=12)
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


def test_ltc_aligns_within_a_sample_without_the_pulse(judged):
    name, cells = judged
    c = cells["ltc"]
    assert c.used == "ltc" and c.max_error_s < 1 / 48_000, (name, c)
    assert c.mapped_share >= 0.99 and np.isfinite(c.max_error_s)
