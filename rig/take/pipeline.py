"""Finalize a take: the pipeline from what the recorders wrote to a ready, checksummed take.

::

    from rig.take import finalize
    manifest = finalize(take_dir)          # state "ready" (or stays "recovered"); warnings, never raises for a part

A pure, re-runnable function of what is on disk. Every recorder segment of every role is read
in order (:mod:`rig.take.lifecycle`, "Recorder segments"). The work is a sequence of named
stages (:data:`STAGES`) over one :class:`FinalizeRun`, which holds the take, what each stage
found and the two thread pools the stages share:

1. :func:`find_segments`    every role's segment folders, the lost ``stream.json`` notes
2. :func:`start_prefetch`   on the other core: checksums of the recorders' files, the sync
                            channel's edges, the LTC; the one-pass read of ``packets.rec``
3. :func:`decode_motion`    motion.npz (written by a thread while the next stages run)
4. :func:`read_logs`        the mocap, audio and pulse logs the sync map is made from
5. :func:`compute_sync`     the sync map (``sync.npz``, ``sync.json``)
6. :func:`collect_motion`   the written motion.npz and its checksum
7. :func:`journal_warnings` device faults from the journal, the ``finalize`` event
8. :func:`checksum_files`   every file's size, sha256 and, for record files, record counts
9. :func:`write_manifest`   the manifest, atomically

A part that fails (no audio, no mocap, a corrupt file, a restarted recorder) becomes a
warning in the manifest and the journal; nothing is deleted. Each prefetched result is used
only if it still describes the file on disk (:func:`rig.store.atomic.stat_key`), so the
manifest is the one a serial run would write.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.store.atomic import sha256_file, stat_key
from rig.store.layout import (
    AUDIO_DIR,
    BLOCK_LOG,
    JOURNAL,
    MOCAP_DIR,
    MOTION,
    PACKETS,
    PULSE_DIR,
    PULSE_LOG,
    ROLES,
    SYNC_ARRAYS,
    SYNC_MODEL,
    TakeLayout,
    data_files,
    segment_label,
)
from rig.store.records import RecordFileError
from rig.store.record_scan import DamageScan, scan_damage

from .damage import record_entry
from .journal import append_event, device_fault_warnings, read_events, utc_text
from .logs import prefetch_ltc, prefetch_sync_edges, read_audio_log, read_mocap_log, read_pulse_log, sync_inputs_of
from .manifest import Manifest, read_manifest
from .mocap_scan import MocapScan, scan_mocap
from .motion import finalize_motion, start_finalize_motion
from .stream_info import read_stream_info
from .sync import AudioLog, MocapLog, PulseLog, compute_sync_map

__all__ = [
    "STAGES",
    "FinalizeRun",
    "checksum_files",
    "collect_motion",
    "compute_sync",
    "decode_motion",
    "finalize",
    "find_segments",
    "journal_warnings",
    "read_logs",
    "start_prefetch",
    "sync_summary",
    "write_manifest",
]

log = logging.getLogger(__name__)


@dataclass
class FinalizeRun:
    """One finalize of one take: its inputs, the pools its stages share, and what each stage found."""

    take_dir: Path
    manifest: Manifest
    pool: ThreadPoolExecutor  # two workers: checksums, sync edges, LTC
    writer: ThreadPoolExecutor  # one worker: motion.npz
    warnings: list[str] = field(default_factory=list)
    segments: dict[str, list[str]] = field(default_factory=dict)  # role -> every segment folder, relative
    found: dict[str, list[Path]] = field(default_factory=dict)  # mocap/pulse segments holding their record file
    scan: MocapScan | None = None
    edges_job: Any = None
    ltc_job: Any = None
    hashes: dict[str, Any] = field(default_factory=dict)  # rel -> future or (stat key, sha256)
    motion: dict | None = None
    motion_written: tuple[Future, int, dict] | None = None  # (future, index in warnings, summary)
    mocap_log: MocapLog | None = None
    mocap_summary: dict | None = None
    audio_log: AudioLog | None = None
    audio_summary: dict | None = None
    pulses: PulseLog | None = None
    sync: dict | None = None

    @property
    def layout(self) -> TakeLayout:
        return TakeLayout(self.take_dir)


def find_segments(run: FinalizeRun) -> None:
    """Every recorder segment of every role (a crashed recorder continues in ``<role>/segment-N/``)."""
    take_dir = run.take_dir
    for role, main in ROLES.items():
        dirs = run.layout.segments(role)
        run.segments[role] = [d.relative_to(take_dir).as_posix() for d in dirs]
        if len(dirs) > 1:
            run.warnings.append(f"{role}: recorder restarted {len(dirs) - 1} time(s): {len(dirs)} segments")
            for d in dirs[1:]:
                if not (d / main).exists():
                    run.warnings.append(f"{role}: {d.relative_to(take_dir).as_posix()} has no {main}")
    run.found = {"mocap": run.layout.segments(MOCAP_DIR, PACKETS), "pulse": run.layout.segments(PULSE_DIR, PULSE_LOG)}
    for segment in run.found["mocap"]:  # a lost stream.json: the motion decodes all the same, the take says from what
        note = read_stream_info(segment).note
        if note is not None:
            run.warnings.append(f"mocap: {segment_label(segment)}/{note}")


def start_prefetch(run: FinalizeRun) -> None:
    """Work for the other core while the motion decodes here (hashlib and numpy release the GIL)."""
    take_dir = run.take_dir
    run.edges_job = prefetch_sync_edges(run.pool, take_dir, run.manifest)
    run.ltc_job = prefetch_ltc(run.pool, take_dir, run.manifest)
    written = {
        f"{MOCAP_DIR}/{MOTION}",
        SYNC_ARRAYS,
        SYNC_MODEL,
        JOURNAL,
    }  # finalize rewrites these: hashed once written
    run.hashes = _prefetch_checksums(run.pool, take_dir, [r for r in data_files(take_dir) if r not in written])
    if run.found["mocap"]:
        try:
            run.scan = scan_mocap(run.layout.mocap, run.found["mocap"])
        except Exception as exc:  # the per-part paths below read the files again and report it
            log.debug("%s: one-pass mocap read failed (%s); reading part by part", take_dir, exc)


def decode_motion(run: FinalizeRun) -> None:
    """motion.npz: from the one-pass scan (written by the writer thread), else decoded part by part here."""
    if not run.found["mocap"]:
        run.warnings.append(f"mocap: no {MOCAP_DIR}/{PACKETS}")
        return
    mocap_dir = run.layout.mocap
    try:
        if run.scan is not None:  # the arrays here; the file written by another thread while the sync map is made
            future, summary = start_finalize_motion(mocap_dir, run.scan, run.writer)
            run.motion_written = future, len(run.warnings), summary
        else:
            with np.load(finalize_motion(mocap_dir, segments=run.found["mocap"])) as mz:
                names = [str(n) for n in mz["performers"]]
                frames = {n: int(len(mz[f"{n}/frame_number"])) for n in names}
                run.motion = {"performers": names, "frames": frames, "malformed": int(mz["malformed"])}
    except Exception as exc:
        run.warnings.append(f"motion: {type(exc).__name__}: {exc}")


def read_logs(run: FinalizeRun) -> None:
    """The mocap, audio and pulse logs (rig.take.logs); a part that fails is a warning."""
    if run.found["mocap"]:
        try:
            run.mocap_log, run.mocap_summary = read_mocap_log(
                run.found["mocap"], run.manifest, run.warnings, scan=run.scan
            )
        except Exception as exc:
            run.warnings.append(f"mocap log: {type(exc).__name__}: {exc}")
    if run.layout.segments(AUDIO_DIR, BLOCK_LOG):
        try:
            run.audio_log, run.audio_summary = read_audio_log(
                run.take_dir, run.manifest, run.warnings, edges_job=run.edges_job, ltc_job=run.ltc_job
            )
        except Exception as exc:
            run.warnings.append(f"audio: {type(exc).__name__}: {exc}")
    else:
        run.warnings.append(f"audio: no {AUDIO_DIR}/{BLOCK_LOG}")
    if run.found["pulse"]:
        try:
            run.pulses = read_pulse_log(run.found["pulse"], run.warnings)
        except Exception as exc:
            run.warnings.append(f"pulse: {type(exc).__name__}: {exc}")


def compute_sync(run: FinalizeRun) -> None:
    """The sync map, saved beside the manifest; its summary for the manifest."""
    if run.mocap_log is None or run.audio_log is None:
        run.warnings.append("sync map: not computed (needs both mocap and audio)")
        return
    try:
        sm = compute_sync_map(sync_inputs_of(run.manifest, run.mocap_log, run.audio_log, run.pulses))
        sm.save(run.take_dir)
        run.sync = sync_summary(sm)
    except Exception as exc:
        run.warnings.append(f"sync map: {type(exc).__name__}: {exc}")


def collect_motion(run: FinalizeRun) -> None:
    """Wait for motion.npz; its checksum was computed as it was written."""
    if run.motion_written is None:
        return
    future, at, summary = run.motion_written
    try:
        _, key, digest = future.result()
        run.hashes[f"{MOCAP_DIR}/{MOTION}"] = (key, digest)
        run.motion = summary
    except Exception as exc:  # in the place the warning had when finalize_motion ran first
        run.warnings.insert(at, f"motion: {type(exc).__name__}: {exc}")


def journal_warnings(run: FinalizeRun) -> None:
    """The device faults the journal holds join the warnings; every warning is logged and journaled."""
    run.warnings.extend(device_fault_warnings(read_events(run.take_dir, JOURNAL)))
    for w in run.warnings:
        log.warning("%s: %s", run.take_dir, w)
    append_event(run.take_dir, "finalize", warnings=run.warnings, verdict=run.sync["verdict"] if run.sync else None)


def checksum_files(run: FinalizeRun) -> None:
    """Every file's size and sha256; a record file's record count and bad regions (what verify localizes with)."""
    take_dir = run.take_dir
    rels = data_files(take_dir)
    run.hashes.update(_prefetch_checksums(run.pool, take_dir, [r for r in rels if r not in run.hashes]))
    before = run.manifest.files
    files = {}
    for rel in rels:
        path = take_dir / rel
        files[rel] = {"size": path.stat().st_size, "sha256": _checksum(path, run.hashes.get(rel))}
        if rel.endswith(".rec"):  # each record has its own CRC
            try:
                files[rel].update(record_entry(_scanned_damage(take_dir, rel, run.scan), before.get(rel)))
            except (RecordFileError, OSError) as exc:  # an unreadable header: verify says so, nothing to count
                log.warning("%s: %s: %s", take_dir, rel, exc)
    run.manifest["files"] = files


def write_manifest(run: FinalizeRun) -> None:
    """The manifest with every stage's summary, state ready (or recovered), written atomically."""
    m = run.manifest
    m.update(
        state="recovered" if m["state"] == "recovered" else "ready",
        finalized_utc=utc_text(time.time_ns()),
        motion=run.motion,
        mocap=run.mocap_summary,
        audio_summary=run.audio_summary,
        sync=run.sync,
        warnings=run.warnings,
        segments=run.segments,
    )
    m.save(run.take_dir)


#: The stages, in order (module docstring).
STAGES: tuple[Callable[[FinalizeRun], None], ...] = (
    find_segments,
    start_prefetch,
    decode_motion,
    read_logs,
    compute_sync,
    collect_motion,
    journal_warnings,
    checksum_files,
    write_manifest,
)


def finalize(take_dir: str | os.PathLike[str], *, on_stage: Callable[[str], None] | None = None) -> dict:
    """Decode the motion, compute the sync map, checksum every file; state "ready" (or stays "recovered").

    Returns the manifest as written. ``on_stage`` is called with each stage's name before it runs
    (progress for an operator).
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    warnings: list[str] = list(manifest.pop("recovery_warnings", None) or [])  # what recover --force found changed
    if manifest["state"] == "recording":
        warnings.append("finalized without a stop (state was 'recording')")
    pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="finalize")
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="finalize-motion")
    run = FinalizeRun(take_dir, manifest, pool, writer, warnings=warnings)
    try:
        for stage in STAGES:
            if on_stage is not None:
                on_stage(stage.__name__)
            stage(run)
        return run.manifest
    finally:
        writer.shutdown(wait=True)
        if run.scan is not None:
            run.scan.close()
        pool.shutdown(wait=True, cancel_futures=True)


def _hash_if_unchanged(path: Path) -> tuple[tuple | None, str]:
    before = stat_key(path)
    digest = sha256_file(path)
    return (before if stat_key(path) == before else None), digest


def _prefetch_checksums(pool: ThreadPoolExecutor, take_dir: Path, rels: list[str]) -> dict:
    """sha256 of files on ``pool``, biggest first: {rel: future of (stat key or None, hex)}."""
    rels = sorted(rels, key=lambda r: -((stat_key(take_dir / r) or (0, 0))[1]))
    return {rel: pool.submit(_hash_if_unchanged, take_dir / rel) for rel in rels if rel != JOURNAL}


def _checksum(path: Path, job) -> str:
    """sha256 of ``path``: from ``job`` if it hashed the file as it is now, else computed here."""
    if job is not None:
        try:
            key, digest = job if isinstance(job, tuple) else job.result()
        except Exception:
            key = None
        if key is not None and key == stat_key(path):
            return digest
    return sha256_file(path)


def sync_summary(sm) -> dict:
    """The manifest's ``sync`` entry: method, verdict and its bound, frames mapped, gaps, warnings."""
    audio_gaps = [g for g in sm.gaps if g.get("stream") == "audio"]
    sized = [g["missing_samples"] for g in audio_gaps if g.get("missing_samples") is not None]
    return {
        "method": sm.method,
        "verdict": sm.verdict,
        "bound_s": sm.bound_s,
        "frames": int(len(sm.frame_number)),
        "mapped_frames": int(np.count_nonzero(np.isfinite(sm.audio_sample))),
        "audio_gaps": len(audio_gaps),
        "samples_lost": float(sum(sized)) if len(sized) == len(audio_gaps) else None,
        "mocap_gaps": sum(1 for g in sm.gaps if g.get("stream") == "mocap"),
        "frames_lost": int(sum(g.get("missing_frames", 0) for g in sm.gaps if g.get("stream") == "mocap")),
        "unmapped": dict(sm.stats.get("unmapped") or {}),
        "audio_delay_s": sm.stats.get("audio_delay_s"),
        "box_delay_s": sm.stats.get("box_delay_s"),
        "warnings": list(sm.warnings),
    }


def _scanned_damage(take_dir: Path, rel: str, scan: MocapScan | None) -> DamageScan:
    """:func:`rig.store.record_scan.scan_damage` of a take's record file (a packets.rec the scan read: not again)."""
    path = take_dir / rel
    for seg in scan.segments if scan is not None else ():
        if seg.path / PACKETS == path and seg.scan is not None and seg.packets_stat == stat_key(path):
            return seg.scan.damage()
    return scan_damage(path)
