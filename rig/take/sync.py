"""Compute a take's sync map from what its recorders logged.

::

    >>> from rig.take.sync import SyncInputs, MocapLog, AudioLog, compute_sync_map   # doctest: +SKIP
    >>> sync_map = compute_sync_map(SyncInputs(mocap=mocap_log, audio=audio_log))
    >>> sync_map.verdict, sync_map.bound_s
    ('locked', 1e-06)

The map is a pure function of the inputs, so finalize can run it again at any time (say
after a decoder fix). Which evidence places the frames, best first (the method; what each
promises is :mod:`rig.take.verdict`):

``sync_channel``
    Rising edges of the genlock pulse on a spare audio channel.
``ltc``
    SMPTE LTC from the sync generator on a spare audio channel, decoded by libltc: every
    LTC frame start is a labelled edge.
``pulse_box``
    The serial pulse box: its microsecond clock latched at every edge, mapped to host time;
    the audio is mapped to host time through its block log.
``host_clock``
    No genlock evidence: both streams against host time.

**Stretches.** The audio is cut into *stretches* in which no sample is missing: at every
flagged discontinuity (an ``input_overflow``, a recorder restart) and at every step of the
pulse train (samples lost without a flag: ``position − ratio · index`` jumps by what was
lost, modulo one pulse period). Inside a stretch, the edges' relative pulse indices are
exact (they follow from the grid) and the phase is fitted with the exact nominal ratio.

**How many pulse periods a gap holds** is what the edges cannot say: a gap of 2048 samples
at 90 fps looks like one of 448 or 981.3. Each stretch is placed on the take's genlock count
independently by every clue the take has, each with its own bound (``margin`` is the
distance of the measured offset from a rounding boundary, in periods; a clue is used only
when its error bound is under half a period):

* *NatNet frames* (frame numbers are exact genlock counters inside a run between server
  restarts): the frames received while the stretch was recorded are paired with its edges
  by host time, Motive's own latency taken out with its ticks. The bound is the host-time
  jitter and the unexplained latency between the two paths against the period: a window of
  −0.5..+0.3 period (−5.6..+3.3 ms at 90 fps, −1.4..+0.8 ms at 360 fps) pairs.
* *The pulse box* (its counter counts the same pulses): its lines are paired with the edges
  by host time the same way; window ±0.4 period.
* *LTC* on the audio: absolute labels, so every stretch that holds LTC frames is placed
  exactly, with no host time at all (an LTC frame start is measured to a fraction of a
  sample, a pulse period is hundreds of samples).
* *Motive's ticks* across a server restart: Motive's clock keeps running when frame numbers
  start again, so two runs are joined by their mid-exposure ticks (a clock error of ppm over
  seconds: far under a period).
* *The block log's host times* (last resort, only where nothing above joins two stretches):
  the host time elapsed across the gap, counted in pulses. It assumes the audio device's
  callbacks kept time with the genlock across the gap, which is what a lost buffer does not
  always do; so it never overrules a measured clue, and a disagreement is a warning.

Clues are combined as a graph of integer offsets (stretches, runs of frame numbers, runs of
the box's counter, LTC) solved from the strongest clue down; a clue that contradicts the
stretch's placement by a stronger one *disputes* the stretch, and a disputed or unplaced
stretch maps no frame (a warning says which clues disagreed). Never a guess: a frame whose
pulse cannot be decided keeps no genlock time and no audio position.

**Word-clock lock.** Per stretch the lock monitor (:mod:`rig.timebase.lock`) compares the
free slope with the nominal one; where the word clock let go, positions follow the
measured edges, smoothed by a sliding line over ±``UNLOCKED_HALF_WINDOW`` edges (a free
crystal is a straight line over a second; the edge noise averages down).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from rig.timebase import counting, lock, robust, segments

from .syncmap import Segment, SyncMap
from .verdict import assess

log = logging.getLogger(__name__)

REORDER_WINDOW = 16
MIN_EDGES = 10  # fewer edges than this on a sync channel means it is not connected
MIN_PAIRED = 8  # events of each side a host-time pairing needs
UNLOCKED_HALF_WINDOW = 32  # edges each side of the sliding line through an unlocked stretch
# Host-time pairing compares when two paths saw the same pulse; what their stamps do not take
# out is a constant each, and the pairing is centred on their expected difference so that
# ±0.4 period around it pairs and the rest is refused (never guessed):
#   * the audio path's delivery delay: from a block's last sample to its callback, beyond what
#     PortAudio's times say (a driver's safety buffer, USB frames; under JACK the graph runs
#     the simulated headsets' client before the recorder's: 0.25 ms measured). It is measured in
#     every take with a sync channel (``stats["audio_delay_s"]``) and can be configured
#     (``SyncInputs.audio_delay_s``); it is a time, so at 360 fps it is half a period;
#   * the network: a frame reaches the recorder ~0.1 ms after Motive sent it (its ticks take
#     Motive's own pipeline out); NatNet 2.x frames carry no ticks: Motive's pipeline,
#     ~5.5 ms from mid-exposure to transmit, is then assumed.
# So frames look early against the audio by the delivery delay less the network. The window is
# half a period either side: an unexplained latency further off than that cannot be seen from
# host times at all (only LTC on the audio tells), which is why the delay is measured.
AUDIO_DELAY_S = 0.3e-3
# The pulse box's lines are fitted under their arrivals like the audio callbacks; what separates
# the two floors (the box's line latency against the audio's delivery delay) is measured in every
# take with a sync channel (``stats["box_delay_s"]``: how much later the audio sees a pulse than
# the box's lines) and configured as ``SyncInputs.box_delay_s`` for takes with the box alone.
BOX_DELAY_S = 0.0
BOX_UNLOCKED_PPM = 2.0  # free slope of the positions through the pulse box, against the exact ratio, beyond which it is unlocked
BOX_UNLOCKED_S = 0.1e-3  # ... or the span of their smoothed phase beyond which it is
BOX_SMOOTH_S = 2.0  # the running median through the pulse box's positions where the word clock is not locked
BOX_STEP_S = 5e-3  # through the pulse box, a phase step smaller than this (samples lost unflagged) is not told from host jitter
BOX_STEP_WINDOW_S = 1.0  # ... and a step must hold this long on either side
BOX_MIN_PIECE_S = 2.0  # a stretch between steps shorter than this maps nothing through the pulse box
BOX_DRIFT_MIN_S = 10.0  # a free slope is believed over at least this long
FLOOR_WINDOW_S = 4.0  # the running floor of the audio callbacks' lateness, where it bends off its line
NETWORK_S = 0.1e-3
MOTIVE_PIPELINE_S = 5.5e-3
PAIR_MARGIN = 0.1  # periods from the rounding boundary a host-time pairing needs
LABEL_MARGIN = 0.25  # periods from the rounding boundary a label (LTC, ticks) needs


@dataclass
class MocapLog:
    """Per received frame datagram, in arrival order (duplicates and resets included).

    ``timecode``/``timecode_subframe`` are NatNet's packed SMPTE timecode and subframe per
    datagram (``None`` when the take has none), with ``timecode_rate`` (LTC frames per
    second, a Fraction; drop-frame for 30000/1001).
    """

    frame_number: np.ndarray
    recv_ns: np.ndarray
    fps: float
    mid_exposure_ticks: np.ndarray | None = None
    transmit_ticks: np.ndarray | None = None
    clock_frequency: int | None = None
    timecode: np.ndarray | None = None
    timecode_subframe: np.ndarray | None = None
    timecode_rate: Fraction | None = None


@dataclass
class AudioLog:
    """The audio recorder's block log, and the sync channel's edges (recorded sample positions).

    ``block_overflow`` marks a discontinuity before a block: samples lost there (an input
    overflow, or a recorder restart between segment files), their number unknown to the
    recorder and measured from the pulses. ``block_delay_ns`` is, per block, how long
    after its last sample was captured the callback ran, as PortAudio tells it
    (``currentTime − inputBufferAdcTime − frames/rate``, both on the stream's own clock):
    taken off the callback's host time, it leaves the host time of the block's end with the
    scheduling jitter of one clock reading instead of the callback's (PortAudio may hand a
    device buffer over in several callbacks at once). ``ltc`` holds the LTC frames decoded from an LTC
    channel (:class:`rig.pulse.ltc.LtcFrames`: ``start`` positions, absolute ``count``,
    ``rate``), or ``None``.
    """

    sample_rate: int
    block_first_sample: np.ndarray
    block_frames: np.ndarray
    block_host_ns: np.ndarray
    block_overflow: np.ndarray
    sync_edges: np.ndarray | None = None
    ltc: object | None = None
    block_delay_ns: np.ndarray | None = None

    def block_end_host_ns(self, origin_ns: int) -> np.ndarray:
        """Host time (ns from ``origin_ns``) at which each block's last sample was captured, as well as the log tells."""
        host = (np.asarray(self.block_host_ns, np.int64) - origin_ns).astype(np.float64)
        if self.block_delay_ns is not None:
            host = host - np.asarray(self.block_delay_ns, np.float64)
        return host


@dataclass
class PulseLog:
    """The serial pulse box: its pulse counter, its µs clock at each edge, the line's host arrival time."""

    index: np.ndarray
    box_us: np.ndarray
    host_ns: np.ndarray


@dataclass
class SyncInputs:
    """What the recorders logged; ``audio_delay_s`` (the audio path's delivery delay, :data:`AUDIO_DELAY_S`) and
    ``box_delay_s`` (the audio against the box's lines, :data:`BOX_DELAY_S`) as measured, or None for the defaults."""

    mocap: MocapLog
    audio: AudioLog
    pulses: PulseLog | None = None
    pulse_divider: int = 1
    audio_delay_s: float | None = None
    box_delay_s: float | None = None

    @property
    def delay_s(self) -> float:
        return AUDIO_DELAY_S if self.audio_delay_s is None else float(self.audio_delay_s)

    @property
    def box_lead_s(self) -> float:
        return BOX_DELAY_S if self.box_delay_s is None else float(self.box_delay_s)


def _frames_late_s(run, audio_delay_s: float) -> float:
    """How much later than the audio (or the box) a run's frame stamps are expected to see the same pulse (s)."""
    return NETWORK_S + (0.0 if run.latency_known else MOTIVE_PIPELINE_S) - audio_delay_s


@dataclass
class _Notes:
    """What the computation found on the way: warnings, gaps, segments, stats."""

    warnings: list[str] = field(default_factory=list)
    gaps: list[dict] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    unmapped: dict[str, int] = field(default_factory=dict)  # reason → frames, for frames the evidence could not place
    in_lost_audio: int = 0  # frames whose mid-exposure fell in samples the recording lost (a sized gap): nothing to place

    def warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)

    def leave_unmapped(self, reason: str, frames: int) -> None:
        if frames > 0:
            self.unmapped[reason] = self.unmapped.get(reason, 0) + int(frames)


# ---------------------------------------------------------------------------- mocap


@dataclass
class _Run:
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


def _mocap_runs(m: MocapLog, notes: _Notes, origin_ns: int) -> list[_Run]:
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
        notes.warn(f"NatNet frame numbers started again {len(slices) - 1} time(s): server restart; each run is placed separately")
    for number, part in enumerate(slices):
        frames, first = np.unique(frame_number[part], return_index=True)
        exposure = (recv[part][first] - origin_ns).astype(np.float64) - latency[part][first]
        for gap in segments.find_gaps(frames):
            notes.gaps.append({"stream": "mocap", "run": number, "after_frame": int(gap.after), "missing_frames": int(gap.missing)})
        ticks = np.asarray(m.mid_exposure_ticks, np.int64)[part][first] if latency_known else None
        fit = robust.lower_envelope_fit(frames.astype(np.float64), exposure) if len(frames) >= 3 else None
        tc_index = _timecode_index(m, part, first, notes)
        runs.append(_Run(number, frames, exposure, latency_known, ticks, fit, tc_index))
    return runs


def _timecode_index(m: MocapLog, part: slice, first: np.ndarray, notes: _Notes) -> np.ndarray | None:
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
        return np.asarray(mocap_frame_index(packed, np.asarray(m.timecode_subframe, np.int64)[part][first], fps=m.fps,
                                            tc_rate=tc_rate, drop_frame=drop), dtype=np.int64)  # fmt: skip
    except (TimecodeError, ValueError) as exc:
        notes.warn(f"NatNet timecode unusable ({exc})")
        return None


# ---------------------------------------------------------------------------- audio


@dataclass
class _AudioPart:
    """Audio blocks between two flagged discontinuities: no flag inside (samples may still be lost unflagged)."""

    first_sample: int
    stop_sample: int
    host_fit: robust.LineFit  # recorded sample → host ns, under the callback times
    flagged_start: bool  # a discontinuity flag (overflow, restart) opens this part
    blocks: slice
    curve: tuple[np.ndarray, np.ndarray] | None = None  # (host ns, sample) under the callbacks where they bend off the line
    first_block: int = 0  # frames of its first and last blocks (next to a flag, those may hold a damaged or repeated buffer)
    last_block: int = 0

    def inner(self, lo: float, hi: float, at_start: bool, at_end: bool) -> tuple[float, float]:
        """``(lo, hi)`` kept off the blocks next to the flags that bound the part (``at_start``/``at_end``: there is one)."""
        if at_start:
            lo = max(lo, float(self.first_sample + self.first_block))
        if at_end:
            hi = min(hi, float(self.stop_sample - self.last_block))
        return lo, hi

    def sample_at(self, host_ns: np.ndarray) -> np.ndarray:
        """The recorded sample captured at host time ``host_ns``: on the line, or on the floor curve where the audio's
        clock bent away from it (a word clock lost: a free crystal against the host's)."""
        if self.curve is None:
            return np.asarray(self.host_fit.inverse(host_ns), dtype=np.float64)
        hosts, samples = self.curve
        out = np.interp(host_ns, hosts, samples)
        slope = 1.0 / self.host_fit.slope
        return out + np.where(host_ns < hosts[0], (host_ns - hosts[0]) * slope, 0.0) + np.where(host_ns > hosts[-1], (host_ns - hosts[-1]) * slope, 0.0)


def _floor_curve(ends: np.ndarray, host: np.ndarray, fit: robust.LineFit, sample_rate: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The callbacks' floor as a curve (host ns, sample) when it bends off the line by more than :data:`BOX_UNLOCKED_S`.

    Each block's lateness over the line, its running low quantile over :data:`FLOOR_WINDOW_S`
    of blocks: a kink (the audio's clock let go of the genlock, so it runs on a crystal of its
    own against the host's) shows as a floor that walks away; a locked one stays flat and the
    line is kept (it is the better estimate then).
    """
    n = len(ends)
    per_s = n / max((ends[-1] - ends[0]) / sample_rate, 1e-9)
    width = int(FLOOR_WINDOW_S * per_s) | 1
    if n < 3 * width:
        return None
    late = host - np.asarray(fit(ends), dtype=np.float64)
    from scipy.ndimage import percentile_filter

    floor = percentile_filter(late, 5, size=width, mode="nearest")
    if np.ptp(floor) * 1e-9 < BOX_UNLOCKED_S:
        return None
    floor -= np.quantile(late - floor, 0.02)  # back onto the line's own floor
    return np.asarray(fit(ends), dtype=np.float64) + floor, ends.astype(np.float64)


def _audio_parts(a: AudioLog, origin_ns: int) -> list[_AudioPart]:
    ends = (np.asarray(a.block_first_sample, np.int64) + np.asarray(a.block_frames, np.int64)).astype(np.float64)
    host = a.block_end_host_ns(origin_ns)
    starts = np.flatnonzero(np.asarray(a.block_overflow, bool))
    bounds = np.unique(np.r_[0, starts, len(ends)])
    parts = []
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        if b1 - b0 < 3:
            continue
        fit = robust.lower_envelope_fit(ends[b0:b1], host[b0:b1])
        frames = np.asarray(a.block_frames, np.int64)
        parts.append(_AudioPart(int(a.block_first_sample[b0]), int(ends[b1 - 1]), fit, bool(b0 in set(starts.tolist())),
                                slice(int(b0), int(b1)), _floor_curve(ends[b0:b1], host[b0:b1], fit, a.sample_rate),
                                int(frames[b0]), int(frames[b1 - 1])))  # fmt: skip
    return parts


# ---------------------------------------------------------------------------- stretches of the sync channel


@dataclass
class _Stretch:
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
    labels: np.ndarray | None = None  # LTC stretches: each edge's absolute frame-grid index (mocap frames since midnight)
    offset: int | None = None  # frame-grid index of edge j = 0 (0 for LTC stretches: their labels are absolute), once placed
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
        pad = 0.5 * (self.spacing if self.labels is not None else 1.0)  # half a step of the stretch's own index
        for j0, j1, mode, model in self.pieces:
            inside = (jf >= j0 - pad) & (jf <= j1 + pad)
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


def _smoothed(j: np.ndarray, e: np.ndarray, spacing: float, half: int = UNLOCKED_HALF_WINDOW, chunk: int = 4096) -> np.ndarray:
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


def _valid_range(parts: list[_AudioPart], p_i: int, first_in_part: bool, last_in_part: bool, first: float, last: float,
                 slack: float) -> tuple[float, float]:  # fmt: skip
    """The recorded samples a stretch's model may place frames in: its evidence, and no further than the bounds it can vouch for.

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


def _stretches(a: AudioLog, parts: list[_AudioPart], ratio: Fraction, divider: int, pulse_rate: float, origin_ns: int,
               notes: _Notes) -> list[_Stretch]:  # fmt: skip
    edges = np.asarray(a.sync_edges, dtype=np.float64)
    fs = a.sample_rate
    out: list[_Stretch] = []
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
            valid_from, valid_to = _valid_range(parts, p_i, first_in_part, last_in_part, float(es[0]), float(es[-1]), 0.5 * float(ratio))
            if len(es) < 2:
                continue
            blocks = _blocks_inside(a, origin_ns, valid_from, valid_to + float(ratio))
            gap_before = "" if first_in_part and not out else ("flagged" if first_in_part else "unflagged")
            stretch = _Stretch(len(out), p_i, es, js - js[0], valid_from, valid_to, _block_host_fit(blocks), blocks,
                               gap_before=gap_before, spacing=float(divider))
            _model_stretch(stretch, ratio, fs, pulse_rate, notes)
            out.append(stretch)
    return out


def _model_stretch(s: _Stretch, ratio: Fraction, fs: int, pulse_rate: float, notes: _Notes) -> None:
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
        notes.stats.setdefault("lock_lost_local", []).append((s.number, int(report.onset_index), int(report.detected_index), float(report.slope_ppm),
                                                float(report.detection_delay_s or 0.0)))  # fmt: skip
    cuts = sorted({0, len(e)} | {int(np.searchsorted(j, start)) for start, _ in states})
    for c0, c1 in zip(cuts[:-1], cuts[1:]):
        if c1 - c0 < 2:
            continue
        js, es = j[c0:c1], e[c0:c1]
        locked = next((lk for start, lk in reversed(states) if start <= js[0]), True)
        if locked:
            fit = counting.fit_phase(js, es, ratio)
            s.pieces.append((int(js[0]), int(js[-1]), "locked", (fit.phase, float(ratio))))
            notes.segments.append(Segment("audio", int(es[0]), int(es[-1]), "locked", phase=fit.phase, slope=float(ratio),
                                          slope_ppm=fit.slope_ppm, residual_rms_s=fit.rms / fs, residual_max_s=fit.max_abs / fs,
                                          points=len(js)))  # fmt: skip
        else:
            free = robust.siegel_fit(js, es)
            s.pieces.append((int(js[0]), int(js[-1]), "unlocked", (js.astype(np.float64), _smoothed(js, es, float(ratio)))))
            notes.segments.append(Segment("audio", int(es[0]), int(es[-1]), "unlocked", slope=free.slope,
                                          slope_ppm=(free.slope / float(ratio) - 1) * 1e6, points=len(js),
                                          note="word clock not locked: positions follow the measured edges (sliding line)"))  # fmt: skip


# ---------------------------------------------------------------------------- the offset graph


@dataclass(frozen=True)
class _Clue:
    """``potential(a) − potential(b) = offset`` (frame-grid units), from ``source``; ``margin`` in periods."""

    a: str
    b: str
    offset: int
    source: str  # "ltc", "timecode", "natnet", "pulse_box", "ticks", "host"
    margin: float
    detail: str = ""
    measured: float | None = None  # host-time pairings: the offset as measured (fractional) with the latency assumed


_STRENGTH = {"ltc": 0, "timecode": 0, "natnet": 1, "pulse_box": 1, "ticks": 2, "host": 3}


class _Offsets:
    """Integer potentials by weighted union-find."""

    def __init__(self):
        self.parent: dict[str, str] = {}
        self.delta: dict[str, int] = {}  # potential(x) − potential(parent)

    def find(self, x: str) -> tuple[str, int]:
        self.parent.setdefault(x, x)
        self.delta.setdefault(x, 0)
        path = []
        while self.parent[x] != x:
            path.append(x)
            x = self.parent[x]
        root, total = x, 0
        for node in reversed(path):
            total += self.delta[node]
            self.parent[node], self.delta[node] = root, total
        return root, 0 if not path else self.delta[path[0]]

    def implied(self, a: str, b: str) -> int | None:
        (ra, da), (rb, db) = self.find(a), self.find(b)
        return da - db if ra == rb else None

    def union(self, a: str, b: str, offset: int) -> None:
        (ra, da), (rb, db) = self.find(a), self.find(b)
        if ra != rb:  # potential(ra) − potential(rb) = offset − da + db
            self.parent[ra], self.delta[ra] = rb, offset - da + db


_LABELS = ("ltc", "timecode")


def _solve(clues: list[_Clue], stretches: list[_Stretch], notes: _Notes) -> _Offsets:
    """Potentials from the clues, strongest first; a stretch that two clues place differently is disputed.

    Labels (LTC, NatNet timecode) are exact: a host-time clue that contradicts what they
    say is wrong (the latency was not what it was assumed to be) and is dropped with a
    warning, it disputes nothing. Between clues of the same kind a contradiction disputes
    the stretch: neither can be believed, so its frames stay unmapped.
    """
    labels = _Offsets()
    for c in sorted((c for c in clues if c.source in _LABELS), key=lambda c: -c.margin):
        have = labels.implied(c.a, c.b)
        if have is None:
            labels.union(c.a, c.b, c.offset)
        elif have != c.offset:
            notes.warn(f"{c.source} ({c.detail}) disagrees by {c.offset - have:+d} frame period(s) with the other labels: ignored")
    disputed: set[str] = set()
    for _ in range(4):
        graph = _Offsets()
        for c in clues:
            if c.source in _LABELS and labels.implied(c.a, c.b) == c.offset:
                graph.union(c.a, c.b, c.offset)
        new: set[str] = set()
        usable = [c for c in clues if c.source not in _LABELS and c.a not in disputed and c.b not in disputed]
        for c in sorted(usable, key=lambda c: (_STRENGTH[c.source], -c.margin)):
            by_labels = labels.implied(c.a, c.b)
            if by_labels is not None and by_labels != c.offset:
                notes.warn(f"{c.source} pairing ({c.detail}) is {c.offset - by_labels:+d} frame period(s) off what the labels say: "
                           "ignored (the latency it assumed is off by more than half a period)")  # fmt: skip
                continue
            have = graph.implied(c.a, c.b)
            if have is None:
                graph.union(c.a, c.b, c.offset)
                continue
            if have == c.offset:
                continue
            if c.source == "host":  # the weakest clue never overrules a measured one
                notes.warn(f"the audio host times across the gap before {c.a} say {c.offset - have:+d} frame period(s) more than "
                           f"the other clues; the audio device's callbacks did not keep time with the genlock there")  # fmt: skip
                continue
            target = next((n for n in (c.a, c.b) if n.startswith("stretch")), None)
            if target is None:
                notes.warn(f"clue {c.source} ({c.detail}) disagrees with the others by {c.offset - have:+d} and is ignored")
                continue
            new.add(target)
            notes.warn(f"{target.replace('stretch', 'audio stretch ')}: {c.source} ({c.detail}) disagrees by {c.offset - have:+d} "
                       "frame period(s) with the other clues: its frames are left unmapped")  # fmt: skip
        if not new:
            break
        disputed |= new
    for s in stretches:
        if s.node in disputed:
            s.reason = "clues disagree on its pulse count"
    graph.labels = labels  # type: ignore[attr-defined]
    return graph


@dataclass(frozen=True)
class _Pairing:
    offset: int  # counter_b − counter_a at the same instant
    fraction: float  # measured − offset, in units (what the latency differed from the expected one)
    margin: float  # distance of the measured offset from the rounding boundary, in units
    spread: float  # robust σ of the per-event offsets, in units
    n: int


def _pair(t_a: np.ndarray, counter_a: np.ndarray, t_b: np.ndarray, counter_b: np.ndarray, period_ns: float, centre: float,
          unit: int = 1) -> _Pairing:  # fmt: skip
    """``counter_b − counter_a`` at the same instant, a whole multiple of ``unit``, from host times.

    Every A event reads B's (fractional) count at its host time, interpolated between B's
    events, so drift over a long stretch and missing events do not matter; ``centre`` is
    A's expected latency against B in periods (``period_ns``). Refused with
    :class:`rig.timebase.counting.AmbiguityError` when the median is within
    :data:`PAIR_MARGIN` (or 4 standard errors) of a rounding boundary, or when fewer than
    half the events round to it on their own.
    """
    order = np.argsort(t_b, kind="stable")
    tb, cb = t_b[order], np.asarray(counter_b, np.float64)[order]
    ta = t_a - centre * period_ns
    inside = (ta >= tb[0]) & (ta <= tb[-1])
    n = int(inside.sum())
    if n < MIN_PAIRED or len(tb) < 2:
        raise counting.AmbiguityError(f"too few events overlap in host time ({n} of {len(ta)})")
    d = (np.interp(ta[inside], tb, cb) - np.asarray(counter_a, np.float64)[inside]) / unit
    base = math.floor(float(np.median(d)))
    rel = d - base
    med = float(np.median(rel))
    offset_rel = int(np.rint(med))
    margin = 0.5 - abs(med - offset_rel)
    spread = float(robust.MAD_TO_SIGMA * np.median(np.abs(rel - med)))
    sem = 1.2533 * spread / math.sqrt(n)
    agreement = float(np.mean(np.rint(rel) == offset_rel))
    if margin < max(PAIR_MARGIN, 4 * sem):
        raise counting.AmbiguityError(f"offset {base + offset_rel} is {margin:.3f} of a period from the rounding boundary "
                                      f"(needs {max(PAIR_MARGIN, 4 * sem):.3f}); spread {spread:.3f} periods over {n} events")  # fmt: skip
    if agreement < 0.5:
        raise counting.AmbiguityError(f"only {agreement:.0%} of {n} events agree on offset {base + offset_rel} (spread {spread:.3f})")
    return _Pairing((base + offset_rel) * unit, float(med - offset_rel), float(margin), spread, n)


def _window(host: np.ndarray, lo: float, hi: float, period_ns: float) -> np.ndarray:
    """Events inside [lo, hi] host ns, less a few periods at each end (where two regimes meet)."""
    trim = min(2 * period_ns, 0.1 * (hi - lo))
    return (host >= lo + trim) & (host <= hi - trim)


def _local_line(x: np.ndarray, y: np.ndarray, period_ns: float) -> robust.LineFit:
    """The line under the arrivals ``y`` (ns) of counter values ``x`` (lower envelope); nominal slope when too few."""
    if len(x) >= 16:
        return robust.lower_envelope_fit(x.astype(np.float64), y)
    floor = float(np.min(y - period_ns * x))
    return robust.LineFit(period_ns, floor, y - (floor + period_ns * x), 0.0, len(x), "nominal", intercept_ref=floor)


def _pairing_clues(runs: list[_Run], box: list[tuple[np.ndarray, np.ndarray]], stretches: list[_Stretch], divider: int,
                   frame_ns: float, audio_delay_s: float, notes: _Notes, box_delay_s: float = BOX_DELAY_S) -> list[_Clue]:  # fmt: skip
    """Each stretch paired with the frames and the box pulses seen while it was recorded, by host time."""
    clues = []
    period_ns = frame_ns * divider
    for s in stretches:
        if s.host is None:
            continue
        lo, hi = (float(v) for v in s.host_of(s.edges[[0, -1]]))
        spf = s.samples_per_frame()
        for run in runs:
            inside = _window(run.exposure_ns, lo, hi, frame_ns)
            if inside.sum() < MIN_PAIRED:
                continue
            frames = run.frames[inside]
            line = _local_line(frames, run.exposure_ns[inside], frame_ns)
            edge_host = s.edge_host_at_rate(line.slope / spf)
            late_ns = _frames_late_s(run, audio_delay_s) * 1e9
            try:
                res = _pair(np.asarray(line(frames.astype(np.float64))), frames, edge_host, s.relative_grid(), frame_ns,
                            late_ns / frame_ns)  # fmt: skip
            except counting.AmbiguityError as exc:
                notes.warn(f"mocap run {run.number} not paired with audio stretch {s.number} by host time: {exc}")
                continue
            # the delay is measured where the audio's clock held (a line through its callbacks is then true)
            clues.append(_Clue(run.node, s.node, int(res.offset), "natnet", res.margin,
                               f"frames {int(frames[0])}..{int(frames[-1])}, margin {res.margin:.2f}",
                               res.offset + res.fraction if run.latency_known and s.locked else None))  # fmt: skip
        for b, (index, host_all) in enumerate(box):
            inside = _window(host_all, lo, hi, period_ns)
            if inside.sum() < MIN_PAIRED:
                continue
            idx = index[inside]
            line = _local_line(idx, host_all[inside], period_ns)
            edge_host = s.edge_host_at_rate(line.slope / divider / spf)
            try:
                res = _pair(np.asarray(line(idx.astype(np.float64))), idx * divider, edge_host, s.relative_grid(), period_ns,
                            -box_delay_s * 1e9 / period_ns, unit=divider)  # fmt: skip
            except counting.AmbiguityError as exc:
                notes.warn(f"pulse box run {b} not paired with audio stretch {s.number} by host time: {exc}")
                continue
            clues.append(_Clue(f"box{b}", s.node, int(res.offset), "pulse_box", res.margin, f"margin {res.margin:.2f}",
                               res.offset + res.fraction * divider if s.locked else None))  # fmt: skip
    return clues


def _ltc_clues(ltc, stretches: list[_Stretch], fps: float, sample_rate: int, divider: int, notes: _Notes) -> list[_Clue]:
    """Each stretch's LTC labels → its frame-grid index (fractional phase common to the take)."""
    if ltc is None or not len(getattr(ltc, "start", ())):
        return []
    starts = np.asarray(ltc.start, np.float64)
    absolute = counting.exact_multiple(counting.exact_rate(fps) / Fraction(ltc.rate), np.asarray(ltc.count, np.int64))
    measured = []
    for s in stretches:
        inside = (starts >= s.edges[0]) & (starts <= s.edges[-1])
        if inside.sum() < 2:
            continue
        # the LTC count at every edge, interpolated between the LTC frames of this stretch (no gap inside)
        at = np.interp(s.edges, starts[inside], absolute[inside])
        keep = (s.edges >= starts[inside][0]) & (s.edges <= starts[inside][-1])
        if keep.sum() < 2:
            continue
        d = at[keep] - s.j[keep] * divider
        measured.append((s, float(np.median(d)), int(keep.sum())))
    if not measured:
        return []
    reference = max(measured, key=lambda m: m[2])[1]
    phase = reference - math.floor(reference)
    clues = []
    for s, d, n in measured:
        k = d - phase
        offset = int(np.rint(k))
        margin = 0.5 - abs(k - offset)
        if margin < LABEL_MARGIN:
            notes.warn(f"LTC on audio stretch {s.number} is {abs(k - offset):.2f} frame off the pulses: not used there")
            continue
        # labels ≈ G + K: potential(ltc) − potential(stretch) = −round(median(label − spacing·j) − phase)
        clues.append(_Clue("ltc", s.node, -offset, "ltc", margin, f"{n} edges"))
    notes.stats["ltc_pulse_phase_frames"] = phase
    if min(phase, 1 - phase) < LABEL_MARGIN:
        # The eSync stamps each frame with the LTC frame in progress: NatNet's timecode index and the
        # LTC's labels count the same frames (the phase, ~0, is the LTC's start against the exposures).
        clues.append(_Clue("ltc", "timecode", int(round(phase)), "ltc", 0.5 - min(phase, 1 - phase), "NatNet timecode is the LTC"))
    return clues


def _tick_clues(runs: list[_Run], fps: float) -> list[_Clue]:
    """Consecutive runs joined by Motive's mid-exposure ticks (its clock runs on through a restart)."""
    clues = []
    for r1, r2 in zip(runs[:-1], runs[1:]):
        if r1.ticks is None or r2.ticks is None or len(r1.frames) < 16 or len(r2.frames) < 16:
            continue
        tail = slice(max(0, len(r1.frames) - 256), None)
        line = robust.siegel_fit(r1.frames[tail].astype(np.float64), r1.ticks[tail].astype(np.float64))
        head = slice(0, min(256, len(r2.frames)))
        f_star = np.asarray(line.inverse(r2.ticks[head].astype(np.float64))) - r2.frames[head]
        est = float(np.median(f_star))
        offset = int(np.rint(est))  # potential(run2) − potential(run1): the same frame-grid index
        margin = 0.5 - abs(est - offset)
        if margin >= LABEL_MARGIN:
            clues.append(_Clue(r2.node, r1.node, offset, "ticks", margin, f"runs {r1.number}→{r2.number}"))
    return clues


def _timecode_clues(runs: list[_Run], node: str = "timecode") -> list[_Clue]:
    clues = []
    for run in runs:
        if run.tc_index is None or len(run.tc_index) < 2:
            continue
        d = run.tc_index - run.frames
        offset = int(np.median(d))
        if np.mean(d == offset) < 0.9:
            continue
        # G = frame + potential(run) = timecode index + potential(timecode)
        clues.append(_Clue(node, run.node, -offset, "timecode", 0.5, f"run {run.number}"))
    return clues


def _host_clues(stretches: list[_Stretch], divider: int, frame_ns: float) -> list[_Clue]:
    """Across each flagged gap: the host time elapsed, in frame periods (the block log's own clue).

    Only where the block log itself says something happened (an overflow flag, a recorder
    restart): a device that loses samples without telling may not keep its callbacks on
    time either (the simulated headsets do not), so across an unflagged gap the block log's
    host times are no evidence.
    """
    clues = []
    for s1, s2 in zip(stretches[:-1], stretches[1:]):
        if s1.host is None or s2.host is None or s2.gap_before != "flagged":
            continue
        t1 = float(s1.host_of(np.array([s1.edges[-1]]))[0])
        t2 = float(s2.host_of(np.array([s2.edges[0]]))[0])
        elapsed = (t2 - t1) / frame_ns  # frames from the last edge of s1 to the first of s2
        grid = elapsed - (s2.j[0] - s1.j[-1]) * divider
        # potential(s2) − potential(s1) = frame index of s2's edge 0 − that of s1's: G2(j=0) − G1(j=0)
        raw = s1.j[-1] * divider + elapsed - s2.j[0] * divider
        offset = int(np.rint(raw / divider)) * divider if divider > 1 else int(np.rint(raw))
        margin = 0.5 - abs(raw - offset) / divider
        if margin >= PAIR_MARGIN:
            clues.append(_Clue(s2.node, s1.node, offset, "host", margin, f"{grid:.2f}"))
    return clues


# ---------------------------------------------------------------------------- the map


def compute_sync_map(inputs: SyncInputs) -> SyncMap:
    """The sync map of a take (see the module docstring for the methods and their order)."""
    m, a = inputs.mocap, inputs.audio
    fs, fps = int(a.sample_rate), float(m.fps)
    divider = int(inputs.pulse_divider)
    ratio = counting.nominal_ratio(fs, fps) * divider
    frame_ns = 1e9 / float(counting.exact_rate(fps))
    notes = _Notes()
    origin_ns = int(np.asarray(a.block_host_ns, np.int64)[0]) if len(a.block_host_ns) else 0
    runs = _mocap_runs(m, notes, origin_ns)
    parts = _audio_parts(a, origin_ns)
    if not parts:
        raise ValueError("the audio log has too few blocks to map")
    flags = int(np.count_nonzero(np.asarray(a.block_overflow, bool)))
    if flags:
        notes.stats["discontinuity_flags"] = flags

    n_rows = sum(len(r.frames) for r in runs)
    frame_number = np.concatenate([r.frames for r in runs]) if runs else np.zeros(0, np.int64)
    mocap_segment = np.concatenate([np.full(len(r.frames), i) for i, r in enumerate(runs)]) if runs else np.zeros(0, np.int64)
    columns = (np.full(n_rows, np.nan), np.full(n_rows, np.nan), np.full(n_rows, -1))

    method = None
    if a.sync_edges is not None and len(a.sync_edges) >= MIN_EDGES:
        stretches = _stretches(a, parts, ratio, divider, float(counting.exact_rate(fps)) / divider, origin_ns, notes)
        if stretches:
            method = "sync_channel"
            _map_by_stretches(runs, stretches, inputs, frame_ns, origin_ns, notes, columns)
        else:
            notes.warn("sync channel unusable (no stretch has enough edges); falling back")
    elif a.sync_edges is not None:
        notes.warn(f"the sync channel has {len(a.sync_edges)} edges: unplugged? falling back")
    if method is None and a.ltc is not None and len(getattr(a.ltc, "start", ())) >= MIN_EDGES:
        stretches = _ltc_stretches(a, parts, fps, origin_ns, notes)
        if stretches:
            method = "ltc"
            _map_by_stretches(runs, stretches, inputs, frame_ns, origin_ns, notes, columns, ltc_only=True)
    bias = None
    if method is None and inputs.pulses is not None and len(inputs.pulses.index) >= MIN_EDGES:
        method = "pulse_box"
        _map_by_pulse_box(runs, parts, inputs.pulses, ratio, fs, divider, frame_ns, origin_ns, inputs.box_lead_s, notes, columns)
    if method is None:
        method = "host_clock"
        bias = _map_by_host_clock(runs, parts, fs, inputs.delay_s, notes, columns)
    genlock, audio_sample, audio_segment = columns
    for reason, count in notes.unmapped.items():
        notes.warn(f"{count} frame(s) left unmapped: {reason}")
    measured = (inputs.box_delay_s if method == "pulse_box" else inputs.audio_delay_s) is not None
    verdict, bound = assess(method, notes.segments, notes.warnings, notes.unmapped, fs, delay_measured=measured)
    notes.stats["unmapped"] = dict(notes.unmapped)
    notes.stats["audio_delay_assumed_s"] = inputs.delay_s
    if notes.in_lost_audio:
        notes.stats["frames_in_lost_audio"] = notes.in_lost_audio
    return SyncMap(frame_number.astype(np.int64), mocap_segment.astype(np.int64), genlock, audio_sample,
                   audio_segment.astype(np.int64), fps, fs, method, verdict, notes.segments, notes.gaps, notes.warnings, bias,
                   notes.stats, bound_s=bound)  # fmt: skip


def _map_by_stretches(runs: list[_Run], stretches: list[_Stretch], inputs: SyncInputs, frame_ns: float, origin_ns: int,
                      notes: _Notes, columns, ltc_only: bool = False) -> None:  # fmt: skip
    """Place every stretch on the frame grid from the clues, then every frame in its stretch."""
    fs, fps = int(inputs.audio.sample_rate), float(inputs.mocap.fps)
    divider = 1 if ltc_only else int(inputs.pulse_divider)
    box = _box_runs(inputs.pulses, origin_ns) if not ltc_only else []

    def gather(delay_s: float, scratch: _Notes) -> list[_Clue]:
        if ltc_only:
            return ([_Clue("ltc", s.node, 0, "ltc", 0.5, "labels") for s in stretches]
                    + _timecode_clues(runs, node="ltc")  # NatNet timecode is the same LTC, stamped by the eSync
                    + _pairing_clues(runs, [], stretches, 1, frame_ns, delay_s, scratch))  # fmt: skip
        return (_ltc_clues(inputs.audio.ltc, stretches, fps, fs, divider, scratch) + _timecode_clues(runs)
                + _pairing_clues(runs, box, stretches, divider, frame_ns, delay_s, scratch, inputs.box_lead_s) + _tick_clues(runs, fps)
                + _host_clues(stretches, divider, frame_ns))  # fmt: skip

    delay_s = inputs.delay_s
    first = _Notes()
    clues = gather(delay_s, first)
    graph = _solve(clues, stretches, first)
    measured = _measured_delay(clues, graph, delay_s, frame_ns)
    if measured is not None and measured[1] == "labels" and abs(measured[0] - delay_s) > 0.1e-3:
        # LTC measured the audio path's delay: pair the stretches it does not cover with it
        delay_s = measured[0]
        first = _Notes()
        clues = gather(delay_s, first)
        graph = _solve(clues, stretches, first)
        measured = _measured_delay(clues, graph, delay_s, frame_ns) or measured
    for w in first.warnings:
        notes.warn(w)
    notes.stats.update(first.stats)
    if measured is not None:
        notes.stats["audio_delay_s"], notes.stats["audio_delay_measured_by"] = measured
    notes.stats["audio_delay_used_s"] = delay_s
    box_measured = _measured_delay(clues, graph, inputs.box_lead_s, frame_ns, source="pulse_box")
    if box_measured is not None:
        notes.stats["box_delay_s"], notes.stats["box_delay_measured_by"] = box_measured
    # The reference: the component that holds the most frames.
    weight: dict[str, int] = {}
    for run in runs:
        root, _ = graph.find(run.node)
        weight[root] = weight.get(root, 0) + len(run.frames)
    if not weight:
        return
    main = max(weight, key=weight.get)
    for s in stretches:
        if s.reason:
            continue
        root, pot = graph.find(s.node)
        if root == main:
            s.offset = pot  # a stretch's potential is the frame-grid index of its edge 0 (see _Clue)
        else:
            s.reason = "no clue places it on the take's genlock count"
    _record_gaps(stretches, fs, fps, notes, ltc_only)
    placed = [s for s in stretches if s.offset is not None]
    for s in stretches:
        if s.offset is None:
            inside = sum(int(np.count_nonzero((r.exposure_ns >= s.host_of(s.edges[:1])[0]) & (r.exposure_ns <= s.host_of(s.edges[-1:])[0])))
                         for r in runs) if s.host is not None else 0  # fmt: skip
            notes.leave_unmapped(f"audio stretch {s.number} ({s.reason})", inside)
    genlock, audio_sample, audio_segment = columns
    g_origin = min([float(s.edge_grid()[0]) for s in placed], default=0.0)
    row = 0
    for run in runs:
        rows = slice(row, row + len(run.frames))
        row += len(run.frames)
        root, pot = graph.find(run.node)
        if root != main:
            notes.leave_unmapped(f"mocap run {run.number} is not paired with the audio", len(run.frames))
            continue
        g = run.frames + pot  # a run's potential: frame-grid index − frame number
        g_origin = min(g_origin, float(g[0]))
        pos = np.full(len(g), np.nan)
        which = np.full(len(g), -1)
        for s in placed:
            grid = s.edge_grid()
            near = (g >= grid[0] - s.spacing) & (g <= grid[-1] + s.spacing)
            if not np.any(near):
                continue
            p = s.position(s.index_of(g[near].astype(np.float64)))
            ok = np.isfinite(p) & (p >= s.valid_from) & (p < s.valid_to)
            idx = np.flatnonzero(near)[ok]
            pos[idx] = p[ok]
            which[idx] = s.number
        _count_unplaced(g[np.isnan(pos)], stretches, notes)
        audio_sample[rows] = pos
        audio_segment[rows] = which
        genlock[rows] = g.astype(np.float64)  # made relative below
        notes.segments.append(Segment("mocap", rows.start, rows.stop - 1, "locked", phase=float(pot), points=len(run.frames),
                                      note=f"frame {int(run.frames[0])} ↔ frame-grid index {int(g[0])}"))  # fmt: skip
    placed_rows = np.isfinite(genlock)
    genlock[placed_rows] = (genlock[placed_rows] - g_origin) * frame_ns / 1e9
    for s in placed:
        notes.segments.append(Segment("stretch", int(s.edges[0]), int(s.edges[-1]), "placed", phase=float(s.offset), points=len(s.edges),
                                      note=f"gap before: {s.gap_before or 'none'}"))  # fmt: skip
    for number, onset, detected, ppm, delay in notes.stats.pop("lock_lost_local", []):  # now on the genlock timeline
        s = stretches[number]
        if s.offset is None:
            continue
        onset_s = ((s.offset + onset * divider) - g_origin) * frame_ns / 1e9
        notes.stats.setdefault("lock_lost_at_s", onset_s)
        notes.stats.setdefault("lock_lost_detected_at_s", ((s.offset + detected * divider) - g_origin) * frame_ns / 1e9)
        notes.warn(f"word-clock lock lost near {onset_s:.2f} s ({ppm:+.1f} ppm, noticed {delay:.2f} s later): "
                   "mapped by the measured edges from there")  # fmt: skip


def _measured_delay(clues: list[_Clue], graph: _Offsets, assumed_s: float, frame_ns: float,
                    source: str = "natnet") -> tuple[float, str] | None:  # fmt: skip
    """The delay (s) the ``source`` pairings measured against the audio, where their offset is known to be right.

    With ``assumed_s`` the delay the pairing was centred on, the measured one is ``assumed −
    (measured offset − true offset) · period``. ``(delay s, "labels")`` when LTC or NatNet
    timecode vouch for the offsets, ``(delay s, "pairing")`` when only the pairings themselves
    do (a delay more than half a period off what was assumed cannot be seen then); None
    without such a pairing.
    """
    labels = getattr(graph, "labels", None)
    found: dict[str, list[float]] = {"labels": [], "pairing": []}
    for c in clues:
        if c.source != source or c.measured is None:
            continue
        by_labels = labels.implied(c.a, c.b) if labels is not None else None
        true = by_labels if by_labels is not None else graph.implied(c.a, c.b)
        if true is None or (by_labels is None and abs(c.measured - true) > 0.5):
            continue
        found["labels" if by_labels is not None else "pairing"].append(assumed_s - (c.measured - true) * frame_ns / 1e9)
    for kind in ("labels", "pairing"):
        if found[kind]:
            return float(np.median(found[kind])), kind
    return None


def _count_unplaced(g: np.ndarray, stretches: list[_Stretch], notes: _Notes) -> None:
    """Frames between placed stretches: in lost audio (a sized gap) or undecided (an unplaced stretch lies between)."""
    placed = [k for k, s in enumerate(stretches) if s.offset is not None]
    for k1, k2 in zip(placed[:-1], placed[1:]):
        lo, hi = float(stretches[k1].edge_grid()[-1]), float(stretches[k2].edge_grid()[0])
        n = int(np.count_nonzero((g > lo) & (g < hi)))
        if k2 == k1 + 1:
            notes.in_lost_audio += n
        else:
            notes.leave_unmapped("their audio is in a stretch that could not be placed", n)


def _record_gaps(stretches: list[_Stretch], fs: int, fps: float, notes: _Notes, ltc_only: bool) -> None:
    """Samples lost between consecutive stretches, measured in whole periods by the placed offsets."""
    spf = float(Fraction(fs) / counting.exact_rate(fps))  # samples per frame
    for s1, s2 in zip(stretches[:-1], stretches[1:]):
        if not s2.gap_before:
            continue
        entry = {"stream": "audio", "at_sample": float(s2.valid_from if s2.gap_before == "flagged" else 0.5 * (s1.edges[-1] + s2.edges[0])),
                 "cause": "discontinuity" if s2.gap_before == "flagged" else "unflagged", "measured_by": "ltc" if ltc_only else "sync_channel"}  # fmt: skip
        if s1.offset is None or s2.offset is None:
            entry["missing_samples"] = None
            entry["note"] = "not sized: a stretch on either side could not be placed"
            notes.gaps.append(entry)
            notes.warn(f"audio samples lost near sample {entry['at_sample']:.0f}: how many could not be decided")
            continue
        g1 = float(s1.edge_grid()[-1])
        g2 = float(s2.edge_grid()[0])
        lost = spf * (g2 - g1) - (float(s2.edges[0]) - float(s1.edges[-1]))
        if abs(lost) < 0.5:
            notes.stats["discontinuities_without_loss"] = notes.stats.get("discontinuities_without_loss", 0) + 1
            continue
        entry["missing_samples"] = float(lost)
        notes.gaps.append(entry)
        how = ("at a flagged discontinuity (input overflow or recorder restart)" if s2.gap_before == "flagged"
               else "without an overflow flag")  # fmt: skip
        notes.warn(f"{lost:.1f} audio samples lost near sample {entry['at_sample']:.0f} {how}, sized by the pulse count")


def _box_runs(p: PulseLog | None, origin_ns: int) -> list[tuple[np.ndarray, np.ndarray]]:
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


def _ltc_stretches(a: AudioLog, parts: list[_AudioPart], fps: float, origin_ns: int, notes: _Notes) -> list[_Stretch]:
    """LTC frames as labelled edges: stretches in absolute frame-grid units (mocap frames since midnight)."""
    ltc = a.ltc
    fs = a.sample_rate
    rate = Fraction(ltc.rate)
    per_frame_samples = Fraction(fs) / rate  # samples per LTC frame (1600 at 30, 1601.6 at 29.97)
    frames_per_ltc = counting.exact_rate(fps) / rate
    starts = np.asarray(ltc.start, np.float64)
    count = np.asarray(ltc.count, np.int64)
    out: list[_Stretch] = []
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
            valid_from, valid_to = _valid_range(parts, p_i, c0 == 0, c1 == len(s), float(es[0]), float(es[-1]) + float(per_frame_samples), 0.0)
            valid_from, valid_to = part.inner(valid_from, valid_to, c0 == 0 and (p_i > 0 or part.flagged_start),
                                              c1 == len(s) and p_i < len(parts) - 1)  # fmt: skip
            blocks = _blocks_inside(a, origin_ns, valid_from, valid_to)
            host = _block_host_fit(blocks)
            gap_before = "" if (c0 == 0 and not out) else ("flagged" if c0 == 0 else "unflagged")
            g = counting.exact_multiple(frames_per_ltc, cs)  # each LTC frame start's frame-grid index (absolute)
            stretch = _Stretch(len(out), p_i, es, (cs - cs[0]).astype(np.int64), valid_from, valid_to, host, blocks, gap_before=gap_before,
                               spacing=float(frames_per_ltc), labels=g.astype(np.float64))  # fmt: skip
            _model_ltc_stretch(stretch, g, per_frame_samples, float(Fraction(fs) / counting.exact_rate(fps)), fs, float(rate), notes)
            out.append(stretch)
    return out


def _model_ltc_stretch(s: _Stretch, g: np.ndarray, per_ltc: Fraction, spf: float, fs: int, ltc_rate: float, notes: _Notes) -> None:
    """Pieces of an LTC stretch in frame-grid units: the exact ratio with a fitted phase where the word clock held,
    the measured LTC frame starts (a sliding line through them) where it let go."""
    j, e = s.j, s.edges
    states = [(0, True)]
    if len(e) >= 8:
        try:
            report = lock.detect_lock_loss(j, e, per_ltc, pulse_rate=ltc_rate)
            states = [(int(seg.start), bool(seg.locked)) for seg in report.segments] or states
            if not report.locked:
                notes.warn(f"word-clock lock lost in LTC stretch {s.number} ({report.slope_ppm:+.1f} ppm): "
                           "mapped by the measured LTC frame starts from there")  # fmt: skip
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
            notes.segments.append(Segment("audio", int(es[0]), int(es[-1]), "locked", phase=phase, slope=spf,
                                          residual_rms_s=float(np.sqrt(np.mean(residual**2))) / fs,
                                          residual_max_s=float(np.max(np.abs(residual))) / fs, points=len(es),
                                          note="phase from LTC frame starts (absolute labels)"))  # fmt: skip
        else:
            s.pieces.append((float(gs[0]), float(gs[-1]), "unlocked", (gs, _smoothed(j[c0:c1], es, float(per_ltc)))))
            notes.segments.append(Segment("audio", int(es[0]), int(es[-1]), "unlocked", points=len(es),
                                          note="word clock not locked: positions follow the measured LTC frame starts"))  # fmt: skip


def _map_by_pulse_box(runs: list[_Run], parts: list[_AudioPart], p: PulseLog, ratio: Fraction, fs: int, divider: int,
                      frame_ns: float, origin_ns: int, box_delay_s: float, notes: _Notes, columns) -> None:  # fmt: skip
    """Box pulses → host time (under the serial arrivals) → audio samples (through the block log, less the box delay)."""
    model, pulse_j, pulse_host = _pulse_box_model(p, parts, ratio, fs, origin_ns, box_delay_s, notes, 1e9 / frame_ns / divider)
    genlock, audio_sample, audio_segment = columns
    line_host = (np.asarray(p.host_ns, np.int64) - origin_ns).astype(np.float64)
    index = np.asarray(p.index, np.int64)
    row = 0
    paired = []
    for run in runs:
        rows = slice(row, row + len(run.frames))
        row += len(run.frames)
        late_ns = (NETWORK_S + (0.0 if run.latency_known else MOTIVE_PIPELINE_S)) * 1e9  # against the box: no audio path
        try:
            # each frame against the box's own lines (both sharp, both on host time): no line through either, so a
            # jump of the genlock against the host clock moves both alike
            res = _pair(run.exposure_ns, run.frames, line_host, index * divider, frame_ns, late_ns / frame_ns)
        except counting.AmbiguityError as exc:
            notes.warn(f"mocap run {run.number} (frames {int(run.frames[0])}..{int(run.frames[-1])}) not paired with pulses: {exc}")
            notes.leave_unmapped(f"mocap run {run.number} could not be paired with the pulse box", len(run.frames))
            continue
        paired.append((rows, run, res, (run.frames + res.offset) / divider))
    j_origin = min([float(np.min(pulse_j))] + [float(j[0]) for *_, j in paired])
    for rows, run, res, j in paired:
        position, which = model.position(j)
        genlock[rows] = (j - j_origin) * divider * frame_ns / 1e9
        audio_sample[rows] = position
        audio_segment[rows] = which
        notes.leave_unmapped("between pieces the pulse box could not place", int(np.count_nonzero(np.isnan(position) & model.inside(j))))
        notes.segments.append(Segment("mocap", rows.start, rows.stop - 1, "locked", phase=float(res.offset), points=len(run.frames),
                                      note=f"frame {int(run.frames[0])} ↔ pulse {int(run.frames[0] + res.offset)} (margin {res.margin:.2f})"))  # fmt: skip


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
                p = np.interp(j, js, ps) + np.where(j < js[0], slope * (j - js[0]), 0.0) + np.where(j > js[-1], slope * (j - js[-1]), 0.0)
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


def _box_lock_pieces(js: np.ndarray, ns: np.ndarray, ratio: Fraction, pulse_rate: float, first_at: float | None,
                     stop_at: float | None, sample_rate: int, notes: _Notes) -> list[tuple]:  # fmt: skip
    """The box's pulses of one step-free stretch, placed in the samples: ``(j0, j1, intercept, slope, first, stop, curve)``.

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
    drifting = long_enough and float(np.ptp(smooth)) > BOX_UNLOCKED_S * sample_rate and abs(phase.slope_ppm) > BOX_UNLOCKED_PPM
    if drifting:
        notes.warn(f"the pulse box says the audio runs off the genlock ({phase.slope_ppm:+.1f} ppm on average, the phase "
                   f"wandering {np.ptp(smooth) / sample_rate * 1e3:.2f} ms): word-clock lock lost? mapped on the measured pulses")  # fmt: skip
        intercept, slope, curve, mode = float(phase.free(0.0)), float(phase.free.slope), (js.astype(np.float64), smooth + r * js), "unlocked"
    else:
        intercept, slope, curve, mode = float(phase.phase), r, None, "locked"
    first = first_at if first_at is not None else intercept + slope * (js[0] - 0.5)
    stop = stop_at if stop_at is not None else intercept + slope * (js[-1] + 0.5)
    fitted = (np.interp(js, *curve) if curve is not None else intercept + slope * js)
    notes.segments.append(Segment("audio", int(first), int(stop) - 1, mode, phase=intercept, slope=slope,
                                  slope_ppm=float(phase.slope_ppm), residual_rms_s=float(np.sqrt(np.mean((ns - fitted) ** 2)) / sample_rate),
                                  points=len(js), note="phase from the pulse box through host time"))  # fmt: skip
    return [(int(js[0]), int(js[-1]), intercept, slope, float(first), float(stop), curve)]


def _pulse_box_model(p: PulseLog, parts: list[_AudioPart], ratio: Fraction, sample_rate: int, origin_ns: int,
                     box_delay_s: float, notes: _Notes, pulse_rate: float = 90.0) -> tuple[_BoxModel, np.ndarray, np.ndarray]:  # fmt: skip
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
    line_host = host[longest]
    r = float(ratio)
    pieces: list[tuple] = []
    previous = None
    for p_i, part in enumerate(parts):
        # the audio sees a pulse box_delay later than the box's lines do: a pulse at host t is in sample n(t + delay)
        n_line = part.sample_at(line_host + box_delay_s * 1e9)
        inside = (n_line >= part.first_sample) & (n_line < part.stop_sample)
        if inside.sum() < MIN_EDGES:
            continue
        # steps are found on the lines' own arrivals (the box clock's fit would smooth a jump of the genlock away)
        jj, nn = j[inside], n_line[inside]
        # a level held for a second either side: a busy host delays lines for a moment, a loss moves them for good
        window = max(31, int(BOX_STEP_WINDOW_S * pulse_rate)) | 1
        cuts = [0] + _steps(nn - r * jj, max(BOX_STEP_S * sample_rate, 0.25 * r), window) + [len(jj)]
        us_in, host_in = box_us[longest][inside], line_host[inside]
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
            piece_fit = fit if len(cuts) == 2 else robust.lower_envelope_fit(us_in[lo:hi], host_in[lo:hi])
            ns = part.sample_at(np.asarray(piece_fit(us_in[lo:hi])) + box_delay_s * 1e9)
            if (js[-1] - js[0]) / pulse_rate < BOX_MIN_PIECE_S and len(cuts) > 2:
                continue  # too short to fit between two steps: its frames stay unmapped
            # the file's own start and end bound a piece there; at a flag only its pulses do (see _valid_range)
            first_at = float(part.first_sample) if c0 == 0 and p_i == 0 and not part.flagged_start else None
            stop_at = float(part.stop_sample) if c1 == len(jj) and p_i == len(parts) - 1 else None
            for piece in _box_lock_pieces(js, ns, ratio, pulse_rate, first_at, stop_at, sample_rate, notes):
                # never beyond the part's own samples, nor into the blocks next to its flags (an xrun may leave a
                # repeated or damaged buffer there, which the box cannot see)
                lo, hi = part.inner(piece[4], piece[5], p_i > 0 or part.flagged_start, p_i < len(parts) - 1)
                piece = (*piece[:4], max(lo, float(part.first_sample)), min(hi, float(part.stop_sample)), piece[6])
                j0, first = piece[0], piece[4]
                if previous is not None:  # the samples lost: where the previous model put this piece's first pulse, less where it is
                    lost = float(previous[2] + previous[3] * j0 - (piece[2] + piece[3] * j0))
                    if abs(lost) >= 0.5:
                        notes.gaps.append({"stream": "audio", "at_sample": first, "missing_samples": lost,
                                           "cause": "discontinuity" if c0 == 0 else "unflagged", "measured_by": "pulse_box"})  # fmt: skip
                previous = piece
                pieces.append(piece)
    missing = int(j[-1] - j[0] + 1 - len(j))
    if missing:
        notes.warn(f"the pulse box log misses {missing} pulse(s)")
    audio_start, audio_end = parts[0].host_fit(parts[0].first_sample), parts[-1].host_fit(parts[-1].stop_sample)
    silent = [(audio_start, edge_host[0]), (edge_host[-1], audio_end)] + list(zip(edge_host[:-1], edge_host[1:]))
    for t0, t1 in silent:
        if t1 - t0 > 2e9:
            notes.warn(f"the pulse box reported nothing for {(t1 - t0) / 1e9:.1f} s (stuck or disconnected): "
                       "the phase there is carried by the lock, not measured")  # fmt: skip
    notes.stats["pulse_box_bias_ns"] = float(fit.bias)
    if not pieces:
        raise ValueError("the pulse box and the audio do not overlap")
    return _BoxModel(pieces), j.astype(np.float64), edge_host


def _map_by_host_clock(runs: list[_Run], parts: list[_AudioPart], fs: int, audio_delay_s: float, notes: _Notes,
                       columns) -> float | None:  # fmt: skip
    genlock, audio_sample, audio_segment = columns
    h0 = None
    row = 0
    for run in runs:
        rows = slice(row, row + len(run.frames))
        row += len(run.frames)
        if run.host_fit is None:
            continue
        host = np.asarray(run.host_fit(run.frames.astype(np.float64)), dtype=np.float64)
        h0 = host[0] if h0 is None else h0
        genlock[rows] = (host - h0) / 1e9
        for k, part in enumerate(parts):
            n = part.sample_at(host + audio_delay_s * 1e9)
            inside = (n >= part.first_sample) & (n < part.stop_sample)
            audio_sample[rows][inside] = n[inside]
            audio_segment[rows][inside] = k
        notes.segments.append(Segment("mocap", rows.start, rows.stop - 1, "host", slope=float(run.host_fit.slope), points=len(run.frames)))
    for k, part in enumerate(parts):
        notes.segments.append(Segment("audio", part.first_sample, part.stop_sample - 1, "host", slope=float(part.host_fit.slope)))
        if k:  # host time from the end of the previous stretch to the start of this one, in samples
            elapsed = (part.host_fit(part.first_sample) - parts[k - 1].host_fit(parts[k - 1].stop_sample)) / 1e9 * fs
            if abs(elapsed) >= 0.5:
                notes.gaps.append({"stream": "audio", "at_sample": float(part.first_sample), "missing_samples": float(elapsed),
                                   "cause": "discontinuity", "measured_by": "host_clock"})  # fmt: skip
    floors = [r.host_fit.bias for r in runs if r.host_fit is not None] + [p.host_fit.bias for p in parts]
    notes.warn("no genlock evidence (no sync channel, no LTC, no pulse box): aligned by host clocks; "
               "the constant latency floors of both paths are not observable")  # fmt: skip
    return float(np.sum(floors)) / 1e9 if floors else None
