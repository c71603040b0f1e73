"""The mocap recorder: every NatNet datagram to disk, raw, and the motion decoded at finalize.

::

    from rig.natnet.client import NatNetClient
    from rig.recorders.mocap import MocapRecorder, finalize_motion

    with NatNetClient("10.0.0.5", local="10.0.0.9") as client:
        recorder = MocapRecorder(client, on_status=print).start()   # streams while idle
        recorder.start_take(take / "mocap")                          # now it writes
        ...
        summary = recorder.stop_take()      # {"written": ..., "frames": ..., ...}
        recorder.close()
    finalize_motion(take / "mocap")         # -> take/mocap/motion.npz (re-runnable)

What lands in the take directory (ARCHITECTURE "The take on disk", principle 2 "Record raw,
decode later"):

``packets.rec``
    Every datagram the client received while recording, verbatim, in arrival order, as a
    :class:`rig.store.records.RecordWriter` file of kind ``"natnet"`` with the client's
    ``recv_ns`` (host monotonic) and ``wall_ns`` (kernel arrival time, UTC). Malformed
    datagrams are kept too: a decoder fix may read them later.
``modeldef.rec``
    The model definitions as received (raw MODEL_DEF datagrams): first the ones current
    when the take started (with their original receive times, so a take always has them),
    then every MODEL_DEF that arrives during the take.
``stream.json``
    Written (atomically, fsync'ed) at start: the server info, the NatNet version the stream
    decodes with, the server clock frequency. If the stream's version changes during the take
    (a bitstream switch, a server restart) it is rewritten with ``version_changes``:
    ``[[first_record_index, "x.y"], ...]``.
``motion.npz``
    Written by :func:`finalize_motion` from the three files above, nothing else.

Which datagrams belong to the take is decided by their receive time, not by when the recorder
thread got to them: those received at or after :meth:`MocapRecorder.start_take` and before
:meth:`MocapRecorder.stop_take` are written, so a backlog in the client's lossless queue never
loses or adds a datagram. The recorder never decodes frames on the hot path (only the newest
one, on demand, for status), so its cost per frame is an append into a buffered file.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from rig.natnet.decode import HEADER, decode
from rig.natnet.encode import encode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.messages import FrameOfData, MessageId, ModelDefinitions, ServerInfo
from rig.natnet.version import Version
from rig.store.records import RecordFileError, RecordReader, RecordWriter

log = logging.getLogger(__name__)

__all__ = ["MocapWriter", "MocapRecorder", "RecorderStats", "finalize_motion", "PACKETS", "MODELDEF", "STREAM", "MOTION"]

PACKETS = "packets.rec"
MODELDEF = "modeldef.rec"
STREAM = "stream.json"
MOTION = "motion.npz"
RECORD_KIND = "natnet"
FLUSH_INTERVAL = 0.5  # s: principle 4 allows at most 1 s of loss
STATUS_INTERVAL = 0.25  # s: status at 4 Hz (the bus asks 2-5 Hz)
# Frame numbers that fall by more than this start a new run (the server restarted);
# smaller steps back are datagrams the network reordered. Same rule as the client's.
REORDER_WINDOW = 16

_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF


def _message_id(data: bytes) -> int:
    return HEADER.unpack_from(data)[0] if len(data) >= 4 else -1


def _server_info_dict(info: ServerInfo | None) -> dict[str, Any] | None:
    if info is None:
        return None
    return {
        "app_name": info.app_name,
        "app_version": str(info.app_version),
        "natnet_version": str(info.natnet_version),
        "clock_frequency": info.clock_frequency,
        "data_port": info.data_port,
        "multicast": info.multicast,
        "multicast_group": info.multicast_group,
    }


def _write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class MocapWriter:
    """The three raw files of a take's mocap directory; ``append`` every datagram.

    ``directory`` is created if needed; the record files are created exclusively (an existing
    take is never overwritten: :class:`FileExistsError`). Flushed and fsync'ed every
    ``flush_interval`` s by the record writers' own threads.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        server_info: ServerInfo | None = None,
        version: Version | None = None,
        server: str | None = None,
        flush_interval: float = FLUSH_INTERVAL,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.version = version if version is not None else (server_info.natnet_version if server_info else None)
        self._stream = {
            "format": 1,
            "natnet_version": str(self.version) if self.version is not None else None,
            "clock_frequency": server_info.clock_frequency if server_info else None,
            "server": server,
            "server_info": _server_info_dict(server_info),
            "started_utc_ns": time.time_ns(),
            "started_recv_ns": time.perf_counter_ns(),
            "version_changes": [],
        }
        self.packets = RecordWriter(self.directory / PACKETS, RECORD_KIND, flush_interval=flush_interval)
        try:
            self.modeldef = RecordWriter(self.directory / MODELDEF, RECORD_KIND, flush_interval=flush_interval)
        except BaseException:
            self.packets.close()
            raise
        _write_json_atomic(self.directory / STREAM, self._stream)
        self.written = 0
        self.frames = 0
        self.model_defs = 0

    def append(self, data: bytes, recv_ns: int, wall_ns: int, version: Version | None = None) -> int:
        """Write one received datagram; returns its byte offset in ``packets.rec``."""
        if version is not None and version != self.version:
            log.warning("%s: stream version changed %s -> %s at record %d", self.directory, self.version, version, self.written)
            self.version = version
            self._stream["version_changes"].append([self.written, str(version)])
            if self._stream["natnet_version"] is None:
                self._stream["natnet_version"] = str(version)
            _write_json_atomic(self.directory / STREAM, self._stream)
        offset = self.packets.append(data, recv_ns, wall_ns)
        self.written += 1
        message_id = _message_id(data)
        if message_id == _FRAME:
            self.frames += 1
        elif message_id == _MODEL_DEF:
            self.append_model_definitions(data, recv_ns, wall_ns)
        return offset

    def append_model_definitions(self, data: bytes, recv_ns: int, wall_ns: int) -> None:
        """Write a MODEL_DEF datagram to ``modeldef.rec`` only (e.g. the ones current at start)."""
        self.modeldef.append(data, recv_ns, wall_ns)
        self.model_defs += 1

    def flush(self) -> None:
        self.packets.flush()
        self.modeldef.flush()

    def close(self) -> None:
        """Flush, fsync and close both record files; idempotent."""
        try:
            self.packets.close()
        finally:
            self.modeldef.close()

    def __enter__(self) -> "MocapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RecorderStats:
    """What the recorder saw (all the time) and wrote (inside takes)."""

    datagrams: int = 0  # consumed from the client, idle or recording
    frames: int = 0
    model_defs: int = 0
    written: int = 0  # datagrams written in the current (or last) take
    written_frames: int = 0
    takes: int = 0
    last_frame_number: int | None = None
    errors: list[str] = field(default_factory=list)


class MocapRecorder:
    """A thread that consumes ``client.datagrams()``: streams while idle, writes inside takes.

    ``on_status(dict)`` is called from the recorder thread every :data:`STATUS_INTERVAL` s
    with :meth:`status`; it must return quickly (publish on the bus, nothing more).
    """

    def __init__(self, client, *, on_status: Callable[[dict], None] | None = None, flush_interval: float = FLUSH_INTERVAL):
        self.client = client
        self.on_status = on_status
        self.flush_interval = flush_interval
        self.stats = RecorderStats()
        self._lock = threading.Lock()
        self._writer: MocapWriter | None = None
        self._take_start_ns = 0
        self._take_stop_ns: int | None = None
        self._stopped = threading.Event()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_model_def: tuple[bytes, int, int] | None = None  # raw, recv_ns, wall_ns
        self._latest_frame = None  # the newest frame Datagram
        self._client_at_start: dict[str, int] = {}
        self._last_status_at = 0.0
        self._summary: dict | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "MocapRecorder":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="mocap-recorder", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Stop a take still running (cleanly), then the thread."""
        if self._writer is not None:
            self.stop_take()
        self._closing.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def __enter__(self) -> "MocapRecorder":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def recording(self) -> bool:
        return self._writer is not None

    # ------------------------------------------------------------------ takes

    def start_take(self, directory: str | os.PathLike[str]) -> Path:
        """Write from now on into ``directory`` (see the module docstring); returns it."""
        if self._thread is None:
            self.start()
        with self._lock:
            if self._writer is not None:
                raise RuntimeError(f"a take is already recording into {self._writer.directory}")
            client = self.client
            writer = MocapWriter(directory, server_info=client.server_info, version=client.version,
                                 server=getattr(client, "server", None), flush_interval=self.flush_interval)  # fmt: skip
            current = self._last_model_def
            if current is None and client.model_definitions is not None and client.version is not None:
                # Not seen raw yet (the client had them before we consumed): re-encode, marked by its time.
                now = time.perf_counter_ns()
                current = (encode(client.model_definitions, client.version), now, time.time_ns())
                log.info("no raw model definitions seen yet; writing the client's, re-encoded")
            if current is not None:
                writer.append_model_definitions(*current)
            else:
                log.warning("%s: no model definitions known at take start", writer.directory)
            s = client.stats
            self._client_at_start = {"datagrams": s.datagrams, "frames": s.frames, "dropped_frames": s.dropped_frames,
                                     "malformed": s.malformed, "queue_overflows": s.queue_overflows}  # fmt: skip
            self.stats.written = self.stats.written_frames = 0
            self.stats.takes += 1
            self._take_stop_ns = None
            self._summary = None
            self._stopped.clear()
            self._take_start_ns = time.perf_counter_ns()
            self._writer = writer
        try:  # Motive answers with the current definitions: they land in the take as received
            client.request_model_definitions()
        except Exception:
            log.exception("could not ask for model definitions")
        log.info("mocap take started in %s", writer.directory)
        return writer.directory

    def stop_take(self, timeout: float = 5.0) -> dict:
        """Stop writing; every datagram received before now is on disk when this returns.

        Returns a summary: ``written`` (datagrams), ``frames``, ``model_defs`` and the
        client's counter deltas over the take (``client_frames``, ``client_dropped_frames``,
        ``client_malformed``, ``client_queue_overflows``: non-zero means the recorder lost data).
        """
        with self._lock:
            if self._writer is None:
                raise RuntimeError("no take is recording")
            self._take_stop_ns = time.perf_counter_ns()
        # The recorder thread closes the writer once it has seen past the stop time (or the
        # queue ran dry): the backlog received before the stop still goes to disk.
        if not self._stopped.wait(timeout):
            log.error("recorder thread did not finish the take within %.1f s; closing it here", timeout)
            with self._lock:
                self._finish_take()
        return dict(self._summary or {})

    def _finish_take(self) -> None:
        """Close the writer (under the lock)."""
        writer = self._writer
        if writer is None:
            return
        self._writer = None
        writer.close()
        s, a = self.client.stats, self._client_at_start
        self._summary = {
            "directory": str(writer.directory),
            "written": writer.written,
            "frames": writer.frames,
            "model_defs": writer.model_defs,
            "client_frames": s.frames - a["frames"],
            "client_dropped_frames": s.dropped_frames - a["dropped_frames"],
            "client_malformed": s.malformed - a["malformed"],
            "client_queue_overflows": s.queue_overflows - a["queue_overflows"],
            "start_recv_ns": self._take_start_ns,
            "stop_recv_ns": self._take_stop_ns,
        }
        log.info("mocap take stopped: %s", self._summary)
        self._stopped.set()

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        client = self.client
        while not self._closing.is_set():
            for packet in client.datagrams(timeout=0.1):
                self._on_datagram(packet)
                if self._closing.is_set():
                    break
                now = time.monotonic()
                if now - self._last_status_at >= STATUS_INTERVAL:
                    self._publish(now)
            # The queue ran dry: everything received before a pending stop is written.
            if self._take_stop_ns is not None and self._writer is not None:
                with self._lock:
                    self._finish_take()
            self._publish(time.monotonic())

    def _on_datagram(self, packet) -> None:
        data = packet.data
        message_id = _message_id(data)
        st = self.stats
        st.datagrams += 1
        if message_id == _FRAME:
            st.frames += 1
            self._latest_frame = packet
        elif message_id == _MODEL_DEF:
            st.model_defs += 1
            self._last_model_def = (data, packet.recv_ns, packet.wall_ns)
        writer = self._writer
        if writer is None or packet.recv_ns < self._take_start_ns:
            return
        with self._lock:
            writer = self._writer
            if writer is None:
                return
            stop = self._take_stop_ns
            if stop is not None and packet.recv_ns >= stop:
                self._finish_take()
                return
            writer.append(data, packet.recv_ns, packet.wall_ns, packet.version)
            st.written = writer.written
            st.written_frames = writer.frames

    def _publish(self, now: float) -> None:
        if self.on_status is None or now - self._last_status_at < STATUS_INTERVAL:
            return
        self._last_status_at = now
        try:
            self.on_status(self.status())
        except Exception:
            log.exception("status callback failed")

    # ------------------------------------------------------------------ status

    def status(self) -> dict:
        """A snapshot for monitoring: fps, dropped, malformed, latency, newest frame, counters."""
        c = self.client.stats
        out: dict[str, Any] = {
            "state": "recording" if self._writer is not None else "idle",
            "fps": round(c.fps, 3),
            "dropped": c.dropped_frames,
            "malformed": c.malformed,
            "queue_overflows": c.queue_overflows,
            "restarts": c.restarts,
            "datagrams": self.stats.datagrams,
            "frames": self.stats.frames,
            "written": self.stats.written,
            "frame_number": None,
            "server_latency_ms": None,
            "latency_ms": None,
            "performers": None,
        }
        packet = self._latest_frame
        if packet is None:
            return out
        try:
            frame: FrameOfData = packet.decode()
        except NatNetDecodeError:
            return out
        out["frame_number"] = frame.frame_number
        out["performers"] = len(frame.skeletons)
        info = self.client.server_info
        freq = info.clock_frequency if info else None
        if freq and frame.transmit_ticks and frame.mid_exposure_ticks:
            out["server_latency_ms"] = (frame.transmit_ticks - frame.mid_exposure_ticks) / freq * 1e3
        clock = self.client.clock
        if clock is not None and clock.estimate() is not None and frame.mid_exposure_ticks:
            out["latency_ms"] = (packet.recv_ns - clock.to_local_ns(frame.mid_exposure_ticks)) / 1e6
        elif frame.latency is not None:
            out["latency_ms"] = float(frame.latency) * 1e3
        return out


# ---------------------------------------------------------------------------------- finalize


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
        self.positions: list[np.ndarray] = []
        self.orientations: list[np.ndarray] = []
        self.valid: list[np.ndarray] = []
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
            if p.description is None and current is not None:
                p.description = next((d for d in current.skeletons if d.id == sk.id), None)
            if len(bones) != len(p.bone_ids) or not np.array_equal(bones.bone_id, p.bone_ids):
                p.mismatched += 1
                continue
            p.frame_number.append(number)
            p.recv_ns.append(rec.recv_ns)
            p.run.append(run)
            p.positions.append(bones.position.copy())
            p.orientations.append(bones.orientation.copy())
            p.valid.append(bones.tracking_valid)
        m_fn.append(number)
        m_recv.append(rec.recv_ns)
        m_run.append(run)
        m_records.append(frame.labeled_markers.records.copy())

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
        out[f"{name}/positions"] = (np.stack(p.positions) if p.positions else np.zeros((0, B, 3))).astype(np.float32)[order]
        out[f"{name}/orientations"] = (np.stack(p.orientations) if p.orientations else np.zeros((0, B, 4))).astype(np.float32)[order]
        out[f"{name}/valid"] = (np.stack(p.valid) if p.valid else np.zeros((0, B), bool)).astype(bool)[order]
        out[f"{name}/skeleton_id"] = np.asarray(sid, np.int32)
        out[f"{name}/bone_ids"] = p.bone_ids.astype(np.int32)
        out[f"{name}/parent_ids"] = np.array([by_id[b].parent_id if b in by_id else -1 for b in p.bone_ids.tolist()], np.int32)
        out[f"{name}/bone_names"] = np.array([by_id[b].name if b in by_id else "" for b in p.bone_ids.tolist()], dtype=str)
        if p.mismatched:
            log.warning("%s: %s: %d frames with a different bone list skipped", directory, name, p.mismatched)

    order = _unique_order(np.asarray(m_run, np.int64), np.asarray(m_fn, np.int64))
    kept = [m_records[i] for i in order.tolist()]
    counts = np.array([len(r) for r in kept], np.int64)
    markers = np.concatenate(kept) if kept else np.zeros(0, dtype=FrameOfData().labeled_markers.records.dtype)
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


def _unique_order(run: np.ndarray, frame_number: np.ndarray) -> np.ndarray:
    """Indices sorting by (run, frame number), the first arrival of each duplicate kept."""
    if run.size == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((np.arange(run.size), frame_number, run))
    r, f = run[order], frame_number[order]
    keep = np.ones(order.size, bool)
    keep[1:] = (r[1:] != r[:-1]) | (f[1:] != f[:-1])
    return order[keep]
