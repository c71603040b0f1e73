"""The clues that place stretches and runs on the take's genlock count, and the offset graph that combines them.

Each clue says ``potential(a) − potential(b) = offset`` in frame-grid units, with a margin
(its distance from a rounding boundary, in periods). :func:`solve_offsets` joins them
strongest first; a stretch two clues place differently is disputed and maps nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rig.timebase import counting, robust

from .inputs import BOX_DELAY_S
from .mocap import MocapRun, frames_late_s
from .notes import SyncNotes
from .stretches import Stretch

MIN_PAIRED = 8  # events of each side a host-time pairing needs


PAIR_MARGIN = 0.1  # periods from the rounding boundary a host-time pairing needs
LABEL_MARGIN = 0.25  # periods from the rounding boundary a label (LTC, ticks) needs


@dataclass(frozen=True)
class Clue:
    """``potential(a) − potential(b) = offset`` (frame-grid units), from ``source``; ``margin`` in periods."""

    a: str
    b: str
    offset: int
    source: str  # "ltc", "timecode", "natnet", "pulse_box", "ticks", "host"
    margin: float
    detail: str = ""
    measured: float | None = None  # host-time pairings: the offset as measured (fractional) with the latency assumed


_STRENGTH = {"ltc": 0, "timecode": 0, "natnet": 1, "pulse_box": 1, "ticks": 2, "host": 3}


class OffsetGraph:
    """Integer potentials by weighted union-find.

    ``labels`` is, on a graph :func:`solve_offsets` returns, the graph of the labels alone
    (LTC, NatNet timecode): what the exact clues say, apart from the pairings.
    """

    def __init__(self):
        self.parent: dict[str, str] = {}
        self.delta: dict[str, int] = {}  # potential(x) − potential(parent)
        self.labels: OffsetGraph | None = None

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


def solve_offsets(clues: list[Clue], stretches: list[Stretch], notes: SyncNotes) -> OffsetGraph:
    """Potentials from the clues, strongest first; a stretch that two clues place differently is disputed.

    Labels (LTC, NatNet timecode) are exact: a host-time clue that contradicts what they
    say is wrong (the latency was not what it was assumed to be) and is dropped with a
    warning, it disputes nothing. Between clues of the same kind a contradiction disputes
    the stretch: neither can be believed, so its frames stay unmapped.
    """
    labels = OffsetGraph()
    for c in sorted((c for c in clues if c.source in _LABELS), key=lambda c: -c.margin):
        have = labels.implied(c.a, c.b)
        if have is None:
            labels.union(c.a, c.b, c.offset)
        elif have != c.offset:
            notes.warn(
                f"{c.source} ({c.detail}) disagrees by {c.offset - have:+d} frame period(s) "
                "with the other labels: ignored"
            )
    disputed: set[str] = set()
    for _ in range(4):
        graph = OffsetGraph()
        for c in clues:
            if c.source in _LABELS and labels.implied(c.a, c.b) == c.offset:
                graph.union(c.a, c.b, c.offset)
        new: set[str] = set()
        usable = [c for c in clues if c.source not in _LABELS and c.a not in disputed and c.b not in disputed]
        for c in sorted(usable, key=lambda c: (_STRENGTH[c.source], -c.margin)):
            by_labels = labels.implied(c.a, c.b)
            if by_labels is not None and by_labels != c.offset:
                notes.warn(
                    f"{c.source} pairing ({c.detail}) is {c.offset - by_labels:+d} frame period(s) "
                    "off what the labels say: "
                    "ignored (the latency it assumed is off by more than half a period)"
                )
                continue
            have = graph.implied(c.a, c.b)
            if have is None:
                graph.union(c.a, c.b, c.offset)
                continue
            if have == c.offset:
                continue
            if c.source == "host":  # the weakest clue never overrules a measured one
                notes.warn(
                    f"the audio host times across the gap before {c.a} say {c.offset - have:+d} frame period(s) "
                    "more than "
                    f"the other clues; the audio device's callbacks did not keep time with the genlock there"
                )
                continue
            target = next((n for n in (c.a, c.b) if n.startswith("stretch")), None)
            if target is None:
                notes.warn(
                    f"clue {c.source} ({c.detail}) disagrees with the others by {c.offset - have:+d} and is ignored"
                )
                continue
            new.add(target)
            notes.warn(
                f"{target.replace('stretch', 'audio stretch ')}: {c.source} ({c.detail}) "
                f"disagrees by {c.offset - have:+d} "
                "frame period(s) with the other clues: its frames are left unmapped"
            )
        if not new:
            break
        disputed |= new
    for s in stretches:
        if s.node in disputed:
            s.reason = "clues disagree on its pulse count"
    graph.labels = labels
    return graph


@dataclass(frozen=True)
class Pairing:
    offset: int  # counter_b − counter_a at the same instant
    fraction: float  # measured − offset, in units (what the latency differed from the expected one)
    margin: float  # distance of the measured offset from the rounding boundary, in units
    spread: float  # robust σ of the per-event offsets, in units
    n: int


def pair_by_host_time(
    t_a: np.ndarray,
    counter_a: np.ndarray,
    t_b: np.ndarray,
    counter_b: np.ndarray,
    period_ns: float,
    centre: float,
    unit: int = 1,
) -> Pairing:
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
        raise counting.AmbiguityError(
            f"offset {base + offset_rel} is {margin:.3f} of a period from the rounding boundary "
            f"(needs {max(PAIR_MARGIN, 4 * sem):.3f}); spread {spread:.3f} periods over {n} events"
        )
    if agreement < 0.5:
        raise counting.AmbiguityError(
            f"only {agreement:.0%} of {n} events agree on offset {base + offset_rel} (spread {spread:.3f})"
        )
    return Pairing((base + offset_rel) * unit, float(med - offset_rel), float(margin), spread, n)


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


def pairing_clues(
    runs: list[MocapRun],
    box: list[tuple[np.ndarray, np.ndarray]],
    stretches: list[Stretch],
    divider: int,
    frame_ns: float,
    audio_delay_s: float,
    notes: SyncNotes,
    box_delay_s: float = BOX_DELAY_S,
) -> list[Clue]:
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
            late_ns = frames_late_s(run, audio_delay_s) * 1e9
            try:
                res = pair_by_host_time(
                    np.asarray(line(frames.astype(np.float64))),
                    frames,
                    edge_host,
                    s.relative_grid(),
                    frame_ns,
                    late_ns / frame_ns,
                )
            except counting.AmbiguityError as exc:
                notes.warn(f"mocap run {run.number} not paired with audio stretch {s.number} by host time: {exc}")
                continue
            # the delay is measured where the audio's clock held (a line through its callbacks is then true)
            clues.append(
                Clue(
                    run.node,
                    s.node,
                    int(res.offset),
                    "natnet",
                    res.margin,
                    f"frames {int(frames[0])}..{int(frames[-1])}, margin {res.margin:.2f}",
                    res.offset + res.fraction if run.latency_known and s.locked else None,
                )
            )
        for b, (index, host_all) in enumerate(box):
            inside = _window(host_all, lo, hi, period_ns)
            if inside.sum() < MIN_PAIRED:
                continue
            idx = index[inside]
            line = _local_line(idx, host_all[inside], period_ns)
            edge_host = s.edge_host_at_rate(line.slope / divider / spf)
            try:
                res = pair_by_host_time(
                    np.asarray(line(idx.astype(np.float64))),
                    idx * divider,
                    edge_host,
                    s.relative_grid(),
                    period_ns,
                    -box_delay_s * 1e9 / period_ns,
                    unit=divider,
                )
            except counting.AmbiguityError as exc:
                notes.warn(f"pulse box run {b} not paired with audio stretch {s.number} by host time: {exc}")
                continue
            clues.append(
                Clue(
                    f"box{b}",
                    s.node,
                    int(res.offset),
                    "pulse_box",
                    res.margin,
                    f"margin {res.margin:.2f}",
                    res.offset + res.fraction * divider if s.locked else None,
                )
            )
    return clues


def ltc_clues(
    ltc: object | None, stretches: list[Stretch], fps: float, sample_rate: int, divider: int, notes: SyncNotes
) -> list[Clue]:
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
        clues.append(Clue("ltc", s.node, -offset, "ltc", margin, f"{n} edges"))
    notes.stats["ltc_pulse_phase_frames"] = phase
    if min(phase, 1 - phase) < LABEL_MARGIN:
        # The eSync stamps each frame with the LTC frame in progress: NatNet's timecode index and the
        # LTC's labels count the same frames (the phase, ~0, is the LTC's start against the exposures).
        clues.append(
            Clue("ltc", "timecode", int(round(phase)), "ltc", 0.5 - min(phase, 1 - phase), "NatNet timecode is the LTC")
        )
    return clues


def tick_clues(runs: list[MocapRun], fps: float) -> list[Clue]:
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
            clues.append(Clue(r2.node, r1.node, offset, "ticks", margin, f"runs {r1.number}→{r2.number}"))
    return clues


def timecode_clues(runs: list[MocapRun], node: str = "timecode") -> list[Clue]:
    clues = []
    for run in runs:
        if run.tc_index is None or len(run.tc_index) < 2:
            continue
        d = run.tc_index - run.frames
        offset = int(np.median(d))
        if np.mean(d == offset) < 0.9:
            continue
        # G = frame + potential(run) = timecode index + potential(timecode)
        clues.append(Clue(node, run.node, -offset, "timecode", 0.5, f"run {run.number}"))
    return clues


def host_clues(stretches: list[Stretch], divider: int, frame_ns: float) -> list[Clue]:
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
            clues.append(Clue(s2.node, s1.node, offset, "host", margin, f"{grid:.2f}"))
    return clues
