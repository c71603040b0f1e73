"""The pulse-box method: the box's pulses placed in the audio through host time, and the frames paired with them.

The box's counter counts the genlock pulses and its microsecond clock is latched at every
edge; its lines are mapped to host time under their arrivals, the audio to host time
through its block log. Inside an audio part the phase may step (samples lost without a
flag): each piece between steps gets a phase of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.timebase import counting, robust, segments

from ..syncmap import Segment
from .clues import pair_by_host_time
from .inputs import BOX_UNLOCKED_PPM, BOX_UNLOCKED_S, MIN_EDGES, MOTIVE_PIPELINE_S, NETWORK_S, REORDER_WINDOW, PulseLog
from .mocap import MocapRun
from .notes import MapColumns, SyncNotes
from .parts import AudioPart

BOX_SMOOTH_S = 2.0  # the running median through the pulse box's positions where the word clock is not locked
# through the pulse box, a phase step smaller than this (samples lost unflagged) is not told from host jitter
BOX_STEP_S = 5e-3
BOX_STEP_WINDOW_S = 1.0  # a phase step must hold this long on either side
BOX_MIN_PIECE_S = 2.0  # a stretch between steps shorter than this maps nothing through the pulse box
BOX_DRIFT_MIN_S = 10.0  # a free slope is believed over at least this long


def box_runs(p: PulseLog | None, origin_ns: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The box's counter in runs between resets: (index, host ns of each line's arrival)."""
    if p is None or len(p.index) < MIN_EDGES:
        return []
    index = np.asarray(p.index, np.int64)
    host = np.asarray(p.host_ns, np.int64)
    runs = []
    for part in segments.split_at_resets(index, window=REORDER_WINDOW):
        if part.stop - part.start < MIN_EDGES:
            continue
        runs.append((index[part], (host[part] - origin_ns).astype(np.float64)))
    return runs


def map_by_pulse_box(
    runs: list[MocapRun],
    parts: list[AudioPart],
    p: PulseLog,
    ratio: Fraction,
    fs: int,
    divider: int,
    frame_ns: float,
    origin_ns: int,
    box_delay_s: float,
    notes: SyncNotes,
    columns: MapColumns,
) -> None:
    """Box pulses → host time (under the serial arrivals) → audio samples (through the block log, less the box
    delay)."""
    model, pulse_j, pulse_host = _pulse_box_model(
        p, parts, ratio, fs, origin_ns, box_delay_s, notes, 1e9 / frame_ns / divider
    )
    genlock, audio_sample, audio_segment = columns
    line_host = (np.asarray(p.host_ns, np.int64) - origin_ns).astype(np.float64)
    index = np.asarray(p.index, np.int64)
    row = 0
    paired = []
    for run in runs:
        rows = slice(row, row + len(run.frames))
        row += len(run.frames)
        # against the box: no audio path
        late_ns = (NETWORK_S + (0.0 if run.latency_known else MOTIVE_PIPELINE_S)) * 1e9
        try:
            # each frame against the box's own lines (both sharp, both on host time): no line through either, so a
            # jump of the genlock against the host clock moves both alike
            res = pair_by_host_time(
                run.exposure_ns, run.frames, line_host, index * divider, frame_ns, late_ns / frame_ns
            )
        except counting.AmbiguityError as exc:
            notes.warn(
                f"mocap run {run.number} (frames {int(run.frames[0])}..{int(run.frames[-1])}) "
                f"not paired with pulses: {exc}"
            )
            notes.leave_unmapped(f"mocap run {run.number} could not be paired with the pulse box", len(run.frames))
            continue
        paired.append((rows, run, res, (run.frames + res.offset) / divider))
    j_origin = min([float(np.min(pulse_j))] + [float(j[0]) for *_, j in paired])
    for rows, run, res, j in paired:
        position, which = model.position(j)
        genlock[rows] = (j - j_origin) * divider * frame_ns / 1e9
        audio_sample[rows] = position
        audio_segment[rows] = which
        notes.leave_unmapped(
            "between pieces the pulse box could not place", int(np.count_nonzero(np.isnan(position) & model.inside(j)))
        )
        notes.segments.append(
            Segment(
                "mocap",
                rows.start,
                rows.stop - 1,
                "locked",
                phase=float(res.offset),
                points=len(run.frames),
                note=f"frame {int(run.frames[0])} ↔ pulse {int(run.frames[0] + res.offset)} (margin {res.margin:.2f})",
            )
        )


class _BoxModel:
    """Box pulse index → recorded sample, per piece (exact ratio and a phase, or the smoothed measured positions)."""

    def __init__(self, pieces: list[tuple]):
        self.pieces = pieces  # (first j, last j, intercept, slope, first sample, stop sample, curve or None)

    def position(self, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.full(len(j), np.nan)
        which = np.full(len(j), -1)
        for number, (j0, j1, intercept, slope, first, stop, curve) in enumerate(self.pieces):
            p = intercept + slope * j
            if curve is not None:  # inside, the smoothed positions; beyond the ends, along the average slope
                js, ps = curve
                p = (
                    np.interp(j, js, ps)
                    + np.where(j < js[0], slope * (j - js[0]), 0.0)
                    + np.where(j > js[-1], slope * (j - js[-1]), 0.0)
                )
            inside = (j >= j0 - 0.5) & (j <= j1 + 0.5) & (p >= first) & (p < stop)
            out[inside] = p[inside]
            which[inside] = number
        return out, which

    def inside(self, j: np.ndarray) -> np.ndarray:
        """Pulse indices between the first piece's start and the last one's end."""
        if not self.pieces:
            return np.zeros(len(j), bool)
        return (j >= min(p[0] for p in self.pieces)) & (j <= max(p[1] for p in self.pieces))


def _steps(residual: np.ndarray, threshold: float, window: int = 31) -> list[int]:
    """Where a residual that is late-biased noise on a level jumps by more than ``threshold`` and stays there.

    Serial lines arrive late, never early, and in bursts when the host is busy: the level is
    the running low quantile (10 %) over ``window`` points, and a step counts only where the
    quantiles of the ``window`` points on either side differ by more than ``threshold``.
    Returns the indices of the first point after each step.
    """
    n = len(residual)
    if n < 2 * window:
        return []
    from scipy.ndimage import percentile_filter

    level = percentile_filter(residual, 10, size=window, mode="nearest")
    half = window // 2
    before = np.r_[np.full(half, level[0]), level[:-half]]  # the level a half window back
    after = np.r_[level[half:], np.full(half, level[-1])]  # and a half window ahead
    jumps = np.flatnonzero(np.abs(after - before) > threshold)
    out: list[int] = []
    for k in jumps.tolist():  # one cut per jump, at the biggest change within it
        if out and k - out[-1] <= window:
            continue
        seg = slice(k, min(n - 1, k + window))
        d = np.abs(np.diff(level[seg.start : seg.stop + 1]))
        out.append(int(seg.start + (int(np.argmax(d)) if len(d) else 0)) + 1)
    return out


def _box_lock_pieces(
    js: np.ndarray,
    ns: np.ndarray,
    ratio: Fraction,
    pulse_rate: float,
    first_at: float | None,
    stop_at: float | None,
    sample_rate: int,
    notes: SyncNotes,
) -> list[tuple]:
    """The box's pulses of one step-free stretch, placed in the samples.

    Returns ``[(j0, j1, intercept, slope, first, stop, curve)]``.

    Where the word clock held, the exact ratio and a fitted phase (``curve`` None). Where the
    positions walk away from it (the running median of their residual from the exact ratio
    spans more than :data:`BOX_UNLOCKED_S`, or the free slope is off by more than
    :data:`BOX_UNLOCKED_PPM`), the audio's clock is not locked and the positions follow the
    measured ones, smoothed by a running median over :data:`BOX_SMOOTH_S` (``curve`` = (j,
    position)): host time is noisy, but hundreds of pulses a second average it out.
    ``first_at``/``stop_at``: the stretch's sample bounds when a discontinuity or the
    recording ends it (else half a pulse beyond its first and last).
    """
    from scipy.ndimage import median_filter

    r = float(ratio)
    phase = counting.fit_phase(js, ns, ratio)
    residual = ns - r * js
    width = max(31, int(BOX_SMOOTH_S * pulse_rate)) | 1
    smooth = median_filter(residual, size=min(width, len(js) - (1 - len(js) % 2)), mode="nearest")
    # host time is a noisy ruler: a drift is believed only over a long piece, by the span of the smoothed phase
    long_enough = (js[-1] - js[0]) / pulse_rate >= BOX_DRIFT_MIN_S
    drifting = (
        long_enough and float(np.ptp(smooth)) > BOX_UNLOCKED_S * sample_rate and abs(phase.slope_ppm) > BOX_UNLOCKED_PPM
    )
    if drifting:
        notes.warn(
            f"the pulse box says the audio runs off the genlock ({phase.slope_ppm:+.1f} ppm on average, the phase "
            f"wandering {np.ptp(smooth) / sample_rate * 1e3:.2f} ms): word-clock lock lost? "
            "mapped on the measured pulses"
        )
        intercept, slope, curve, mode = (
            float(phase.free(0.0)),
            float(phase.free.slope),
            (js.astype(np.float64), smooth + r * js),
            "unlocked",
        )
    else:
        intercept, slope, curve, mode = float(phase.phase), r, None, "locked"
    first = first_at if first_at is not None else intercept + slope * (js[0] - 0.5)
    stop = stop_at if stop_at is not None else intercept + slope * (js[-1] + 0.5)
    fitted = np.interp(js, *curve) if curve is not None else intercept + slope * js
    notes.segments.append(
        Segment(
            "audio",
            int(first),
            int(stop) - 1,
            mode,
            phase=intercept,
            slope=slope,
            slope_ppm=float(phase.slope_ppm),
            residual_rms_s=float(np.sqrt(np.mean((ns - fitted) ** 2)) / sample_rate),
            points=len(js),
            note="phase from the pulse box through host time",
        )
    )
    return [(int(js[0]), int(js[-1]), intercept, slope, float(first), float(stop), curve)]


@dataclass
class _BoxLines:
    """The box's longest run between restarts: pulse index, box clock (µs) and line arrival (host ns) per line, and
    the box clock's fit under the arrivals."""

    j: np.ndarray
    box_us: np.ndarray
    host: np.ndarray
    fit: robust.LineFit


def _pulse_box_model(
    p: PulseLog,
    parts: list[AudioPart],
    ratio: Fraction,
    sample_rate: int,
    origin_ns: int,
    box_delay_s: float,
    notes: SyncNotes,
    pulse_rate: float = 90.0,
) -> tuple[_BoxModel, np.ndarray, np.ndarray]:
    """Per audio part, the box's pulses placed in the samples through host time: the exact ratio and a phase.

    Inside a part the phase may step (samples lost with no flag, or the genlock and the host
    clock parted): each stretch between steps gets a phase of its own, and the pulses at a
    step are left out.
    """
    index = np.asarray(p.index, np.int64)
    box_us = np.asarray(p.box_us, np.int64).astype(np.float64)
    host = (np.asarray(p.host_ns, np.int64) - origin_ns).astype(np.float64)
    runs = segments.split_at_resets(index, window=REORDER_WINDOW)
    if len(runs) > 1:
        notes.warn(f"the pulse box restarted {len(runs) - 1} time(s)")
    longest = max(runs, key=lambda s: s.stop - s.start)
    j = index[longest]
    fit = robust.lower_envelope_fit(box_us[longest], host[longest])
    edge_host = np.asarray(fit(box_us[longest]), dtype=np.float64)
    lines = _BoxLines(j, box_us[longest], host[longest], fit)
    pieces: list[tuple] = []
    previous = None
    for p_i, part in enumerate(parts):
        for piece, opens_part in _part_pieces(lines, parts, p_i, ratio, sample_rate, box_delay_s, pulse_rate, notes):
            j0, first = piece[0], piece[4]
            # the samples lost: where the previous model put this piece's first pulse, less where it is
            if previous is not None:
                lost = float(previous[2] + previous[3] * j0 - (piece[2] + piece[3] * j0))
                if abs(lost) >= 0.5:
                    notes.gaps.append(
                        {
                            "stream": "audio",
                            "at_sample": first,
                            "missing_samples": lost,
                            "cause": "discontinuity" if opens_part else "unflagged",
                            "measured_by": "pulse_box",
                        }
                    )
            previous = piece
            pieces.append(piece)
    missing = int(j[-1] - j[0] + 1 - len(j))
    if missing:
        notes.warn(f"the pulse box log misses {missing} pulse(s)")
    _warn_silences(parts, edge_host, notes)
    notes.stats["pulse_box_bias_ns"] = float(fit.bias)
    if not pieces:
        raise ValueError("the pulse box and the audio do not overlap")
    return _BoxModel(pieces), j.astype(np.float64), edge_host


def _part_pieces(
    lines: _BoxLines,
    parts: list[AudioPart],
    p_i: int,
    ratio: Fraction,
    sample_rate: int,
    box_delay_s: float,
    pulse_rate: float,
    notes: SyncNotes,
) -> list[tuple[tuple, bool]]:
    """The pieces of audio part ``p_i`` between the steps of its phase, each with whether it opens the part."""
    part = parts[p_i]
    r = float(ratio)
    out: list[tuple[tuple, bool]] = []
    # the audio sees a pulse box_delay later than the box's lines do: a pulse at host t is in sample n(t + delay)
    n_line = part.sample_at(lines.host + box_delay_s * 1e9)
    inside = (n_line >= part.first_sample) & (n_line < part.stop_sample)
    if inside.sum() < MIN_EDGES:
        return out
    # steps are found on the lines' own arrivals (the box clock's fit would smooth a jump of the genlock away)
    jj, nn = lines.j[inside], n_line[inside]
    # a level held for a second either side: a busy host delays lines for a moment, a loss moves them for good
    window = max(31, int(BOX_STEP_WINDOW_S * pulse_rate)) | 1
    cuts = [0] + _steps(nn - r * jj, max(BOX_STEP_S * sample_rate, 0.25 * r), window) + [len(jj)]
    us_in, host_in = lines.box_us[inside], lines.host[inside]
    for c0, c1 in zip(cuts[:-1], cuts[1:]):
        lo, hi = c0 + (4 if c0 else 0), c1 - (4 if c1 < len(jj) else 0)  # the pulses at a step are left out
        if hi - lo < MIN_EDGES:
            continue
        js = jj[lo:hi]
        # the box clock under the line arrivals of this piece alone: a step of the genlock against host time
        # (which the simulated rig shows where samples were lost unflagged) does not bend it
        # pulses near a step belong to neither side (the genlock's instants in lost samples all arrive at the
        # moment of the loss): keep the ones on the piece's own line
        res = nn[lo:hi] - r * js
        on_line = np.abs(res - np.median(res)) < max(BOX_STEP_S * sample_rate, 0.25 * r) / 2
        if c0 or c1 < len(jj):
            keep = np.flatnonzero(on_line)
            if len(keep) < MIN_EDGES:
                continue
            lo, hi = lo + int(keep[0]), lo + int(keep[-1]) + 1
            js = jj[lo:hi]
        piece_fit = lines.fit if len(cuts) == 2 else robust.lower_envelope_fit(us_in[lo:hi], host_in[lo:hi])
        ns = part.sample_at(np.asarray(piece_fit(us_in[lo:hi])) + box_delay_s * 1e9)
        if (js[-1] - js[0]) / pulse_rate < BOX_MIN_PIECE_S and len(cuts) > 2:
            continue  # too short to fit between two steps: its frames stay unmapped
        # the file's own start and end bound a piece there; at a flag only its pulses do (as for the sync channel's
        # stretches)
        first_at = float(part.first_sample) if c0 == 0 and p_i == 0 and not part.flagged_start else None
        stop_at = float(part.stop_sample) if c1 == len(jj) and p_i == len(parts) - 1 else None
        for piece in _box_lock_pieces(js, ns, ratio, pulse_rate, first_at, stop_at, sample_rate, notes):
            # never beyond the part's own samples, nor into the blocks next to its flags (an xrun may leave a
            # repeated or damaged buffer there, which the box cannot see)
            lo, hi = part.inner(piece[4], piece[5], p_i > 0 or part.flagged_start, p_i < len(parts) - 1)
            piece = (*piece[:4], max(lo, float(part.first_sample)), min(hi, float(part.stop_sample)), piece[6])
            out.append((piece, c0 == 0))
    return out


def _warn_silences(parts: list[AudioPart], edge_host: np.ndarray, notes: SyncNotes) -> None:
    """A warning for every stretch of more than 2 s of the audio in which the box reported no pulse."""
    audio_start, audio_end = parts[0].host_fit(parts[0].first_sample), parts[-1].host_fit(parts[-1].stop_sample)
    silent = [(audio_start, edge_host[0]), (edge_host[-1], audio_end)] + list(zip(edge_host[:-1], edge_host[1:]))
    for t0, t1 in silent:
        if t1 - t0 > 2e9:
            notes.warn(
                f"the pulse box reported nothing for {(t1 - t0) / 1e9:.1f} s (stuck or disconnected): "
                "the phase there is carried by the lock, not measured"
            )
