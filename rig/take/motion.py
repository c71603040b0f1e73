"""Finalize a take's motion: decode the raw NatNet datagrams on disk into per-performer arrays.

::

    from rig.take.motion import finalize_motion, segment_dirs
    finalize_motion(take / "mocap")         # -> take/mocap/motion.npz (re-runnable)
    segment_dirs(take / "mocap")            # [take/mocap, take/mocap/segment-1, ...]

A pure function of ``packets.rec``, ``modeldef.rec`` and ``stream.json`` (written by
:mod:`rig.recorders.mocap`; their layout is described there and in ARCHITECTURE "The take
on disk"), so a decoder fix can re-decode any old take.

Speed (a 20-minute two-performer take is 108,000 datagrams, 1.2 GB): ``packets.rec`` is read
once (:func:`scan_mocap` → :func:`rig.store.records.scan_records`: records located and
CRC-checked in one loop, the file kept mapped, no payload copies); the frames are walked in
bulk (:func:`rig.natnet.frame_index.index_frames`) and the bone and marker records copied straight
from the mapping into the arrays, a few thousand frames at a time; any datagram the bulk walk
does not vouch for goes through :func:`rig.natnet.decode.decode` as before, which alone says
what is malformed and why. ``motion.npz`` has np.savez's very bytes; finalize streams it
(:func:`start_finalize_motion`: written, and hashed, by another thread while the rest is made).
The same scan gives the mocap timing log (:meth:`MocapScan.frame_log`). The datagram-by-
datagram path is kept as ``_finalize_motion_per_record``: the tests hold the two equal.

``stream.json`` (the NatNet version, its changes during the take, the server's clock
frequency: :func:`read_stream_info`) is small and rewritten while recording; when it is
missing or unreadable, what decoding needs is re-derived from the take's own datagrams
(:class:`StreamInfo` ``note`` says what, and finalize puts it in the take's warnings).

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.natnet.decode import HEADER, decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.frames import FrameOfData
from rig.natnet.messages import LABELED_MARKER_DTYPE, RIGID_BODY_DTYPE, MessageId, ModelDefinitions, RigidBodyParams, split_id
from rig.natnet.version import SUPPORTED, Version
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

__all__ = ["finalize_motion", "start_finalize_motion", "scan_mocap", "MocapScan", "segment_dirs", "read_stream_info", "StreamInfo",
           "PACKETS", "MODELDEF", "STREAM", "MOTION", "SEGMENT_PREFIX"]  # fmt: skip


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


@dataclass(frozen=True)
class StreamInfo:
    """What a mocap segment's ``stream.json`` says, or what was re-derived without it.

    ``natnet_version``: the version the segment's datagrams decode with (until the first of
    ``version_changes``, ``[(first record index, version)]``); ``clock_frequency``: the
    server's tick rate (Hz) of the frames' mid-exposure/transmit counters; ``raw``: the JSON
    object as written (empty when it was unreadable). ``note`` is ``None`` when stream.json
    was read; else it says that it was missing or unreadable and what was re-derived
    (``"stream.json is unreadable (...): re-derived from the datagrams: NatNet 4.1 ..."``).
    """

    natnet_version: Version | None
    version_changes: list[tuple[int, Version]] = field(default_factory=list)
    clock_frequency: int | None = None
    raw: dict = field(default_factory=dict)
    note: str | None = None


# Re-deriving reads packets.rec: done once per segment and file state (finalize asks from several places).
_DERIVED: dict[tuple, StreamInfo] = {}
_SAMPLE_FRAMES = 64  # frames decoded per candidate version when re-deriving it
_CLOCK_SNAP = (1_000_000, 3_579_545, 10_000_000, 14_318_180, 24_000_000, 100_000_000, 1_000_000_000)


def read_stream_info(segment: str | os.PathLike[str]) -> StreamInfo:
    """A mocap segment's stream facts: from its ``stream.json``, else re-derived from its datagrams.

    A ``stream.json`` that is missing, not JSON, not an object, or names a version that does
    not parse is "unreadable": then the NatNet version is the one under which the segment's
    model definitions (``modeldef.rec`` and any in ``packets.rec``) and a sample of its frames
    decode (the newest such, when several layouts read them alike), and the clock frequency is
    the frames' mid-exposure ticks over their timestamps (snapped to a usual counter rate
    within 200 ppm; it only scales the server's exposure-to-transmit latency). A version
    change during the take cannot be re-derived: frames after one are counted malformed.
    """
    segment = Path(segment)
    path = segment / STREAM
    if path.exists():
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(raw, dict):
                raise ValueError(f"a JSON {type(raw).__name__}, not an object")
            base = Version.parse(raw["natnet_version"]) if raw.get("natnet_version") else None
            changes = sorted((int(i), Version.parse(v)) for i, v in raw.get("version_changes") or [])
            clock = raw.get("clock_frequency")
            if clock is not None and (not isinstance(clock, int) or isinstance(clock, bool) or clock <= 0):
                raise ValueError(f"clock_frequency {clock!r} is not a positive integer")
            return StreamInfo(base, changes, clock, raw)
        except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError) as exc:  # JSONDecodeError is a ValueError
            problem = f"is unreadable ({type(exc).__name__}: {exc})"
    else:
        problem = "is missing"
    key = (str(segment), problem) + tuple(_stat(segment / name) for name in (STREAM, PACKETS, MODELDEF))
    if key not in _DERIVED:
        _DERIVED.clear()  # one take at a time: keep the cache small
        _DERIVED[key] = _derive_stream(segment, problem)
    return _DERIVED[key]


def _stat(path: Path) -> tuple | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _derive_stream(segment: Path, problem: str) -> StreamInfo:
    """:func:`read_stream_info` without a readable stream.json: the version and clock from the datagrams."""
    from rig.natnet.decode import frame_suffix_of

    packets, _ = _read_records(segment / PACKETS) if (segment / PACKETS).exists() else ([], None)
    defs_raw, _ = _read_records(segment / MODELDEF) if (segment / MODELDEF).exists() else ([], None)
    defs = list(dict.fromkeys(r.payload for r in defs_raw + packets if _message_id(r.payload) == _MODEL_DEF))  # distinct
    frames = [r for r in packets if _message_id(r.payload) == _FRAME]
    step = max(1, len(frames) // _SAMPLE_FRAMES)
    sample = frames[::step][:_SAMPLE_FRAMES]
    where = STREAM  # the caller names the segment
    if not defs and not sample:
        log.warning("%s %s, and no datagram says the NatNet version", segment / STREAM, problem)
        return StreamInfo(None, note=f"{where} {problem}: no model definition or frame to re-derive the NatNet version from")

    def score(v: Version) -> tuple[int, int]:
        good_defs = good_frames = 0
        for d in defs:
            try:
                decode(d, v)
                good_defs += 1
            except NatNetDecodeError:
                pass
        for r in sample:
            try:
                decode(r.payload, v)
                good_frames += 1
            except NatNetDecodeError:
                pass
        return good_defs, good_frames

    scores = {v: score(v) for v in SUPPORTED}
    best = max(scores.values())
    version = max(v for v, sc in scores.items() if sc == best)  # several alike: the newest (they decode the same)
    if best == (0, 0):
        log.warning("%s %s, and no NatNet version decodes its datagrams", segment / STREAM, problem)
        return StreamInfo(None, note=f"{where} {problem}: no NatNet version decodes its datagrams")
    clock = None
    ticks, stamps = [], []
    for r in frames[::max(1, len(frames) // 2000)]:
        try:
            suffix = frame_suffix_of(r.payload, version) or {}
        except NatNetDecodeError:
            continue
        if suffix.get("mid_exposure_ticks") and suffix.get("timestamp") is not None:
            ticks.append(suffix["mid_exposure_ticks"])
            stamps.append(suffix["timestamp"])
    if len(ticks) >= 3:
        dt, dk = np.diff(np.asarray(stamps, np.float64)), np.diff(np.asarray(ticks, np.float64))
        ok = (dt > 0) & (dk > 0)
        if ok.sum() >= 2:
            measured = float(np.median(dk[ok] / dt[ok]))
            near = min(_CLOCK_SNAP, key=lambda f: abs(f - measured))
            clock = near if abs(near - measured) <= 2e-4 * near else int(round(measured))
    note = (f"{where} {problem}: re-derived from the datagrams: NatNet {version} (model definitions "
            f"{best[0]}/{len(defs)} and frames {best[1]}/{len(sample)} decode with it), clock frequency "
            + (f"{clock} Hz (mid-exposure ticks over frame timestamps)" if clock else "unknown (latency not corrected)")
            + "; the server info and any version change during the take are lost")  # fmt: skip
    log.warning("%s", note)
    return StreamInfo(version, [], clock, {}, note)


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


def finalize_motion(directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None, *,
                    scan: "MocapScan | None" = None) -> Path:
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
    if scan is not None:
        return _finalize_scanned(directory, scan)
    dirs = segment_dirs(directory) if segments is None else [Path(d) for d in segments]
    with scan_mocap(directory, dirs or [directory]) as own:  # a missing directory reads as empty (logged)
        return _finalize_scanned(directory, own)


def _finalize_motion_per_record(directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None) -> Path:
    """:func:`finalize_motion` as it was: every datagram through :func:`decode` (the reference of the fast path)."""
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
    out["runs"] = np.asarray(run + 1 if decoded else 0, np.int64)
    out["out_of_sequence"] = np.asarray(len(outliers), np.int64)
    out["out_of_sequence_offsets"] = np.array([decoded[i][3] for i in outliers], np.int64)
    out["out_of_sequence_files"] = np.array([decoded[i][4] for i in outliers], dtype=str)
    out["segments"] = np.array([seg.name.rstrip("/") or "." for seg in segs], dtype=str)
    out["segment_natnet_version"] = np.array([str(seg.base_version) if seg.base_version else "" for seg in segs], dtype=str)
    out["segment_truncated_at"] = np.asarray(truncated, np.int64)
    out["segment_frames"] = np.asarray(segment_frames, np.int64)

    path = _write_motion(directory, out)
    log.info("%s: %d datagrams in %d segment(s), %d frames, %d performers, %d malformed, %d runs in %.2f s",
             path, sum(len(seg.packets) for seg in segs), len(segs), len(m_fn), len(names), len(malformed_offsets), run + 1,
             time.perf_counter() - t0)  # fmt: skip
    return path


def frame_runs(frame_number: np.ndarray, recv_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """The client's rule (:class:`rig.natnet.sequence.FrameSequence`) over a take's frames in arrival order.

    Returns ``(run, keep, starts)``: each frame's run (server restarts confirmed by the frames
    that follow), whether it is in sequence (``False``: a frame whose number contradicted the
    stream and that nothing confirmed, e.g. one forged with Motive's address; or held when
    the take ended), and the index of each run's first frame after the first. Vectorised
    when no frame contradicts the stream (the usual take), frame by frame otherwise.
    """
    from rig.natnet.sequence import CONFIRMED, HELD, JUMP_SLACK_S, MAX_FRAME_RATE, FrameSequence

    fn = np.asarray(frame_number, np.int64)
    n = fn.size
    runs = np.zeros(n, np.int64)
    keep = np.ones(n, bool)
    if n < 2:
        return runs, keep, []
    top = np.maximum.accumulate(fn)[:-1]
    d = fn[1:] - top
    dt = np.diff(np.asarray(recv_ns, np.int64)) * 1e-9
    # A superset of what the rule holds (it measures time from the last frame in sequence, never later).
    odd = (d <= -REORDER_WINDOW) | ((d > 4 * REORDER_WINDOW) & (d > MAX_FRAME_RATE * (np.maximum(dt, 0.0) + JUMP_SLACK_S)))
    if not odd.any():
        return runs, keep, []
    seq = FrameSequence()
    run, starts, held, top = 0, [], [], None  # top: the highest frame number in sequence of this run
    for i, (number, ns) in enumerate(zip(fn.tolist(), np.asarray(recv_ns, np.int64).tolist())):
        verdict = seq.step(number, ns)
        if verdict:
            if seq.rejected:
                keep[held[: seq.rejected]] = False
                del held[: seq.rejected]
            if verdict == HELD:
                held.append(i)
                continue
            if verdict == CONFIRMED:
                held.append(i)
                if top is not None and fn[held[0]] < top:
                    run += 1
                    starts.append(held[0])
                runs[held] = run
                held, top = [], number
                continue
        runs[i] = run
        top = number if top is None or number > top else top
    keep[held] = False  # held when the take ended: nothing confirmed them
    return runs, keep, starts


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


def _write_motion(directory: Path, out: dict[str, np.ndarray]) -> Path:
    with _NpzWriter(directory / MOTION) as w:
        for key, value in out.items():
            w.add(key, value)
    return w.path


class _NpzWriter:
    """``np.savez(path, **arrays)`` one array at a time, atomically, with the file's sha256 on the way.

    The very bytes of ``np.savez`` (its loop: one stored zip64 member per array, written by
    ``numpy.lib.format.write_array``), so that arrays can be written while the next are still
    being made. Written to ``<path>.tmp``, fsync'ed, renamed into place at :meth:`close`. The
    sha256 is of the bytes as they end up on disk: a member's bytes are final once it is closed
    (zipfile patches its local header then), so they are hashed from the file behind the writing.
    """

    def __init__(self, path: Path):
        import zipfile

        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.sha256: str | None = None
        self.stat_key: tuple | None = None
        self._f = open(self.tmp, "wb")
        self._zip = zipfile.ZipFile(self._f, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True)
        self._rf = open(self.tmp, "rb", buffering=0)
        self._hash = __import__("hashlib").sha256()
        self._hashed = 0
        # The hashing follows the writing in its own thread (hashlib releases the GIL): the bytes
        # up to the end of the last closed member are final, read back from the page cache.
        import queue
        import threading

        self._ends: queue.SimpleQueue = queue.SimpleQueue()
        self._hash_error: BaseException | None = None
        self._hasher = threading.Thread(target=self._hash_loop, name="npz-sha256", daemon=True)
        self._hasher.start()

    def add(self, key: str, value) -> None:
        with self._zip.open(key + ".npy", "w", force_zip64=True) as fid:
            np.lib.format.write_array(fid, np.asanyarray(value), allow_pickle=True, pickle_kwargs=None)
        self._f.flush()
        self._ends.put(self._f.tell())

    def _hash_loop(self) -> None:
        while (end := self._ends.get()) is not None:
            if self._hash_error is not None:
                continue
            try:
                while self._hashed < end:  # pread: exactly these bytes, nothing read ahead and kept (it may change)
                    chunk = os.pread(self._rf.fileno(), min(8 << 20, end - self._hashed), self._hashed)
                    if not chunk:
                        raise OSError(f"{self.tmp}: shorter than written ({self._hashed} of {end} bytes)")
                    self._hash.update(chunk)
                    self._hashed += len(chunk)
            except BaseException as exc:
                self._hash_error = exc

    def _stop_hashing(self) -> None:
        if self._hasher.is_alive():
            self._ends.put(None)
            self._hasher.join()

    def close(self) -> Path:
        try:
            self._zip.close()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._ends.put(os.fstat(self._f.fileno()).st_size)
            self._stop_hashing()
            if self._hash_error is not None:
                raise self._hash_error
        finally:
            self._stop_hashing()
            self._f.close()
            self._rf.close()
        os.replace(self.tmp, self.path)
        st = self.path.stat()
        self.stat_key = (st.st_ino, st.st_size, st.st_mtime_ns)
        self.sha256 = self._hash.hexdigest()
        return self.path

    def abort(self) -> None:
        """Stop and remove the partial ``.tmp`` (the previous motion.npz, if any, stays)."""
        self._stop_hashing()
        try:
            self._zip.close()  # else its __del__ would, on a closed file
        except Exception:
            self._zip.fp = None
        for f in (self._f, self._rf):
            try:
                f.close()
            except Exception:
                pass
        try:
            self.tmp.unlink()
        except OSError:
            pass

    def __enter__(self) -> "_NpzWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ---------------------------------------------------------------------------- the one-pass path
#
# finalize reads packets.rec once (rig.store.records.scan_records: every record located and
# CRC-checked without copying payloads), walks the frames in bulk (rig.natnet.frame_index.index_frames)
# and copies the bone and marker records straight from the mapped file into the arrays. A datagram
# the bulk walk does not vouch for goes through decode() one by one, as before, so what is
# malformed, and why, is decided by the decoder alone. The same scan gives the mocap timing log.

_HEAD = 4  # NatNet datagram header
_CHUNK = 4096  # frames copied from the file at a time (a few MB of scratch, reused)
_REC = 28  # rig.store.records.RECORD_HEADER_SIZE
_SUFFIX_CODES = {"I": "<u4", "d": "<f8", "Q": "<u8", "f": "<f4", "h": "<i2"}


def _rows(buf: np.ndarray, at: np.ndarray, nbytes: int) -> np.ndarray:
    """``buf[at[i] : at[i] + nbytes]`` for every i, as an (n, nbytes) uint8 array (one memcpy a row)."""
    if nbytes == 0 or not at.size:
        return np.zeros((at.size, nbytes), np.uint8)
    view = np.ndarray((buf.size - nbytes + 1,), np.dtype((np.void, nbytes)), buffer=buf, offset=0, strides=(1,))
    return view[at].view(np.uint8).reshape(at.size, nbytes)


class _ScannedSegment:
    """One recorder segment's files, its packets.rec scanned once (located, CRC-checked, mapped)."""

    def __init__(self, directory: Path, segment: Path):
        from rig.store.records import scan_records

        self.path = segment
        self.name = _segment_name(directory, segment)
        stream = read_stream_info(segment)
        self.stream_info = stream
        self.stream = stream.raw
        self.base_version = stream.natnet_version
        self.changes = list(stream.version_changes)
        self.scan = None
        self.open_error: RecordFileError | None = None
        self.missing = not (segment / PACKETS).exists()
        self.packets_stat = _stat(segment / PACKETS)  # finalize reuses this scan's damage count only for the file as it was
        if self.missing:
            log.warning("%s is missing", segment / PACKETS)
        else:
            try:
                self.scan = scan_records(segment / PACKETS, resync=True)
            except RecordFileError as exc:  # an unreadable header: nothing in the file can be trusted
                log.error("%s", exc)
                self.open_error = exc
        self.truncated_at = self.scan.truncated_at if self.scan is not None else None
        self.defs_raw, _ = _read_records(segment / MODELDEF)
        n = len(self.scan) if self.scan is not None else 0
        empty = np.zeros(0, np.int64)
        self.offset = self.scan.offset if n else empty
        self.recv_ns = self.scan.recv_ns if n else empty
        self.start = self.offset + _REC  # datagram start in the buffer
        self.size = self.scan.length if n else empty  # datagram bytes
        buf = self.scan.buffer if n else None
        self.buffer = buf
        # versions: 0 the base version, k >= 1 changes[k - 1] (the last change at or before the record)
        self.versions = [self.base_version] + [v for _, v in self.changes]
        firsts = np.array([i for i, _ in self.changes], np.int64)
        self.version_index = np.searchsorted(firsts, np.arange(n), side="right") if self.changes else np.zeros(n, np.int64)
        if n:
            s = np.where(self.size >= 4, self.start, 0)
            mid = buf[s].astype(np.int64) | (buf[s + 1].astype(np.int64) << 8)
            self.message_id = np.where(self.size >= 4, mid, -1)
        else:
            self.message_id = empty

    def __len__(self) -> int:
        return len(self.offset)

    def datagram(self, i: int) -> bytes:
        return self.scan.payload(i)

    def close(self) -> None:
        self.buffer = None
        if self.scan is not None:
            self.scan.close()


class MocapScan:
    """The mocap segments of a take read once: for :func:`finalize_motion` and the timing log."""

    def __init__(self, directory: Path, dirs: Sequence[Path]):
        self.directory = Path(directory)
        self.segments: list[_ScannedSegment] = []
        try:
            for d in dirs:
                self.segments.append(_ScannedSegment(self.directory, Path(d)))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for seg in self.segments:
            seg.close()

    def __enter__(self) -> "MocapScan":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def frame_log(self) -> list[dict] | None:
        """Per segment, the timing of every frame datagram as the mocap log reads it; ``None``: read it the slow way.

        Each entry: ``{"open_error", "datagrams", "undecodable", "frame_number", "recv_ns",
        "mid_exposure_ticks", "transmit_ticks", "timestamp", "timecode", "timecode_subframe"}``: exactly what
        ``frame_number_of`` and ``frame_suffix_of`` give datagram by datagram. ``None`` when that
        is not reproducible here (a frame without a version; tick counts past int64).
        """
        from rig.natnet.layout import layout_for

        out = []
        for seg in self.segments:
            if seg.missing:
                return None
            entry = {"open_error": seg.open_error, "datagrams": len(seg), "undecodable": 0}
            n = len(seg)
            buf = seg.buffer
            numbered = np.zeros(n, bool)
            length = np.zeros(n, np.int64)
            if n:
                s = np.where(seg.size >= 8, seg.start, 0)
                numbered = (seg.size >= 8) & (buf[s] == _FRAME) & (buf[s + 1] == 0)
                length = buf[s + 2].astype(np.int64) | (buf[s + 3].astype(np.int64) << 8)
                numbered &= length >= 4
            rows = np.flatnonzero(numbered)
            fn = _i32_at(buf, seg.start[rows] + _HEAD) if rows.size else np.zeros(0, np.int64)
            good = np.zeros(rows.size, bool)
            mid = np.zeros(rows.size, np.int64)
            transmit = np.zeros(rows.size, np.int64)
            timecode = np.zeros(rows.size, np.int64)
            subframe = np.zeros(rows.size, np.int64)
            stamp = np.full(rows.size, np.nan)
            vidx = seg.version_index[rows]
            for k in np.unique(vidx).tolist():
                version = seg.versions[k]
                if version is None:
                    return None
                L = layout_for(version)
                sel = np.flatnonzero(vidx == k)
                r = rows[sel]
                tail = L.suffix.size + 4
                fits = (length[r] <= seg.size[r] - _HEAD) & (length[r] >= 4 + tail)
                sel, r = sel[fits], r[fits]
                good[sel] = True
                names = L.suffix_fields
                dtype = np.dtype([(nm, _SUFFIX_CODES[c]) for nm, c in zip(names, L.suffix.format.lstrip("<"))])
                suf = _rows(buf, seg.start[r] + _HEAD + length[r] - tail, L.suffix.size).view(dtype).ravel()
                for name in ("mid_exposure_ticks", "data_received_ticks", "transmit_ticks"):
                    if name in names:  # a tick counter >= 2**63 is a forged or corrupted frame (rig.natnet.decode)
                        bad = suf[name] >= np.uint64(1 << 63)
                        good[sel[bad]] = False
                for name, column in (("mid_exposure_ticks", mid), ("transmit_ticks", transmit)):
                    if name in names:
                        column[sel] = suf[name].astype(np.int64)  # wraps the bad rows, which are left out
                if "timestamp" in names:
                    stamp[sel] = suf["timestamp"].astype(np.float64)
                for name, column in (("timecode", timecode), ("timecode_subframe", subframe)):
                    if name in names:
                        column[sel] = suf[name].astype(np.int64)
            entry["undecodable"] = int(rows.size - np.count_nonzero(good))
            keep = rows[good]
            entry.update(frame_number=fn[good], recv_ns=seg.recv_ns[keep], mid_exposure_ticks=mid[good],
                         transmit_ticks=transmit[good], timestamp=stamp[good], timecode=timecode[good],
                         timecode_subframe=subframe[good])  # fmt: skip
            out.append(entry)
        return out


def _description(sid: int, models) -> "SkeletonDescription | None":
    """The description of skeleton ``sid`` in any of the take's model definitions (``[(recv_ns, ModelDefinitions)]``)."""
    for _, definitions in models:
        d = next((x for x in definitions.skeletons if x.id == sid), None)
        if d is not None:
            return d
    return None


def _phantom(directory, sid: int, frames: int) -> None:
    # Motive describes every skeleton it streams: one that no model definition of the take names is
    # a forged or corrupted frame's, not a performer (it would become one in motion.npz)
    log.warning("%s: skeleton id %d is in %d frame(s) but in none of the take's model definitions: left out", directory, sid, frames)


def scan_mocap(directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None) -> MocapScan:
    """Read the mocap segments' packets once (close it, or use it as a context manager)."""
    directory = Path(directory)
    dirs = segment_dirs(directory) if segments is None else [Path(d) for d in segments]
    return MocapScan(directory, dirs or [directory])


def _i32_at(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return _rows(buf, pos, 4).view("<i4").ravel().astype(np.int64)


class _Decoded:
    """The frames of one segment that decode, in record order, and where their records are."""

    def __init__(self) -> None:
        self.rec: list[np.ndarray] = []  # record index
        self.fn: list[np.ndarray] = []
        self.fast: list[np.ndarray] = []  # bool
        self.row: list[np.ndarray] = []  # fast: index into self.index[...]; else into self.frames


def _decode_segment(directory: Path, seg: _ScannedSegment, malformed: list) -> dict:
    """Decode one segment's frame datagrams: fast (bulk walk) where it vouches, decode() for the rest."""
    from rig.natnet.frame_index import index_frames

    n = len(seg)
    where = seg.name + PACKETS
    mid = seg.message_id
    # not frames, not model definitions: decoded only to count the malformed ones
    for i in np.flatnonzero((mid != _FRAME) & (mid != _MODEL_DEF)).tolist():
        try:
            decode(seg.datagram(i), seg.versions[seg.version_index[i]])
        except NatNetDecodeError as exc:
            malformed.append((i, int(seg.offset[i]), where, "datagram", exc))
    frames = np.flatnonzero(mid == _FRAME)
    fast_rec = []
    fast_parts = []  # (records, FrameIndex rows)
    slow = []
    vidx = seg.version_index[frames]
    for k in np.unique(vidx).tolist():
        rec = frames[vidx == k]
        version = seg.versions[k]
        if version is None:
            slow.append(rec)
            continue
        idx = index_frames(seg.buffer, seg.start[rec], seg.start[rec] + seg.size[rec], version)
        fast_parts.append((rec[idx.ok], idx, np.flatnonzero(idx.ok)))
        slow.append(rec[~idx.ok])
    slow_rec = np.sort(np.concatenate(slow)) if slow else np.zeros(0, np.int64)
    decoded_slow: list[tuple[int, FrameOfData]] = []
    for i in slow_rec.tolist():
        try:
            decoded_slow.append((i, decode(seg.datagram(i), seg.versions[seg.version_index[i]])))
        except NatNetDecodeError as exc:
            malformed.append((i, int(seg.offset[i]), where, "frame", exc))
    # One table of the decoded frames in record order: fast ones by (part, row), slow ones by list index.
    K = max([p[1].skeleton_id.shape[1] for p in fast_parts] + [0])
    recs, fns, counts, sk_ids, sk_at, sk_n, m_at, m_n, slow_i = [], [], [], [], [], [], [], [], []
    for rec, idx, rows in fast_parts:
        recs.append(rec)
        fns.append(idx.frame_number[rows])
        counts.append(idx.skeleton_count[rows])
        pad = ((0, 0), (0, K - idx.skeleton_id.shape[1]))
        sk_ids.append(np.pad(idx.skeleton_id[rows], pad))
        sk_at.append(np.pad(idx.bones_at[rows], pad))
        sk_n.append(np.pad(idx.bone_count[rows], pad))
        m_at.append(idx.markers_at[rows])
        m_n.append(idx.marker_count[rows])
        slow_i.append(np.full(rows.size, -1, np.int64))
    if decoded_slow:
        recs.append(np.array([i for i, _ in decoded_slow], np.int64))
        fns.append(np.array([f.frame_number for _, f in decoded_slow], np.int64))
        counts.append(np.array([len(f.skeletons) for _, f in decoded_slow], np.int64))
        z = np.zeros((len(decoded_slow), K), np.int64)
        sk_ids.append(z), sk_at.append(z), sk_n.append(z)
        m_at.append(np.full(len(decoded_slow), -1, np.int64))
        m_n.append(np.array([len(f.labeled_markers.records) for _, f in decoded_slow], np.int64))
        slow_i.append(np.arange(len(decoded_slow), dtype=np.int64))
    cat = (lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape, np.int64))
    rec = cat(recs, (0,))
    order = np.argsort(rec, kind="stable")
    return {
        "rec": rec[order], "frame_number": cat(fns, (0,))[order], "skeleton_count": cat(counts, (0,))[order],
        "skeleton_id": cat(sk_ids, (0, K))[order], "bones_at": cat(sk_at, (0, K))[order],
        "bone_count": cat(sk_n, (0, K))[order], "markers_at": cat(m_at, (0,))[order],
        "marker_count": cat(m_n, (0,))[order], "slow": cat(slow_i, (0,))[order],
        "slow_frames": [f for _, f in decoded_slow],
    }  # fmt: skip


def _finalize_scanned(directory: Path, scan: MocapScan) -> Path:
    """finalize_motion over a :class:`MocapScan`: the same motion.npz as the per-record path, in one pass."""
    t0 = time.perf_counter()
    out, note = _motion_arrays(directory, scan)
    path = _write_motion(directory, out)
    log.info("%s: %s in %.2f s", path, note, time.perf_counter() - t0)
    return path


def start_finalize_motion(directory: str | os.PathLike[str], scan: MocapScan, executor) -> tuple:
    """:func:`finalize_motion` with motion.npz written by ``executor`` (one worker) as its arrays are made.

    Returns ``(future, summary)``: the future gives ``(path, stat key, sha256)`` once the file
    is written, fsync'ed and renamed into place (or raises what writing raised); ``summary``
    is the manifest's ``motion`` entry, ``{"performers", "frames", "malformed"}``.
    """
    directory = Path(directory)
    t0 = time.perf_counter()
    state: dict = {}

    def open_writer() -> None:
        state["w"] = _NpzWriter(directory / MOTION)

    def add(key: str, value) -> None:
        if "error" not in state:
            try:
                state["w"].add(key, value)
            except BaseException as exc:
                state["error"] = exc
                state["w"].abort()

    def finish(note: str) -> tuple:
        if "error" in state:
            raise state["error"]
        w = state["w"]
        try:
            w.close()
        except BaseException:
            w.abort()
            raise
        log.info("%s: %s in %.2f s", w.path, note, time.perf_counter() - t0)
        return w.path, w.stat_key, w.sha256

    opened = executor.submit(open_writer)
    sent: set[str] = set()

    def emit(out: dict) -> None:  # every array made so far, in the order np.savez would write them
        for key, value in out.items():
            if key not in sent:
                sent.add(key)
                executor.submit(add, key, value)

    try:
        out, note = _motion_arrays(directory, scan, emit)
    except BaseException as exc:
        log.debug("%s: motion arrays failed (%s): writing aborted", directory, exc)
        executor.submit(lambda: state.get("w") and state["w"].abort())
        raise
    emit(out)
    opened.result()  # opening failed: raise it now, as writing at once would have
    names = [str(n) for n in out["performers"]]
    summary = {"performers": names, "frames": {n: int(len(out[f"{n}/frame_number"])) for n in names},
               "malformed": int(out["malformed"])}  # fmt: skip
    return executor.submit(finish, note), summary


def _motion_arrays(directory: Path, scan: MocapScan, emit=None) -> tuple[dict[str, np.ndarray], str]:
    """The arrays of motion.npz from a scan, and a line for the log; ``emit(out)`` is called when more are complete."""
    emit = emit or (lambda out: None)
    segs = scan.segments

    # Model definitions in order of arrival, from every file (the same datagram may be in both of a segment's).
    seen: set[tuple[int, bytes]] = set()
    model_events: list[tuple[int, bytes, Version | None]] = []
    for seg in segs:
        for rec in seg.defs_raw:
            model_events.append((rec.recv_ns, rec.payload, seg.base_version))
        for i in np.flatnonzero(seg.message_id == _MODEL_DEF).tolist():
            model_events.append((int(seg.recv_ns[i]), seg.datagram(i), seg.versions[seg.version_index[i]]))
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
    parts = []
    for s_i, seg in enumerate(segs):
        bad: list = []
        part = _decode_segment(directory, seg, bad)
        for _i, offset, where, what, exc in sorted(bad, key=lambda b: b[0]):
            malformed_offsets.append(offset)
            malformed_files.append(where)
            log.warning("%s: malformed %s at byte %d of %s: %s", directory, what, offset, where, exc)
        part["seg"] = np.full(part["rec"].size, s_i, np.int64)
        parts.append(part)
    segment_frames = [int(p["rec"].size) for p in parts]
    K = max(p["skeleton_id"].shape[1] for p in parts) if parts else 0

    def col(name: str) -> np.ndarray:
        arrays = [p[name] for p in parts]
        if arrays and arrays[0].ndim == 2:
            arrays = [np.pad(a, ((0, 0), (0, K - a.shape[1]))) for a in arrays]
        return np.concatenate(arrays) if arrays else np.zeros((0, K) if name in ("skeleton_id", "bones_at", "bone_count") else 0, np.int64)

    seg_of, rec_of, fn = col("seg"), col("rec"), col("frame_number")
    slow_of = col("slow")
    recv = np.concatenate([segs[p["seg"][0]].recv_ns[p["rec"]] for p in parts if p["rec"].size] or [np.zeros(0, np.int64)])
    offset_of = np.concatenate([segs[p["seg"][0]].offset[p["rec"]] for p in parts if p["rec"].size] or [np.zeros(0, np.int64)])
    nf = fn.size

    # Runs: frame numbers that start again, confirmed by the frames after them (a server restart); a lone
    # frame whose number contradicts the stream is out of sequence (forged with Motive's address): left out.
    runs, in_seq, starts = frame_runs(fn, recv)
    run = len(starts)
    for r, i in enumerate(starts, 1):
        log.info("%s: frame number fell to %d at byte %d of %s: run %d (server restart)", directory, int(fn[i]),
                 int(offset_of[i]), segs[seg_of[i]].name + PACKETS, r)  # fmt: skip
    outliers = np.flatnonzero(~in_seq)
    for i in outliers[:10].tolist():
        log.warning("%s: frame %d at byte %d of %s is out of sequence (nothing continued it): left out", directory,
                    int(fn[i]), int(offset_of[i]), segs[seg_of[i]].name + PACKETS)  # fmt: skip
    # Model definitions in force at each frame (the newest received at or before it; never going back).
    model_recv = np.array([r for r, _ in models], np.int64)
    model_at = np.maximum.accumulate(np.searchsorted(model_recv, recv, side="right") - 1) if nf else np.zeros(0, np.int64)

    # Skeleton entries (frame, slot) in frame order, then slot order.
    slow_frames = [f for p in parts for f in p["slow_frames"]]
    slow_base = np.cumsum([0] + [len(p["slow_frames"]) for p in parts])
    slow_global = np.where(slow_of >= 0, slow_of + slow_base[seg_of] if nf else slow_of, -1)
    sk_count = col("skeleton_count")
    sk_id, sk_at, sk_n = col("skeleton_id"), col("bones_at"), col("bone_count")
    e_frame, e_slot = [], []
    for k in range(K):
        f = np.flatnonzero((sk_count > k) & (slow_global < 0))
        e_frame.append(f)
        e_slot.append(np.full(f.size, k, np.int64))
    e_sid = [sk_id[e_frame[k], k] for k in range(K)]
    e_at = [sk_at[e_frame[k], k] for k in range(K)]
    e_n = [sk_n[e_frame[k], k] for k in range(K)]
    slow_records: list[np.ndarray] = []
    for f in np.flatnonzero(slow_global >= 0).tolist():
        frame = slow_frames[slow_global[f]]
        for k, sk in enumerate(frame.skeletons):
            e_frame.append(np.array([f])), e_slot.append(np.array([k])), e_sid.append(np.array([sk.id]))
            e_at.append(np.array([-1 - len(slow_records)])), e_n.append(np.array([len(sk.bones)]))
            slow_records.append(sk.bones.records)
    cat = (lambda a: np.concatenate(a).astype(np.int64) if a else np.zeros(0, np.int64))
    e_frame, e_slot, e_sid, e_at, e_n = cat(e_frame), cat(e_slot), cat(e_sid), cat(e_at), cat(e_n)
    eo = np.lexsort((e_slot, e_frame))
    eo = eo[in_seq[e_frame[eo]]]  # the skeletons of frames out of sequence are left out with them
    e_frame, e_sid, e_at, e_n = e_frame[eo], e_sid[eo], e_at[eo], e_n[eo]

    def bone_rows(entries: np.ndarray, B: int) -> np.ndarray:
        """The B bone records of each entry, as one flat RIGID_BODY_DTYPE array (entry by entry)."""
        if B == 0:
            return np.zeros(0, RIGID_BODY_DTYPE)
        out = np.empty((entries.size, B * RIGID_BODY_DTYPE.itemsize), np.uint8)
        at = e_at[entries]
        fast = at >= 0
        segs_of = seg_of[e_frame[entries]]
        for s_i in np.unique(segs_of[fast]).tolist():
            sel = np.flatnonzero(fast & (segs_of == s_i))
            out[sel] = _rows(segs[s_i].buffer, at[sel], B * RIGID_BODY_DTYPE.itemsize)
        for j in np.flatnonzero(~fast).tolist():
            out[j] = np.frombuffer(slow_records[-1 - int(at[j])].tobytes(), np.uint8)
        return out.view(RIGID_BODY_DTYPE).reshape(-1)

    out: dict[str, np.ndarray] = {}
    names: list[str] = []
    first_entry = {}
    for j, sid in enumerate(e_sid.tolist()):
        first_entry.setdefault(sid, j)
    for sid, j0 in first_entry.items():
        entries = np.flatnonzero(e_sid == sid)
        first = bone_rows(np.array([j0]), int(e_n[j0]))
        wire_ids = first["id"].copy()
        bone_ids = split_id(first["id"])[1].astype(np.int32)
        B = len(wire_ids)
        d = None
        for m in np.unique(model_at[e_frame[entries]]).tolist():
            if m >= 0:
                d = next((x for x in models[m][1].skeletons if x.id == sid), None)
                if d is not None:
                    break
        same = entries[e_n[entries] == B]
        if B == 0:
            np.zeros(0, RIGID_BODY_DTYPE).reshape(-1, B)  # raises, as the per-record path does
        match = np.ones(same.size, bool)
        for a in range(0, same.size, _CHUNK):  # the ids only, a chunk at a time
            ids = bone_rows(same[a : a + _CHUNK], B)["id"].reshape(-1, B)
            match[a : a + _CHUNK] = (ids == wire_ids).all(axis=1)
        mismatched = entries.size - int(np.count_nonzero(match))
        sel = same[match]
        kept = e_frame[sel]
        d = d if d is not None else _description(sid, models)
        if d is None and models:
            _phantom(directory, sid, int(kept.size))
            continue
        name = d.name if d is not None else f"skeleton{sid}"
        if name in names:
            name = f"{name}#{sid}"
        names.append(name)
        order = _unique_order(runs[kept], fn[kept])
        by_id = {b.id: b for b in d.bones} if d is not None else {}
        out[f"{name}/frame_number"] = fn[kept][order]
        out[f"{name}/recv_ns"] = recv[kept][order]
        out[f"{name}/run"] = runs[kept][order]
        pick = sel[order]
        positions = out[f"{name}/positions"] = np.empty((pick.size, B, 3), np.float32)
        orientations = out[f"{name}/orientations"] = np.empty((pick.size, B, 4), np.float32)
        valid = out[f"{name}/valid"] = np.empty((pick.size, B), bool)
        for a in range(0, pick.size, _CHUNK):  # straight from the file into the arrays, through a small buffer
            bones = bone_rows(pick[a : a + _CHUNK], B).reshape(-1, B)
            positions[a : a + _CHUNK] = bones["position"]
            orientations[a : a + _CHUNK] = bones["orientation"]
            valid[a : a + _CHUNK] = (bones["params"] & RigidBodyParams.TRACKING_VALID) != 0
        out[f"{name}/skeleton_id"] = np.asarray(sid, np.int32)
        out[f"{name}/bone_ids"] = bone_ids.astype(np.int32)
        out[f"{name}/parent_ids"] = np.array([by_id[b].parent_id if b in by_id else -1 for b in bone_ids.tolist()], np.int32)
        out[f"{name}/bone_names"] = np.array([by_id[b].name if b in by_id else "" for b in bone_ids.tolist()], dtype=str)
        if mismatched:
            log.warning("%s: %s: %d frames with a different bone list skipped", directory, name, mismatched)
        emit(out)

    order = np.flatnonzero(in_seq)
    order = order[_unique_order(runs[order], fn[order])]
    counts = col("marker_count")[order]
    m_at = col("markers_at")[order]
    item = LABELED_MARKER_DTYPE.itemsize
    first = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
    total = int(first[-1])
    columns = {c: np.empty((total,) + LABELED_MARKER_DTYPE[c].shape, LABELED_MARKER_DTYPE[c].base) for c in LABELED_MARKER_DTYPE.names}
    views = [memoryview(seg.buffer) if seg.buffer is not None else None for seg in segs]
    order_l, at_l, nbytes_l = order.tolist(), m_at.tolist(), (counts * item).tolist()
    try:
        for a in range(0, order.size, _CHUNK):  # a chunk of frames' markers: copied together, then split into columns
            b = min(a + _CHUNK, order.size)
            raw = bytearray(int(first[b] - first[a]) * item)
            with memoryview(raw) as dst:
                j = 0
                for f, at, c in zip(order_l[a:b], at_l[a:b], nbytes_l[a:b]):
                    if at >= 0:
                        dst[j : j + c] = views[seg_of[f]][at : at + c]
                    else:
                        dst[j : j + c] = slow_frames[slow_global[f]].labeled_markers.records.tobytes()
                    j += c
            chunk = np.frombuffer(raw, LABELED_MARKER_DTYPE)
            for c, column in columns.items():
                column[first[a] : first[b]] = chunk[c]
            del chunk
    finally:
        for v in views:
            if v is not None:
                v.release()
    out["markers/frame_number"] = fn[order]
    out["markers/recv_ns"] = recv[order]
    out["markers/run"] = runs[order]
    out["markers/offsets"] = first
    for column, dtype in (("id", np.int32), ("position", np.float32), ("size", np.float32), ("params", np.int16), ("residual", np.float32)):
        out[f"markers/{column}"] = np.ascontiguousarray(columns[column], dtype=dtype)

    truncated = [-1 if seg.truncated_at is None else seg.truncated_at for seg in segs]
    out["performers"] = np.array(names, dtype=str)
    out["natnet_version"] = np.array(str(segs[0].base_version) if segs[0].base_version else "")
    out["malformed"] = np.asarray(len(malformed_offsets), np.int64)
    out["malformed_offsets"] = np.asarray(malformed_offsets, np.int64)
    out["malformed_files"] = np.array(malformed_files, dtype=str)
    out["truncated_at"] = np.asarray(truncated[0], np.int64)
    out["runs"] = np.asarray(run + 1 if nf else 0, np.int64)
    out["out_of_sequence"] = np.asarray(outliers.size, np.int64)
    out["out_of_sequence_offsets"] = offset_of[outliers].astype(np.int64)
    out["out_of_sequence_files"] = np.array([segs[k].name + PACKETS for k in seg_of[outliers].tolist()], dtype=str)
    out["segments"] = np.array([seg.name.rstrip("/") or "." for seg in segs], dtype=str)
    out["segment_natnet_version"] = np.array([str(seg.base_version) if seg.base_version else "" for seg in segs], dtype=str)
    out["segment_truncated_at"] = np.asarray(truncated, np.int64)
    out["segment_frames"] = np.asarray(segment_frames, np.int64)
    note = (f"{sum(len(seg) for seg in segs)} datagrams in {len(segs)} segment(s), {nf} frames, {len(names)} performers, "
            f"{len(malformed_offsets)} malformed, {outliers.size} out of sequence, {run + 1} runs")  # fmt: skip
    return out, note
