"""A take's streams on the genlock timeline, for the writers: audio positions, host times, pulses.

::

    audio = AudioTimeline.of(take)            # take: rig.take.aligned.AlignedTake with audio
    audio.time_of(12_345)                     # genlock s of recorded audio position 12345
    audio.position_at(1.5)                    # the (gap-free) audio position at genlock 1.5 s
    block = audio.read(take, column, v0, v1)  # samples v0..v1 of the gap-free timeline, zeros where none were recorded

    clock = HostClock.of(take)                # host perf_counter_ns -> genlock s, from the mocap receive times
    clock.genlock(host_ns)

Audio positions. The sync map places every mocap frame in the audio *as recorded*: samples
lost to an overflow or a recorder restart are in no file, so recorded positions after a
gap are shifted back by the gap (``sync.json`` ``gaps``: ``at_sample``, ``missing_samples``).
:class:`AudioTimeline` undoes that: a *timeline position* ``v`` counts every sample period
since the first recorded sample, recorded or not, so ``v = offset + sample_rate · t`` is one
straight line on the genlock timeline (exactly, when locked). The writers cut WAVs on
timeline positions and write zeros for the samples that were never recorded.

Host times (operator marks, pulse-box lines) come onto the genlock timeline through the
mocap frames' mid-exposure host times (each frame's first arrival less the latency Motive
reports for it): a lower-envelope line (:func:`rig.timebase.robust.lower_envelope_fit`) of
host time against genlock time, inverted. It carries the network's smallest latency (not
observable from host times; ~0.1–1 ms on a LAN), plenty for marks and to count pulses onto
the grid. Without Motive's latency (NatNet before 3.0) the receive times serve, a few ms late.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from rig.store.layout import TakeLayout
from rig.timebase.robust import lower_envelope_fit

__all__ = ["AudioTimeline", "HostClock", "pulse_times"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AudioTimeline:
    """Recorded audio positions <-> timeline positions <-> genlock time (module docstring)."""

    sample_rate: int
    offset: float  # timeline position at genlock time 0
    stretches: tuple[tuple[int, int, int], ...]  # (recorded start, recorded stop, timeline start) of gap-free runs
    total: int  # recorded positions 0..total

    @classmethod
    def of(cls, take) -> "AudioTimeline":
        """The take's audio timeline; :class:`ValueError` if no frame has both a genlock time and an audio position."""
        sync = take.sync
        total = int(take.audio_length)
        gaps = sorted(
            (float(g["at_sample"]), float(g.get("missing_samples") or 0.0))
            for g in sync.gaps
            if g.get("stream") == "audio"
        )
        cuts: list[tuple[int, int]] = []  # (recorded position, samples missing there)
        for at, missing in gaps:
            lost = int(round(missing))
            if lost > 0 and 0 <= at <= total:
                cuts.append((int(round(at)), lost))
        stretches = []
        start, shift = 0, 0
        for at, lost in cuts:
            if at > start:
                stretches.append((start, at, start + shift))
            start = max(start, at)
            shift += lost
        if total > start:
            stretches.append((start, total, start + shift))
        tl = cls(int(sync.sample_rate), 0.0, tuple(stretches), total)
        t = np.asarray(sync.genlock_time, dtype=float)
        a = np.asarray(sync.audio_sample, dtype=float)
        ok = np.isfinite(t) & np.isfinite(a)
        if not ok.any():
            raise ValueError(
                f"{take.path}: no mocap frame has both a genlock time and an audio position: the audio cannot be placed"
            )
        offsets = tl.timeline_of(a[ok]) - tl.sample_rate * t[ok]
        offset = float(np.median(offsets))
        spread = float(np.max(np.abs(offsets - offset)))
        if spread > 1.0:
            log.warning(
                "%s: audio positions scatter by up to %.1f samples about one line on the genlock timeline",
                take.path,
                spread,
            )
        return cls(tl.sample_rate, offset, tl.stretches, total)

    def timeline_of(self, recorded) -> np.ndarray:
        """Timeline positions of recorded (fractional) positions."""
        x = np.asarray(recorded, dtype=float)
        shift = np.zeros_like(x)
        for r0, _, v0 in self.stretches:
            shift = np.where(x >= r0, v0 - r0, shift)
        return x + shift

    def time_of(self, recorded) -> np.ndarray:
        """Genlock seconds of recorded (fractional) audio positions."""
        return (self.timeline_of(recorded) - self.offset) / self.sample_rate

    def position_at(self, t) -> np.ndarray | float:
        """The timeline position at genlock time ``t`` (fractional)."""
        out = self.offset + self.sample_rate * np.asarray(t, dtype=float)
        return float(out) if np.ndim(out) == 0 else out

    def recorded_span(self) -> tuple[int, int]:
        """First and one-past-last timeline positions that hold recorded samples."""
        if not self.stretches:
            return 0, 0
        return self.stretches[0][2], self.stretches[-1][2] + self.stretches[-1][1] - self.stretches[-1][0]

    def read(self, take, column: int, v0: int, v1: int) -> tuple[np.ndarray, int]:
        """Timeline positions ``v0..v1`` of one audio column (float32) and how many were never recorded (zeros)."""
        out = np.zeros(max(v1 - v0, 0), dtype=np.float32)
        filled = 0
        for r0, r1, s0 in self.stretches:
            lo, hi = max(v0, s0), min(v1, s0 + (r1 - r0))
            if lo >= hi:
                continue
            out[lo - v0 : hi - v0] = take.audio(column, r0 + (lo - s0), r0 + (hi - s0))
            filled += hi - lo
        return out, len(out) - filled


@dataclass(frozen=True)
class HostClock:
    """Host ``perf_counter_ns`` -> genlock seconds (module docstring)."""

    fit: object | None  # rig.timebase.robust.LineFit of receive ns against genlock s
    source: str

    @classmethod
    def of(cls, take) -> "HostClock":
        """The take's host clock: from the frames' mid-exposure host times where Motive reports its latency,
        else from their receive times (which lag the exposure by Motive's latency, a few ms)."""
        exposure = _exposure_points(take)
        if exposure is not None:
            x, y = exposure
            source = "mocap mid-exposure host times (receive time less Motive's latency; lower envelope)"
        else:
            x, y = _receive_points(take)
            source = "mocap receive times (lower envelope)"
        if len(x) < 3:
            return cls(None, "none")
        order = np.argsort(x, kind="stable")
        return cls(lower_envelope_fit(x[order], y[order]), source)

    def genlock(self, host_ns) -> np.ndarray | float:
        """Genlock seconds of host times (NaN without a fit)."""
        if self.fit is None:
            out = np.full(np.shape(host_ns), np.nan)
            return float(out) if np.ndim(out) == 0 else out
        return self.fit.inverse(np.asarray(host_ns, dtype=np.int64))


def _receive_points(take) -> tuple[np.ndarray, np.ndarray]:
    """(genlock s, receive host ns) of every timed frame of the take's performers."""
    xs, ys = [np.zeros(0)], [np.zeros(0, np.int64)]
    npz_path = TakeLayout(take.path).motion
    if npz_path.exists():
        with np.load(npz_path) as npz:
            for asset, motion in take.performers.items():
                key = f"{asset}/recv_ns"
                if key not in npz.files:
                    continue
                recv = npz[key].astype(np.int64)
                ok = (motion.rows >= 0) & np.isfinite(motion.times)
                xs.append(motion.times[ok])
                ys.append(recv[ok])
    return np.concatenate(xs), np.concatenate(ys)


def _exposure_points(take) -> tuple[np.ndarray, np.ndarray] | None:
    """(genlock s, mid-exposure host ns) of every frame of the sync map, from the take's own mocap log: each
    frame's first arrival less the latency Motive reports for it (mid-exposure to transmit). None when Motive
    reports none, or the take has no sync map or mocap log."""
    from rig.store.layout import MOCAP_DIR, PACKETS
    from rig.take.logs import read_mocap_log
    from rig.take.sync.mocap import mocap_runs
    from rig.take.sync.notes import SyncNotes

    sync = take.sync
    segments = TakeLayout(take.path).segments(MOCAP_DIR, PACKETS)
    if sync is None or not segments:
        return None
    try:
        mocap, _ = read_mocap_log(segments, take.manifest, [])
        runs = mocap_runs(mocap, SyncNotes(), 0)
    except (OSError, ValueError) as exc:
        log.info("%s: no mid-exposure host times (%s): marks and pulses placed by receive times", take.path, exc)
        return None
    if not runs or not all(r.latency_known for r in runs) or sum(len(r.frames) for r in runs) != len(sync.frame_number):
        return None
    exposure = np.concatenate([r.exposure_ns for r in runs])
    frames = np.concatenate([r.frames for r in runs])
    if not np.array_equal(frames, sync.frame_number):  # the map's rows are the runs' frames, in order
        return None
    ok = np.isfinite(sync.genlock_time) & np.isfinite(exposure)
    return sync.genlock_time[ok], np.round(exposure[ok]).astype(np.int64)


def pulse_times(
    index: np.ndarray, host_ns: np.ndarray, clock: HostClock, period_s: float, box_us: np.ndarray | None = None
) -> tuple[np.ndarray, dict]:
    """Genlock times of pulse-box pulses by counting: ``t = t0 + (index - index[0]) · period``.

    Only the phase ``t0`` comes from host time: each pulse's edge on the host clock (the
    lower envelope of its line arrivals against the box's latched microsecond clock, when
    ``box_us`` is given, as the sync map does; else the arrivals), through ``clock``, less
    the counted part, the median over pulses. The genlock origin is a pulse, so a phase
    within a quarter period of a whole number of periods is snapped to it; otherwise it is
    kept as measured (it then carries the difference between the NatNet and serial latencies,
    a few ms). Returns the times and what was done (for the stream's description).
    """
    index = np.asarray(index, dtype=np.int64)
    if not len(index):
        return np.zeros(0), {"method": "none"}
    counted = (index - index[0]) * period_s
    host = np.asarray(host_ns, dtype=np.int64)
    if box_us is not None and len(index) >= 3:
        fit = lower_envelope_fit(np.asarray(box_us, dtype=np.int64), host)
        host = np.round(fit(np.asarray(box_us, dtype=np.int64))).astype(np.int64)
    est = clock.genlock(host)
    if not np.isfinite(est).any():
        return np.full(len(index), np.nan), {"method": "no host clock"}
    phase = float(np.nanmedian(est - counted))
    whole = round(phase / period_s) * period_s
    info = {"method": "counted from the box's index; phase from host time", "period_s": period_s, "host_phase_s": phase}
    if abs(phase - whole) <= period_s / 4:
        info["snapped_by_s"] = whole - phase
        phase = whole
    else:
        info["not_snapped"] = (
            f"the host-time phase {math.fmod(phase, period_s) * 1e3:.2f} ms is not within a quarter period of a pulse"
        )
    return phase + counted, info
