"""A take's mocap segments read once: every record of ``packets.rec`` located, CRC-checked and mapped.

finalize reads packets.rec once (:func:`rig.store.record_scan.scan_records`: every record located
and CRC-checked without copying payloads) and keeps the file mapped; the decode
(:mod:`rig.take.motion`) walks the frames in bulk and copies the bone and marker records
straight from the mapping. The same scan gives the mocap timing log (:meth:`MocapScan.frame_log`)::

    with scan_mocap(take / "mocap") as scan:       # every segment, in take order
        log = scan.frame_log()
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rig.natnet.messages import MessageId
from rig.store.atomic import stat_key
from rig.store.layout import MODELDEF, PACKETS, segment_dirs
from rig.store.records import RecordFileError

from .stream_info import read_records, read_stream_info

__all__ = ["CHUNK_FRAMES", "MocapScan", "ScannedSegment", "rows_at", "scan_mocap", "segment_prefix"]

log = logging.getLogger(__name__)

_FRAME = MessageId.FRAME_OF_DATA
_HEAD = 4  # NatNet datagram header
CHUNK_FRAMES = 4096  # frames copied from the file at a time (a few MB of scratch, reused)
_REC = 28  # rig.store.records.RECORD_HEADER_SIZE
_SUFFIX_CODES = {"I": "<u4", "d": "<f8", "Q": "<u8", "f": "<f4", "h": "<i2"}


def segment_prefix(directory: Path, segment: Path) -> str:
    """A segment's file prefix relative to ``directory``: ``""`` for itself, ``"segment-1/"``..."""
    try:
        rel = segment.relative_to(directory).as_posix()
    except ValueError:
        return segment.as_posix() + "/"
    return "" if rel == "." else rel + "/"


def rows_at(buf: np.ndarray, at: np.ndarray, nbytes: int) -> np.ndarray:
    """``buf[at[i] : at[i] + nbytes]`` for every i, as an (n, nbytes) uint8 array (one memcpy a row)."""
    if nbytes == 0 or not at.size:
        return np.zeros((at.size, nbytes), np.uint8)
    view = np.ndarray((buf.size - nbytes + 1,), np.dtype((np.void, nbytes)), buffer=buf, offset=0, strides=(1,))
    return view[at].view(np.uint8).reshape(at.size, nbytes)


class ScannedSegment:
    """One recorder segment's files, its packets.rec scanned once (located, CRC-checked, mapped)."""

    def __init__(self, directory: Path, segment: Path):
        from rig.store.record_scan import scan_records

        self.path = segment
        self.name = segment_prefix(directory, segment)
        stream = read_stream_info(segment)
        self.stream_info = stream
        self.stream = stream.raw
        self.base_version = stream.natnet_version
        self.changes = list(stream.version_changes)
        self.scan = None
        self.open_error: RecordFileError | None = None
        self.missing = not (segment / PACKETS).exists()
        self.packets_stat = stat_key(
            segment / PACKETS
        )  # finalize reuses this scan's damage count only for the file as it was
        if self.missing:
            log.warning("%s is missing", segment / PACKETS)
        else:
            try:
                self.scan = scan_records(segment / PACKETS, resync=True)
            except RecordFileError as exc:  # an unreadable header: nothing in the file can be trusted
                log.error("%s", exc)
                self.open_error = exc
        self.truncated_at = self.scan.truncated_at if self.scan is not None else None
        self.defs_raw, _ = read_records(segment / MODELDEF)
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
        self.version_index = (
            np.searchsorted(firsts, np.arange(n), side="right") if self.changes else np.zeros(n, np.int64)
        )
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
        self.segments: list[ScannedSegment] = []
        try:
            for d in dirs:
                self.segments.append(ScannedSegment(self.directory, Path(d)))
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
                suf = rows_at(buf, seg.start[r] + _HEAD + length[r] - tail, L.suffix.size).view(dtype).ravel()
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
            entry.update(
                frame_number=fn[good],
                recv_ns=seg.recv_ns[keep],
                mid_exposure_ticks=mid[good],
                transmit_ticks=transmit[good],
                timestamp=stamp[good],
                timecode=timecode[good],
                timecode_subframe=subframe[good],
            )
            out.append(entry)
        return out


def scan_mocap(
    directory: str | os.PathLike[str], segments: Sequence[str | os.PathLike[str]] | None = None
) -> MocapScan:
    """Read the mocap segments' packets once (close it, or use it as a context manager)."""
    directory = Path(directory)
    dirs = segment_dirs(directory) if segments is None else [Path(d) for d in segments]
    return MocapScan(directory, dirs or [directory])


def _i32_at(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return rows_at(buf, pos, 4).view("<i4").ravel().astype(np.int64)
