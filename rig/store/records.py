"""Append-only, checksummed record files for raw datagrams and events (crash-safe).

A record file keeps every NatNet datagram (or pulse event, or audio block log entry)
verbatim with its receive time, as ARCHITECTURE principles 2 and 4 ask: it can be read back
after ``kill -9`` or power loss up to its last flushed record.

Use::

    from rig.store.records import RecordWriter, RecordReader, recover

    with RecordWriter(take / MOCAP_DIR / PACKETS, "natnet", flush_interval=0.5) as w:
        w.append(datagram, recv_ns=time.perf_counter_ns(), wall_ns=time.time_ns())

    report = recover(path)              # after a crash: truncate a torn tail in place
    with RecordReader(path) as r:
        for rec in r:                   # Record(offset, recv_ns, wall_ns, payload)
            ...
        r.truncated_at, r.complete_records

Bulk reads (an index, a one-pass CRC-checked scan, damage) are :mod:`rig.store.record_scan`'s.

On-disk format (all integers little-endian)::

    file header, 40 bytes
      0  8s   magic            b"THRREC\\r\\n"   (the CR LF catches text-mode mangling)
      8  u16  format version   1
     10  u16  header size      40 (records start here; lets later versions grow the header)
     12  16s  record kind      ASCII, NUL padded, e.g. b"natnet", b"pulse", b"audio-blocks"
     28  i64  created          UTC, ns since the Unix epoch
     36  u32  CRC32            zlib.crc32 of bytes 0..35
    record, 28-byte header + payload
      0  4s   sync word        b"\\xa5RK\\x5a"
      4  u32  payload length   bytes, at most MAX_PAYLOAD
      8  i64  recv_ns          host monotonic receive time (time.perf_counter_ns / monotonic_ns)
     16  i64  wall_ns          host wall-clock time (time.time_ns)
     24  u32  CRC32            zlib.crc32 of record bytes 0..23 followed by the payload
     28  ...  payload

Crash semantics: a defect (bad sync word, a length running past the end of the file, a bad
CRC) after which *no* valid record follows anywhere in the file is a **torn tail** (a writer
killed mid-record, or the zero-filled block a power loss can leave); reading ends cleanly
before it and reports ``truncated_at``. A defect followed by a valid record is **corruption**
and raises :class:`RecordFileError` (or, with ``resync=True``, is skipped up to the next
valid record and logged). So a corrupt length field can never make :func:`recover` drop
good records.
"""

from __future__ import annotations

import logging
import mmap
import os
import struct
import threading
import time
import weakref
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import numpy as np

from .errors import StoreError

log = logging.getLogger(__name__)

__all__ = [
    "FILE_MAGIC",
    "FORMAT_VERSION",
    "MAX_PAYLOAD",
    "SYNC",
    "FILE_HEADER_SIZE",
    "RECORD_HEADER_SIZE",
    "Record",
    "RecordFileError",
    "RecordIndex",
    "RecordReader",
    "RecordWriter",
    "RecoveryReport",
    "recover",
]

FILE_MAGIC = b"THRREC\r\n"
FORMAT_VERSION = 1
SYNC = b"\xa5RK\x5a"
MAX_PAYLOAD = 1 << 24  # 16 MiB; a NatNet datagram is < 64 KiB, so anything larger is a corrupt length

_FILE_HEADER = struct.Struct("<8sHH16sqI")
RECORD_HEADER = struct.Struct("<4sIqqI")
FILE_HEADER_SIZE = _FILE_HEADER.size  # 40
RECORD_HEADER_SIZE = RECORD_HEADER.size  # 28
CRC_SPAN = RECORD_HEADER_SIZE - 4  # the CRC covers the header up to (not including) itself

RECORD_DTYPE = np.dtype([("sync", "<u4"), ("length", "<u4"), ("recv_ns", "<i8"), ("wall_ns", "<i8"), ("crc", "<u4")])
assert RECORD_DTYPE.itemsize == RECORD_HEADER_SIZE
SYNC_U32 = int.from_bytes(SYNC, "little")


class RecordFileError(StoreError):
    """A record file is not readable as written: names the file, the byte offset and the defect."""

    def __init__(self, path: str | os.PathLike[str], offset: int, problem: str) -> None:
        self.path = Path(path)
        self.offset = offset
        self.problem = problem
        super().__init__(f"{self.path}: at byte offset {offset}: {problem}")


class Record(NamedTuple):
    """One record as read back: byte offset of its header, the two host times, the payload."""

    offset: int
    recv_ns: int
    wall_ns: int
    payload: bytes


class RecordIndex(NamedTuple):
    """Columns of a record file (see :func:`read_index`); ``offset`` is that of the record header."""

    offset: np.ndarray  # int64
    length: np.ndarray  # int64, payload bytes
    recv_ns: np.ndarray  # int64
    wall_ns: np.ndarray  # int64
    truncated_at: int | None  # start of a torn tail, or None


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` did to a file."""

    path: Path
    complete_records: int
    original_size: int
    new_size: int

    @property
    def bytes_dropped(self) -> int:
        return self.original_size - self.new_size

    @property
    def truncated(self) -> bool:
        return self.new_size != self.original_size


def _encode_kind(kind: str) -> bytes:
    if not isinstance(kind, str):
        raise TypeError(f"record kind must be str, not {type(kind).__name__}")
    try:
        raw = kind.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError(f"record kind {kind!r} must be ASCII") from None
    if not 1 <= len(raw) <= 16 or b"\0" in raw:
        raise ValueError(f"record kind {kind!r} must be 1 to 16 ASCII characters without NUL")
    return raw


class RecordWriter:
    """Appends records to a new file; thread-safe; flushed and fsync'ed every ``flush_interval`` s.

    The file is created exclusively (an existing file raises :class:`FileExistsError`, nothing
    is ever overwritten). The header is written and fsync'ed at once, so even an empty file
    reads back. A daemon thread flushes (``f.flush()`` + ``os.fsync``) at least every
    ``flush_interval`` seconds while there is unflushed data, so ``kill -9`` or power loss costs
    at most that much; :meth:`close` flushes the rest.

    ``append`` only copies into a buffer under a lock; the fsync runs outside the lock so a
    slow disk does not block the receiving thread.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        kind: str,
        *,
        flush_interval: float = 0.5,
        buffer_size: int = 1 << 20,
    ) -> None:
        if not flush_interval > 0:
            raise ValueError(f"flush_interval must be > 0 s, got {flush_interval!r}")
        kind_raw = _encode_kind(kind)
        self.path = Path(path)
        self.kind = kind
        self.flush_interval = float(flush_interval)
        self._lock = threading.Lock()
        self._fsync_lock = threading.Lock()
        self._closed = False
        self._dirty = False
        self._records = 0
        self._f = open(self.path, "xb", buffering=buffer_size)  # "x": FileExistsError, never overwrite
        try:
            created = time.time_ns()
            head = _FILE_HEADER.pack(FILE_MAGIC, FORMAT_VERSION, FILE_HEADER_SIZE, kind_raw, created, 0)
            head = head[:-4] + struct.pack("<I", zlib.crc32(head[:-4]))
            self._f.write(head)
            self._f.flush()
            os.fsync(self._f.fileno())
        except BaseException:
            self._f.close()
            raise
        self.created_utc_ns = created
        self._offset = FILE_HEADER_SIZE
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"flush:{self.path.name}", daemon=True)
        self._flusher.start()
        log.debug("record file %s created (kind %r, flush every %.3f s)", self.path, kind, self.flush_interval)

    @property
    def records_written(self) -> int:
        """Records appended so far (flushed or not)."""
        return self._records

    @property
    def bytes_written(self) -> int:
        """File size once everything appended so far is flushed."""
        return self._offset

    def append(self, payload: bytes | bytearray | memoryview, recv_ns: int, wall_ns: int) -> int:
        """Append one record; returns its byte offset. Raises ``ValueError`` once closed."""
        n = len(payload)
        if n > MAX_PAYLOAD:
            raise ValueError(f"payload of {n} bytes exceeds MAX_PAYLOAD ({MAX_PAYLOAD})")
        head = struct.pack("<4sIqq", SYNC, n, recv_ns, wall_ns)
        crc = zlib.crc32(payload, zlib.crc32(head))
        with self._lock:
            if self._closed:
                raise ValueError(f"record file {self.path} is closed")
            offset = self._offset
            self._f.write(head)
            self._f.write(struct.pack("<I", crc))
            self._f.write(payload)
            self._offset = offset + RECORD_HEADER_SIZE + n
            self._records += 1
            self._dirty = True
        return offset

    def flush(self) -> None:
        """Push buffered records to the OS (under the lock), then fsync them (outside it)."""
        with self._lock:
            if self._f.closed:
                return
            self._f.flush()
            self._dirty = False
            fd = self._f.fileno()
        with self._fsync_lock:
            try:
                os.fsync(fd)
            except OSError:
                if not self._closed:
                    raise

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval):
            if self._dirty:
                try:
                    self.flush()
                except Exception:  # the next append or close will raise it again, in the caller
                    log.exception("periodic flush of %s failed", self.path)

    def close(self) -> None:
        """Flush, fsync and close; idempotent."""
        if self._closed:
            return
        self._stop.set()
        self._flusher.join()
        with self._lock:
            self._closed = True
            try:
                self._f.flush()
                os.fsync(self._f.fileno())
            finally:
                self._f.close()
        log.debug("record file %s closed: %d records, %d bytes", self.path, self._records, self._offset)

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _check_file_header(path: Path, buf: mmap.mmap | bytes) -> tuple[str, int, int]:
    """Validate the file header; return (kind, created_utc_ns, records start offset)."""
    if len(buf) < FILE_HEADER_SIZE:
        raise RecordFileError(path, 0, f"file header incomplete ({len(buf)} of {FILE_HEADER_SIZE} bytes)")
    magic, version, hsize, kind, created, crc = _FILE_HEADER.unpack_from(buf, 0)
    if magic != FILE_MAGIC:
        raise RecordFileError(path, 0, f"not a record file (magic {magic!r}, expected {FILE_MAGIC!r})")
    if zlib.crc32(buf[: FILE_HEADER_SIZE - 4]) != crc:
        raise RecordFileError(path, 0, "file header CRC mismatch")
    if version != FORMAT_VERSION:
        raise RecordFileError(path, 8, f"unsupported format version {version} (this reader knows {FORMAT_VERSION})")
    if hsize < FILE_HEADER_SIZE or hsize > len(buf):
        raise RecordFileError(path, 10, f"bad header size {hsize}")
    return kind.rstrip(b"\0").decode("ascii", "replace"), created, hsize


class RecordReader:
    """Iterates the records of a file: ``Record(offset, recv_ns, wall_ns, payload)``.

    After iteration: ``complete_records`` (records yielded), ``truncated_at`` (byte offset of a
    torn tail, or ``None``), ``skipped_bytes`` and ``skipped_regions`` (only with ``resync=True``).
    Corruption followed by valid data raises :class:`RecordFileError`, unless ``resync=True``:
    then the reader scans for the next sync word that starts a record with a good CRC.

    The file is memory-mapped at open, so a file still being written is read as it was then.
    """

    def __init__(self, path: str | os.PathLike[str], *, resync: bool = False) -> None:
        self.path = Path(path)
        self.resync = resync
        self._fh = open(self.path, "rb")
        try:
            size = os.fstat(self._fh.fileno()).st_size
            if size == 0:
                raise RecordFileError(self.path, 0, "empty file (no file header)")
            self._mm = mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ)
            self.kind, self.created_utc_ns, self._start = _check_file_header(self.path, self._mm)
        except BaseException:
            self._fh.close()
            raise
        self.size = size
        self.complete_records = 0
        self.truncated_at: int | None = None
        self.skipped_bytes = 0
        self.skipped_regions: list[tuple[int, int]] = []  # (offset, length)
        self._active: weakref.WeakSet[Iterator[Record]] = weakref.WeakSet()

    # -- record parsing ------------------------------------------------------------------

    def _defect_at(self, off: int) -> tuple[str | None, int]:
        """(None, payload length) if a valid record starts at ``off``, else (what is wrong, 0)."""
        mm, size = self._mm, self.size
        if off + RECORD_HEADER_SIZE > size:
            return f"record header incomplete ({size - off} of {RECORD_HEADER_SIZE} bytes)", 0
        sync, n, _recv, _wall, crc = RECORD_HEADER.unpack_from(mm, off)
        if sync != SYNC:
            return f"bad sync word {sync!r} (expected {SYNC!r})", 0
        if n > MAX_PAYLOAD:
            return f"payload length {n} exceeds MAX_PAYLOAD ({MAX_PAYLOAD})", 0
        end = off + RECORD_HEADER_SIZE + n
        if end > size:
            return f"payload incomplete ({size - off - RECORD_HEADER_SIZE} of {n} bytes)", 0
        with memoryview(mm) as view:
            got = zlib.crc32(view[off + RECORD_HEADER_SIZE : end], zlib.crc32(view[off : off + CRC_SPAN]))
        if got != crc:
            return f"CRC mismatch (stored {crc:#010x}, computed {got:#010x}) over {n}-byte payload", 0
        return None, n

    def _next_valid(self, after: int) -> int | None:
        """Offset of the first valid record starting after byte ``after``, or None."""
        pos = after + 1
        while True:
            pos = self._mm.find(SYNC, pos)
            if pos < 0:
                return None
            if self._defect_at(pos)[0] is None:
                return pos
            pos += 1

    def _iter_from(self, off: int, with_payload: bool = True) -> Iterator[tuple[int, int, int, int, bytes]]:
        mm, size = self._mm, self.size
        unpack = RECORD_HEADER.unpack_from
        crc32 = zlib.crc32
        view = memoryview(mm)
        try:
            while off < size:
                # Fast path: everything checks out.
                if off + RECORD_HEADER_SIZE <= size:
                    sync, n, recv, wall, crc = unpack(mm, off)
                    end = off + RECORD_HEADER_SIZE + n
                    if sync == SYNC and n <= MAX_PAYLOAD and end <= size:
                        # slices only as temporaries: a named one would outlive an exception
                        # in a traceback and keep the mmap from closing
                        if crc32(view[off + RECORD_HEADER_SIZE : end], crc32(view[off : off + CRC_SPAN])) == crc:
                            self.complete_records += 1
                            yield off, n, recv, wall, (mm[off + RECORD_HEADER_SIZE : end] if with_payload else b"")
                            off = end
                            continue
                problem, _ = self._defect_at(off)
                nxt = self._next_valid(off)
                if nxt is None:
                    self.truncated_at = off
                    log.info(
                        "%s: torn tail at byte %d (%d bytes: %s) after %d complete records",
                        self.path,
                        off,
                        size - off,
                        problem,
                        self.complete_records,
                    )
                    return
                if not self.resync:
                    raise RecordFileError(
                        self.path, off, f"{problem}; a valid record follows at byte {nxt} (use resync=True to skip)"
                    )
                skipped = nxt - off
                self.skipped_bytes += skipped
                self.skipped_regions.append((off, skipped))
                log.warning("%s: skipped %d corrupt bytes at offset %d (%s)", self.path, skipped, off, problem)
                off = nxt
        finally:
            view.release()

    def __iter__(self) -> Iterator[Record]:
        it = self._records()
        self._active.add(it)
        return it

    def _records(self) -> Iterator[Record]:
        self.complete_records = 0
        self.truncated_at = None
        self.skipped_bytes = 0
        self.skipped_regions = []
        for off, _n, recv, wall, payload in self._iter_from(self._start):
            yield Record(off, recv, wall, payload)

    def close(self) -> None:
        """Close the file; also ends any iteration still in progress."""
        for it in list(self._active):
            it.close()  # runs its finally, which releases its view of the mmap
        self._mm.close()
        self._fh.close()

    def __enter__(self) -> RecordReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def recover(path: str | os.PathLike[str]) -> RecoveryReport:
    """Truncate a torn tail in place, keeping every complete record; idempotent.

    Raises :class:`RecordFileError` (and changes nothing) if the file is corrupt in the middle
    or its header is unreadable. Do not run it on a file a writer still has open.
    """
    path = Path(path)
    with RecordReader(path) as reader:
        for _ in reader._iter_from(reader._start, with_payload=False):
            pass
        size, cut, n = reader.size, reader.truncated_at, reader.complete_records
    if cut is None:
        log.info("%s: intact, %d records, %d bytes", path, n, size)
        return RecoveryReport(path, n, size, size)
    with open(path, "r+b") as f:
        f.truncate(cut)
        f.flush()
        os.fsync(f.fileno())
    log.warning("%s: truncated torn tail, %d bytes dropped at byte %d; %d records kept", path, size - cut, cut, n)
    return RecoveryReport(path, n, size, cut)
