"""The audio callback's ring: blocks copied whole across the wrap, a full ring loses blocks flagged, the timing figures."""

from __future__ import annotations

import functools
import threading
import time

import numpy as np
import soundfile as sf

from rig.audio import INPUT_OVERFLOW, AudioCapture, parse_audio_url, read_block_log
from rig.audio.ring import RING_OVERRUN, BlockRing, CallbackTimes
from rig.sim.conversation import Conversation
from rig.sim.headsets import HeadsetSignal
from rig.sim.inproc_audio import InProcessInputStream
from rig.sim.timeline import HostClock, Timeline

FS = 48_000


def _block(start: int, frames: int, channels: int = 3) -> np.ndarray:
    # every sample names its frame and channel, so a misplaced copy shows
    return (np.arange(start, start + frames)[:, None] * 10 + np.arange(channels)[None, :]).astype(np.float32)


def test_blocks_come_out_whole_and_in_order_across_the_wrap():
    ring = BlockRing(channels=3, seconds=1000 / FS, sample_rate=FS)  # 1000 samples: blocks of 300 wrap
    first = 0
    for round_ in range(5):
        for _ in range(3):
            assert ring.put(_block(first, 300), None, first, 0.0, 0.0, 1_000 + first, 0)
            first += 300
        out = list(ring.drain())
        assert [int(r["first_sample"]) for r, _ in out] == [first - 900, first - 600, first - 300]
        for row, block in out:
            assert np.array_equal(block, _block(int(row["first_sample"]), 300))
        assert ring.depth == 0 and ring.depth_frames == 0
    assert ring.overruns == 0


def test_columns_are_picked_without_a_fancy_index():
    ring = BlockRing(channels=2, seconds=0.1, sample_rate=FS)
    ring.put(_block(0, 64, channels=4), [3, 1], 0, 0.0, 0.0, 0, 0)
    (_, block), = ring.drain()
    assert np.array_equal(block, _block(0, 64, channels=4)[:, [3, 1]])


def test_a_full_ring_loses_the_block_and_flags_the_next_one_stored():
    ring = BlockRing(channels=3, seconds=600 / FS, sample_rate=FS)
    assert ring.put(_block(0, 300), None, 0, 0.0, 0.0, 0, 0)
    assert ring.put(_block(300, 300), None, 300, 0.0, 0.0, 0, 0)
    assert not ring.put(_block(600, 300), None, 600, 0.0, 0.0, 0, 0)  # full: lost
    assert ring.overruns == 1
    list(ring.drain())
    assert ring.put(_block(900, 300), None, 600, 0.0, 0.0, 0, 0x1)
    (row, _), = ring.drain()
    assert int(row["flags"]) == 0x1 | INPUT_OVERFLOW | RING_OVERRUN
    assert ring.put(_block(1200, 300), None, 900, 0.0, 0.0, 0, 0)
    (row, _), = ring.drain()
    assert int(row["flags"]) == 0  # only the first block after the loss


def test_callback_times_histogram_lateness_and_high_water():
    times = CallbackTimes(FS)
    rows = np.zeros(3, BlockRing(1, 0.01, FS).rows.dtype)
    base = 5_000_000_000
    for i, (cb_ns, late_ns) in enumerate([(20_000, 0), (3_000, 7_000_000), (600_000, 0)]):
        rows[i]["first_sample"] = i * 480
        rows[i]["host_ns"] = base + i * 10_000_000 + late_ns  # 480 samples = 10 ms
        rows[i]["callback_ns"] = cb_ns
    lates = [times.add(r, depth=d, depth_frames=d * 480) for r, d in zip(rows, (1, 4, 2))]
    assert lates == [0, 7_000_000, 0]
    s = times.summary()
    assert s["callback_max_us"] == 600.0 and s["lateness_max_ms"] == 7.0
    assert s["ring_high_water_blocks"] == 4 and s["ring_high_water_s"] == 0.04
    assert s["callback_us_histogram"] == {"<8": 1, "16-32": 1, "512-1024": 1}


def test_a_stalled_consumer_costs_only_the_blocks_that_did_not_fit(tmp_path, monkeypatch):
    """The consumer stops for longer than the ring holds: the recording has a flagged gap, nothing else."""
    import rig.audio.capture as capture

    monkeypatch.setattr(capture, "RING_SECONDS", 0.2)
    signal = HeadsetSignal(Conversation(seed=3, mean_turn_s=1.0), Timeline(fps=90, sample_rate=FS))
    signal.prepare(20 * FS)
    factory = functools.partial(InProcessInputStream, signal=signal, clock=HostClock(FS))
    cap = AudioCapture(parse_audio_url("sounddevice://OctaMic?channels=1,2,3&sync=3&rate=48000&blocksize=480"),
                       stream_factory=factory)  # fmt: skip
    stall = threading.Event()
    real_monitor = cap._monitor

    def monitor(item):
        if stall.is_set():
            stall.clear()
            time.sleep(0.5)  # 0.5 s behind, the ring holds 0.2 s
        real_monitor(item)

    cap._monitor = monitor
    with cap:
        cap.start_recording(tmp_path)
        time.sleep(0.5)
        stall.set()
        time.sleep(1.0)
        summary = cap.stop_recording()
        status = cap.status()
    blocks = read_block_log(tmp_path / "blocks.rec")
    flagged = np.flatnonzero(blocks["status"] & RING_OVERRUN)
    assert len(flagged) == 1 and status.ring_overruns >= 20  # ~0.3 s of 10-ms blocks lost
    assert blocks["status"][flagged[0]] & INPUT_OVERFLOW
    # the stream index runs on the stored samples: the file and the block log agree everywhere
    assert np.array_equal(blocks["first_sample"][1:], blocks["first_sample"][:-1] + blocks["frames"][:-1])
    assert sf.info(str(tmp_path / "input.rf64")).frames == summary.frames == int(blocks["frames"].sum())
    assert summary.overflows == 1 and summary.timing["ring_high_water_s"] >= 0.19
    assert status.timing["lateness_max_ms"] < 100  # the callback itself was never late
