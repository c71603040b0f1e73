"""Finalize a take's motion: decode the raw NatNet datagrams on disk into per-performer arrays.

::

    from rig.take.motion import finalize_motion
    finalize_motion(take / "mocap")         # -> take/mocap/motion.npz (re-runnable)

A pure function of ``packets.rec``, ``modeldef.rec`` and ``stream.json`` (written by
:mod:`rig.recorders.mocap`; their layout is described there and in ARCHITECTURE "The take
on disk"), so a decoder fix can re-decode any old take.
"""

from __future__ import annotations

import json
import logging
import os
import time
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
_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF

__all__ = ["finalize_motion", "PACKETS", "MODELDEF", "STREAM", "MOTION"]


def _message_id(data: bytes) -> int:
    return HEADER.unpack_from(data)[0] if len(data) >= 4 else -1


def _read_records(path: Path, stats: dict) -> list:
    """All complete records of a record file (torn tail and corruption skipped, logged)."""
    if not path.exists():
        log.warning("%s is missing", path)
        return []
    try:
        with RecordReader(path, resync=True) as reader:
            records = list(reader)
            stats.setdefault("truncated_at", {})[path.name] = reader.truncated_at
            stats.setdefault("skipped_bytes", {})[path.name] = reader.skipped_bytes
    except RecordFileError as exc:  # an unreadable header: nothing in the file can be trusted
        log.error("%s", exc)
        return []
    return records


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


def finalize_motion(directory: str | os.PathLike[str]) -> Path:
    """Decode ``packets.rec`` into ``motion.npz`` (atomically) and return its path.

    A pure function of what is on disk, safe to run again (after a decoder fix, after a
    crash). Frames decode with the version of ``stream.json`` (and its ``version_changes``)
    and the newest model definitions received before each frame (``modeldef.rec``, and any
    MODEL_DEF in ``packets.rec``). Malformed datagrams are counted, logged with their byte
    offset, and skipped. A torn tail or a corrupt region ends or skips only itself.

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
    * ``natnet_version``, ``malformed`` (count), ``malformed_offsets`` int64 (byte offsets in
      packets.rec), ``truncated_at`` (-1 if the file ended cleanly), ``runs``.
    """
    directory = Path(directory)
    t0 = time.perf_counter()
    stream = json.loads((directory / STREAM).read_text(encoding="utf-8")) if (directory / STREAM).exists() else {}
    base_version = Version.parse(stream["natnet_version"]) if stream.get("natnet_version") else None
    changes = sorted((int(i), Version.parse(v)) for i, v in stream.get("version_changes", []))
    info: dict = {}
    packets = _read_records(directory / PACKETS, info)
    defs_raw = _read_records(directory / MODELDEF, info)

    def version_at(index: int) -> Version | None:
        v = base_version
        for first, changed in changes:
            if first <= index:
                v = changed
        return v

    # Model definitions in order of arrival, from both files (the same datagram may be in both).
    seen: set[tuple[int, bytes]] = set()
    model_events: list[tuple[int, bytes, Version | None]] = []
    for rec in defs_raw:
        model_events.append((rec.recv_ns, rec.payload, base_version))
    for index, rec in enumerate(packets):
        if _message_id(rec.payload) == _MODEL_DEF:
            model_events.append((rec.recv_ns, rec.payload, version_at(index)))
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
    performers: dict[int, _Performer] = {}
    m_fn: list[int] = []
    m_recv: list[int] = []
    m_run: list[int] = []
    m_records: list[np.ndarray] = []
    run = 0
    run_max: int | None = None
    model_i = -1
    current: ModelDefinitions | None = None
    for index, rec in enumerate(packets):
        data = rec.payload
        message_id = _message_id(data)
        version = version_at(index)
        if message_id != _FRAME:
            if message_id == _MODEL_DEF:
                continue  # handled above
            try:
                decode(data, version)
            except NatNetDecodeError as exc:
                malformed_offsets.append(rec.offset)
                log.warning("%s: malformed datagram at byte %d of %s: %s", directory, rec.offset, PACKETS, exc)
            continue
        try:
            frame: FrameOfData = decode(data, version)
        except NatNetDecodeError as exc:
            malformed_offsets.append(rec.offset)
            log.warning("%s: malformed frame at byte %d of %s: %s", directory, rec.offset, PACKETS, exc)
            continue
        while model_i + 1 < len(models) and models[model_i + 1][0] <= rec.recv_ns:
            model_i += 1
            current = models[model_i][1]
        number = frame.frame_number
        if run_max is not None and number < run_max - REORDER_WINDOW:
            run += 1
            run_max = None
            log.info("%s: frame number fell to %d at byte %d: run %d (server restart)", directory, number, rec.offset, run)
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

    truncated = (info.get("truncated_at") or {}).get(PACKETS)
    out["performers"] = np.array(names, dtype=str)
    out["natnet_version"] = np.array(str(base_version) if base_version else "")
    out["malformed"] = np.asarray(len(malformed_offsets), np.int64)
    out["malformed_offsets"] = np.asarray(malformed_offsets, np.int64)
    out["truncated_at"] = np.asarray(-1 if truncated is None else truncated, np.int64)
    out["runs"] = np.asarray(run + 1 if m_fn else 0, np.int64)

    path = directory / MOTION
    tmp = directory / (MOTION + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **out)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    log.info("%s: %d datagrams, %d frames, %d performers, %d malformed, %d runs in %.2f s",
             path, len(packets), len(m_fn), len(names), len(malformed_offsets), run + 1, time.perf_counter() - t0)  # fmt: skip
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
