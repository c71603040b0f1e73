"""Compute a take's sync map from what its recorders logged.

::

    >>> from rig.take.sync import SyncInputs, MocapLog, AudioLog, compute_sync_map   # doctest: +SKIP
    >>> sync_map = compute_sync_map(SyncInputs(mocap=mocap_log, audio=audio_log))
    >>> sync_map.save(take_dir)

The map is a pure function of the inputs, so finalize can run it again at any
time (say after a decoder fix). Which evidence it uses, best first:

``sync_channel``
    Rising edges of the genlock pulse on a spare audio channel. With genlock,
    audio samples per pulse are an exact rational (1600/3 at 48 kHz and 90 fps),
    so per audio segment only the phase is fitted (the median of
    ``edge − ratio · index``); the lock monitor compares the free slope with the
    nominal one and, when the word clock let go, that part of the segment is
    flagged ``unlocked`` and mapped by the measured edges themselves. Overflows
    (samples the recorder never got) split the audio into segments; their size
    is measured by the pulse train: the pulses elapsed between the last edge
    before and the first edge after (counted on host time, far finer than a
    period) less the samples recorded in between; each is a ``gaps`` entry
    ``{"stream": "audio", "at_sample", "missing_samples", "cause": "discontinuity"}``.
    A recorder restart (a new audio segment, :mod:`rig.take.lifecycle`) is flagged
    like an overflow and measured the same way.
``pulse_box``
    The serial pulse box: its microsecond clock latched at every edge, mapped to
    host time by a fit under the line arrival times (serial latency is always
    positive); the audio is mapped to host time the same way from its block log,
    and the exact ratio again leaves only a phase per segment.
``host_clock``
    No genlock evidence: both streams against host time, each by a robust fit
    under its arrival times. The constant latency floors of the two paths cannot
    be observed this way; the map says so (``unobservable_bias_s``).

The integer that pairs NatNet frame numbers with pulse indices is resolved from
host times, separately for each run of frame numbers between server restarts:
the frames' stamps minus Motive's own reported latency meet the pulses' host
times up to the network (frames later) and the audio path's delivery delay
(audio later, so frames look early). An unexplained latency from −0.5 to +0.3
frame periods pairs (−0.1 to +0.7 for NatNet 2.x frames, which carry no ticks);
closer to the rounding boundary the run is refused (no positions, a warning); a
latency of more than a whole frame that nothing reports cannot be seen from
host times at all (only timecode or LTC on the audio would tell).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.timebase import counting, lock, robust, segments

from .syncmap import Segment, SyncMap

log = logging.getLogger(__name__)

REORDER_WINDOW = 16
MIN_EDGES = 10  # fewer edges than this on a sync channel means it is not connected
# Where the pairing expects the frames' unexplained latency (periods), so that a window of
# -0.4..+0.4 around it pairs and the rest is refused. With Motive's ticks its own pipeline is
# taken out and what is left is the network (small, positive) minus the audio path's delivery
# delay after the block's last sample (positive on every interface: a driver's safety buffer,
# USB frames; ~1 ms for the simulated JACK graph), so the frames look a little early: centred
# on -0.1 period, -0.5..+0.3 pairs (-5.6..+3.3 ms at 90 fps, -1.4..+0.8 ms at 360 fps).
# NatNet 2.x frames carry no ticks and arrive ~half a period after exposure: centred on 0.3.
LATENCY_CENTRE = -0.1
LATENCY_CENTRE_NO_TICKS = 0.3


@dataclass
class MocapLog:
    """Per received frame datagram, in arrival order (duplicates and resets included)."""

    frame_number: np.ndarray
    recv_ns: np.ndarray
    fps: float
    mid_exposure_ticks: np.ndarray | None = None
    transmit_ticks: np.ndarray | None = None
    clock_frequency: int | None = None


@dataclass
class AudioLog:
    """The audio recorder's block log, and the sync channel's edges (recorded sample positions).

    ``block_overflow`` marks a discontinuity before a block: samples lost there (an input
    overflow, or a recorder restart between segment files), their number unknown to the
    recorder and measured from the pulses.
    """

    sample_rate: int
    block_first_sample: np.ndarray
    block_frames: np.ndarray
    block_host_ns: np.ndarray
    block_overflow: np.ndarray
    sync_edges: np.ndarray | None = None


@dataclass
class PulseLog:
    """The serial pulse box: its pulse counter, its µs clock at each edge, the line's host arrival time."""

    index: np.ndarray
    box_us: np.ndarray
    host_ns: np.ndarray


@dataclass
class SyncInputs:
    mocap: MocapLog
    audio: AudioLog
    pulses: PulseLog | None = None
    pulse_divider: int = 1


# ---------------------------------------------------------------------------- mocap


@dataclass
class _Run:
    """One run of frame numbers between server restarts: distinct frames and their host model."""

    frames: np.ndarray  # distinct frame numbers, sorted
    host_fit: robust.LineFit | None  # frame number → exposure host ns, under the arrivals
    latency_known: bool = False  # Motive's own latency (ticks) was taken out of the arrivals


def _mocap_runs(m: MocapLog, warnings: list[str], gaps: list[dict]) -> list[_Run]:
    frame_number = np.asarray(m.frame_number, dtype=np.int64)
    recv = np.asarray(m.recv_ns, dtype=np.int64)
    latency = np.zeros(len(recv))
    latency_known = bool(m.mid_exposure_ticks is not None and m.transmit_ticks is not None and m.clock_frequency)
    if latency_known:
        # Motive says how long exposure → transmit took; what is left is the network's.
        latency = (np.asarray(m.transmit_ticks, np.int64) - np.asarray(m.mid_exposure_ticks, np.int64)) / m.clock_frequency * 1e9
        latency[(latency < 0) | (latency > 1e9)] = 0.0
    runs = []
    slices = segments.split_at_resets(frame_number, window=REORDER_WINDOW)
    if len(slices) > 1:
        warnings.append(f"NatNet frame numbers started again {len(slices) - 1} time(s): server restart; each run is paired separately")
    for number, part in enumerate(slices):
        frames, first = np.unique(frame_number[part], return_index=True)
        exposure = recv[part][first] - latency[part][first]
        for gap in segments.find_gaps(frames):
            gaps.append({"stream": "mocap", "run": number, "after_frame": int(gap.after), "missing_frames": int(gap.missing)})
        fit = robust.lower_envelope_fit(frames.astype(np.float64), exposure.astype(np.float64)) if len(frames) >= 3 else None
        runs.append(_Run(frames, fit, latency_known))
    return runs


# ---------------------------------------------------------------------------- audio


@dataclass
class _AudioPart:
    """Audio blocks between two overflows: a stretch of the recorded file with no samples missing."""

    first_sample: int
    stop_sample: int
    host_fit: robust.LineFit  # recorded sample → host ns, under the callback times


def _audio_parts(a: AudioLog, warnings: list[str]) -> list[_AudioPart]:
    ends = (np.asarray(a.block_first_sample, np.int64) + np.asarray(a.block_frames, np.int64)).astype(np.float64)
    host = np.asarray(a.block_host_ns, np.int64).astype(np.float64)
    starts = np.flatnonzero(np.asarray(a.block_overflow, bool))
    bounds = np.unique(np.r_[0, starts, len(ends)])
    if len(starts):
        warnings.append(f"the audio has {len(starts)} discontinuit{'y' if len(starts) == 1 else 'ies'} (input overflow "
                        "or recorder restart): samples were lost there")  # fmt: skip
    parts = []
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        if b1 - b0 < 3:
            continue
        fit = robust.lower_envelope_fit(ends[b0:b1], host[b0:b1])
        parts.append(_AudioPart(int(a.block_first_sample[b0]), int(ends[b1 - 1]), fit))
    return parts


def _sample_of_host(part: _AudioPart, host_ns: np.ndarray) -> np.ndarray:
    return np.asarray(part.host_fit.inverse(host_ns), dtype=np.float64)


# ---------------------------------------------------------------------------- pulses on the sync channel


@dataclass
class _PulseModel:
    """Global pulse index → recorded sample position, piece by piece."""

    pieces: list[tuple[int, int, str, object]]  # (first j, last j, mode, model), model: (phase, ratio) or (j array, e array)

    def position(self, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.full(len(j), np.nan)
        which = np.full(len(j), -1)
        for number, (j0, j1, mode, model) in enumerate(self.pieces):
            inside = (j >= j0 - 0.5) & (j <= j1 + 0.5)
            if mode == "locked":
                phase, ratio = model
                out[inside] = phase + ratio * j[inside]
            else:
                js, es = model
                out[inside] = np.interp(j[inside], js, es)
                # beyond the end edges, along the local slope
                for edge, k0, k1 in ((j[inside] < js[0], 0, 1), (j[inside] > js[-1], -2, -1)):
                    idx = np.flatnonzero(inside)[edge]
                    if len(idx) and len(js) > 1:
                        slope = (es[k1] - es[k0]) / (js[k1] - js[k0])
                        ref = 0 if k0 == 0 else -1
                        out[idx] = es[ref] + slope * (j[idx] - js[ref])
            which[inside] = number
        return out, which


def _sync_channel_model(a: AudioLog, parts: list[_AudioPart], ratio: Fraction, pulse_period_ns: float,
                        segs: list[Segment], warnings: list[str], stats: dict, gaps: list[dict]) -> tuple[_PulseModel, np.ndarray, np.ndarray]:
    """Index every edge globally and model each gap-free, single-lock-state stretch.

    Returns the model and the (global pulse index, host ns) of every edge used.
    """
    edges = np.asarray(a.sync_edges, dtype=np.float64)
    fs = a.sample_rate
    pieces, all_j, all_host = [], [], []
    reference = None  # (host ns, global j) of the first indexed edge
    previous = None  # (global j, edge position) of the last edge of the previous stretch used
    for part in parts:
        e = edges[(edges >= part.first_sample) & (edges < part.stop_sample)]
        if len(e) < MIN_EDGES:
            continue
        where = f"samples {part.first_sample}..{part.stop_sample}"
        host_all = part.host_fit(e)
        # host time in samples is a gap-free clock, good to far better than half a spacing
        assignment = counting.assign_indices(e, ratio, clock=(host_all - host_all[0]) / 1e9 * fs)
        if assignment.rejected:
            warnings.append(f"{len(assignment.rejected)} sync edge(s) off the pulse grid ignored ({where})")
        if assignment.missing:
            warnings.append(f"{assignment.missing} pulse edge(s) missing on the sync channel ({where})")
        e, j_local = assignment.positions, assignment.indices
        sample_gaps = segments.find_sample_gaps(e, j_local, ratio)
        for gap in sample_gaps:
            gaps.append({"stream": "audio", "at_sample": float(gap.at), "missing_samples": float(gap.missing_estimate)})
            warnings.append(f"{gap.missing_estimate:.1f} audio samples lost near sample {gap.at:.0f} without an overflow flag")
        host = part.host_fit(e)
        if reference is None:
            # pulses against host time, measured: the host clock runs some ppm off the genlock,
            # which over a long take is more than a pulse period
            reference = robust.siegel_fit(host, j_local.astype(np.float64))
        # Across an overflow the number of pulses in between comes from host time: far finer than a period.
        offset = int(np.round(np.median(reference(host[:64]) - j_local[:64])))
        j = j_local + offset
        if previous is not None:
            # The gap, measured: pulses elapsed × samples per pulse, less the samples recorded in between.
            lost = float(ratio) * (j[0] - previous[0]) - (e[0] - previous[1])
            gaps.append({"stream": "audio", "at_sample": float(part.first_sample), "missing_samples": lost,
                         "cause": "discontinuity", "measured_by": "sync_channel"})  # fmt: skip
        previous = (int(j[-1]), float(e[-1]))
        report = lock.detect_lock_loss(j_local, e, ratio, sample_gaps=sample_gaps, pulse_rate=1e9 / pulse_period_ns)
        if not report.locked and "lock_lost_j" not in stats:
            stats["lock_lost_j"] = int(report.onset_index + offset)
            stats["lock_lost_detected_j"] = int(report.detected_index + offset)
            warnings.append(f"word-clock lock lost near pulse {report.onset_index + offset} ({report.slope_ppm:+.1f} ppm, "
                            f"noticed {report.detection_delay_s:.2f} s later): mapped by the measured edges from there")  # fmt: skip
        cuts = {0, len(e)} | {g.after_edge + 1 for g in sample_gaps}
        cuts |= {int(np.searchsorted(j_local, seg.start)) for seg in report.segments}
        cuts = sorted(c for c in cuts if 0 <= c <= len(e))
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            if c1 - c0 < 2:
                continue
            js, es = j[c0:c1], e[c0:c1]
            state = next((seg for seg in report.segments if seg.start <= j_local[c0] < seg.stop), None)
            if state is None or state.locked:
                fit = counting.fit_phase(js, es, ratio)
                pieces.append((int(js[0]), int(js[-1]), "locked", (fit.phase, float(ratio))))
                segs.append(Segment("audio", int(es[0]), int(es[-1]), "locked", phase=fit.phase, slope=float(ratio),
                                    slope_ppm=fit.slope_ppm, residual_rms_s=fit.rms / fs, residual_max_s=fit.max_abs / fs,
                                    points=len(js)))  # fmt: skip
            else:
                free = robust.siegel_fit(js, es)
                pieces.append((int(js[0]), int(js[-1]), "unlocked", (js.astype(np.float64), es)))
                segs.append(Segment("audio", int(es[0]), int(es[-1]), "unlocked", slope=free.slope,
                                    slope_ppm=(free.slope / float(ratio) - 1) * 1e6, points=len(js),
                                    note="word clock not locked: positions interpolated between the measured edges"))  # fmt: skip
        all_j.append(j)
        all_host.append(host)
    if not pieces:
        raise ValueError("no stretch of the sync channel has enough edges")
    return _PulseModel(pieces), np.concatenate(all_j), np.concatenate(all_host)


# ---------------------------------------------------------------------------- the map


def compute_sync_map(inputs: SyncInputs) -> SyncMap:
    """The sync map of a take (see the module docstring for the methods and their order)."""
    m, a = inputs.mocap, inputs.audio
    fs, fps = int(a.sample_rate), float(m.fps)
    ratio = counting.nominal_ratio(fs, fps) * inputs.pulse_divider
    pulse_period_ns = inputs.pulse_divider / fps * 1e9
    warnings: list[str] = []
    gaps: list[dict] = []
    segs: list[Segment] = []
    stats: dict = {}
    runs = _mocap_runs(m, warnings, gaps)
    parts = _audio_parts(a, warnings)
    if not parts:
        raise ValueError("the audio log has too few blocks to map")

    method = "host_clock"
    model = None
    if a.sync_edges is not None and len(a.sync_edges) >= MIN_EDGES:
        try:
            model, pulse_j, pulse_host = _sync_channel_model(a, parts, ratio, pulse_period_ns, segs, warnings, stats, gaps)
            method = "sync_channel"
        except (ValueError, counting.AmbiguityError) as exc:
            warnings.append(f"sync channel unusable ({exc}); falling back")
    elif a.sync_edges is not None:
        warnings.append(f"the sync channel has {len(a.sync_edges)} edges: unplugged? falling back")
    if model is None and inputs.pulses is not None and len(inputs.pulses.index) >= MIN_EDGES:
        model, pulse_j, pulse_host = _pulse_box_model(inputs.pulses, parts, ratio, fs, segs, warnings, stats, gaps)
        method = "pulse_box"

    n_rows = sum(len(r.frames) for r in runs)
    frame_number = np.concatenate([r.frames for r in runs]) if runs else np.zeros(0, np.int64)
    mocap_segment = np.concatenate([np.full(len(r.frames), i) for i, r in enumerate(runs)]) if runs else np.zeros(0, np.int64)
    genlock = np.full(n_rows, np.nan)
    audio_sample = np.full(n_rows, np.nan)
    audio_segment = np.full(n_rows, -1)
    row = 0
    bias = None
    if model is not None:
        # Pulses tick on the genlock and the host clock is a crystal: host → pulse index is one line,
        # which also reaches runs of frames where no pulse was seen (a stuck box, an unplugged channel).
        pulse_line = robust.siegel_fit(pulse_host, pulse_j.astype(np.float64))
        frames_per_pulse = inputs.pulse_divider
        paired = []
        for number, run in enumerate(runs):
            rows = slice(row, row + len(run.frames))
            row += len(run.frames)
            if run.host_fit is None:
                warnings.append(f"mocap run {number} has too few frames to pair with pulses")
                continue
            hosts = run.host_fit(run.frames.astype(np.float64))
            lo, hi = np.floor(pulse_line(np.min(hosts))) - 2, np.ceil(pulse_line(np.max(hosts))) + 2
            grid = np.arange(lo, hi + 1)
            try:
                # The rounding is centred where the unexplained latency is expected (see LATENCY_CENTRE):
                # anything within 0.4 period of it pairs, the rest is refused, never guessed.
                period = pulse_period_ns / frames_per_pulse
                centre = LATENCY_CENTRE if run.latency_known else LATENCY_CENTRE_NO_TICKS
                resolution = counting.resolve_offset(hosts - centre * period, pulse_line.inverse(grid), period,
                                                     a_counter=run.frames, b_counter=(grid * frames_per_pulse).astype(np.int64))
            except counting.AmbiguityError as exc:
                # Never a guess: these frames keep no genlock time and no audio position.
                warnings.append(f"mocap run {number} (frames {int(run.frames[0])}..{int(run.frames[-1])}) not paired with pulses: {exc}")
                continue
            paired.append((rows, run, resolution, (run.frames + resolution.offset) / frames_per_pulse))
        j_origin = min([float(np.min(pulse_j))] + [float(j[0]) for *_, j in paired])  # the take's first pulse
        for key in ("lock_lost", "lock_lost_detected"):
            if f"{key}_j" in stats:
                stats[f"{key}_at_s"] = (stats[f"{key}_j"] - j_origin) * pulse_period_ns / 1e9
        for rows, run, resolution, j in paired:
            position, which = model.position(j)
            genlock[rows] = (j - j_origin) * pulse_period_ns / 1e9
            audio_sample[rows] = position
            audio_segment[rows] = which
            segs.append(Segment("mocap", rows.start, rows.stop - 1, "locked", phase=float(resolution.offset),
                                points=len(run.frames), note=f"frame {int(run.frames[0])} ↔ pulse {int(run.frames[0] + resolution.offset)} "
                                f"(margin {resolution.margin:.2f} of a period)"))  # fmt: skip
    else:
        h0 = None
        for number, run in enumerate(runs):
            rows = slice(row, row + len(run.frames))
            row += len(run.frames)
            if run.host_fit is None:
                continue
            host = run.host_fit(run.frames.astype(np.float64))
            h0 = host[0] if h0 is None else h0
            genlock[rows] = (host - h0) / 1e9
            for k, part in enumerate(parts):
                n = _sample_of_host(part, host)
                inside = (n >= part.first_sample) & (n < part.stop_sample)
                audio_sample[rows][inside] = n[inside]
                audio_segment[rows][inside] = k
            segs.append(Segment("mocap", rows.start, rows.stop - 1, "host", slope=float(run.host_fit.slope), points=len(run.frames)))
        for k, part in enumerate(parts):
            segs.append(Segment("audio", part.first_sample, part.stop_sample - 1, "host", slope=float(part.host_fit.slope)))
            if k:  # host time from the end of the previous stretch to the start of this one, in samples
                elapsed = (part.host_fit(part.first_sample) - parts[k - 1].host_fit(parts[k - 1].stop_sample)) / 1e9 * fs
                gaps.append({"stream": "audio", "at_sample": float(part.first_sample), "missing_samples": float(elapsed),
                             "cause": "discontinuity", "measured_by": "host_clock"})  # fmt: skip
        floors = [r.host_fit.bias for r in runs if r.host_fit is not None] + [p.host_fit.bias for p in parts]
        bias = float(np.sum(floors)) / 1e9 if floors else None
        warnings.append("no genlock evidence (no sync channel, no pulse box): aligned by host clocks; "
                        "the constant latency floors of both paths are not observable")  # fmt: skip
    modes = {s.mode for s in segs if s.kind == "audio"}
    if method == "host_clock":
        verdict = "unlocked"
    elif modes == {"locked"} and method == "sync_channel" and not any("edge" in w or "not paired" in w for w in warnings):
        verdict = "locked"
    else:
        verdict = "degraded"
    return SyncMap(frame_number.astype(np.int64), mocap_segment.astype(np.int64), genlock, audio_sample,
                   audio_segment.astype(np.int64), fps, fs, method, verdict, segs, gaps, warnings, bias, stats)  # fmt: skip


def _pulse_box_model(p: PulseLog, parts: list[_AudioPart], ratio: Fraction, sample_rate: int, segs: list[Segment],
                     warnings: list[str], stats: dict, gaps: list[dict]) -> tuple[_PulseModel, np.ndarray, np.ndarray]:
    """Box pulses → host time (under the serial arrivals) → audio samples (through the block log)."""
    index = np.asarray(p.index, np.int64)
    box_us = np.asarray(p.box_us, np.int64).astype(np.float64)
    host = np.asarray(p.host_ns, np.int64).astype(np.float64)
    runs = segments.split_at_resets(index, window=REORDER_WINDOW)
    if len(runs) > 1:
        warnings.append(f"the pulse box restarted {len(runs) - 1} time(s)")
    part_of_run = max(runs, key=lambda s: s.stop - s.start)  # the longest run of the box's counter
    j = index[part_of_run]
    fit = robust.lower_envelope_fit(box_us[part_of_run], host[part_of_run])
    edge_host = fit(box_us[part_of_run])
    r = float(ratio)
    pieces = []
    previous_phase = None
    for k, part in enumerate(parts):
        n = _sample_of_host(part, edge_host)
        inside = (n >= part.first_sample) & (n < part.stop_sample)
        if inside.sum() < MIN_EDGES:
            continue
        phase = counting.fit_phase(j[inside], n[inside], ratio)
        residual = n[inside] - (phase.phase + r * j[inside])
        pieces.append((int(j[inside][0]), int(j[inside][-1]), "locked", (phase.phase, r)))
        if previous_phase is not None:  # both stretches on the nominal ratio: the lost samples are the phase step
            gaps.append({"stream": "audio", "at_sample": float(part.first_sample), "missing_samples": float(previous_phase - phase.phase),
                         "cause": "discontinuity", "measured_by": "pulse_box"})  # fmt: skip
        previous_phase = phase.phase
        segs.append(Segment("audio", part.first_sample, part.stop_sample - 1, "locked", phase=float(phase.phase), slope=r,
                            slope_ppm=float(phase.slope_ppm), residual_rms_s=float(np.sqrt(np.mean(residual**2)) / sample_rate),
                            points=int(inside.sum()), note="phase from the pulse box through host time"))  # fmt: skip
    missing = int(j[-1] - j[0] + 1 - len(j))
    if missing:
        warnings.append(f"the pulse box log misses {missing} pulse(s)")
    audio_start, audio_end = parts[0].host_fit(parts[0].first_sample), parts[-1].host_fit(parts[-1].stop_sample)
    silent = [(audio_start, edge_host[0]), (edge_host[-1], audio_end)] + [
        (t0, t1) for t0, t1 in zip(edge_host[:-1], edge_host[1:]) if t1 - t0 > 2e9
    ]
    for t0, t1 in silent:
        if t1 - t0 > 2e9:
            warnings.append(f"the pulse box reported nothing for {(t1 - t0) / 1e9:.1f} s (stuck or disconnected): "
                            "the phase there is carried by the lock, not measured")  # fmt: skip
    warnings.append("no sync channel: the phase comes from the serial pulse box through host time (about 0.1 ms)")
    stats["pulse_box_bias_ns"] = float(fit.bias)
    if not pieces:
        raise ValueError("the pulse box and the audio do not overlap")
    return _PulseModel(pieces), j.astype(np.float64), edge_host
