"""Reading a record file in bulk: an index of its records, a CRC-checked scan, and where it is damaged.

The format is :mod:`rig.store.records`'s. :func:`read_index` locates every record of a file
(following the chain of lengths, resynchronising on the sync word after damage);
:func:`scan_records` locates and CRC-checks them in one pass over the mapped file without
copying payloads; :func:`scan_damage` says which regions did not read back, and how many
records they held::

    with scan_records(path) as scan:
        scan.recv_ns, scan.offset, scan.length            # one entry per valid record
    scan_damage(path).regions                             # [DamagedRegion(offset, length, records, at_end), ...]
"""

from __future__ import annotations

import logging
import mmap
import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .records import (
    CRC_SPAN,
    MAX_PAYLOAD,
    RECORD_DTYPE,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    SYNC,
    RecordIndex,
    RecordReader,
)

__all__ = ["DamageScan", "DamagedRegion", "RecordScan", "read_index", "scan_damage", "scan_records"]

log = logging.getLogger(__name__)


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
    out = np.empty(cand.size, RECORD_DTYPE)
    cols = np.arange(RECORD_HEADER_SIZE)
    for a in range(0, cand.size, chunk):
        c = cand[a : a + chunk]
        out[a : a + c.size] = buf[c[:, None] + cols].view(RECORD_DTYPE).ravel()
    return out


def _chained_prefix(mm: mmap.mmap, start: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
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

    def __init__(
        self, reader: RecordReader, offset: np.ndarray, length: np.ndarray, recv_ns: np.ndarray, wall_ns: np.ndarray
    ) -> None:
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
        unpack = RECORD_HEADER.unpack_from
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
                if crc32(view[off + RECORD_HEADER_SIZE : end], crc32(view[off : off + CRC_SPAN])) != crc:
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
            heads = buf[off_a[:, None] + np.arange(RECORD_HEADER_SIZE)].view(RECORD_DTYPE).ravel()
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
        sync, n, _recv, _wall, _crc = RECORD_HEADER.unpack_from(mm, off)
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


def _damage_scan(
    path: Path, kind: str, size: int, valid: np.ndarray, spans: list[tuple[int, int]], mm: mmap.mmap
) -> DamageScan:
    regions = []
    for off, length in spans:
        chain = _chained_records(mm, off, off + length)
        regions.append(
            DamagedRegion(
                off,
                length,
                int(np.searchsorted(valid, off)),
                None if chain is None else len(chain),
                chain or (),
                off + length == size,
            )
        )
    return DamageScan(path, kind, size, int(len(valid)), tuple(regions))
