"""Finalize a take's motion: decode the raw NatNet datagrams on disk into per-performer arrays.

::

    from rig.take.motion import finalize_motion
    finalize_motion(take / "mocap")         # -> take/mocap/motion.npz (re-runnable), every segment

A pure function of ``packets.rec``, ``modeldef.rec`` and ``stream.json`` (written by
:mod:`rig.recorders.mocap`; their layout is described there and in ARCHITECTURE "The take
on disk"), so a decoder fix can re-decode any old take.

Speed (a 20-minute two-performer take is 108,000 datagrams, 1.2 GB): ``packets.rec`` is read
once (:func:`scan_mocap` → :func:`rig.store.record_scan.scan_records`: records located and
CRC-checked in one loop, the file kept mapped, no payload copies); the frames are walked in
bulk (:func:`rig.natnet.frame_index.index_frames`) and the bone and marker records copied straight
from the mapping into the arrays, a few thousand frames at a time; any datagram the bulk walk
does not vouch for goes through :func:`rig.natnet.decode.decode`, which alone says
what is malformed and why. ``motion.npz`` has np.savez's very bytes; finalize streams it
(:func:`start_finalize_motion`: written, and hashed, by another thread while the rest is made).
The same scan gives the mocap timing log (:meth:`rig.take.mocap_scan.MocapScan.frame_log`). The
tests hold this path equal to a datagram-by-datagram reference decoder (``tests/motion_oracle.py``).

``stream.json`` (the NatNet version, its changes during the take, the server's clock
frequency: :func:`rig.take.stream_info.read_stream_info`) is small and rewritten while recording; when it is
missing or unreadable, what decoding needs is re-derived from the take's own datagrams
(:class:`rig.take.stream_info.StreamInfo` ``note`` says what, and finalize puts it in the take's warnings).

Recorder segments: when a recorder process crashes during a take, the supervisor
(:mod:`rig.coordinator.supervisor`) restarts it into ``<role>/segment-1/``, then
``segment-2/`` ...; the first process wrote into ``<role>/`` itself (segment 0). Each
segment is a complete set of the recorder's files. :func:`rig.store.layout.segment_dirs` lists them in
take order (by the numeric N, so ``segment-10`` follows ``segment-9``), and
:func:`finalize_motion` decodes all of a mocap directory's segments into one ``motion.npz``.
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
from rig.natnet.messages import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    MessageId,
    ModelDefinitions,
    RigidBodyParams,
    SkeletonDescription,
    split_id,
)
from rig.natnet.version import Version
from rig.store.layout import MOTION, PACKETS, segment_dirs
from rig.store.npz import StreamingNpzWriter

from .mocap_scan import CHUNK_FRAMES, MocapScan, ScannedSegment, rows_at, scan_mocap

log = logging.getLogger(__name__)

REORDER_WINDOW = 16  # frame numbers falling by more than this start a new run (a server restart)
_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF

__all__ = ["finalize_motion", "frame_runs", "motion_arrays", "start_finalize_motion", "write_motion"]


def finalize_motion(
    directory: str | os.PathLike[str],
    segments: Sequence[str | os.PathLike[str]] | None = None,
    *,
    scan: "MocapScan | None" = None,
) -> Path:
    """Decode ``packets.rec`` (of every recorder segment) into ``motion.npz`` (atomically) and return its path.

    ::

        finalize_motion(take / "mocap")                                   # finds segment-N itself
        finalize_motion(take / "mocap", segments=[take / "mocap"])        # segment 0 only

    ``segments``: the segment directories to decode, in take order; by default
    :func:`rig.store.layout.segment_dirs` of ``directory`` (``directory`` itself, then ``segment-N`` by N).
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
    odd = (d <= -REORDER_WINDOW) | (
        (d > 4 * REORDER_WINDOW) & (d > MAX_FRAME_RATE * (np.maximum(dt, 0.0) + JUMP_SLACK_S))
    )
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


def write_motion(directory: Path, out: dict[str, np.ndarray]) -> Path:
    with StreamingNpzWriter(directory / MOTION) as w:
        for key, value in out.items():
            w.add(key, value)
    return w.path


# ---------------------------------------------------------------------------- the one-pass path
#
# finalize reads packets.rec once (rig.store.record_scan.scan_records: every record located and
# CRC-checked without copying payloads), walks the frames in bulk (rig.natnet.frame_index.index_frames)
# and copies the bone and marker records straight from the mapped file into the arrays. A datagram
# the bulk walk does not vouch for goes through decode() one by one, so what is
# malformed, and why, is decided by the decoder alone. The same scan gives the mocap timing log.


def _description(sid: int, models) -> "SkeletonDescription | None":
    """The description of skeleton ``sid`` in any of the take's model definitions (``[(recv_ns, definitions)]``)."""
    for _, definitions in models:
        d = next((x for x in definitions.skeletons if x.id == sid), None)
        if d is not None:
            return d
    return None


def _phantom(directory, sid: int, frames: int) -> None:
    # Motive describes every skeleton it streams: one that no model definition of the take names is
    # a forged or corrupted frame's, not a performer (it would become one in motion.npz)
    log.warning(
        "%s: skeleton id %d is in %d frame(s) but in none of the take's model definitions: left out",
        directory,
        sid,
        frames,
    )


class _Decoded:
    """The frames of one segment that decode, in record order, and where their records are."""

    def __init__(self) -> None:
        self.rec: list[np.ndarray] = []  # record index
        self.fn: list[np.ndarray] = []
        self.fast: list[np.ndarray] = []  # bool
        self.row: list[np.ndarray] = []  # fast: index into self.index[...]; else into self.frames


def _decode_segment(directory: Path, seg: ScannedSegment, malformed: list) -> dict:
    """Decode one segment's frame datagrams: fast (bulk walk) where it vouches, decode() for the rest."""
    from rig.natnet.frame_index import index_frames

    where = seg.name + PACKETS
    mid = seg.message_id
    # not frames, not model definitions: decoded only to count the malformed ones
    for i in np.flatnonzero((mid != _FRAME) & (mid != _MODEL_DEF)).tolist():
        try:
            decode(seg.datagram(i), seg.versions[seg.version_index[i]])
        except NatNetDecodeError as exc:
            malformed.append((i, int(seg.offset[i]), where, "datagram", exc))
    frames = np.flatnonzero(mid == _FRAME)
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
    cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape, np.int64)
    rec = cat(recs, (0,))
    order = np.argsort(rec, kind="stable")
    return {
        "rec": rec[order],
        "frame_number": cat(fns, (0,))[order],
        "skeleton_count": cat(counts, (0,))[order],
        "skeleton_id": cat(sk_ids, (0, K))[order],
        "bones_at": cat(sk_at, (0, K))[order],
        "bone_count": cat(sk_n, (0, K))[order],
        "markers_at": cat(m_at, (0,))[order],
        "marker_count": cat(m_n, (0,))[order],
        "slow": cat(slow_i, (0,))[order],
        "slow_frames": [f for _, f in decoded_slow],
    }


def _finalize_scanned(directory: Path, scan: MocapScan) -> Path:
    """finalize_motion over a :class:`MocapScan`: the same motion.npz as the per-record path, in one pass."""
    t0 = time.perf_counter()
    out, note = motion_arrays(directory, scan)
    path = write_motion(directory, out)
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
        state["w"] = StreamingNpzWriter(directory / MOTION)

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
        out, note = motion_arrays(directory, scan, emit)
    except BaseException as exc:
        log.debug("%s: motion arrays failed (%s): writing aborted", directory, exc)
        executor.submit(lambda: state.get("w") and state["w"].abort())
        raise
    emit(out)
    opened.result()  # opening failed: raise it now, as writing at once would have
    names = [str(n) for n in out["performers"]]
    summary = {
        "performers": names,
        "frames": {n: int(len(out[f"{n}/frame_number"])) for n in names},
        "malformed": int(out["malformed"]),
    }
    return executor.submit(finish, note), summary


def _models_in_order(directory: Path, segs: list[ScannedSegment]) -> list[tuple[int, ModelDefinitions]]:
    """Model definitions in order of arrival, from every file (the same datagram may be in both of a segment's)."""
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
    return models


class _Frames:
    """Every decoded frame of the take, in arrival order: columns over the segments' parts."""

    def __init__(self, directory: Path, segs: list[ScannedSegment], models: list[tuple[int, ModelDefinitions]]):
        self.segs = segs
        self.malformed_offsets: list[int] = []
        self.malformed_files: list[str] = []
        parts = []
        for s_i, seg in enumerate(segs):
            bad: list = []
            part = _decode_segment(directory, seg, bad)
            for _i, offset, where, what, exc in sorted(bad, key=lambda b: b[0]):
                self.malformed_offsets.append(offset)
                self.malformed_files.append(where)
                log.warning("%s: malformed %s at byte %d of %s: %s", directory, what, offset, where, exc)
            part["seg"] = np.full(part["rec"].size, s_i, np.int64)
            parts.append(part)
        self.parts = parts
        self.segment_frames = [int(p["rec"].size) for p in parts]
        self.slots = max(p["skeleton_id"].shape[1] for p in parts) if parts else 0
        self.seg_of, self.fn = self.col("seg"), self.col("frame_number")
        empty = [np.zeros(0, np.int64)]
        self.recv = np.concatenate([segs[p["seg"][0]].recv_ns[p["rec"]] for p in parts if p["rec"].size] or empty)
        self.offset_of = np.concatenate([segs[p["seg"][0]].offset[p["rec"]] for p in parts if p["rec"].size] or empty)
        self.count = self.fn.size
        self._runs(directory)
        # Model definitions in force at each frame (the newest received at or before it; never going back).
        model_recv = np.array([r for r, _ in models], np.int64)
        newest = np.searchsorted(model_recv, self.recv, side="right") - 1
        self.model_at = np.maximum.accumulate(newest) if self.count else np.zeros(0, np.int64)
        # Frames the bulk walk left to decode(), by index into slow_frames (-1: read from the file).
        self.slow_frames = [f for p in parts for f in p["slow_frames"]]
        slow_of = self.col("slow")
        slow_base = np.cumsum([0] + [len(p["slow_frames"]) for p in parts])
        self.slow_global = np.where(slow_of >= 0, slow_of + slow_base[self.seg_of] if self.count else slow_of, -1)

    def col(self, name: str) -> np.ndarray:
        """One column of every part, concatenated (2-D columns padded to the most skeleton slots)."""
        arrays = [p[name] for p in self.parts]
        if arrays and arrays[0].ndim == 2:
            arrays = [np.pad(a, ((0, 0), (0, self.slots - a.shape[1]))) for a in arrays]
        if arrays:
            return np.concatenate(arrays)
        return np.zeros((0, self.slots) if name in ("skeleton_id", "bones_at", "bone_count") else 0, np.int64)

    def where(self, i: int) -> str:
        return self.segs[self.seg_of[i]].name + PACKETS

    def _runs(self, directory: Path) -> None:
        # Runs: frame numbers that start again, confirmed by the frames after them (a server restart); a lone
        # frame whose number contradicts the stream is out of sequence (forged with Motive's address): left out.
        self.runs, self.in_seq, starts = frame_runs(self.fn, self.recv)
        self.run = len(starts)
        for r, i in enumerate(starts, 1):
            log.info(
                "%s: frame number fell to %d at byte %d of %s: run %d (server restart)",
                directory,
                int(self.fn[i]),
                int(self.offset_of[i]),
                self.where(i),
                r,
            )
        self.outliers = np.flatnonzero(~self.in_seq)
        for i in self.outliers[:10].tolist():
            log.warning(
                "%s: frame %d at byte %d of %s is out of sequence (nothing continued it): left out",
                directory,
                int(self.fn[i]),
                int(self.offset_of[i]),
                self.where(i),
            )


class _SkeletonEntries:
    """Skeleton entries (frame, slot) of the frames in sequence, in frame order, then slot order."""

    def __init__(self, frames: _Frames):
        self.frames = frames
        sk_count = frames.col("skeleton_count")
        sk_id, sk_at, sk_n = frames.col("skeleton_id"), frames.col("bones_at"), frames.col("bone_count")
        e_frame, e_slot = [], []
        for k in range(frames.slots):
            f = np.flatnonzero((sk_count > k) & (frames.slow_global < 0))
            e_frame.append(f)
            e_slot.append(np.full(f.size, k, np.int64))
        e_sid = [sk_id[e_frame[k], k] for k in range(frames.slots)]
        e_at = [sk_at[e_frame[k], k] for k in range(frames.slots)]
        e_n = [sk_n[e_frame[k], k] for k in range(frames.slots)]
        self.slow_records: list[np.ndarray] = []
        for f in np.flatnonzero(frames.slow_global >= 0).tolist():
            frame = frames.slow_frames[frames.slow_global[f]]
            for k, sk in enumerate(frame.skeletons):
                e_frame.append(np.array([f])), e_slot.append(np.array([k])), e_sid.append(np.array([sk.id]))
                e_at.append(np.array([-1 - len(self.slow_records)])), e_n.append(np.array([len(sk.bones)]))
                self.slow_records.append(sk.bones.records)

        def cat(a):
            return np.concatenate(a).astype(np.int64) if a else np.zeros(0, np.int64)

        e_frame, e_slot, e_sid, e_at, e_n = cat(e_frame), cat(e_slot), cat(e_sid), cat(e_at), cat(e_n)
        eo = np.lexsort((e_slot, e_frame))
        eo = eo[frames.in_seq[e_frame[eo]]]  # the skeletons of frames out of sequence are left out with them
        self.frame, self.sid, self.at, self.bones = e_frame[eo], e_sid[eo], e_at[eo], e_n[eo]

    def bone_rows(self, entries: np.ndarray, B: int) -> np.ndarray:
        """The B bone records of each entry, as one flat RIGID_BODY_DTYPE array (entry by entry)."""
        if B == 0:
            return np.zeros(0, RIGID_BODY_DTYPE)
        out = np.empty((entries.size, B * RIGID_BODY_DTYPE.itemsize), np.uint8)
        at = self.at[entries]
        fast = at >= 0
        segs_of = self.frames.seg_of[self.frame[entries]]
        for s_i in np.unique(segs_of[fast]).tolist():
            sel = np.flatnonzero(fast & (segs_of == s_i))
            out[sel] = rows_at(self.frames.segs[s_i].buffer, at[sel], B * RIGID_BODY_DTYPE.itemsize)
        for j in np.flatnonzero(~fast).tolist():
            out[j] = np.frombuffer(self.slow_records[-1 - int(at[j])].tobytes(), np.uint8)
        return out.view(RIGID_BODY_DTYPE).reshape(-1)


def _description_in_force(frames: _Frames, entries: np.ndarray, sid: int, models) -> "SkeletonDescription | None":
    """The description of skeleton ``sid`` in the first model definitions in force at one of its frames."""
    for m in np.unique(frames.model_at[entries]).tolist():
        if m >= 0:
            d = next((x for x in models[m][1].skeletons if x.id == sid), None)
            if d is not None:
                return d
    return None


def _performer_arrays(
    directory: Path, sk: _SkeletonEntries, sid: int, models, names: list[str], out: dict[str, np.ndarray]
) -> None:
    """The arrays of one performer (skeleton ``sid``) into ``out``; a skeleton no definition names is left out."""
    frames = sk.frames
    entries = np.flatnonzero(sk.sid == sid)
    j0 = int(entries[0])
    first = sk.bone_rows(np.array([j0]), int(sk.bones[j0]))
    wire_ids = first["id"].copy()
    bone_ids = split_id(first["id"])[1].astype(np.int32)
    B = len(wire_ids)
    d = _description_in_force(frames, sk.frame[entries], sid, models)
    same = entries[sk.bones[entries] == B]
    if B == 0:
        np.zeros(0, RIGID_BODY_DTYPE).reshape(-1, B)  # raises, as the per-record path does
    match = np.ones(same.size, bool)
    for a in range(0, same.size, CHUNK_FRAMES):  # the ids only, a chunk at a time
        ids = sk.bone_rows(same[a : a + CHUNK_FRAMES], B)["id"].reshape(-1, B)
        match[a : a + CHUNK_FRAMES] = (ids == wire_ids).all(axis=1)
    mismatched = entries.size - int(np.count_nonzero(match))
    sel = same[match]
    kept = sk.frame[sel]
    d = d if d is not None else _description(sid, models)
    if d is None and models:
        _phantom(directory, sid, int(kept.size))
        return
    name = d.name if d is not None else f"skeleton{sid}"
    if name in names:
        name = f"{name}#{sid}"
    names.append(name)
    order = _unique_order(frames.runs[kept], frames.fn[kept])
    by_id = {b.id: b for b in d.bones} if d is not None else {}
    out[f"{name}/frame_number"] = frames.fn[kept][order]
    out[f"{name}/recv_ns"] = frames.recv[kept][order]
    out[f"{name}/run"] = frames.runs[kept][order]
    pick = sel[order]
    positions = out[f"{name}/positions"] = np.empty((pick.size, B, 3), np.float32)
    orientations = out[f"{name}/orientations"] = np.empty((pick.size, B, 4), np.float32)
    valid = out[f"{name}/valid"] = np.empty((pick.size, B), bool)
    for a in range(0, pick.size, CHUNK_FRAMES):  # straight from the file into the arrays, through a small buffer
        bones = sk.bone_rows(pick[a : a + CHUNK_FRAMES], B).reshape(-1, B)
        positions[a : a + CHUNK_FRAMES] = bones["position"]
        orientations[a : a + CHUNK_FRAMES] = bones["orientation"]
        valid[a : a + CHUNK_FRAMES] = (bones["params"] & RigidBodyParams.TRACKING_VALID) != 0
    out[f"{name}/skeleton_id"] = np.asarray(sid, np.int32)
    out[f"{name}/bone_ids"] = bone_ids.astype(np.int32)
    out[f"{name}/parent_ids"] = np.array(
        [by_id[b].parent_id if b in by_id else -1 for b in bone_ids.tolist()], np.int32
    )
    out[f"{name}/bone_names"] = np.array([by_id[b].name if b in by_id else "" for b in bone_ids.tolist()], dtype=str)
    if mismatched:
        log.warning("%s: %s: %d frames with a different bone list skipped", directory, name, mismatched)


def _marker_arrays(frames: _Frames, out: dict[str, np.ndarray]) -> None:
    """The labeled markers of every frame in sequence, ragged (``markers/offsets``), into ``out``."""
    order = np.flatnonzero(frames.in_seq)
    order = order[_unique_order(frames.runs[order], frames.fn[order])]
    counts = frames.col("marker_count")[order]
    m_at = frames.col("markers_at")[order]
    item = LABELED_MARKER_DTYPE.itemsize
    first = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
    total = int(first[-1])
    dtype = LABELED_MARKER_DTYPE
    columns = {c: np.empty((total,) + dtype[c].shape, dtype[c].base) for c in dtype.names}
    views = [memoryview(seg.buffer) if seg.buffer is not None else None for seg in frames.segs]
    order_l, at_l, nbytes_l = order.tolist(), m_at.tolist(), (counts * item).tolist()
    seg_of, slow_frames, slow_global = frames.seg_of, frames.slow_frames, frames.slow_global
    try:
        for a in range(
            0, order.size, CHUNK_FRAMES
        ):  # a chunk of frames' markers: copied together, then split into columns
            b = min(a + CHUNK_FRAMES, order.size)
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
    out["markers/frame_number"] = frames.fn[order]
    out["markers/recv_ns"] = frames.recv[order]
    out["markers/run"] = frames.runs[order]
    out["markers/offsets"] = first
    for column, dtype in (
        ("id", np.int32),
        ("position", np.float32),
        ("size", np.float32),
        ("params", np.int16),
        ("residual", np.float32),
    ):
        out[f"markers/{column}"] = np.ascontiguousarray(columns[column], dtype=dtype)


def _take_arrays(frames: _Frames, names: list[str], out: dict[str, np.ndarray]) -> None:
    """The take-wide keys of motion.npz: performers, malformed and out-of-sequence datagrams, segments."""
    segs, outliers = frames.segs, frames.outliers
    truncated = [-1 if seg.truncated_at is None else seg.truncated_at for seg in segs]
    out["performers"] = np.array(names, dtype=str)
    out["natnet_version"] = np.array(str(segs[0].base_version) if segs[0].base_version else "")
    out["malformed"] = np.asarray(len(frames.malformed_offsets), np.int64)
    out["malformed_offsets"] = np.asarray(frames.malformed_offsets, np.int64)
    out["malformed_files"] = np.array(frames.malformed_files, dtype=str)
    out["truncated_at"] = np.asarray(truncated[0], np.int64)
    out["runs"] = np.asarray(frames.run + 1 if frames.count else 0, np.int64)
    out["out_of_sequence"] = np.asarray(outliers.size, np.int64)
    out["out_of_sequence_offsets"] = frames.offset_of[outliers].astype(np.int64)
    out["out_of_sequence_files"] = np.array(
        [segs[k].name + PACKETS for k in frames.seg_of[outliers].tolist()], dtype=str
    )
    out["segments"] = np.array([seg.name.rstrip("/") or "." for seg in segs], dtype=str)
    out["segment_natnet_version"] = np.array(
        [str(seg.base_version) if seg.base_version else "" for seg in segs], dtype=str
    )
    out["segment_truncated_at"] = np.asarray(truncated, np.int64)
    out["segment_frames"] = np.asarray(frames.segment_frames, np.int64)


def motion_arrays(directory: Path, scan: MocapScan, emit=None) -> tuple[dict[str, np.ndarray], str]:
    """The arrays of motion.npz from a scan, and a line for the log; ``emit(out)`` is called when more are complete."""
    emit = emit or (lambda out: None)
    segs = scan.segments
    models = _models_in_order(directory, segs)
    frames = _Frames(directory, segs, models)
    skeletons = _SkeletonEntries(frames)
    out: dict[str, np.ndarray] = {}
    names: list[str] = []
    for sid in dict.fromkeys(skeletons.sid.tolist()):  # in order of first appearance
        _performer_arrays(directory, skeletons, sid, models, names, out)
        emit(out)
    _marker_arrays(frames, out)
    _take_arrays(frames, names, out)
    note = (
        f"{sum(len(seg) for seg in segs)} datagrams in {len(segs)} segment(s), {frames.count} frames, "
        f"{len(names)} performers, {len(frames.malformed_offsets)} malformed, {frames.outliers.size} out of sequence, "
        f"{frames.run + 1} runs"
    )
    return out, note
