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

A write error (a full disk, an I/O error) never stops the recorder and never costs what is
already on disk: the take stops writing there, both record files are closed (they read back up
to their last complete record; a torn tail is what :func:`rig.store.records.recover` trims),
streaming and status go on, :meth:`MocapRecorder.status` says ``state: "failed"`` with
``error: "<file>: [Errno 28] No space left on device"``, and :meth:`MocapRecorder.stop_take`
returns the summary with that ``error``::

    recorder.status()["state"], recorder.status()["error"]
    # ('failed', '/data/S01/T001/mocap/packets.rec: [Errno 28] No space left on device')
    recorder.stop_take()["error"]      # the same text; the recorder is idle again
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from rig.natnet.decode import HEADER
from rig.natnet.encode import encode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.frames import FrameOfData
from rig.natnet.messages import MessageId, ServerInfo
from rig.natnet.version import Version
from rig.store.atomic import write_json_atomic
from rig.store.records import RecordWriter
from rig.take import finalize_motion
from rig.store.layout import MODELDEF, MOTION, PACKETS, STREAM

log = logging.getLogger(__name__)

__all__ = [
    "MocapWriter",
    "MocapRecorder",
    "RecorderStats",
    "describe_write_error",
    "finalize_motion",
    "PACKETS",
    "MODELDEF",
    "STREAM",
    "MOTION",
]

RECORD_KIND = "natnet"
FLUSH_INTERVAL = 0.5  # s: principle 4 allows at most 1 s of loss
STATUS_INTERVAL = 0.25  # s: status at 4 Hz (the bus asks 2-5 Hz)
# Frame numbers that fall by more than this contradict the stream (a restart once the next
# frames confirm it: rig.natnet.sequence.FrameSequence); smaller steps back are datagrams the
# network reordered. Same rule as the client's.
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


def _named(exc: OSError, path: str | os.PathLike[str]) -> OSError:
    """``exc`` naming ``path`` (a buffered write's OSError carries no file name)."""
    if exc.filename is not None:
        return exc
    if exc.errno is None:
        return OSError(f"{path}: {exc}")
    return OSError(exc.errno, exc.strerror, str(path))


def describe_write_error(exc: BaseException) -> str:
    """``"<file>: [Errno 28] No space left on device"`` for an OSError that names its file."""
    if isinstance(exc, OSError) and exc.errno is not None and exc.filename is not None:
        return f"{exc.filename}: [Errno {exc.errno}] {exc.strerror}"
    return str(exc) if isinstance(exc, OSError) else f"{type(exc).__name__}: {exc}"


class MocapWriter:
    """The three raw files of a take's mocap directory; ``append`` every datagram.

    ``directory`` is created if needed; the record files are created exclusively (an existing
    take is never overwritten: :class:`FileExistsError`). Flushed and fsync'ed every
    ``flush_interval`` s by the record writers' own threads. Every :class:`OSError` raised by
    ``append``/``flush`` names the file it happened in (``exc.filename``).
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
        try:
            write_json_atomic(self.directory / STREAM, self._stream)
        except BaseException as exc:
            self._close_quietly()  # no flusher threads left behind by a take that never started
            if isinstance(exc, OSError):
                raise _named(exc, self.directory / STREAM) from exc
            raise
        self.written = 0
        self.frames = 0
        self.model_defs = 0

    def append(self, data: bytes, recv_ns: int, wall_ns: int, version: Version | None = None) -> int:
        """Write one received datagram; returns its byte offset in ``packets.rec``."""
        if version is not None and version != self.version:
            log.warning(
                "%s: stream version changed %s -> %s at record %d", self.directory, self.version, version, self.written
            )
            self.version = version
            self._stream["version_changes"].append([self.written, str(version)])
            if self._stream["natnet_version"] is None:
                self._stream["natnet_version"] = str(version)
            try:
                write_json_atomic(self.directory / STREAM, self._stream)
            except OSError as exc:
                raise _named(exc, self.directory / STREAM) from exc
        try:
            offset = self.packets.append(data, recv_ns, wall_ns)
        except OSError as exc:
            raise _named(exc, self.packets.path) from exc
        self.written += 1
        message_id = _message_id(data)
        if message_id == _FRAME:
            self.frames += 1
        elif message_id == _MODEL_DEF:
            self.append_model_definitions(data, recv_ns, wall_ns)
        return offset

    def append_model_definitions(self, data: bytes, recv_ns: int, wall_ns: int) -> None:
        """Write a MODEL_DEF datagram to ``modeldef.rec`` only (e.g. the ones current at start).

        Flushed (fsync'ed) at once: they are rare, and without them the take's skeletons have
        no names or bones, so they must not sit in a buffer while the packets fill the disk.
        """
        try:
            self.modeldef.append(data, recv_ns, wall_ns)
            self.modeldef.flush()
        except OSError as exc:
            raise _named(exc, self.modeldef.path) from exc
        self.model_defs += 1

    def flush(self) -> None:
        """Push both files to disk (fsync); an OSError names the file that failed."""
        for writer in (self.packets, self.modeldef):
            try:
                writer.flush()
            except OSError as exc:
                raise _named(exc, writer.path) from exc

    def close(self) -> None:
        """Flush, fsync and close both record files; idempotent. An OSError names its file.

        Both files are closed even when the first one fails.
        """
        first: OSError | None = None
        for writer in (self.packets, self.modeldef):
            try:
                writer.close()
            except OSError as exc:
                first = first or _named(exc, writer.path)
        if first is not None:
            raise first

    def _close_quietly(self) -> None:
        for writer in (self.packets, self.modeldef):
            try:
                writer.close()
            except OSError as exc:
                log.debug("closing %s: %s", writer.path, exc)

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

    While recording, the thread also flushes the writer every ``flush_interval`` s itself: the
    record writers' own flusher threads can only log a failed flush, so without this a full
    disk would show only once a 1 MiB write buffer had filled (seconds of mocap, minutes of
    anything slower). A failure is handled as the module docstring says.
    """

    def __init__(
        self,
        client,
        *,
        on_status: Callable[[dict], None] | None = None,
        flush_interval: float = FLUSH_INTERVAL,
        on_datagram: Callable[[Any], None] | None = None,
    ):
        self.client = client
        self.on_status = on_status
        self.on_datagram = on_datagram  # every datagram, before it is written (rig.lsl's outlets: must not block)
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
        self._last_flush_at = 0.0
        self._summary: dict | None = None
        self._failure: str | None = None  # why the open take stopped writing ("<file>: [Errno ..] ...")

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
            writer = MocapWriter(
                directory,
                server_info=client.server_info,
                version=client.version,
                server=getattr(client, "server", None),
                flush_interval=self.flush_interval,
            )
            current = self._last_model_def
            if current is None and client.model_definitions is not None and client.version is not None:
                # Not seen raw yet (the client had them before we consumed): re-encode, marked by its time.
                now = time.perf_counter_ns()
                current = (encode(client.model_definitions, client.version), now, time.time_ns())
                log.info("no raw model definitions seen yet; writing the client's, re-encoded")
            try:
                if current is not None:
                    writer.append_model_definitions(*current)
                else:
                    log.warning("%s: no model definitions known at take start", writer.directory)
            except BaseException:
                writer._close_quietly()  # the take never started: stay idle and healthy
                raise
            s = client.stats
            self._client_at_start = {
                "datagrams": s.datagrams,
                "frames": s.frames,
                "dropped_frames": s.dropped_frames,
                "malformed": s.malformed,
                "queue_overflows": s.queue_overflows,
                "foreign": s.foreign,
                "out_of_sequence": s.out_of_sequence,
            }
            self.stats.written = self.stats.written_frames = 0
            self.stats.takes += 1
            self._take_stop_ns = None
            self._summary = None
            self._failure = None
            self._stopped.clear()
            self._take_start_ns = time.perf_counter_ns()
            self._last_flush_at = time.monotonic()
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
        ``client_malformed``, ``client_queue_overflows``: non-zero means the recorder lost data;
        ``client_foreign``: datagrams from anyone but the server, dropped;
        ``client_out_of_sequence``: frames whose numbers contradicted the stream and that
        nothing confirmed, e.g. forged with Motive's own address: written raw, not counted),
        and ``error``: ``None``, or why writing stopped early (``"<file>: [Errno 28] ..."``;
        the files hold everything up to there). A write error is reported, never raised.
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
        try:
            writer.close()  # a no-op after a write failure (closed then)
        except OSError as exc:
            if self._failure is None:
                self._failure = describe_write_error(exc)
                log.error("mocap take in %s: closing failed: %s", writer.directory, self._failure)
        s, a = self.client.stats, self._client_at_start
        self._summary = {
            "directory": str(writer.directory),
            "written": writer.written,
            "frames": writer.frames,
            "model_defs": writer.model_defs,
            "client_frames": s.frames - a["frames"],
            "client_dropped_frames": s.dropped_frames - a["dropped_frames"],
            "client_malformed": s.malformed - a["malformed"],
            "client_foreign": s.foreign - a["foreign"],  # datagrams from anyone but the server: dropped, not written
            "client_queue_overflows": s.queue_overflows - a["queue_overflows"],
            # frames from the server's address whose numbers contradicted the stream (forged): written, not counted
            "client_out_of_sequence": s.out_of_sequence - a["out_of_sequence"],
            "start_recv_ns": self._take_start_ns,
            "stop_recv_ns": self._take_stop_ns,
            "error": self._failure,
        }
        self._failure = None
        log.info("mocap take stopped: %s", self._summary)
        self._stopped.set()

    def _fail(self, writer: MocapWriter, exc: BaseException) -> None:
        """Stop writing the open take after ``exc`` (under the lock); streaming goes on."""
        if self._failure is not None:
            return
        self._failure = describe_write_error(exc)
        log.error(
            "mocap take in %s: writing failed: %s; the take stops writing here (after %d datagrams), streaming goes on",
            writer.directory,
            self._failure,
            writer.written,
        )
        writer._close_quietly()  # closed now, so everything written reads back whatever happens next

    def _flush_check(self, now: float) -> None:
        if self._writer is None or self._failure is not None or now - self._last_flush_at < self.flush_interval:
            return
        self._last_flush_at = now
        with self._lock:
            writer = self._writer
            if writer is None or self._failure is not None:
                return
            try:
                writer.flush()
            except OSError as exc:
                self._fail(writer, exc)

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        client = self.client
        while not self._closing.is_set():
            for packet in client.datagrams(timeout=0.1):
                try:
                    self._on_datagram(packet)
                except Exception as exc:  # a bug here must not end streaming: fail the take, go on
                    log.exception("mocap recorder: datagram handling failed")
                    with self._lock:
                        if self._writer is not None:
                            self._fail(self._writer, exc)
                if self._closing.is_set():
                    break
                now = time.monotonic()
                self._flush_check(now)
                if now - self._last_status_at >= STATUS_INTERVAL:
                    self._publish(now)
            # The queue ran dry: everything received before a pending stop is written.
            if self._take_stop_ns is not None and self._writer is not None:
                with self._lock:
                    self._finish_take()
            now = time.monotonic()
            self._flush_check(now)
            self._publish(now)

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
        if self.on_datagram is not None:
            try:
                self.on_datagram(packet)
            except Exception:  # a live outlet must never cost the recording
                log.exception("mocap recorder: the datagram listener failed")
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
            if self._failure is not None:
                return
            try:
                writer.append(data, packet.recv_ns, packet.wall_ns, packet.version)
            except OSError as exc:
                self._fail(writer, exc)
                return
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
        """A snapshot for monitoring: fps, dropped, malformed, latency, newest frame, counters.

        ``state`` is ``idle``, ``recording`` or ``failed`` (a take is open but writing stopped
        on ``error``); ``motive_recording`` is the newest frame's "Motive is recording" flag
        (:attr:`rig.natnet.frames.FrameOfData.recording`), ``None`` before the first frame and
        for streams without the suffix ``params`` field (NatNet < 2.6).
        """
        c = self.client.stats
        failure = self._failure
        out: dict[str, Any] = {
            "state": "failed" if failure is not None else ("recording" if self._writer is not None else "idle"),
            "error": failure,
            "fps": round(c.fps, 3),
            "dropped": c.dropped_frames,
            "malformed": c.malformed,
            "foreign": c.foreign,
            "out_of_sequence": c.out_of_sequence,
            "queue_overflows": c.queue_overflows,
            "restarts": c.restarts,
            "datagrams": self.stats.datagrams,
            "frames": self.stats.frames,
            "written": self.stats.written,
            "frame_number": None,
            "server_latency_ms": None,
            "latency_ms": None,
            "performers": None,
            "motive_recording": None,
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
        # No suffix params (NatNet < 2.6): the stream does not say, so neither do we.
        out["motive_recording"] = None if frame.params is None else frame.recording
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
