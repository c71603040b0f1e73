"""Finalize a take's motion: decode the raw NatNet datagrams on disk into per-performer arrays.

::

    from rig.take.motion import finalize_motion, segment_dirs
    finalize_motion(take / "mocap")         # -> take/mocap/motion.npz (re-runnable)
    segment_dirs(take / "mocap")            # [take/mocap, take/mocap/segment-1, ...]

A pure function of ``packets.rec``, ``modeldef.rec`` and ``stream.json`` (written by
:mod:`rig.recorders.mocap`; their layout is described there and in ARCHITECTURE "The take
on disk"), so a decoder fix can re-decode any old take.

Recorder segments: when a recorder process crashes during a take, the supervisor
(:mod:`rig.coordinator.supervisor`) restarts it into ``<role>/segment-1/``, then
``segment-2/`` ...; the first process wrote into ``<role>/`` itself (segment 0). Each
segment is a complete set of the recorder's files. :func:`segment_dirs` lists them in
take order (by the numeric N, so ``segment-10`` follows ``segment-9``), and
:func:`finalize_motion` decodes all of a mocap directory's segments into one ``motion.npz``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.natnet.decode import HEADER, decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.messages import LABELED_MARKER_DTYPE, RIGID_BODY_DTYPE, FrameOfData, MessageId, ModelDefinitions, RigidBodyParams
from rig.natnet.version import Version
from rig.store.records import RecordFileError, RecordReader

log = logging.getLogger(__name__)

PACKETS = "packets.rec"
MODELDEF = "modeldef.rec"
STREAM = "stream.json"
MOTION = "motion.npz"
REORDER_WINDOW = 16  # frame numbers falling by more than this start a new run (a server restart)
SEGMENT_PREFIX = "segment-"
_SEGMENT_RE = re.compile(r"segment-([1-9][0-9]*)")  # segment 0 is the role directory itself, never named
_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF

__all__ = ["finalize_motion", "segment_dirs", "PACKETS", "MODELDEF", "STREAM", "MOTION", "SEGMENT_PREFIX"]


def segment_dirs(role_dir: str | os.PathLike[str]) -> list[Path]:
    """A recorder's segment directories in take order: ``role_dir`` itself, then ``segment-N`` by N.

    ::

        >>> segment_dirs(take / "audio")                       # doctest: +SKIP
        [PosixPath('.../audio'), PosixPath('.../audio/segment-1'), PosixPath('.../audio/segment-2')]

    Only directories named ``segment-<N>`` with N a positive integer without leading zeros
    count; anything else in ``role_dir`` is not a segment. The role directory is listed even
    if it holds no files (the caller checks for the file it needs); a missing ``role_dir``
    gives ``[]``.
    """
    role_dir = Path(role_dir)
    if not role_dir.is_dir():
        return []
    numbered = []
    for child in role_dir.iterdir():
        match = _SEGMENT_RE.fullmatch(child.name)
        if match and child.is_dir():
            numbered.append((int(match.group(1)), child))
    return [role_dir] + [path for _, path in sorted(numbered)]


def _segment_name(directory: Path, segment: Path) -> str:
    """A segment's file prefix relative to ``directory``: ``""`` for itself, ``"segment-1/"``..."""
    try:
        rel = segment.relative_to(directory).as_posix()
    except ValueError:
        return segment.as_posix() + "/"
    return "" if rel == "." else rel + "/"


def _message_id(data: bytes) -> int:
    return HEADER.unpack_from(data)[0] if len(data) >= 4 else -1


def _read_records(path: Path) -> tuple[list, int | None]:
    """All complete records of a record file (torn tail and corruption skipped, logged), and where its tail tore."""
    if not path.exists():
        log.warning("%s is missing", path)
        return [], None
    try:
        with RecordReader(path, resync=True) as reader:
            records = list(reader)
            return records, reader.truncated_at
    except RecordFileError as exc:  # an unreadable header: nothing in the file can be trusted
        log.error("%s", exc)
        return [], None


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
        stream = json.loads((segment / STREAM).read_text(encoding="utf-8")) if (segment / STREAM).exists() else {}
        self.base_version = Version.parse(stream["natnet_version"]) if stream.get("natnet_version") else None
        # version_changes index this segment's own packets.rec
        self.changes = sorted((int(i), Version.parse(v)) for i, v in stream.get("version_changes", []))
        self.packets, self.truncated_at = _read_records(segment / PACKETS)
        self.defs_raw, _ = _read_records(segment / MODELDEF)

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


def finalize_motion(directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None) -> Path:
    """Decode ``packets.rec`` (of every recorder segment) into ``motion.npz`` (atomically) and return its path.

    ::

        finalize_motion(take / "mocap")                                   # finds segment-N itself
        finalize_motion(take / "mocap", segments=[take / "mocap"])        # segment 0 only

    ``segments``: the segment directories to decode, in take order; by default
    :func:`segment_dirs` of ``directory`` (``directory`` itself, then ``segment-N`` by N).
    ``motion.npz`` is written into ``directory``. Frames of all segments are merged into one
    set of arrays: Motive's frame numbers continue across a recorder restart (the server did
    not restart), so a restart shows as missing frame numbers, like any loss.

    A pure function of what is on disk, safe to run again (after a decoder fix, after a
    crash). Frames decode with their own segment's version (its ``stream.json`` and its
    ``version_changes``, which index that segment's ``packets.rec``) and the newest model
    definitions received before each frame in any segment (``modeldef.rec``, and any
    MODEL_DEF in ``packets.rec``; by receive time, which is host monotonic and so comparable
    across the recorder processes). Malformed datagrams are counted, logged with their file and
    byte offset, and skipped. A torn tail or a corrupt region ends or skips only itself.

    ``motion.npz`` keys (per performer ``P``, named by its skeleton; ``performers`` lists them):

    * ``P/frame_number`` int64 (n,), ``P/recv_ns`` int64 (n,), ``P/run`` int64 (n,): sorted by
      (run, frame number), duplicates dropped; ``run`` counts server restarts (frame numbers
      that start again), which are kept apart, never merged;
    * ``P/positions`` float32 (n,B,3), ``P/orientations`` float32 (n,B,4) (qx,qy,qz,qw), as
      streamed: the root bone in world, the others relative to their parent (Motive's
      skeleton data); ``P/valid`` bool (n,B) from each bone's tracking-valid flag;
    * ``P/bone_ids``, ``P/parent_ids`` int32 (B,), ``P/bone_names`` str (B,), ``P/skeleton_id``;
    * labeled markers of every frame, ragged: ``markers/frame_number``, ``markers/recv_ns``,
      ``markers/run`` (m,), ``markers/offsets`` int64 (m+1,) into the concatenated
      ``markers/id`` int32 (model << 16 | marker), ``markers/position`` float32 (k,3),
      ``markers/size`` float32, ``markers/params`` int16, ``markers/residual`` float32;
    * ``natnet_version`` (of the first segment), ``malformed`` (count), ``malformed_offsets``
      int64 (byte offsets) with ``malformed_files`` str (the file each offset is in, relative
      to ``directory``: ``packets.rec``, ``segment-1/packets.rec``), ``truncated_at`` (of the
      first segment's packets.rec, -1 if it ended cleanly), ``runs``;
    * per segment (S,): ``segments`` str (relative to ``directory``, ``"."`` for itself),
      ``segment_natnet_version`` str, ``segment_truncated_at`` int64 (-1: ended cleanly),
      ``segment_frames`` int64 (frame datagrams decoded).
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
            if _message_id(rec.payload) == _MODEL_DEF:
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
    run = 0
    run_max: int | None = None
    model_i = -1
    current: ModelDefinitions | None = None
    # One pass over the segments in order: the run state carries over a recorder restart (the
    # server kept numbering), so only a real server restart starts a new run.
    for seg in segs:
        where = seg.name + PACKETS
        frames_before = len(m_fn)
        version = seg.base_version
        version_at = seg.version_at if seg.changes else None
        for index, rec in enumerate(seg.packets):
            data = rec.payload
            message_id = _message_id(data)
            if version_at is not None:
                version = version_at(index)
            if message_id != _FRAME:
                if message_id == _MODEL_DEF:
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
            number = frame.frame_number
            if run_max is not None and number < run_max - REORDER_WINDOW:
                run += 1
                run_max = None
                log.info("%s: frame number fell to %d at byte %d of %s: run %d (server restart)", directory, number, rec.offset, where, run)
            run_max = number if run_max is None else max(run_max, number)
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
                p.recv_ns.append(rec.recv_ns)
                p.run.append(run)
                p.records.append(bones.records)  # a view: the columns are taken once, at the end
            m_fn.append(number)
            m_recv.append(rec.recv_ns)
            m_run.append(run)
            m_records.append(frame.labeled_markers.records)
        segment_frames.append(len(m_fn) - frames_before)

    out: dict[str, np.ndarray] = {}
    names: list[str] = []
    for sid, p in performers.items():
        d = p.description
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
        out[f"{name}/parent_ids"] = np.array([by_id[b].parent_id if b in by_id else -1 for b in p.bone_ids.tolist()], np.int32)
        out[f"{name}/bone_names"] = np.array([by_id[b].name if b in by_id else "" for b in p.bone_ids.tolist()], dtype=str)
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
    for column, dtype in (("id", np.int32), ("position", np.float32), ("size", np.float32), ("params", np.int16), ("residual", np.float32)):
        values = markers[column] if column in (markers.dtype.names or ()) else np.zeros(len(markers), dtype)
        out[f"markers/{column}"] = np.ascontiguousarray(values, dtype=dtype)

    truncated = [-1 if seg.truncated_at is None else seg.truncated_at for seg in segs]
    out["performers"] = np.array(names, dtype=str)
    out["natnet_version"] = np.array(str(segs[0].base_version) if segs[0].base_version else "")
    out["malformed"] = np.asarray(len(malformed_offsets), np.int64)
    out["malformed_offsets"] = np.asarray(malformed_offsets, np.int64)
    out["malformed_files"] = np.array(malformed_files, dtype=str)
    out["truncated_at"] = np.asarray(truncated[0], np.int64)
    out["runs"] = np.asarray(run + 1 if m_fn else 0, np.int64)
    out["segments"] = np.array([seg.name.rstrip("/") or "." for seg in segs], dtype=str)
    out["segment_natnet_version"] = np.array([str(seg.base_version) if seg.base_version else "" for seg in segs], dtype=str)
    out["segment_truncated_at"] = np.asarray(truncated, np.int64)
    out["segment_frames"] = np.asarray(segment_frames, np.int64)

    path = directory / MOTION
    tmp = directory / (MOTION + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **out)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    log.info("%s: %d datagrams in %d segment(s), %d frames, %d performers, %d malformed, %d runs in %.2f s",
             path, sum(len(seg.packets) for seg in segs), len(segs), len(m_fn), len(names), len(malformed_offsets), run + 1,
             time.perf_counter() - t0)  # fmt: skip
    return path


def _join_records(parts: list[np.ndarray], dtype: np.dtype) -> np.ndarray:
    """One array of many record views: joined as bytes (np.stack promotes structured fields, slowly)."""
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
