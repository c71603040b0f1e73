"""The sync map of a take: the method chosen by the evidence, the frames placed, the verdict assessed.

See :mod:`rig.take.sync` for the methods, their order and what each clue promises.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from rig.timebase import counting

from ..syncmap import Segment, SyncMap
from ..verdict import assess
from .box import box_runs, map_by_pulse_box
from .clues import Clue, OffsetGraph, host_clues, ltc_clues, pairing_clues, solve_offsets, tick_clues, timecode_clues
from .inputs import MIN_EDGES, MocapLog, SyncInputs
from .mocap import MocapRun, mocap_runs
from .notes import MapColumns, SyncNotes
from .parts import AudioPart, audio_parts
from .stretches import Stretch, ltc_stretches, sync_channel_stretches


def compute_sync_map(inputs: SyncInputs) -> SyncMap:
    """The sync map of a take (see :mod:`rig.take.sync` for the methods and their order)."""
    m, a = inputs.mocap, inputs.audio
    fs, fps = int(a.sample_rate), float(m.fps)
    divider = int(inputs.pulse_divider)
    ratio = counting.nominal_ratio(fs, fps) * divider
    frame_ns = 1e9 / float(counting.exact_rate(fps))
    notes = SyncNotes()
    origin_ns = int(np.asarray(a.block_host_ns, np.int64)[0]) if len(a.block_host_ns) else 0
    runs = mocap_runs(m, notes, origin_ns)
    parts = audio_parts(a, origin_ns)
    if not parts:
        raise ValueError("the audio log has too few blocks to map")
    flags = int(np.count_nonzero(np.asarray(a.block_overflow, bool)))
    if flags:
        notes.stats["discontinuity_flags"] = flags

    n_rows = sum(len(r.frames) for r in runs)
    frame_number = np.concatenate([r.frames for r in runs]) if runs else np.zeros(0, np.int64)
    mocap_segment = (
        np.concatenate([np.full(len(r.frames), i) for i, r in enumerate(runs)]) if runs else np.zeros(0, np.int64)
    )
    columns = (np.full(n_rows, np.nan), np.full(n_rows, np.nan), np.full(n_rows, -1))

    method = None
    if a.sync_edges is not None and len(a.sync_edges) >= MIN_EDGES:
        stretches = sync_channel_stretches(
            a, parts, ratio, divider, float(counting.exact_rate(fps)) / divider, origin_ns, notes
        )
        if stretches:
            method = "sync_channel"
            _map_by_stretches(runs, stretches, inputs, frame_ns, origin_ns, notes, columns)
        else:
            notes.warn("sync channel unusable (no stretch has enough edges); falling back")
    elif a.sync_edges is not None:
        notes.warn(f"the sync channel has {len(a.sync_edges)} edges: unplugged? falling back")
    if method is None and a.ltc is not None and len(getattr(a.ltc, "start", ())) >= MIN_EDGES:
        stretches = ltc_stretches(a, parts, fps, origin_ns, notes)
        if stretches:
            method = "ltc"
            _map_by_stretches(runs, stretches, inputs, frame_ns, origin_ns, notes, columns, ltc_only=True)
    bias = None
    if method is None and inputs.pulses is not None and len(inputs.pulses.index) >= MIN_EDGES:
        method = "pulse_box"
        map_by_pulse_box(
            runs, parts, inputs.pulses, ratio, fs, divider, frame_ns, origin_ns, inputs.box_lead_s, notes, columns
        )
    if method is None:
        method = "host_clock"
        bias = _map_by_host_clock(runs, parts, fs, inputs.delay_s, notes, columns)
    genlock, audio_sample, audio_segment = columns
    time_of_day = _time_of_day(runs, genlock, fps, m)
    if time_of_day is not None:
        notes.stats["time_of_day"] = time_of_day
    for reason, count in notes.unmapped.items():
        notes.warn(f"{count} frame(s) left unmapped: {reason}")
    measured = (inputs.box_delay_s if method == "pulse_box" else inputs.audio_delay_s) is not None
    if measured and method == "pulse_box" and a.streams > 1:
        # the delay was measured on a stream as it was opened; a reopened one can settle a period apart
        measured = False
        notes.warn(
            f"the audio stream was reopened {a.streams - 1} time(s) (a recorder restart): the measured delivery "
            "delay holds for the stream it was measured on, the pulse box's bound is the unmeasured one"
        )
    verdict, bound = assess(method, notes.segments, notes.warnings, notes.unmapped, fs, delay_measured=measured)
    notes.stats["unmapped"] = dict(notes.unmapped)
    notes.stats["audio_delay_assumed_s"] = inputs.delay_s
    if notes.in_lost_audio:
        notes.stats["frames_in_lost_audio"] = notes.in_lost_audio
    return SyncMap(
        frame_number.astype(np.int64),
        mocap_segment.astype(np.int64),
        genlock,
        audio_sample,
        audio_segment.astype(np.int64),
        fps,
        fs,
        method,
        verdict,
        notes.segments,
        notes.gaps,
        notes.warnings,
        bias,
        notes.stats,
        bound_s=bound,
    )


def _time_of_day(runs: list[MocapRun], genlock: np.ndarray, fps: float, m: MocapLog) -> dict | None:
    """The time of day on the genlock timeline, from the SMPTE timecode Motive stamps on every frame.

    ``{"offset_s", "timecode_rate", "drop_frame", "frames"}``: time of day = genlock time +
    ``offset_s`` (the median over the mapped frames, to the frame: the timecode names the frame
    slot the exposure falls in). None when the frames carry no usable timecode.
    """
    rows, offsets = 0, []
    for r in runs:
        n = len(r.frames)
        if r.tc_index is not None:
            g = genlock[rows : rows + n]
            tod = r.tc_index.astype(np.float64) / float(counting.exact_rate(fps))
            ok = np.isfinite(g)
            offsets.append(tod[ok] - g[ok])
        rows += n
    if not offsets or not sum(len(o) for o in offsets):
        return None
    both = np.concatenate(offsets)
    rate = Fraction(m.timecode_rate)
    return {
        "offset_s": float(np.median(both)),
        "timecode_rate": str(rate.numerator) if rate.denominator == 1 else f"{rate.numerator}/{rate.denominator}",
        "drop_frame": rate.denominator != 1,
        "frames": int(len(both)),
    }


def _map_by_stretches(
    runs: list[MocapRun],
    stretches: list[Stretch],
    inputs: SyncInputs,
    frame_ns: float,
    origin_ns: int,
    notes: SyncNotes,
    columns: MapColumns,
    ltc_only: bool = False,
) -> None:
    """Place every stretch on the frame grid from the clues, then every frame in its stretch."""
    fs, fps = int(inputs.audio.sample_rate), float(inputs.mocap.fps)
    divider = 1 if ltc_only else int(inputs.pulse_divider)
    graph = _solve_clues(runs, stretches, inputs, frame_ns, origin_ns, notes, ltc_only)
    main = _place_stretches(runs, stretches, graph)
    if main is None:
        return
    _record_gaps(stretches, fs, fps, notes, ltc_only)
    placed = [s for s in stretches if s.offset is not None]
    for s in stretches:
        if s.offset is None:
            notes.leave_unmapped(f"audio stretch {s.number} ({s.reason})", _frames_during(s, runs))
    g_origin = _map_runs(runs, stretches, placed, graph, main, notes, columns)
    genlock = columns[0]
    placed_rows = np.isfinite(genlock)
    genlock[placed_rows] = (genlock[placed_rows] - g_origin) * frame_ns / 1e9
    for s in placed:
        notes.segments.append(
            Segment(
                "stretch",
                int(s.edges[0]),
                int(s.edges[-1]),
                "placed",
                phase=float(s.offset),
                points=len(s.edges),
                note=f"gap before: {s.gap_before or 'none'}",
            )
        )
    _report_lock_loss(stretches, divider, g_origin, frame_ns, notes)


def _gather_clues(
    runs: list[MocapRun],
    stretches: list[Stretch],
    inputs: SyncInputs,
    frame_ns: float,
    box: list[tuple[np.ndarray, np.ndarray]],
    delay_s: float,
    scratch: SyncNotes,
    ltc_only: bool,
) -> list[Clue]:
    """Every clue the take has, the host-time pairings centred on the audio path's delay ``delay_s``."""
    fs, fps = int(inputs.audio.sample_rate), float(inputs.mocap.fps)
    divider = 1 if ltc_only else int(inputs.pulse_divider)
    if ltc_only:
        return (
            [Clue("ltc", s.node, 0, "ltc", 0.5, "labels") for s in stretches]
            + timecode_clues(runs, node="ltc")  # NatNet timecode is the same LTC, stamped by the eSync
            + pairing_clues(runs, [], stretches, 1, frame_ns, delay_s, scratch)
        )
    return (
        ltc_clues(inputs.audio.ltc, stretches, fps, fs, divider, scratch)
        + timecode_clues(runs)
        + pairing_clues(runs, box, stretches, divider, frame_ns, delay_s, scratch, inputs.box_lead_s)
        + tick_clues(runs, fps)
        + host_clues(stretches, divider, frame_ns)
    )


def _solve_clues(
    runs: list[MocapRun],
    stretches: list[Stretch],
    inputs: SyncInputs,
    frame_ns: float,
    origin_ns: int,
    notes: SyncNotes,
    ltc_only: bool,
) -> OffsetGraph:
    """The offset graph of the clues, paired again with the audio path's delay when labels measured it.

    The delays the pairings measured (audio path, pulse box) go to ``notes.stats``.
    """
    box = box_runs(inputs.pulses, origin_ns) if not ltc_only else []
    delay_s = inputs.delay_s
    first = SyncNotes()
    clues = _gather_clues(runs, stretches, inputs, frame_ns, box, delay_s, first, ltc_only)
    graph = solve_offsets(clues, stretches, first)
    measured = _measured_delay(clues, graph, delay_s, frame_ns)
    if measured is not None and measured[1] == "labels" and abs(measured[0] - delay_s) > 0.1e-3:
        # LTC measured the audio path's delay: pair the stretches it does not cover with it
        delay_s = measured[0]
        first = SyncNotes()
        clues = _gather_clues(runs, stretches, inputs, frame_ns, box, delay_s, first, ltc_only)
        graph = solve_offsets(clues, stretches, first)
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
    return graph


def _place_stretches(runs: list[MocapRun], stretches: list[Stretch], graph: OffsetGraph) -> str | None:
    """Each stretch's offset, when the graph joins it to the reference: the component that holds the most frames.

    Returns the reference's root, or None without runs.
    """
    weight: dict[str, int] = {}
    for run in runs:
        root, _ = graph.find(run.node)
        weight[root] = weight.get(root, 0) + len(run.frames)
    if not weight:
        return None
    main = max(weight, key=weight.get)
    for s in stretches:
        if s.reason:
            continue
        root, pot = graph.find(s.node)
        if root == main:
            s.offset = pot  # a stretch's potential is the frame-grid index of its edge 0 (see Clue)
        else:
            s.reason = "no clue places it on the take's genlock count"
    return main


def _frames_during(s: Stretch, runs: list[MocapRun]) -> int:
    """Frames exposed while the stretch was recorded, by host time (0 when it has no host line)."""
    if s.host is None:
        return 0
    lo, hi = s.host_of(s.edges[:1])[0], s.host_of(s.edges[-1:])[0]
    return sum(int(np.count_nonzero((r.exposure_ns >= lo) & (r.exposure_ns <= hi))) for r in runs)


def _map_runs(
    runs: list[MocapRun],
    stretches: list[Stretch],
    placed: list[Stretch],
    graph: OffsetGraph,
    main: str,
    notes: SyncNotes,
    columns: MapColumns,
) -> float:
    """Every frame of the runs joined to the reference, placed in its stretch; returns the genlock origin (frame grid).

    ``columns`` get the audio positions and stretches, and the frame-grid index as genlock (made relative by the
    caller).
    """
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
        genlock[rows] = g.astype(np.float64)  # made relative by the caller
        notes.segments.append(
            Segment(
                "mocap",
                rows.start,
                rows.stop - 1,
                "locked",
                phase=float(pot),
                points=len(run.frames),
                note=f"frame {int(run.frames[0])} ↔ frame-grid index {int(g[0])}",
            )
        )
    return g_origin


def _report_lock_loss(
    stretches: list[Stretch], divider: int, g_origin: float, frame_ns: float, notes: SyncNotes
) -> None:
    """Where the lock monitor saw the word clock let go, now on the genlock timeline (placed stretches only)."""
    for number, onset, detected, ppm, delay in notes.stats.pop("lock_lost_local", []):
        s = stretches[number]
        if s.offset is None:
            continue
        onset_s = ((s.offset + onset * divider) - g_origin) * frame_ns / 1e9
        notes.stats.setdefault("lock_lost_at_s", onset_s)
        notes.stats.setdefault("lock_lost_detected_at_s", ((s.offset + detected * divider) - g_origin) * frame_ns / 1e9)
        notes.warn(
            f"word-clock lock lost near {onset_s:.2f} s ({ppm:+.1f} ppm, noticed {delay:.2f} s later): "
            "mapped by the measured edges from there"
        )


def _measured_delay(
    clues: list[Clue], graph: OffsetGraph, assumed_s: float, frame_ns: float, source: str = "natnet"
) -> tuple[float, str] | None:
    """The delay (s) the ``source`` pairings measured against the audio, where their offset is known to be right.

    With ``assumed_s`` the delay the pairing was centred on, the measured one is ``assumed −
    (measured offset − true offset) · period``. ``(delay s, "labels")`` when LTC or NatNet
    timecode vouch for the offsets, ``(delay s, "pairing")`` when only the pairings themselves
    do (a delay more than half a period off what was assumed cannot be seen then); None
    without such a pairing.
    """
    labels = graph.labels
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


def _count_unplaced(g: np.ndarray, stretches: list[Stretch], notes: SyncNotes) -> None:
    """Frames between placed stretches: in lost audio (a sized gap) or undecided (an unplaced stretch lies between)."""
    placed = [k for k, s in enumerate(stretches) if s.offset is not None]
    for k1, k2 in zip(placed[:-1], placed[1:]):
        lo, hi = float(stretches[k1].edge_grid()[-1]), float(stretches[k2].edge_grid()[0])
        n = int(np.count_nonzero((g > lo) & (g < hi)))
        if k2 == k1 + 1:
            notes.in_lost_audio += n
        else:
            notes.leave_unmapped("their audio is in a stretch that could not be placed", n)


def _record_gaps(stretches: list[Stretch], fs: int, fps: float, notes: SyncNotes, ltc_only: bool) -> None:
    """Samples lost between consecutive stretches, measured in whole periods by the placed offsets."""
    spf = float(Fraction(fs) / counting.exact_rate(fps))  # samples per frame
    for s1, s2 in zip(stretches[:-1], stretches[1:]):
        if not s2.gap_before:
            continue
        entry = {
            "stream": "audio",
            "at_sample": float(s2.valid_from if s2.gap_before == "flagged" else 0.5 * (s1.edges[-1] + s2.edges[0])),
            "cause": "discontinuity" if s2.gap_before == "flagged" else "unflagged",
            "measured_by": "ltc" if ltc_only else "sync_channel",
        }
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
        how = (
            "at a flagged discontinuity (input overflow or recorder restart)"
            if s2.gap_before == "flagged"
            else "without an overflow flag"
        )
        notes.warn(
            f"{lost:.1f} audio samples lost near sample {entry['at_sample']:.0f} {how}, sized by the pulse count"
        )


def _map_by_host_clock(
    runs: list[MocapRun], parts: list[AudioPart], fs: int, audio_delay_s: float, notes: SyncNotes, columns: MapColumns
) -> float | None:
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
        notes.segments.append(
            Segment("mocap", rows.start, rows.stop - 1, "host", slope=float(run.host_fit.slope), points=len(run.frames))
        )
    for k, part in enumerate(parts):
        notes.segments.append(
            Segment("audio", part.first_sample, part.stop_sample - 1, "host", slope=float(part.host_fit.slope))
        )
        if k:  # host time from the end of the previous stretch to the start of this one, in samples
            elapsed = (part.host_fit(part.first_sample) - parts[k - 1].host_fit(parts[k - 1].stop_sample)) / 1e9 * fs
            if abs(elapsed) >= 0.5:
                notes.gaps.append(
                    {
                        "stream": "audio",
                        "at_sample": float(part.first_sample),
                        "missing_samples": float(elapsed),
                        "cause": "discontinuity",
                        "measured_by": "host_clock",
                    }
                )
    floors = [r.host_fit.bias for r in runs if r.host_fit is not None] + [p.host_fit.bias for p in parts]
    notes.warn(
        "no genlock evidence (no sync channel, no LTC, no pulse box): aligned by host clocks; "
        "the constant latency floors of both paths are not observable"
    )
    return float(np.sum(floors)) / 1e9 if floors else None
