"""Append-only, checksummed record files for raw datagrams and events (crash-safe).

A record file keeps every NatNet datagram (or pulse event, or audio block log entry)
verbatim with its receive time, as ARCHITECTURE principles 2 and 4 ask: it can be read back
after ``kill -9`` or power loss up to its last flushed record.

Use::

    from rig.store.records import RecordWriter, RecordReader, recover, read_index

    with RecordWriter(take / "mocap" / "packets.rec", "natnet", flush_interval=0.5) as w:
        w.append(datagram, recv_ns=time.perf_counter_ns(), wall_ns=time.time_ns())

    report = recover(path)              # after a crash: truncate a torn tail in place
    with RecordReader(path) as r:
        for rec in r:                   # Record(offset, recv_ns, wall_ns, payload)
            ...
        r.truncated_at, r.complete_records
    idx = read_index(path)              # numpy arrays: idx.offset, idx.length, idx.recv_ns, idx.wall_ns
    damage = scan_damage(path)          # which bytes are not valid records, how many records they held
    with scan_records(path) as scan:    # every record located, CRCs checked, the file kept mapped
        scan.offset, scan.length, scan.recv_ns, scan.buffer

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
    "RecordScan",
    "DamageScan",
    "DamagedRegion",
    "read_index",
    "recover",
    "scan_damage",
    "scan_records",
]

FILE_MAGIC = b"THRREC\r\n"
FORMAT_VERSION = 1
SYNC = b"\xa5RK\x5a"
MAX_PAYLOAD = 1 << 24  # 16 MiB; a NatNet datagram is < 64 KiB, so anything larger is a corrupt length

_FILE_HEADER = struct.Struct("<8sHH16sqI")
_RECORD_HEADER = struct.Struct("<4sIqqI")
FILE_HEADER_SIZE = _FILE_HEADER.size  # 40
RECORD_HEADER_SIZE = _RECORD_HEADER.size  # 28
_CRC_SPAN = RECORD_HEADER_SIZE - 4  # the CRC covers the header up to (not including) itself

_RECORD_DTYPE = np.dtype(
    [("sync", "<u4"), ("length", "<u4"), ("recv_ns", "<i8"), ("wall_ns", "<i8"), ("crc", "<u4")]
)
assert _RECORD_DTYPE.itemsize == RECORD_HEADER_SIZE
_SYNC_U32 = int.from_bytes(SYNC, "little")


class RecordFileError(Exception):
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
        sync, n, _recv, _wall, crc = _RECORD_HEADER.unpack_from(mm, off)
        if sync != SYNC:
            return f"bad sync word {sync!r} (expected {SYNC!r})", 0
        if n > MAX_PAYLOAD:
            return f"payload length {n} exceeds MAX_PAYLOAD ({MAX_PAYLOAD})", 0
        end = off + RECORD_HEADER_SIZE + n
        if end > size:
            return f"payload incomplete ({size - off - RECORD_HEADER_SIZE} of {n} bytes)", 0
        with memoryview(mm) as view:
            got = zlib.crc32(view[off + RECORD_HEADER_SIZE : end], zlib.crc32(view[off : off + _CRC_SPAN]))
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
        unpack = _RECORD_HEADER.unpack_from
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
                        if crc32(view[off + RECORD_HEADER_SIZE : end], crc32(view[off : off + _CRC_SPAN])) == crc:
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
                        self.path, off, size - off, problem, self.complete_records,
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


def _sync_candidates(buf: np.ndarray, start: int, chunk: int = 1 << 26) -> np.ndarray:
    """Offsets >= start where SYNC occurs, found with numpy in chunks (bounded memory)."""
    s = np.frombuffer(SYNC, np.uint8)
    out = []
    n = buf.size
    for a in range(start, n - 3, chunk):
        b = min(a + chunk + 3, n)
        seg = buf[a:b]
        idx = np.flatnonzero(seg[:-3] == s[0])
        for k in range(1, 4):
            idx = idx[seg[idx + k] == s[k]]
        out.append(idx + a)
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)


def _gather_headers(buf: np.ndarray, cand: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
    """The 28-byte record headers at ``cand``, as a structured array (gathered in chunks)."""
    out = np.empty(cand.size, _RECORD_DTYPE)
    cols = np.arange(RECORD_HEADER_SIZE)
    for a in range(0, cand.size, chunk):
        c = cand[a : a + chunk]
        out[a : a + c.size] = buf[c[:, None] + cols].view(_RECORD_DTYPE).ravel()
    return out


def _chained_prefix(
    mm: mmap.mmap, start: int, size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """The longest run of records from ``start`` that chain exactly, found with numpy; and where it ends."""
    buf = np.frombuffer(mm, np.uint8)
    try:
        cand = _sync_candidates(buf, start)
        cand = cand[cand + RECORD_HEADER_SIZE <= size]
        if not cand.size:
            empty = np.zeros(0, np.int64)
            return empty, empty, empty, empty, start
        heads = _gather_headers(buf, cand)
    finally:
        del buf  # release the buffer export before the caller closes the mmap
    lengths = heads["length"].astype(np.int64)
    ends = cand + RECORD_HEADER_SIZE + lengths
    # chained[i]: record i starts where the previous one ended (record 0 at `start`) and fits
    prev_end = np.concatenate(([start], ends[:-1]))
    chained = (cand == prev_end) & (ends <= size) & (lengths <= MAX_PAYLOAD)
    k = chained.size if chained.all() else int(np.argmin(chained))
    resume = int(ends[k - 1]) if k else start
    return cand[:k], lengths[:k], heads["recv_ns"][:k].astype(np.int64), heads["wall_ns"][:k].astype(np.int64), resume


def read_index(path: str | os.PathLike[str], *, verify_crc: bool = False, resync: bool = False) -> RecordIndex:
    """Offsets, payload lengths and times of all complete records, as int64 numpy arrays.

    Fast path: numpy finds every sync word in the memory-mapped file and gathers the headers;
    if they chain exactly (each record ends where the next begins) no sync word hides in a
    payload and the index is done without a Python-level loop over records. Whatever does not
    chain (a torn tail, corruption, a sync word inside a payload) is walked by the reader's
    loop from the last good record on, with the reader's rules (torn tail reported in
    ``truncated_at``; corruption raises :class:`RecordFileError`). The fast path checks
    structure only; ``verify_crc=True`` walks the whole file with the reader's loop instead,
    checking every CRC. Measured for 1 M records of 200 B (228 MB, page cache warm): fast path
    0.41 s, ``verify_crc=True`` 0.97 s, full ``RecordReader`` iteration with payloads 1.6 s.
    ``resync=True``: corruption is skipped (and logged) as :class:`RecordReader` does, so with
    ``verify_crc=True`` a bad record costs only itself (the index holds every valid record).
    """
    path = Path(path)
    with RecordReader(path, resync=resync) as reader:
        mm, size, start = reader._mm, reader.size, reader._start
        empty = np.zeros(0, np.int64)
        offsets, lengths, recv, wall, resume = empty, empty, empty, empty, start
        if not verify_crc:  # verify_crc: the reader's loop below checks every record's CRC
            offsets, lengths, recv, wall, resume = _chained_prefix(mm, start, size)
        tail = list(reader._iter_from(resume, with_payload=False)) if resume < size else []
        truncated_at = reader.truncated_at
    if tail:
        t = np.array([r[:4] for r in tail], dtype=np.int64)
        offsets = np.concatenate((offsets, t[:, 0]))
        lengths = np.concatenate((lengths, t[:, 1]))
        recv = np.concatenate((recv, t[:, 2]))
        wall = np.concatenate((wall, t[:, 3]))
    return RecordIndex(offsets, lengths, recv, wall, truncated_at)


class RecordScan:
    """Every record of a file located at once, the file kept mapped: :func:`scan_records`.

    ``offset``, ``length``, ``recv_ns``, ``wall_ns`` are int64 arrays (one entry a record, in
    file order, exactly the records :class:`RecordReader` yields); ``buffer`` is the whole file
    as a read-only uint8 array, so record ``i``'s payload is
    ``buffer[offset[i] + RECORD_HEADER_SIZE : offset[i] + RECORD_HEADER_SIZE + length[i]]``.
    ``truncated_at``, ``skipped_bytes``, ``skipped_regions``, ``complete_records``, ``kind``
    and ``created_utc_ns`` are as the reader reports them after a full iteration.
    """

    def __init__(self, reader: RecordReader, offset: np.ndarray, length: np.ndarray, recv_ns: np.ndarray,
                 wall_ns: np.ndarray) -> None:  # fmt: skip
        self.path = reader.path
        self.kind = reader.kind
        self.created_utc_ns = reader.created_utc_ns
        self.size = reader.size
        self.truncated_at = reader.truncated_at
        self.skipped_bytes = reader.skipped_bytes
        self.skipped_regions = list(reader.skipped_regions)
        self.complete_records = reader.complete_records
        self.offset, self.length, self.recv_ns, self.wall_ns = offset, length, recv_ns, wall_ns
        self._reader = reader
        self.buffer = np.frombuffer(reader._mm, np.uint8)

    def __len__(self) -> int:
        return len(self.offset)

    def damage(self) -> "DamageScan":
        """What :func:`scan_damage` says of this file (from this scan: its records are not read again)."""
        spans = list(self.skipped_regions)
        if self.truncated_at is not None:
            spans.append((self.truncated_at, self.size - self.truncated_at))
        return _damage_scan(self.path, self.kind, self.size, self.offset, spans, self._reader._mm)

    def payload(self, i: int) -> bytes:
        """Record ``i``'s payload (a copy)."""
        start = int(self.offset[i]) + RECORD_HEADER_SIZE
        return self._reader._mm[start : start + int(self.length[i])]

    def close(self) -> None:
        """Unmap the file; arrays still viewing ``buffer`` keep the mapping alive until they go."""
        self.buffer = None  # type: ignore[assignment]
        reader = self._reader
        try:
            for it in list(reader._active):
                it.close()
            reader._mm.close()
        except BufferError:  # a caller still holds a view: the mapping goes with it
            log.debug("%s: still viewed at close; left to the garbage collector", self.path)
        finally:
            reader._fh.close()

    def __enter__(self) -> RecordScan:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def scan_records(path: str | os.PathLike[str], *, resync: bool = False) -> RecordScan:
    """All records of a file, as :class:`RecordReader` reads them, in one pass without payload copies.

    ::

        with scan_records(take / "mocap" / "packets.rec", resync=True) as scan:
            payload_at = scan.offset + RECORD_HEADER_SIZE      # into scan.buffer

    The same rules and the same results as iterating a :class:`RecordReader` (every CRC
    checked; torn tail, resync and corruption handled and logged by the reader's own loop from
    the first defect on), for a fraction of the cost: no Record tuples, no payload copies.
    Raises :class:`RecordFileError` like the reader (an unreadable header; corruption without
    ``resync``).
    """
    reader = RecordReader(path, resync=resync)
    try:
        mm, size = reader._mm, reader.size
        unpack = _RECORD_HEADER.unpack_from
        crc32 = zlib.crc32
        offsets: list[int] = []
        append = offsets.append
        off = reader._start
        with memoryview(mm) as view:
            # The reader's fast path, without the generator: stops at the first defect.
            while off + RECORD_HEADER_SIZE <= size:
                sync, n, _recv, _wall, crc = unpack(mm, off)
                end = off + RECORD_HEADER_SIZE + n
                if sync != SYNC or n > MAX_PAYLOAD or end > size:
                    break
                if crc32(view[off + RECORD_HEADER_SIZE : end], crc32(view[off : off + _CRC_SPAN])) != crc:
                    break
                append(off)
                off = end
        reader.complete_records = len(offsets)
        tail: list[tuple] = []
        if off < size:  # a defect (or a torn header): the reader's loop takes over from here
            tail = [r[:1] for r in reader._iter_from(off, with_payload=False)]
            offsets.extend(t[0] for t in tail)
        off_a = np.asarray(offsets, np.int64)
        if off_a.size:
            buf = np.frombuffer(mm, np.uint8)
            heads = buf[off_a[:, None] + np.arange(RECORD_HEADER_SIZE)].view(_RECORD_DTYPE).ravel()
            del buf
            length = heads["length"].astype(np.int64)
            recv, wall = heads["recv_ns"].astype(np.int64), heads["wall_ns"].astype(np.int64)
        else:
            length = recv = wall = np.zeros(0, np.int64)
        return RecordScan(reader, off_a, length, recv, wall)
    except BaseException:
        reader.close()
        raise


@dataclass(frozen=True)
class DamagedRegion:
    """Bytes of a record file that do not read as valid records (see :func:`scan_damage`).

    ``offset``/``length``: the region, from the first byte of the first bad record to the
    next valid record (or the end of the file: ``at_end``). ``valid_before``: valid records
    before it. ``records``: how many records the region held, when their headers still chain
    from ``offset`` to exactly its end (a flipped payload or CRC bit: the header is intact);
    ``None`` when they do not (a flipped sync word or length field), and ``record_offsets``
    their header offsets when known.
    """

    offset: int
    length: int
    valid_before: int
    records: int | None
    record_offsets: tuple[int, ...]
    at_end: bool


@dataclass(frozen=True)
class DamageScan:
    """Every record of a file CRC-checked, with the regions that are not valid records."""

    path: Path
    kind: str
    size: int
    valid_records: int
    regions: tuple[DamagedRegion, ...]

    @property
    def intact(self) -> bool:
        return not self.regions


def _chained_records(mm: mmap.mmap, off: int, end: int, limit: int = 1 << 20) -> tuple[int, ...] | None:
    """Offsets of the record headers that chain from ``off`` to exactly ``end`` (structure only), or None."""
    out = []
    while off < end and len(out) < limit:
        if off + RECORD_HEADER_SIZE > end:
            return None
        sync, n, _recv, _wall, _crc = _RECORD_HEADER.unpack_from(mm, off)
        if sync != SYNC or n > MAX_PAYLOAD or off + RECORD_HEADER_SIZE + n > end:
            return None
        out.append(off)
        off += RECORD_HEADER_SIZE + n
    return tuple(out) if off == end and out else None


def scan_damage(path: str | os.PathLike[str]) -> DamageScan:
    """Read a record file with ``resync=True`` and say which regions are not valid records.

    Every valid record's CRC is checked (the reader's loop); the skipped regions and a defect
    running to the end of the file (what the reader calls a torn tail) become
    :class:`DamagedRegion` entries, each with the number of records it held when that can be
    told from the headers. Whether a region at the end is a torn tail (a writer that died) or
    damage to complete records is for the caller to decide, from what it knew of the file
    (e.g. the record count a take's manifest kept). Raises :class:`RecordFileError` when the
    file header is unreadable (nothing in the file can be trusted then).
    """
    path = Path(path)
    with RecordReader(path, resync=True) as reader:
        offsets = [r[0] for r in reader._iter_from(reader._start, with_payload=False)]
        spans = list(reader.skipped_regions)
        if reader.truncated_at is not None:
            spans.append((reader.truncated_at, reader.size - reader.truncated_at))
        return _damage_scan(path, reader.kind, reader.size, np.asarray(offsets, np.int64), spans, reader._mm)


def _damage_scan(path: Path, kind: str, size: int, valid: np.ndarray, spans: list[tuple[int, int]], mm: mmap.mmap) -> DamageScan:
    regions = []
    for off, length in spans:
        chain = _chained_records(mm, off, off + length)
        regions.append(DamagedRegion(off, length, int(np.searchsorted(valid, off)), None if chain is None else len(chain),
                                     chain or (), off + length == size))  # fmt: skip
    return DamageScan(path, kind, size, int(len(valid)), tuple(regions))
