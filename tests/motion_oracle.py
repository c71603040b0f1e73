"""The per-record reference decoder of a take's mocap: what finalize's bulk path must reproduce.

Every datagram of every segment goes through :func:`rig.natnet.decode.decode`, one at a time;
model definitions, runs (:func:`rig.take.motion.frame_runs`), duplicates and phantom skeletons
are handled as the module docstring of :mod:`rig.take.motion` says. Slow and obvious on purpose.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.natnet.decode import decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.frames import FrameOfData
from rig.natnet.messages import LABELED_MARKER_DTYPE, RIGID_BODY_DTYPE, MessageId, ModelDefinitions, RigidBodyParams
from rig.natnet.version import Version
from rig.store.layout import MODELDEF, MOTION, PACKETS, segment_dirs
from rig.take import frame_runs
from rig.take.stream_info import message_id, read_records, read_stream_info

log = logging.getLogger(__name__)

_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF


def _segment_name(directory: Path, segment: Path) -> str:
    try:
        rel = segment.relative_to(directory).as_posix()
    except ValueError:
        return segment.as_posix() + "/"
    return "" if rel == "." else rel + "/"


def _join_records(parts: list[np.ndarray], dtype: np.dtype) -> np.ndarray:
    return np.frombuffer(b"".join(r.tobytes() for r in parts), dtype=dtype) if parts else np.zeros(0, dtype)


def _unique_order(run: np.ndarray, frame_number: np.ndarray) -> np.ndarray:
    """Indices sorting by (run, frame number), the first arrival of each duplicate kept."""
    if run.size == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((np.arange(run.size), frame_number, run))
    r, f = run[order], frame_number[order]
    keep = np.ones(order.size, bool)
    keep[1:] = (r[1:] != r[:-1]) | (f[1:] != f[:-1])
    return order[keep]


def _description(sid: int, models):
    for _, definitions in models:
        d = next((x for x in definitions.skeletons if x.id == sid), None)
        if d is not None:
            return d
    return None


def _phantom(directory, sid: int, frames: int) -> None:
    log.warning(
        "%s: skeleton id %d is in %d frame(s) but in none of the take's model definitions: left out",
        directory,
        sid,
        frames,
    )


def _version_at(base: Version | None, changes: list[tuple[int, Version]], index: int) -> Version | None:
    v = base
    for first, changed in changes:
        if first <= index:
            v = changed
    return v


class _Segment:
    """One recorder segment's files, read."""

    def __init__(self, directory: Path, segment: Path):
        self.path = segment
        self.name = _segment_name(directory, segment)  # prefix of its files in log lines and malformed_files
        stream = read_stream_info(segment)
        self.stream_info = stream
        self.base_version = stream.natnet_version
        self.changes = list(stream.version_changes)  # they index this segment's own packets.rec
        self.packets, self.truncated_at = read_records(segment / PACKETS)
        self.defs_raw, _ = read_records(segment / MODELDEF)

    def version_at(self, index: int) -> Version | None:
        return _version_at(self.base_version, self.changes, index) if self.changes else self.base_version


class _Performer:
    def __init__(self, skeleton_id: int, bone_ids: np.ndarray):
        self.skeleton_id = skeleton_id
        self.bone_ids = bone_ids.copy()
        self.frame_number: list[int] = []
        self.recv_ns: list[int] = []
        self.run: list[int] = []
        self.records: list[np.ndarray] = []  # per frame, the bones' wire records
        self.wire_ids: np.ndarray | None = None
        self.mismatched = 0
        self.description = None  # the SkeletonDescription in force at the first frame


def finalize_motion_per_record(
    directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None
) -> Path:
    """:func:`rig.take.motion.finalize_motion` the slow, obvious way: every datagram through :func:`decode`.

    The reference the bulk path is checked against (tests/test_take_motion_fast.py) and timed
    against (bench/finalize_speed.py); writes ``motion.npz`` into ``directory`` with ``np.savez``.
    """
    directory = Path(directory)
    t0 = time.perf_counter()
    dirs = segment_dirs(directory) if segments is None else [Path(d) for d in segments]
    if not dirs:
        dirs = [directory]  # a missing directory reads as empty (logged), as it always did
    segs = [_Segment(directory, d) for d in dirs]

    # Model definitions in order of arrival, from every file (the same datagram may be in both of a segment's).
    seen: set[tuple[int, bytes]] = set()
    model_events: list[tuple[int, bytes, Version | None]] = []
    for seg in segs:
        for rec in seg.defs_raw:
            model_events.append((rec.recv_ns, rec.payload, seg.base_version))
        for index, rec in enumerate(seg.packets):
            if message_id(rec.payload) == _MODEL_DEF:
                model_events.append((rec.recv_ns, rec.payload, seg.version_at(index)))
    models: list[tuple[int, ModelDefinitions]] = []
    for recv_ns, payload, version in sorted(model_events, key=lambda e: e[0]):
        if (recv_ns, payload) in seen:
            continue
        seen.add((recv_ns, payload))
        try:
            models.append((recv_ns, decode(payload, version)))
        except NatNetDecodeError as exc:
            log.warning("%s: model definitions received at %d do not decode: %s", directory, recv_ns, exc)

    malformed_offsets: list[int] = []
    malformed_files: list[str] = []
    performers: dict[int, _Performer] = {}
    m_fn: list[int] = []
    m_recv: list[int] = []
    m_run: list[int] = []
    m_records: list[np.ndarray] = []
    segment_frames: list[int] = []
    decoded: list[tuple] = []  # (frame, model definitions in force, recv_ns, offset, file), in arrival order
    model_i = -1
    current: ModelDefinitions | None = None
    # One pass over the segments in order: the run state carries over a recorder restart (the
    # server kept numbering), so only a real server restart starts a new run.
    for seg in segs:
        where = seg.name + PACKETS
        frames_before = len(decoded)
        version = seg.base_version
        version_at = seg.version_at if seg.changes else None
        for index, rec in enumerate(seg.packets):
            data = rec.payload
            kind = message_id(data)
            if version_at is not None:
                version = version_at(index)
            if kind != _FRAME:
                if kind == _MODEL_DEF:
                    continue  # handled above
                try:
                    decode(data, version)
                except NatNetDecodeError as exc:
                    malformed_offsets.append(rec.offset)
                    malformed_files.append(where)
                    log.warning("%s: malformed datagram at byte %d of %s: %s", directory, rec.offset, where, exc)
                continue
            try:
                frame: FrameOfData = decode(data, version)
            except NatNetDecodeError as exc:
                malformed_offsets.append(rec.offset)
                malformed_files.append(where)
                log.warning("%s: malformed frame at byte %d of %s: %s", directory, rec.offset, where, exc)
                continue
            while model_i + 1 < len(models) and models[model_i + 1][0] <= rec.recv_ns:
                model_i += 1
                current = models[model_i][1]
            decoded.append((frame, current, rec.recv_ns, rec.offset, where))
        segment_frames.append(len(decoded) - frames_before)

    # Runs, and the frames out of sequence: the rule of the fast path (frame_runs).
    runs, in_seq, starts = frame_runs(np.array([f.frame_number for f, *_ in decoded], np.int64),
                                      np.array([r for _, _, r, _, _ in decoded], np.int64))  # fmt: skip
    for r, i in enumerate(starts, 1):
        log.info("%s: frame number fell to %d at byte %d of %s: run %d (server restart)", directory,
                 decoded[i][0].frame_number, decoded[i][3], decoded[i][4], r)  # fmt: skip
    run = len(starts)
    outliers = [i for i in range(len(decoded)) if not in_seq[i]]
    for i, (frame, current, recv_ns, _offset, _where) in enumerate(decoded):
        if not in_seq[i]:
            continue
        number, run = frame.frame_number, int(runs[i])
        for sk in frame.skeletons:
            bones = sk.bones
            p = performers.get(sk.id)
            if p is None:
                p = performers[sk.id] = _Performer(sk.id, bones.bone_id.astype(np.int32))
                p.wire_ids = bones.id.copy()
            if p.description is None and current is not None:
                p.description = next((d for d in current.skeletons if d.id == sk.id), None)
            if len(bones) != len(p.wire_ids) or not np.array_equal(bones.id, p.wire_ids):
                p.mismatched += 1
                continue
            p.frame_number.append(number)
            p.recv_ns.append(recv_ns)
            p.run.append(run)
            p.records.append(bones.records)  # a view: the columns are taken once, at the end
        m_fn.append(number)
        m_recv.append(recv_ns)
        m_run.append(run)
        m_records.append(frame.labeled_markers.records)
    run = len(starts)

    out: dict[str, np.ndarray] = {}
    names: list[str] = []
    for sid, p in performers.items():
        d = p.description if p.description is not None else _description(sid, models)
        if d is None and models:
            _phantom(directory, sid, len(p.frame_number))
            continue
        name = d.name if d is not None else f"skeleton{sid}"
        if name in names:
            name = f"{name}#{sid}"
        names.append(name)
        order = _unique_order(np.asarray(p.run, np.int64), np.asarray(p.frame_number, np.int64))
        B = len(p.bone_ids)
        by_id = {b.id: b for b in d.bones} if d is not None else {}
        out[f"{name}/frame_number"] = np.asarray(p.frame_number, np.int64)[order]
        out[f"{name}/recv_ns"] = np.asarray(p.recv_ns, np.int64)[order]
        out[f"{name}/run"] = np.asarray(p.run, np.int64)[order]
        bones = _join_records(p.records, RIGID_BODY_DTYPE).reshape(-1, B)[order]
        out[f"{name}/positions"] = np.ascontiguousarray(bones["position"], np.float32)
        out[f"{name}/orientations"] = np.ascontiguousarray(bones["orientation"], np.float32)
        out[f"{name}/valid"] = (bones["params"] & RigidBodyParams.TRACKING_VALID) != 0
        out[f"{name}/skeleton_id"] = np.asarray(sid, np.int32)
        out[f"{name}/bone_ids"] = p.bone_ids.astype(np.int32)
        out[f"{name}/parent_ids"] = np.array(
            [by_id[b].parent_id if b in by_id else -1 for b in p.bone_ids.tolist()], np.int32
        )
        out[f"{name}/bone_names"] = np.array(
            [by_id[b].name if b in by_id else "" for b in p.bone_ids.tolist()], dtype=str
        )
        if p.mismatched:
            log.warning("%s: %s: %d frames with a different bone list skipped", directory, name, p.mismatched)

    order = _unique_order(np.asarray(m_run, np.int64), np.asarray(m_fn, np.int64))
    kept = [m_records[i] for i in order.tolist()]
    counts = np.array([len(r) for r in kept], np.int64)
    markers = _join_records(kept, LABELED_MARKER_DTYPE)
    out["markers/frame_number"] = np.asarray(m_fn, np.int64)[order]
    out["markers/recv_ns"] = np.asarray(m_recv, np.int64)[order]
    out["markers/run"] = np.asarray(m_run, np.int64)[order]
    out["markers/offsets"] = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
    for column, dtype in (
        ("id", np.int32),
        ("position", np.float32),
        ("size", np.float32),
        ("params", np.int16),
        ("residual", np.float32),
    ):
        values = markers[column] if column in (markers.dtype.names or ()) else np.zeros(len(markers), dtype)
        out[f"markers/{column}"] = np.ascontiguousarray(values, dtype=dtype)

    truncated = [-1 if seg.truncated_at is None else seg.truncated_at for seg in segs]
    out["performers"] = np.array(names, dtype=str)
    out["natnet_version"] = np.array(str(segs[0].base_version) if segs[0].base_version else "")
    out["malformed"] = np.asarray(len(malformed_offsets), np.int64)
    out["malformed_offsets"] = np.asarray(malformed_offsets, np.int64)
    out["malformed_files"] = np.array(malformed_files, dtype=str)
    out["truncated_at"] = np.asarray(truncated[0], np.int64)
    out["runs"] = np.asarray(run + 1 if decoded else 0, np.int64)
    out["out_of_sequence"] = np.asarray(len(outliers), np.int64)
    out["out_of_sequence_offsets"] = np.array([decoded[i][3] for i in outliers], np.int64)
    out["out_of_sequence_files"] = np.array([decoded[i][4] for i in outliers], dtype=str)
    out["segments"] = np.array([seg.name.rstrip("/") or "." for seg in segs], dtype=str)
    out["segment_natnet_version"] = np.array(
        [str(seg.base_version) if seg.base_version else "" for seg in segs], dtype=str
    )
    out["segment_truncated_at"] = np.asarray(truncated, np.int64)
    out["segment_frames"] = np.asarray(segment_frames, np.int64)

    path = directory / MOTION
    np.savez(path, **out)
    log.info("%s: %d datagrams in %d segment(s), %d frames, %d performers, %d malformed, %d runs in %.2f s",
             path, sum(len(seg.packets) for seg in segs), len(segs), len(m_fn), len(names), len(malformed_offsets), run + 1,
             time.perf_counter() - t0)  # fmt: skip
    return path
