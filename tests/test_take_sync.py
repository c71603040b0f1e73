"""The sync map from recorder logs, against the truth of synthetic takes (rig.sim.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

from rig.pulse import EdgeDetector
from rig.sim.synthetic import SyntheticSpec, synthesize
from rig.take.sync import AudioLog, MocapLog, PulseLog, SyncInputs, compute_sync_map
from rig.take.syncmap import SyncMap


def edges_of(take) -> np.ndarray:
    detector = EdgeDetector(take.spec.sample_rate)
    total = int(take.block_first_sample[-1] + take.block_frames[-1])
    step = 48_000 * 5
    found = [detector.feed(take.render_sync(first, min(step, total - first)), first) for first in range(0, total, step)]
    return np.concatenate(found + [detector.flush()])


def inputs(take, edges=None, pulses=None):
    mocap = MocapLog(take.frame_number, take.recv_ns, take.spec.fps, take.mid_exposure_ticks, take.transmit_ticks, take.clock_frequency)
    audio = AudioLog(take.spec.sample_rate, take.block_first_sample, take.block_frames, take.block_host_ns, take.block_overflow, edges)
    return SyncInputs(mocap, audio, pulses)


def box(take, keep=None):
    keep = slice(None) if keep is None else keep
    return PulseLog(take.pulse_index[keep], take.pulse_box_us[keep], take.pulse_host_ns[keep])


def errors_us(take, sync_map) -> np.ndarray:
    """Per frame with an audio position: computed − true audio position, in µs."""
    return take.alignment_error_us(sync_map.frame_number, sync_map.mocap_segment, sync_map.audio_sample)


@pytest.fixture(scope="module")
def faulty():
    take = synthesize(SyntheticSpec(duration_s=90, seed=4, loss=0.05, restart_at_s=30, overflow_at_s=[55.0]))
    return take, edges_of(take)


def test_sync_channel_aligns_to_the_microsecond_through_loss_restart_and_overflow(faulty, tmp_path):
    take, edges = faulty
    sm = compute_sync_map(inputs(take, edges))
    assert sm.method == "sync_channel" and sm.verdict == "locked"
    err = errors_us(take, sm)
    received = len(np.unique(np.c_[take.run, take.frame_number], axis=0))
    assert len(sm.frame_number) == received
    # only the frames exposed while the dropped block played (or outside the recording) have no audio
    assert received - 5 <= len(err) < received
    assert np.sqrt(np.mean(err**2)) < 2.0 and np.max(np.abs(err)) < 10.0
    assert sum(1 for s in sm.segments if s.kind == "mocap") == 2  # the restart: two runs, paired separately
    assert any(g["stream"] == "mocap" for g in sm.gaps)
    assert np.all(np.diff(sm.genlock_time[sm.mocap_segment == 0]) > 0)
    assert sm.genlock_time.min() >= 0  # origin at the first pulse
    sm.save(tmp_path)
    assert np.array_equal(SyncMap.load(tmp_path).audio_sample, sm.audio_sample, equal_nan=True)


def test_missing_and_extra_edges_are_survived_and_reported(faulty):
    take, edges = faulty
    rng = np.random.default_rng(0)
    kept = edges[rng.random(len(edges)) > 0.05]
    extra = rng.uniform(edges[0], edges[-1], 40)
    sm = compute_sync_map(inputs(take, np.sort(np.r_[kept, extra])))
    err = errors_us(take, sm)
    assert np.sqrt(np.mean(err**2)) < 2.0
    assert any("off the pulse grid" in w for w in sm.warnings) and any("missing" in w for w in sm.warnings)
    assert sm.verdict == "degraded"


def box_delay(take, edges) -> float:
    """What a lab measures once, on a take with the sync channel: how much later the audio sees a pulse than the box."""
    sm = compute_sync_map(inputs(take, edges, box(take)))
    assert sm.stats["box_delay_measured_by"] == "pairing"
    return sm.stats["box_delay_s"]


def test_unplugged_sync_channel_falls_back_to_the_pulse_box(faulty):
    take, edges = faulty
    unmeasured = compute_sync_map(inputs(take, np.zeros(0), box(take)))
    assert unmeasured.method == "pulse_box" and unmeasured.verdict == "degraded" and unmeasured.bound_s == 2e-3
    assert any("unplugged" in w for w in unmeasured.warnings)
    assert np.max(np.abs(errors_us(take, unmeasured))) < 2000.0
    measured = inputs(take, np.zeros(0), box(take))
    measured.box_delay_s = box_delay(take, edges)
    sm = compute_sync_map(measured)
    assert sm.bound_s == 0.5e-3 and np.max(np.abs(errors_us(take, sm))) < 500.0
    assert np.sqrt(np.mean(errors_us(take, sm) ** 2)) < 100.0


def test_a_stuck_pulse_box_is_reported_and_the_lock_carries_the_phase(faulty):
    take, edges = faulty
    keep = take.pulse_index < 90 * 20  # the box stops after 20 s
    stuck = inputs(take, None, box(take, keep))
    stuck.box_delay_s = box_delay(take, edges)
    sm = compute_sync_map(stuck)
    assert sm.method == "pulse_box"
    assert any("reported nothing" in w for w in sm.warnings)
    assert np.sqrt(np.mean(errors_us(take, sm) ** 2)) < 100.0


def test_host_clocks_only_says_what_it_cannot_observe(faulty):
    take, _ = faulty
    sm = compute_sync_map(inputs(take))
    assert sm.method == "host_clock" and sm.verdict == "unlocked"
    assert sm.unobservable_bias_s is not None and sm.unobservable_bias_s > 0
    assert any("not observable" in w for w in sm.warnings)
    assert np.sqrt(np.mean(errors_us(take, sm) ** 2)) < 1000.0


def test_lost_word_clock_lock_is_flagged_not_misaligned():
    take = synthesize(SyntheticSpec(duration_s=60, seed=2, drift_ppm=20.0, drift_onset_s=30.0))
    sm = compute_sync_map(inputs(take, edges_of(take)))
    assert sm.verdict == "degraded"
    assert [s.mode for s in sm.segments if s.kind == "audio"] == ["locked", "unlocked"]
    assert 30.0 - 0.5 < sm.stats["lock_lost_at_s"] < 30.5 and sm.stats["lock_lost_detected_at_s"] < 32.0
    err = errors_us(take, sm)
    assert np.max(np.abs(err)) < 10.0  # mapped by the measured edges, never silently off


def test_consumer_api_on_a_computed_map(faulty):
    take, edges = faulty
    sm = compute_sync_map(inputs(take, edges))
    row = len(sm.frame_number) // 3
    start, stop = sm.audio_range(row, row + 89)
    span = sm.audio_sample[row + 89] - sm.audio_sample[row]  # rows are received frames: lost ones are not rows
    assert abs((stop - start) - (span + 1600 / 3)) <= 1
    assert sm.frame_at_sample(sm.audio_sample[row] + 100) == row


@pytest.mark.parametrize("ticks, unexplained_latency, paired", [
    (True, 0.3, True), (True, -0.35, True), (True, 0.45, False), (True, -0.45, False),
    (False, 0.3, True), (False, -0.3, True), (False, 0.45, False),
])  # fmt: skip
def test_pairing_follows_latency_up_to_its_limit_then_refuses(faulty, ticks, unexplained_latency, paired):
    """Host-time pairing is centred on the latencies it expects (the audio path's delivery delay, the
    network, and Motive's pipeline when frames carry no ticks) and pairs within 0.4 period of that;
    an unexplained latency beyond it is refused, never guessed."""
    take, edges = faulty
    skewed = inputs(take, edges)
    if not ticks:  # NatNet 2.x: no ticks, so Motive's pipeline (mid-exposure → transmit) is not taken out
        skewed.mocap.mid_exposure_ticks = skewed.mocap.transmit_ticks = None
    skewed.mocap.recv_ns = skewed.mocap.recv_ns + int(unexplained_latency / 90 * 1e9)
    sm = compute_sync_map(skewed)
    refused = [w for w in sm.warnings if "not paired" in w]
    if paired:
        assert not refused and np.max(np.abs(errors_us(take, sm))) < 10.0
    else:
        assert refused and sm.verdict == "degraded" and np.isnan(sm.audio_sample).all()


def test_an_unflagged_loss_is_sized_in_whole_periods_by_the_frames():
    """Blocks lost with no overflow flag: the pulse train sees the loss modulo one period; the frames
    received meanwhile say how many periods, so no frame is paired with a wrong pulse."""
    take = synthesize(SyntheticSpec(duration_s=40, fps=360, seed=3, block_frames=2048, silent_drops=[(12.0, 2)],
                                    flags_without_loss_at_s=[25.0]))  # fmt: skip
    sm = compute_sync_map(inputs(take, edges_of(take)))
    assert sm.verdict == "locked" and sm.bound_s == 1e-6, sm.warnings
    err = errors_us(take, sm)
    assert np.max(np.abs(err)) < 1.0 and len(err) > 0.99 * len(sm.frame_number)
    lost = [g for g in sm.gaps if g["stream"] == "audio"]
    assert len(lost) == 1 and abs(lost[0]["missing_samples"] - 4096) < 0.01 and lost[0]["cause"] == "unflagged"
    assert not any("lost" in w and "flagged discontinuity" in w for w in sm.warnings)  # the flag lost nothing: no warning
    assert sm.stats["discontinuities_without_loss"] == 1


def test_a_stretch_no_clue_can_place_is_left_unmapped():
    """Mocap gone while the audio lost blocks unflagged (no frames to count the periods with) and no pulse
    box: the stretch after the loss cannot be placed, so its frames are left unmapped, with the reason."""
    take = synthesize(SyntheticSpec(duration_s=40, seed=5, block_frames=2048, silent_drops=[(15.0, 1)], restart_at_s=14.0,
                                    restart_outage_s=3.0))  # fmt: skip
    sm = compute_sync_map(inputs(take, edges_of(take)))
    err = errors_us(take, sm)
    assert np.max(np.abs(err)) < 1.0  # nothing mapped wrong
    if len(err) < len(sm.frame_number) - 10:
        assert sm.verdict == "degraded" and any("left unmapped" in w for w in sm.warnings)


def test_an_ltc_frame_vouches_for_its_samples_to_its_end_and_no_further():
    """An LTC stretch maps a frame inside the last decoded LTC frame (up to its end), never past it."""
    from rig.take.sync.stretches import Stretch

    spacing, spf = 3.0, 48_000 / 90  # 90 fps mocap, 30 fps LTC: three frames per LTC frame
    labels = np.arange(5) * spacing
    edges = 1_000.0 + spf * labels
    s = Stretch(0, 0, edges, np.arange(5), edges[0], edges[-1] + spacing * spf, None, spacing=spacing, labels=labels)
    s.pieces.append((labels[0], labels[-1], "locked", (1_000.0, spf)))
    s.offset = 0
    g = labels[-1] + np.array([0.5, 1.4, 2.9, 3.0, 3.2, 4.0])
    got = s.position(s.index_of(g))
    assert np.allclose(got[:4], 1_000.0 + spf * g[:4])  # up to the end of the last LTC frame
    assert np.isnan(got[4:]).all()
    before = s.position(s.index_of(np.array([-1.4, -1.6])))
    assert np.isfinite(before[0]) and np.isnan(before[1])  # half an LTC frame before the first (the valid range cuts)
