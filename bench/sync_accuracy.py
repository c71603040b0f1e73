"""How well the sync map lines audio up with mocap, against the simulator's truth.

    python bench/sync_accuracy.py [--minutes 20] [--seed 0] [--check]

Builds 20-minute takes offline with :mod:`rig.sim.synthetic` (the simulator's
timeline, sync-channel renderer and fault models: 5 % of frames lost in bursts,
0–2 ms network jitter, one audio overflow, one NatNet server restart), runs what
the recorders would run (edge detection on the rendered sync channel), computes
the sync map with :func:`rig.take.sync.compute_sync_map`, and prints the
alignment error of every mocap frame's audio position (in µs) for:

* the sync channel present (target: RMS <= 2 µs, max <= 10 µs);
* the serial pulse box only (target: RMS <= 100 µs);
* host clocks only (target: RMS <= 1 ms; the latency bias it cannot observe is printed);
* lock lost: the sample clock drifting 20 ppm from minute 10 on (detected within 2 s,
  its segment flagged);
* the XDF/pyxdf-style approach on the same data: one least-squares line per segment,
  split only at gaps longer than max(1 s, 500 samples), and on a take whose only
  fault is one gap of 10 frames.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from rig.pulse import EdgeDetector
from rig.sim.synthetic import SyntheticSpec, synthesize
from rig.take.sync import AudioLog, MocapLog, PulseLog, SyncInputs, compute_sync_map

TARGETS_US = {"sync_channel": (2.0, 10.0), "pulse_box": (100.0, None), "host_clock": (1000.0, None)}


def detect_edges(take, chunk_s: float = 10.0) -> np.ndarray:
    """Rising edges of the recorded sync channel, block by block as the recorder's finalize would."""
    fs = take.spec.sample_rate
    detector = EdgeDetector(fs)
    total = int(take.block_first_sample[-1] + take.block_frames[-1])
    found = []
    step = int(chunk_s * fs)
    for first in range(0, total, step):
        n = min(step, total - first)
        found.append(detector.feed(take.render_sync(first, n), first))
    found.append(detector.flush())
    return np.concatenate(found)


def inputs_for(take, *, edges=None, pulses=False) -> SyncInputs:
    mocap = MocapLog(
        frame_number=take.frame_number, recv_ns=take.recv_ns, mid_exposure_ticks=take.mid_exposure_ticks,
        transmit_ticks=take.transmit_ticks, clock_frequency=take.clock_frequency, fps=take.spec.fps,
    )  # fmt: skip
    audio = AudioLog(
        sample_rate=take.spec.sample_rate, block_first_sample=take.block_first_sample, block_frames=take.block_frames,
        block_host_ns=take.block_host_ns, block_overflow=take.block_overflow, sync_edges=edges,
    )  # fmt: skip
    box = PulseLog(index=take.pulse_index, box_us=take.pulse_box_us, host_ns=take.pulse_host_ns) if pulses else None
    return SyncInputs(mocap=mocap, audio=audio, pulses=box, pulse_divider=take.spec.pulse_divider)


def errors_us(take, sync_map) -> np.ndarray:
    """Per frame with an audio position: computed − true audio position, in µs."""
    return take.alignment_error_us(sync_map.frame_number, sync_map.mocap_segment, sync_map.audio_sample)


def pyxdf_style_errors_us(take) -> np.ndarray:
    """pyxdf's dejitter on both streams, then each frame's stamp looked up in the audio's stamps."""
    fs, fps = take.spec.sample_rate, take.spec.fps

    def dejitter(stamps_s: np.ndarray, srate: float) -> np.ndarray:
        threshold = max(1.0, 500 / srate)
        breaks = np.flatnonzero(np.diff(stamps_s) > threshold) + 1
        out = np.empty_like(stamps_s)
        for seg in np.split(np.arange(len(stamps_s)), breaks):
            index = np.arange(len(seg), dtype=np.float64)  # pyxdf fits against the sample index, not a counter
            slope, intercept = np.polyfit(index, stamps_s[seg], 1)
            out[seg] = intercept + slope * index
        return out

    order = np.argsort(take.recv_ns, kind="stable")
    frame_t = dejitter(take.recv_ns[order] / 1e9, fps)
    # audio: LSL stamps a chunk with the time of its last sample; per-sample stamps are interpolated back
    last = take.block_first_sample + take.block_frames - 1
    block_t = dejitter(take.block_host_ns / 1e9, fs / take.spec.block_frames)
    slope, intercept = np.polyfit(last.astype(np.float64), block_t, 1)
    positions = (frame_t - intercept) / slope
    return (positions - take.true_audio_sample_rec[take.genlock_index[order]]) / fs * 1e6


def summary(name: str, err: np.ndarray) -> str:
    return f"{name:34}{np.sqrt(np.mean(err ** 2)):12.3f}{np.max(np.abs(err)):12.3f}{np.median(err):12.3f}{len(err):9d}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args()
    duration = args.minutes * 60
    faults = dict(loss=0.05, jitter_s=0.002, overflow_at_s=[duration * 0.58], restart_at_s=duration * 0.33)
    results: list[tuple[bool, str]] = []

    started = time.perf_counter()
    take = synthesize(SyntheticSpec(duration_s=duration, seed=args.seed, **faults))
    edges = detect_edges(take)
    prep = time.perf_counter() - started
    print(f"{args.minutes:g}-minute take, 90 fps, 48 kHz: {len(take.frame_number)} frame datagrams "
          f"({len(take.genlock_index) / (duration * 90):.1%} of frames), 1 overflow, 1 restart; "
          f"{len(edges)} sync edges detected ({prep:.1f} s to render and detect)")  # fmt: skip
    print(f"{'':34}{'RMS µs':>12}{'max µs':>12}{'median µs':>12}{'frames':>9}")

    for method, kwargs in (("sync_channel", dict(edges=edges)), ("pulse_box", dict(pulses=True)), ("host_clock", {})):
        t0 = time.perf_counter()
        sync_map = compute_sync_map(inputs_for(take, **kwargs))
        elapsed = time.perf_counter() - t0
        err = errors_us(take, sync_map)
        print(summary(f"{method} ({sync_map.verdict}, {elapsed:.1f} s)", err))
        rms_target, max_target = TARGETS_US[method]
        rms = float(np.sqrt(np.mean(err**2)))
        results.append((rms <= rms_target, f"{method}: RMS {rms:.2f} µs <= {rms_target:g} µs"))
        if max_target is not None:
            worst = float(np.max(np.abs(err)))
            results.append((worst <= max_target, f"{method}: max {worst:.2f} µs <= {max_target:g} µs"))
        if sync_map.unobservable_bias_s is not None:
            print(f"{'':34}latency bias not observable without a pulse: ~{sync_map.unobservable_bias_s * 1e6:.0f} µs (reported in sync.json)")

    xdf = pyxdf_style_errors_us(take)
    print(summary("pyxdf-style, same take", xdf))
    clean = synthesize(SyntheticSpec(duration_s=min(duration, 600.0), seed=args.seed, jitter_s=0.002))
    cut = int(300 * 90)
    keep = (clean.genlock_index < cut) | (clean.genlock_index >= cut + 10)
    for name in ("frame_number", "recv_ns", "mid_exposure_ticks", "transmit_ticks", "genlock_index", "run"):
        setattr(clean, name, getattr(clean, name)[keep])
    xdf10 = pyxdf_style_errors_us(clean)
    print(summary("pyxdf-style, 10 frames dropped", xdf10))
    ours10 = errors_us(clean, compute_sync_map(inputs_for(clean, edges=detect_edges(clean))))
    print(summary("ours, 10 frames dropped", ours10))
    results.append((np.max(np.abs(ours10)) < 10.0, f"10 dropped frames: ours max {np.max(np.abs(ours10)):.2f} µs "
                                                    f"(pyxdf-style {np.max(np.abs(xdf10)) / 1e3:.1f} ms)"))  # fmt: skip

    drift = synthesize(SyntheticSpec(duration_s=duration, seed=args.seed, drift_ppm=20.0, drift_onset_s=duration / 2, **faults))
    drift_map = compute_sync_map(inputs_for(drift, edges=detect_edges(drift)))
    err = errors_us(drift, drift_map)
    onset = drift_map.stats.get("lock_lost_at_s")
    detected = drift_map.stats.get("lock_lost_detected_at_s")
    delay = None if detected is None else detected - duration / 2
    flagged = any(s.kind == "audio" and s.mode == "unlocked" for s in drift_map.segments)
    print(summary(f"lock lost at {duration / 2:g} s ({drift_map.verdict})", err))
    print(f"{'':34}onset estimated at {onset if onset is None else round(onset, 3)} s, detected at "
          f"{detected if detected is None else round(detected, 3)} s; segment flagged unlocked: {flagged}")
    results.append((delay is not None and -0.5 <= delay <= 2.0 and flagged and drift_map.verdict != "locked",
                    f"lock loss detected within 2 s of onset ({'not detected' if delay is None else f'{delay:.2f} s'}), segment flagged"))

    print("targets:")
    for ok, text in results:
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    return 1 if args.check and not all(ok for ok, _ in results) else 0


if __name__ == "__main__":
    sys.exit(main())
