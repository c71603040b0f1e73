"""Stretches of evidence in the audio: sync-channel edges (or LTC frames) with no sample lost between them.

Inside a stretch the relative pulse indices are exact (they follow from the grid); its pieces
model recorded sample against pulse index: the exact ratio and a phase where the word clock
held, the edges smoothed by a sliding line where it did not. Stretches lie inside the audio
parts (:mod:`rig.take.sync.parts`); what places each on the take's genlock count is
:mod:`rig.take.sync.clues`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from rig.timebase import counting, lock, robust, segments

from ..syncmap import Segment
from .inputs import MIN_EDGES, AudioLog
from .notes import SyncNotes
from .parts import AudioPart

log = logging.getLogger(__name__)


UNLOCKED_HALF_WINDOW = 32  # edges each side of the sliding line through an unlocked stretch


@dataclass
class Stretch:
    """Edges with no sample lost between them: exact relative pulse indices, one clock model (per lock state)."""

    number: int
    part: int
    edges: np.ndarray  # recorded sample positions
    j: np.ndarray  # pulse indices, 0 at the first edge
    valid_from: float  # recorded samples where the model holds (a frame's position must lie inside)
    valid_to: float
    host: robust.LineFit | None  # recorded sample → host ns (under the blocks of this stretch)
    blocks: tuple[np.ndarray, np.ndarray] | None = None  # (last sample, its host ns) of every block inside
    pieces: list = field(default_factory=list)  # (j0, j1, mode, model); model: (phase, ratio) or (j array, e array)
    gap_before: str = ""  # "flagged" | "unflagged" | "" (the first)
    spacing: float = 1.0  # frames per index step (the pulse divider; frames per LTC frame)
    # LTC stretches: each edge's absolute frame-grid index (mocap frames since midnight)
    labels: np.ndarray | None = None
    # frame-grid index of edge j = 0 (0 for LTC stretches: their labels are absolute), once placed
    offset: int | None = None
    reason: str = ""  # why it was not placed

    @property
    def node(self) -> str:
        return f"stretch{self.number}"

    def host_of(self, positions: np.ndarray) -> np.ndarray:
        return np.asarray(self.host(positions), dtype=np.float64)

    @property
    def locked(self) -> bool:
        """The word clock held over the whole stretch (every piece on the exact ratio)."""
        return bool(self.pieces) and all(mode == "locked" for *_, mode, _ in self.pieces)

    def samples_per_frame(self) -> float:
        """The stretch's own samples per frame-grid step (robust free slope of its edges)."""
        return float(robust.siegel_fit(self.relative_grid(), self.edges).slope)

    def edge_host_at_rate(self, ns_per_sample: float) -> np.ndarray | None:
        """Host ns of every edge on a line of the given slope under this stretch's block arrivals.

        The slope comes from a sharper clock (the frames' or the box's, through the pulse
        ratio): the audio callbacks' lateness varies too much for a slope of their own over
        a short stretch, but their floor is sharp enough for the one number left.
        """
        if self.blocks is None or len(self.blocks[0]) < 3:
            return None
        ends, host = self.blocks
        floor = float(np.quantile(host - ns_per_sample * ends, 0.02))
        return floor + ns_per_sample * self.edges

    def edge_grid(self) -> np.ndarray:
        """Frame-grid index of every edge (placed stretches only)."""
        if self.labels is not None:
            return self.labels + self.offset
        return self.offset + self.spacing * self.j

    def relative_grid(self) -> np.ndarray:
        """Frame-grid index of every edge less the stretch's offset (known before it is placed)."""
        return self.labels if self.labels is not None else self.spacing * self.j

    def index_of(self, g: np.ndarray) -> np.ndarray:
        """The stretch's own (fractional) index of frame-grid indices ``g``: what :meth:`position` takes."""
        if self.labels is not None:
            return g - self.offset
        return (g - self.offset) / self.spacing

    def position(self, jf: np.ndarray) -> np.ndarray:
        """Recorded sample position of fractional pulse indices ``jf`` (NaN outside the pieces)."""
        out = np.full(len(jf), np.nan)
        step = self.spacing if self.labels is not None else 1.0  # a step of the stretch's own index
        # half a step either side of the edges; an LTC frame vouches for its samples up to its end, a whole
        # step after its start (the valid range, which a position must lie inside, says the rest)
        before, after = 0.5 * step, (1.0 if self.labels is not None else 0.5) * step
        for j0, j1, mode, model in self.pieces:
            inside = (jf >= j0 - before) & (jf <= j1 + after)
            if not np.any(inside):
                continue
            if mode == "locked":
                phase, ratio = model
                out[inside] = phase + ratio * jf[inside]
            else:
                js, es = model
                x = jf[inside]
                y = np.interp(x, js, es)
                if len(js) > 1:  # beyond the end edges, along the local slope
                    lo, hi = x < js[0], x > js[-1]
                    y[lo] = es[0] + (es[1] - es[0]) / (js[1] - js[0]) * (x[lo] - js[0])
                    y[hi] = es[-1] + (es[-1] - es[-2]) / (js[-1] - js[-2]) * (x[hi] - js[-1])
                out[inside] = y
        return out


def _blocks_inside(a: AudioLog, origin_ns: int, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """(last sample, host ns of it) of the blocks that end inside [lo, hi]."""
    ends = (np.asarray(a.block_first_sample, np.int64) + np.asarray(a.block_frames, np.int64)).astype(np.float64)
    inside = (ends >= lo) & (ends <= hi)
    return ends[inside], a.block_end_host_ns(origin_ns)[inside]


def _block_host_fit(blocks: tuple[np.ndarray, np.ndarray]) -> robust.LineFit | None:
    """Recorded sample → host ns under the callbacks of these blocks."""
    return robust.lower_envelope_fit(*blocks) if len(blocks[0]) >= 3 else None


def _smoothed(
    j: np.ndarray, e: np.ndarray, spacing: float, half: int = UNLOCKED_HALF_WINDOW, chunk: int = 4096
) -> np.ndarray:
    """Each edge replaced by a least-squares line through its ±``half`` neighbours, evaluated there.

    Vectorised with running sums, chunk by chunk, on small numbers: the residual from the
    nominal grid against the index within the chunk (so sums of squares stay exact enough).
    """
    n = len(e)
    if n < 5:
        return e.astype(np.float64)
    out = np.empty(n)
    i = np.arange(n)
    for c0 in range(0, n, chunk):
        c1 = min(n, c0 + chunk)
        lo, hi = max(0, c0 - half), min(n, c1 + half)
        x = (j[lo:hi] - j[lo]).astype(np.float64)
        y = e[lo:hi] - spacing * x - e[lo]
        cs = [np.r_[0.0, np.cumsum(v)] for v in (np.ones_like(x), x, y, x * x, x * y)]
        a = np.maximum(i[c0:c1] - half, 0) - lo
        b = np.minimum(i[c0:c1] + half + 1, n) - lo
        m, sx, sy, sxx, sxy = (c[b] - c[a] for c in cs)
        den = m * sxx - sx * sx
        slope = np.where(den > 0, (m * sxy - sx * sy) / np.where(den > 0, den, 1.0), 0.0)
        at = x[c0 - lo : c1 - lo]
        out[c0:c1] = (sy - slope * sx) / m + slope * at + spacing * at + e[lo]
    return out


def _valid_range(
    parts: list[AudioPart], p_i: int, first_in_part: bool, last_in_part: bool, first: float, last: float, slack: float
) -> tuple[float, float]:
    """The recorded samples a stretch's model may place frames in: its evidence, and no further than the bounds
    it can vouch for.

    At the recording's own start and end the model runs to the edge of the file; at a flagged
    discontinuity only ``slack`` samples past the first and last evidence (edge, LTC frame):
    an xrun can leave a repeated or a damaged block just before the flag as well as the loss
    after it; at an unflagged loss, to the evidence exactly.
    """
    part = parts[p_i]
    if not first_in_part:
        lo = first
    elif p_i == 0 and not part.flagged_start:
        lo = float(part.first_sample)
    else:
        lo = max(float(part.first_sample), first - slack)
    if not last_in_part:
        hi = last + 1e-6
    elif p_i == len(parts) - 1:
        hi = float(part.stop_sample)
    else:
        hi = min(float(part.stop_sample), last + slack + 1e-6)
    return lo, hi


def sync_channel_stretches(
    a: AudioLog,
    parts: list[AudioPart],
    ratio: Fraction,
    divider: int,
    pulse_rate: float,
    origin_ns: int,
    notes: SyncNotes,
) -> list[Stretch]:
    edges = np.asarray(a.sync_edges, dtype=np.float64)
    fs = a.sample_rate
    out: list[Stretch] = []
    for p_i, part in enumerate(parts):
        e = edges[(edges >= part.first_sample) & (edges < part.stop_sample)]
        if len(e) < MIN_EDGES:
            continue
        where = f"samples {part.first_sample}..{part.stop_sample}"
        # No host-time hint: across a loss the count is the clues' business, not the grid's.
        assignment = counting.assign_indices(e, ratio)
        rejected = e[~assignment.accepted]
        e, j = assignment.positions, assignment.indices
        gaps = segments.find_sample_gaps(e, j, ratio)
        cuts = [0] + [g.after_edge + 1 for g in gaps] + [len(e)]
        # a pulse cut in two by a loss leaves an edge off the grid: that is the gap, not a bad edge
        cut_by_loss = np.zeros(len(rejected), bool)
        for g in gaps:
            cut_by_loss |= (rejected > g.lo) & (rejected < g.hi)
        if np.count_nonzero(~cut_by_loss):
            notes.warn(f"{int(np.count_nonzero(~cut_by_loss))} sync edge(s) off the pulse grid ignored ({where})")
        missing = sum(int(j[c1 - 1] - j[c0] + 1 - (c1 - c0)) for c0, c1 in zip(cuts[:-1], cuts[1:]) if c1 > c0)
        if missing:
            notes.warn(f"{missing} pulse edge(s) missing on the sync channel ({where})")
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            es, js = e[c0:c1], j[c0:c1]
            first_in_part = c0 == 0
            last_in_part = c1 == len(e)
            valid_from, valid_to = _valid_range(
                parts, p_i, first_in_part, last_in_part, float(es[0]), float(es[-1]), 0.5 * float(ratio)
            )
            if len(es) < 2:
                continue
            blocks = _blocks_inside(a, origin_ns, valid_from, valid_to + float(ratio))
            gap_before = "" if first_in_part and not out else ("flagged" if first_in_part else "unflagged")
            stretch = Stretch(
                len(out),
                p_i,
                es,
                js - js[0],
                valid_from,
                valid_to,
                _block_host_fit(blocks),
                blocks,
                gap_before=gap_before,
                spacing=float(divider),
            )
            _model_stretch(stretch, ratio, fs, pulse_rate, notes)
            out.append(stretch)
    return out


def _model_stretch(s: Stretch, ratio: Fraction, fs: int, pulse_rate: float, notes: SyncNotes) -> None:
    """The stretch's pieces: the exact ratio with a fitted phase where locked, smoothed edges where not."""
    j, e = s.j, s.edges
    report = None
    if len(e) >= 8:
        try:
            report = lock.detect_lock_loss(j, e, ratio, pulse_rate=pulse_rate)
        except ValueError as exc:
            log.debug("lock monitor skipped on stretch %d: %s", s.number, exc)
    states = [(int(seg.start), bool(seg.locked)) for seg in report.segments] if report is not None else [(0, True)]
    if report is not None and not report.locked:
        notes.stats.setdefault("lock_lost_local", []).append(
            (
                s.number,
                int(report.onset_index),
                int(report.detected_index),
                float(report.slope_ppm),
                float(report.detection_delay_s or 0.0),
            )
        )
    cuts = sorted({0, len(e)} | {int(np.searchsorted(j, start)) for start, _ in states})
    for c0, c1 in zip(cuts[:-1], cuts[1:]):
        if c1 - c0 < 2:
            continue
        js, es = j[c0:c1], e[c0:c1]
        locked = next((lk for start, lk in reversed(states) if start <= js[0]), True)
        if locked:
            fit = counting.fit_phase(js, es, ratio)
            s.pieces.append((int(js[0]), int(js[-1]), "locked", (fit.phase, float(ratio))))
            notes.segments.append(
                Segment(
                    "audio",
                    int(es[0]),
                    int(es[-1]),
                    "locked",
                    phase=fit.phase,
                    slope=float(ratio),
                    slope_ppm=fit.slope_ppm,
                    residual_rms_s=fit.rms / fs,
                    residual_max_s=fit.max_abs / fs,
                    points=len(js),
                )
            )
        else:
            free = robust.siegel_fit(js, es)
            s.pieces.append(
                (int(js[0]), int(js[-1]), "unlocked", (js.astype(np.float64), _smoothed(js, es, float(ratio))))
            )
            notes.segments.append(
                Segment(
                    "audio",
                    int(es[0]),
                    int(es[-1]),
                    "unlocked",
                    slope=free.slope,
                    slope_ppm=(free.slope / float(ratio) - 1) * 1e6,
                    points=len(js),
                    note="word clock not locked: positions follow the measured edges (sliding line)",
                )
            )


def ltc_stretches(a: AudioLog, parts: list[AudioPart], fps: float, origin_ns: int, notes: SyncNotes) -> list[Stretch]:
    """LTC frames as labelled edges: stretches in absolute frame-grid units (mocap frames since midnight)."""
    ltc = a.ltc
    fs = a.sample_rate
    rate = Fraction(ltc.rate)
    per_frame_samples = Fraction(fs) / rate  # samples per LTC frame (1600 at 30, 1601.6 at 29.97)
    frames_per_ltc = counting.exact_rate(fps) / rate
    starts = np.asarray(ltc.start, np.float64)
    count = np.asarray(ltc.count, np.int64)
    out: list[Stretch] = []
    for p_i, part in enumerate(parts):
        inside = (starts >= part.first_sample) & (starts < part.stop_sample)
        s, c = starts[inside], count[inside]
        if len(s) < 4:
            continue
        # a stretch ends where the label and the position stop agreeing (samples lost unflagged)
        resid = s - counting.exact_multiple(per_frame_samples, c - c[0])
        steps = np.flatnonzero(np.abs(np.diff(resid)) > 0.5) + 1
        cuts = [0] + steps.tolist() + [len(s)]
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            if c1 - c0 < 3:
                continue
            es, cs = s[c0:c1], c[c0:c1]
            # an LTC frame that decoded vouches for its own samples, up to its end; LTC frames are sparse, so the
            # blocks next to a flag (where an xrun may leave a repeated buffer) are left out as well
            valid_from, valid_to = _valid_range(
                parts, p_i, c0 == 0, c1 == len(s), float(es[0]), float(es[-1]) + float(per_frame_samples), 0.0
            )
            valid_from, valid_to = part.inner(
                valid_from, valid_to, c0 == 0 and (p_i > 0 or part.flagged_start), c1 == len(s) and p_i < len(parts) - 1
            )
            blocks = _blocks_inside(a, origin_ns, valid_from, valid_to)
            host = _block_host_fit(blocks)
            gap_before = "" if (c0 == 0 and not out) else ("flagged" if c0 == 0 else "unflagged")
            g = counting.exact_multiple(frames_per_ltc, cs)  # each LTC frame start's frame-grid index (absolute)
            stretch = Stretch(
                len(out),
                p_i,
                es,
                (cs - cs[0]).astype(np.int64),
                valid_from,
                valid_to,
                host,
                blocks,
                gap_before=gap_before,
                spacing=float(frames_per_ltc),
                labels=g.astype(np.float64),
            )
            _model_ltc_stretch(
                stretch, g, per_frame_samples, float(Fraction(fs) / counting.exact_rate(fps)), fs, float(rate), notes
            )
            out.append(stretch)
    return out


def _model_ltc_stretch(
    s: Stretch, g: np.ndarray, per_ltc: Fraction, spf: float, fs: int, ltc_rate: float, notes: SyncNotes
) -> None:
    """Pieces of an LTC stretch in frame-grid units: the exact ratio with a fitted phase where the word clock held,
    the measured LTC frame starts (a sliding line through them) where it let go."""
    j, e = s.j, s.edges
    states = [(0, True)]
    if len(e) >= 8:
        try:
            report = lock.detect_lock_loss(j, e, per_ltc, pulse_rate=ltc_rate)
            states = [(int(seg.start), bool(seg.locked)) for seg in report.segments] or states
            if not report.locked:
                notes.warn(
                    f"word-clock lock lost in LTC stretch {s.number} ({report.slope_ppm:+.1f} ppm): "
                    "mapped by the measured LTC frame starts from there"
                )
        except ValueError as exc:
            log.debug("lock monitor skipped on LTC stretch %d: %s", s.number, exc)
    cuts = sorted({0, len(e)} | {int(np.searchsorted(j, start)) for start, _ in states})
    for c0, c1 in zip(cuts[:-1], cuts[1:]):
        if c1 - c0 < 2:
            continue
        gs, es = g[c0:c1], e[c0:c1]
        locked = next((lk for start, lk in reversed(states) if start <= j[c0]), True)
        if locked:
            phase = float(np.median(es - spf * gs))
            residual = es - (phase + spf * gs)
            s.pieces.append((float(gs[0]), float(gs[-1]), "locked", (phase, spf)))
            notes.segments.append(
                Segment(
                    "audio",
                    int(es[0]),
                    int(es[-1]),
                    "locked",
                    phase=phase,
                    slope=spf,
                    residual_rms_s=float(np.sqrt(np.mean(residual**2))) / fs,
                    residual_max_s=float(np.max(np.abs(residual))) / fs,
                    points=len(es),
                    note="phase from LTC frame starts (absolute labels)",
                )
            )
        else:
            s.pieces.append((float(gs[0]), float(gs[-1]), "unlocked", (gs, _smoothed(j[c0:c1], es, float(per_ltc)))))
            notes.segments.append(
                Segment(
                    "audio",
                    int(es[0]),
                    int(es[-1]),
                    "unlocked",
                    points=len(es),
                    note="word clock not locked: positions follow the measured LTC frame starts",
                )
            )
