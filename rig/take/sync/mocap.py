"""The mocap side of the sync map: NatNet frame numbers in runs between server restarts, with host times and ticks.

Frame numbers are exact genlock counters inside a run; the runs are what the clues place.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.timebase import robust, segments

from .inputs import MOTIVE_PIPELINE_S, NETWORK_S, REORDER_WINDOW, MocapLog
from .notes import SyncNotes


def frames_late_s(run: MocapRun, audio_delay_s: float) -> float:
    """How much later than the audio (or the box) a run's frame stamps are expected to see the same pulse (s)."""
    return NETWORK_S + (0.0 if run.latency_known else MOTIVE_PIPELINE_S) - audio_delay_s


@dataclass
class MocapRun:
    """One run of frame numbers between server restarts: distinct frames, their exposure host times, ticks."""

    number: int
    frames: np.ndarray  # distinct frame numbers, sorted
    exposure_ns: np.ndarray  # per frame: first arrival − Motive's reported latency (ns, float64 from a reference)
    latency_known: bool
    ticks: np.ndarray | None  # mid-exposure ticks per frame
    host_fit: robust.LineFit | None  # frame number → exposure host ns, under the arrivals (whole run)
    tc_index: np.ndarray | None = None  # per frame: mocap frames since 00:00:00:00 from the timecode

    @property
    def node(self) -> str:
        return f"run{self.number}"


def mocap_runs(m: MocapLog, notes: SyncNotes, origin_ns: int) -> list[MocapRun]:
    frame_number = np.asarray(m.frame_number, dtype=np.int64)
    recv = np.asarray(m.recv_ns, dtype=np.int64)
    latency = np.zeros(len(recv))
    latency_known = bool(m.mid_exposure_ticks is not None and m.transmit_ticks is not None and m.clock_frequency)
    if latency_known:
        # Motive says how long exposure → transmit took; what is left is the network's.
        latency = (
            (np.asarray(m.transmit_ticks, np.int64) - np.asarray(m.mid_exposure_ticks, np.int64))
            / m.clock_frequency
            * 1e9
        )
        latency[(latency < 0) | (latency > 1e9)] = 0.0
    runs = []
    slices = segments.split_at_resets(frame_number, window=REORDER_WINDOW)
    if len(slices) > 1:
        notes.warn(
            f"NatNet frame numbers started again {len(slices) - 1} time(s): server restart; "
            "each run is placed separately"
        )
    for number, part in enumerate(slices):
        frames, first = np.unique(frame_number[part], return_index=True)
        exposure = (recv[part][first] - origin_ns).astype(np.float64) - latency[part][first]
        for gap in segments.find_gaps(frames):
            notes.gaps.append(
                {"stream": "mocap", "run": number, "after_frame": int(gap.after), "missing_frames": int(gap.missing)}
            )
        ticks = np.asarray(m.mid_exposure_ticks, np.int64)[part][first] if latency_known else None
        fit = robust.lower_envelope_fit(frames.astype(np.float64), exposure) if len(frames) >= 3 else None
        tc_index = _timecode_index(m, part, first, notes)
        runs.append(MocapRun(number, frames, exposure, latency_known, ticks, fit, tc_index))
    return runs


def _timecode_index(m: MocapLog, part: slice, first: np.ndarray, notes: SyncNotes) -> np.ndarray | None:
    """Mocap frames since 00:00:00:00 from NatNet's timecode and subframe, or None when absent or unusable."""
    if m.timecode is None or m.timecode_subframe is None or getattr(m, "timecode_rate", None) is None:
        return None
    from rig.pulse.timecode import TimecodeError, mocap_frame_index

    rate = Fraction(m.timecode_rate)
    drop = rate.denominator != 1
    tc_rate = round(rate)
    packed = np.asarray(m.timecode, np.int64)[part][first]
    if not np.any(packed):
        return None
    try:
        return np.asarray(
            mocap_frame_index(
                packed,
                np.asarray(m.timecode_subframe, np.int64)[part][first],
                fps=m.fps,
                tc_rate=tc_rate,
                drop_frame=drop,
            ),
            dtype=np.int64,
        )
    except (TimecodeError, ValueError) as exc:
        notes.warn(f"NatNet timecode unusable ({exc})")
        return None
