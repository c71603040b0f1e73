"""What the recorders logged, read back as the sync map takes it (finalize's inputs to the sync map).

::

    from rig.take.logs import sync_inputs
    inputs = sync_inputs(take)                 # a MocapLog, an AudioLog and a PulseLog (or None)
    sm = compute_sync_map(inputs)              # rig.take.sync

:func:`read_mocap_log` reads the frames' receive times and timecodes of every mocap segment,
:func:`read_audio_log` the block log of every audio segment with the sync channel's edges and
the LTC (positions in the concatenation of the segments' audio files, :mod:`rig.take.audio_files`),
:func:`read_pulse_log` the pulse box's events. Each appends to ``warnings`` what it had to leave
out; finalize (:mod:`rig.take.pipeline`) runs them on the take's segments.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from fractions import Fraction
from pathlib import Path

import numpy as np

from rig.devices.limits import DEFAULT_SAMPLE_RATE
from rig.natnet.decode import frame_number_of, frame_suffix_of
from rig.natnet.errors import NatNetDecodeError
from rig.store.atomic import stat_key
from rig.store.layout import (
    AUDIO_DIR,
    AUDIO_FILE,
    BLOCK_LOG,
    MOCAP_DIR,
    PACKETS,
    PULSE_DIR,
    PULSE_LOG,
    TakeLayout,
    segment_dirs,
    segment_label,
)
from rig.store.records import RecordFileError, RecordReader
from rig.store.record_scan import scan_damage

from .audio_files import AudioSegment, read_column, scan_audio
from .manifest import Manifest, read_manifest
from .mocap_scan import MocapScan
from .motion import frame_runs
from .stream_info import read_stream_info
from .sync import AudioLog, MocapLog, PulseLog, SyncInputs

__all__ = [
    "CHUNK_S",
    "all_sync_edges",
    "prefetch_ltc",
    "prefetch_sync_edges",
    "read_audio_log",
    "read_mocap_log",
    "read_pulse_log",
    "sample_rate_hint",
    "snap_fps",
    "sync_edges",
    "sync_inputs",
    "sync_inputs_of",
]

log = logging.getLogger(__name__)

CHUNK_S = 10.0  # the sync channel is read in chunks of this many seconds
# Motive's frame rates, and their NTSC (×1000/1001) variants: a measured rate snaps to one of these.
_NOMINAL_FPS = [30, 50, 60, 90, 100, 120, 180, 240, 250, 360]
_NOMINAL_FPS = sorted({float(f) for f in _NOMINAL_FPS} | {round(f * 1000 / 1001, 2) for f in _NOMINAL_FPS})


def snap_fps(fps: float) -> float:
    best = min(_NOMINAL_FPS, key=lambda f: abs(f - fps))
    return best if abs(best - fps) <= 5e-4 * best else round(fps, 3)


#: The columns of a mocap log, as the scan's frame log names them, and their dtypes.
_LOG_COLUMNS = {
    "frame_number": np.int64,
    "recv_ns": np.int64,
    "mid_exposure_ticks": np.int64,
    "transmit_ticks": np.int64,
    "timestamp": np.float64,
    "timecode": np.int64,
    "timecode_subframe": np.int64,
}


def _read_segment_frames(segment: Path, stream) -> tuple[dict[str, np.ndarray], int, int]:
    """One segment's frame timing, datagram by datagram: ``(columns, datagrams, undecodable)``."""
    reader = RecordReader(segment / PACKETS, resync=True)
    rows: dict[str, list] = {name: [] for name in _LOG_COLUMNS}
    datagrams = undecodable = 0
    with reader:
        for index, record in enumerate(reader):
            datagrams += 1
            number = frame_number_of(record.payload)
            if number is None:
                continue
            version = stream.natnet_version
            for first, changed in stream.version_changes:  # this segment's indices
                if first <= index:
                    version = changed
            try:  # timing only: the suffix, read from the end (finalize_motion decodes the bodies)
                suffix = frame_suffix_of(record.payload, version)
            except NatNetDecodeError:  # malformed: counted, skipped (finalize_motion logs where)
                undecodable += 1
                continue
            rows["frame_number"].append(number)
            rows["recv_ns"].append(record.recv_ns)
            for name in ("mid_exposure_ticks", "transmit_ticks", "timecode", "timecode_subframe"):
                rows[name].append(suffix.get(name) or 0)
            stamp = suffix.get("timestamp")
            rows["timestamp"].append(np.nan if stamp is None else stamp)
    columns = {name: np.asarray(rows[name], dtype) for name, dtype in _LOG_COLUMNS.items()}
    return columns, datagrams, undecodable


def _frame_rate(manifest: dict, fn: np.ndarray, stamps: np.ndarray, recv: np.ndarray) -> tuple[float, str]:
    """The take's frame rate and where it came from: the manifest, else the frames' timestamps, else receive times."""
    fps = Manifest(manifest).rates.fps
    if fps:
        return fps, "manifest"
    ts = np.asarray(stamps, np.float64)
    dn, dt = np.diff(fn), np.diff(ts)
    ok = (dn > 0) & (dn <= 16) & np.isfinite(dt) & (dt > 0)
    if ok.sum() >= 3:
        return snap_fps(float(1.0 / np.median(dt[ok] / dn[ok]))), "frame timestamps"
    dr = np.diff(np.asarray(recv, np.float64))
    ok = (dn > 0) & (dn <= 16)
    if ok.sum() < 3:
        raise ValueError("too few frames to measure the frame rate")
    return snap_fps(float(1e9 / np.median(dr[ok] / dn[ok]))), "receive times"


def read_mocap_log(
    segment_paths: list[Path], manifest: dict, warnings: list[str], scan: MocapScan | None = None
) -> tuple[MocapLog, dict]:
    """One MocapLog over the mocap segments in order (recv_ns is host monotonic: one clock for all processes).

    ``scan`` (:func:`rig.take.mocap_scan.scan_mocap` of the same segments) saves reading the
    packets again: its frame log gives what the datagram-by-datagram read would.
    """
    parts: dict[str, list[np.ndarray]] = {name: [] for name in _LOG_COLUMNS}
    datagrams = undecodable = 0
    clock = None
    frame_log = None
    if scan is not None and [Path(s.path) for s in scan.segments] == [Path(p) for p in segment_paths]:
        frame_log = scan.frame_log()
    for s_i, segment in enumerate(segment_paths):
        stream = read_stream_info(segment)  # re-derived from the datagrams when stream.json is unreadable
        clock = clock or stream.clock_frequency
        try:
            if frame_log is not None:
                entry = frame_log[s_i]
                if entry["open_error"] is not None:
                    raise entry["open_error"]
                columns, n, bad = {name: entry[name] for name in _LOG_COLUMNS}, entry["datagrams"], entry["undecodable"]
            else:
                columns, n, bad = _read_segment_frames(segment, stream)
        except RecordFileError as exc:
            if len(segment_paths) == 1:
                raise
            label = f"{segment_label(segment)}/{PACKETS}"
            warnings.append(f"mocap log: {label} is unreadable, its frames are left out: {exc}")
            continue
        datagrams, undecodable = datagrams + n, undecodable + bad
        for name in _LOG_COLUMNS:
            parts[name].append(columns[name])

    def join(name: str) -> np.ndarray:
        dtype = _LOG_COLUMNS[name]
        return np.concatenate(parts[name]).astype(dtype, copy=False) if parts[name] else np.zeros(0, dtype)

    col = {name: join(name) for name in _LOG_COLUMNS}
    # Frames out of sequence (a forged frame number nothing continued) are left out, as finalize_motion does.
    in_seq = frame_runs(col["frame_number"], col["recv_ns"])[1]
    out_of_sequence = int(in_seq.size - np.count_nonzero(in_seq))
    if out_of_sequence:
        col = {name: values[in_seq] for name, values in col.items()}
    fn, recv, mid = col["frame_number"], col["recv_ns"], col["mid_exposure_ticks"]
    timecode, subframe = col["timecode"], col["timecode_subframe"]
    fps, source = _frame_rate(manifest, fn, col["timestamp"], recv)
    has_ticks = clock and bool(np.any(mid))
    tc_rate = _timecode_rate(manifest, float(fps), subframe) if np.any(timecode) else None
    m = MocapLog(
        fn,
        recv,
        float(fps),
        mid if has_ticks else None,
        col["transmit_ticks"] if has_ticks else None,
        int(clock) if has_ticks else None,
        timecode if tc_rate else None,
        subframe if tc_rate else None,
        tc_rate,
    )
    summary = {
        "datagrams": datagrams,
        "frames": len(fn),
        "undecodable_frames": undecodable,
        "out_of_sequence_frames": out_of_sequence,
        "fps": float(fps),
        "fps_source": source,
    }
    return m, summary


def _timecode_rate(manifest: dict, fps: float, subframe: np.ndarray) -> Fraction | None:
    """The rate of the frames' SMPTE timecode: the audio URL's ``ltc_rate`` (the same LTC feeds the eSync), else
    what the subframes say (``fps / (largest subframe + 1)`` when that is a timecode rate); None if it
    cannot be told."""
    from rig.pulse.ltc import ltc_rate
    from rig.timebase.counting import exact_rate

    named = (manifest.get("audio") or {}).get("ltc_rate")
    if named:
        try:
            return ltc_rate(named)[2]
        except ValueError:
            return None
    per = int(np.max(subframe)) + 1 if len(subframe) else 0
    if per < 1:
        return None
    rate = exact_rate(fps) / per
    for candidate in (Fraction(24), Fraction(25), Fraction(30), Fraction(30_000, 1001)):
        if rate == candidate:
            return candidate
    return None


def sync_edges(path: Path, column: int, sample_rate: int, offset: int) -> np.ndarray:
    """Rising edges of the sync column of one audio file, as positions ``offset + frame``.

    Only that column is read (:func:`rig.take.audio_files.read_column`: the values soundfile
    gives), in chunks of ``CHUNK_S`` seconds.
    """
    from rig.pulse.edges import EdgeDetector

    detector = EdgeDetector(sample_rate)  # a fresh detector per file: the signal is not continuous across a seam
    found, pos = [], offset
    for chunk in read_column(path, column, int(CHUNK_S * sample_rate)):
        found.append(detector.feed(chunk, pos))
        pos += len(chunk)
    found.append(detector.flush())
    return np.concatenate(found)


def all_sync_edges(files: list[AudioSegment], column: int) -> np.ndarray:
    return np.concatenate([sync_edges(f.path, column, f.sample_rate, f.first_position) for f in files])


def _edges_key(files: list[AudioSegment], column: int) -> tuple:
    return tuple(
        (str(f.path), f.first_position, f.frames, f.sample_rate, f.channels, stat_key(f.path)) for f in files
    ), column


def prefetch_sync_edges(pool: ThreadPoolExecutor, take_dir: Path, manifest: dict):
    """Start the sync edges of the take's audio files on ``pool``: ``(key, future)``, or None if none to find."""
    try:
        files, _ = scan_audio(take_dir)
        column = Manifest(manifest).sync_column
    except Exception:  # read_audio_log meets the same problem and reports it
        return None
    if not files or column is None or not 0 <= column < files[0].channels:
        return None
    return _edges_key(files, column), pool.submit(all_sync_edges, files, column)


def _ltc_frames(path: Path, column: int, sample_rate: int, offset: int, rate: str | None):
    """The LTC frames on the LTC column of one audio file, at positions ``offset + frame`` (as :func:`sync_edges`)."""
    from rig.pulse.ltc import LtcDecoder, LtcFrames

    found, pos = [], offset
    with LtcDecoder(sample_rate, rate) as decoder:  # a fresh decoder per file: the LTC is not continuous across a seam
        for chunk in read_column(path, column, int(CHUNK_S * sample_rate)):
            found.append(decoder.feed(chunk, pos))
            pos += len(chunk)
        found.append(decoder.flush())
        stats = decoder.stats
    if stats.jumps or stats.invalid:
        log.info("%s: LTC: %d frames, %d jumps, %d invalid labels", path, stats.frames, stats.jumps, stats.invalid)
    return LtcFrames.concatenate(found)


def _all_ltc_frames(files: list[AudioSegment], column: int, rate: str | None):
    """The LTC of every audio file, concatenated; a rate detected in the first file is kept for the others."""
    from rig.pulse.ltc import LtcFrames

    parts = []
    for f in files:
        part = _ltc_frames(f.path, column, f.sample_rate, f.first_position, rate)
        if rate is None and part.rate is not None:
            rate = "29.97df" if part.drop_frame else str(part.nominal)
        parts.append(part)
    return LtcFrames.concatenate(parts)


def prefetch_ltc(pool: ThreadPoolExecutor, take_dir: Path, manifest: dict):
    """Start decoding the LTC column of the take's audio files on ``pool``: ``(key, future)``, or None."""
    try:
        files, _ = scan_audio(take_dir)
        view = Manifest(manifest)
        column, rate = view.ltc_column, view.ltc_rate
    except Exception:  # read_audio_log meets the same problem and reports it
        return None
    if not files or column is None or not 0 <= column < files[0].channels:
        return None
    return (_edges_key(files, column), rate), pool.submit(_all_ltc_frames, files, column, rate)


def read_audio_log(
    take_dir: Path, manifest: dict, warnings: list[str], edges_job=None, ltc_job=None
) -> tuple[AudioLog, dict]:
    """One AudioLog over the audio segments: positions in the concatenation of their files (module docstring).

    ``edges_job`` (:func:`_prefetch_sync_edges`) has the sync edges computed already, if it
    was started on these very files and column; ``ltc_job`` (:func:`_prefetch_ltc`) the LTC.
    """
    from rig.audio.blocklog import INPUT_OVERFLOW, read_block_log

    audio = take_dir / AUDIO_DIR
    files, problems = scan_audio(take_dir)
    by_dir = {f.path.parent: f for f in files}
    with_blocks = [d for d in segment_dirs(audio) if (d / BLOCK_LOG).exists()]
    only = len(with_blocks) == 1 and len(segment_dirs(audio)) == 1  # one recorder process: the single-file rules
    if only and problems:
        raise ValueError(problems[0])
    warnings.extend(f"audio: {p}" for p in problems)
    column, ltc_column, ltc_rate = _checked_columns(Manifest(manifest), files, warnings)
    parts_first, parts_frames, parts_host, parts_overflow, parts_delay = [], [], [], [], []
    n_blocks = n_overflows = block_frames = 0
    for k, directory in enumerate(with_blocks):
        rel = directory.relative_to(take_dir).as_posix()
        blocks = read_block_log(directory / BLOCK_LOG)
        if len(blocks) == 0:
            if only:
                raise ValueError("the audio block log is empty")
            warnings.append(f"{rel}/{BLOCK_LOG} is empty")
            continue
        file = by_dir.get(directory)
        if file is None and not only:
            # Positions index the files: blocks whose samples are in no file have none.
            warnings.append(f"{rel}/{AUDIO_FILE} is missing or left out: its {len(blocks)} blocks are not mapped")
            continue
        overflow = (blocks["status"] & INPUT_OVERFLOW) != 0
        n_blocks += len(blocks)
        n_overflows += int(np.count_nonzero(overflow))
        block_frames += int(blocks["frames"].sum())
        if file is not None and file.frames != int(blocks["frames"].sum()):
            name = AUDIO_FILE if directory == audio else f"{rel}/{AUDIO_FILE}"
            warnings.append(f"{name} holds {file.frames} frames, the block log {int(blocks['frames'].sum())}")
        # The file's frame i is stream sample first_recorded_sample + i; each process's stream counts from its
        # own origin.
        origin = _block_origin(directory, rel, blocks, file, warnings)
        first = blocks["first_sample"].astype(np.int64) - origin
        if file is not None:
            first += file.first_position
        if parts_first:
            # A new recorder process: samples were lost here, how many the pulse train says (like an overflow).
            overflow = overflow.copy()
            overflow[0] = True
        parts_first.append(first)
        parts_frames.append(blocks["frames"].astype(np.int64))
        parts_host.append(blocks["recv_ns"].astype(np.int64))
        parts_delay.append(
            _callback_delay_ns(blocks, int(file.sample_rate if file is not None else sample_rate_hint(manifest)))
        )
        parts_overflow.append(overflow)
    if not parts_first:
        raise ValueError("the audio block log is empty")
    summary: dict = {"blocks": n_blocks, "overflows": n_overflows, "block_frames": block_frames}
    sample_rate = Manifest(manifest).rates.sample_rate
    edges = None
    if files:
        sample_rate = files[0].sample_rate
        total = files[-1].stop_position
        summary.update(sample_rate=sample_rate, channels=files[0].channels, frames=total, seconds=total / sample_rate)
        if column is not None:
            if edges_job is not None and edges_job[0] == _edges_key(files, column):
                edges = edges_job[1].result()
            else:
                edges = all_sync_edges(files, column)
            summary["sync_edges"] = int(len(edges))
    else:
        warnings.append(f"{AUDIO_DIR}/{AUDIO_FILE} is missing: sync edges unavailable")
    if column is None:
        summary["sync_edges"] = None
    ltc = _audio_ltc(files, ltc_column, ltc_rate, ltc_job, warnings) if files and ltc_column is not None else None
    summary["ltc_frames"] = None if ltc is None else int(len(ltc))
    summary["files"] = [
        {"path": f.relative_path, "first_position": f.first_position, "frames": f.frames} for f in files
    ]
    if not sample_rate:
        raise ValueError(f"the audio sample rate is unknown (no {AUDIO_FILE}, no rates.sample_rate)")
    a = AudioLog(
        int(sample_rate),
        np.concatenate(parts_first),
        np.concatenate(parts_frames),
        np.concatenate(parts_host),
        np.concatenate(parts_overflow),
        edges,
        ltc=ltc,
        block_delay_ns=np.concatenate(parts_delay),
        streams=len(parts_first),
    )
    return a, summary


def _checked_columns(manifest: Manifest, files: list[AudioSegment], warnings: list[str]):
    """The sync column, the LTC column and rate the take names, a column the audio does not have dropped (warned)."""
    column, ltc_column = manifest.sync_column, manifest.ltc_column
    channels = files[0].channels if files else None
    if files and column is not None and not 0 <= column < channels:
        warnings.append(f"sync column {column} is not among the {channels} channels of {AUDIO_FILE}")
        column = None
    if files and ltc_column is not None and not 0 <= ltc_column < channels:
        warnings.append(f"LTC column {ltc_column} is not among the {channels} channels of {AUDIO_FILE}")
        ltc_column = None
    return column, ltc_column, manifest.ltc_rate


def _block_origin(directory: Path, rel: str, blocks: np.ndarray, file: AudioSegment | None, warnings: list[str]) -> int:
    """The stream sample of the file's frame 0: the first block's, or counted back from the last when it was lost.

    The file's frame i is stream sample ``origin + i``; each process's stream counts from its own origin.
    """
    origin = int(blocks["first_sample"][0])
    damage = _block_log_damage(directory / BLOCK_LOG)
    if not any(not r.at_end for r in damage):  # a torn tail alone is recover's (and verify's) to report
        return origin
    lost_head = any(r.valid_before == 0 for r in damage)
    lost_tail = any(r.at_end for r in damage)
    note = (
        f"{rel}/{BLOCK_LOG}: {len(damage)} damaged region(s) skipped (their blocks' timing is lost, not their samples)"
    )
    if lost_head and file is not None and not lost_tail:
        # The first record is gone: counting from the next one would shift every position by the lost
        # blocks' frames. The file ends where the last block ends, so count back from there.
        origin = int(blocks["first_sample"][-1]) + int(blocks["frames"][-1]) - file.frames
        note += "; the first block's record is among them: positions counted back from the last block"
    elif lost_head:
        note += "; the first block's record is among them and the file's end cannot place it: positions may be off"
    warnings.append(f"audio: {note}")
    return origin


def _audio_ltc(files: list[AudioSegment], column: int, rate: str | None, job, warnings: list[str]):
    """The LTC decoded on ``column`` (from ``job`` when it decoded these files), or None when it cannot be."""
    try:
        if job is not None and job[0] == (_edges_key(files, column), rate):
            ltc = job[1].result()
        else:
            ltc = _all_ltc_frames(files, column, rate)
    except Exception as exc:  # libltc missing, or LTC at two rates: the take keeps its other evidence
        warnings.append(f"LTC on column {column}: {type(exc).__name__}: {exc}")
        return None
    if not len(ltc):
        warnings.append(f"LTC column {column} holds no LTC frames")
    elif ltc.jumps:
        warnings.append(f"LTC: {ltc.jumps} of {len(ltc)} frames do not follow their predecessor")
    return ltc


def _block_log_damage(path: Path) -> list:
    """The regions of an audio block log that do not read back (:func:`rig.store.record_scan.scan_damage`)."""
    try:
        return list(scan_damage(path).regions)
    except (RecordFileError, OSError):
        return []  # read_block_log says what is wrong with it


def sample_rate_hint(manifest: dict) -> int:
    return Manifest(manifest).rates.sample_rate or DEFAULT_SAMPLE_RATE


def _callback_delay_ns(blocks: np.ndarray, sample_rate: int) -> np.ndarray:
    """Per block, ns from its last sample's capture to its callback, from PortAudio's times; 0 where they make no sense.

    ``currentTime − inputBufferAdcTime`` is how long before the callback the block's first
    sample was captured (both on the stream's clock); less the block's own length, the
    delay after its last. Host APIs that leave the times at 0, or report them on clocks
    that do not agree, give nothing usable: those blocks keep their callback time.
    """
    delay = (blocks["current_time"].astype(np.float64) - blocks["adc_time"].astype(np.float64)) - blocks[
        "frames"
    ] / sample_rate
    usable = np.isfinite(delay) & (blocks["adc_time"] != 0) & (delay > -1e-3) & (delay < 1.0)
    if usable.mean() < 0.9:  # not a clock this host API keeps: the callback times alone
        return np.zeros(len(blocks))
    return np.where(usable, np.maximum(delay, 0.0) * 1e9, 0.0)


def read_pulse_log(segment_paths: list[Path], warnings: list[str]) -> PulseLog | None:
    """The pulse events of every pulse segment, concatenated (the box's index runs on across our reader's restarts)."""
    from rig.pulse.log import PulseLogError, read_pulse_log

    events = []
    for d in segment_paths:
        try:
            events.append(read_pulse_log(d / PULSE_LOG))
        except (RecordFileError, PulseLogError) as exc:
            if len(segment_paths) == 1:
                raise
            warnings.append(f"pulse: {segment_label(d)}/{PULSE_LOG} is unreadable, its pulses are left out: {exc}")
    events = np.concatenate(events) if events else np.zeros(0)
    if len(events) == 0:
        return None
    return PulseLog(
        events["index"].astype(np.int64), events["box_us"].astype(np.int64), events["host_ns"].astype(np.int64)
    )


def sync_inputs_of(manifest: dict, mocap_log: MocapLog, audio_log: AudioLog, pulses: PulseLog | None) -> SyncInputs:
    rates = Manifest(manifest).rates
    delay, box = rates.audio_delay_ms, rates.box_delay_ms
    return SyncInputs(
        mocap_log,
        audio_log,
        pulses,
        pulse_divider=rates.pulse_divider,
        audio_delay_s=None if delay is None else delay / 1e3,
        box_delay_s=None if box is None else box / 1e3,
    )


def sync_inputs(take_dir: str | os.PathLike[str]) -> SyncInputs:
    """What the take's recorders logged, as :func:`rig.take.sync.compute_sync_map` takes it (re-computing a map).

    ::

        inputs = sync_inputs(take)
        inputs.pulses = None                      # e.g. the map without the pulse box
        sm = compute_sync_map(inputs)
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    warnings: list[str] = []
    mocap_log, _ = read_mocap_log(TakeLayout(take_dir).segments(MOCAP_DIR, PACKETS), manifest, warnings)
    audio_log, _ = read_audio_log(take_dir, manifest, warnings)
    found = TakeLayout(take_dir).segments(PULSE_DIR, PULSE_LOG)
    pulses = read_pulse_log(found, warnings) if found else None
    for w in warnings:
        log.info("%s: %s", take_dir, w)
    return sync_inputs_of(manifest, mocap_log, audio_log, pulses)
