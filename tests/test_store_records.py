"""rig.store.records: round trip, torn tails, corruption, resync, kill -9 of a writer."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rig.store.records import (
    FILE_HEADER_SIZE,
    RECORD_HEADER_SIZE,
    SYNC,
    RecordFileError,
    RecordReader,
    RecordWriter,
    recover,
)
from rig.store.record_scan import read_index, scan_damage, scan_records


def _payloads(n: int, seed: int = 0) -> list[bytes]:
    rng = np.random.default_rng(seed)
    return [rng.bytes(int(k)) for k in rng.integers(0, 300, n)]


def _write(path: Path, payloads: list[bytes]) -> list[int]:
    with RecordWriter(path, "natnet") as w:
        return [w.append(p, recv_ns=1000 + i, wall_ns=-5 + 2 * i) for i, p in enumerate(payloads)]


def test_round_trip_and_index(tmp_path: Path) -> None:
    path = tmp_path / "packets.rec"
    payloads = _payloads(500) + [b""]
    offsets = _write(path, payloads)
    with RecordReader(path) as r:
        recs = list(r)
        assert r.kind == "natnet" and r.truncated_at is None and r.complete_records == len(payloads)
    assert [x.payload for x in recs] == payloads
    assert [x.offset for x in recs] == offsets
    assert [x.recv_ns for x in recs] == [1000 + i for i in range(len(payloads))]
    assert [x.wall_ns for x in recs] == [-5 + 2 * i for i in range(len(payloads))]
    for verify in (False, True):
        idx = read_index(path, verify_crc=verify)
        assert idx.offset.tolist() == offsets
        assert idx.length.tolist() == [len(p) for p in payloads]
        assert idx.recv_ns.dtype == np.int64 and idx.truncated_at is None


def test_empty_file_and_sync_word_inside_payload(tmp_path: Path) -> None:
    empty = tmp_path / "empty.rec"
    RecordWriter(empty, "pulse").close()
    with RecordReader(empty) as r:
        assert list(r) == [] and r.truncated_at is None
    assert read_index(empty).offset.size == 0
    tricky = tmp_path / "tricky.rec"
    payloads = [b"x" + SYNC + b"\x05\x00\x00\x00" * 10, SYNC * 3, b"abc"]
    _write(tricky, payloads)
    idx = read_index(tricky)
    assert idx.length.tolist() == [len(p) for p in payloads]
    with RecordReader(tricky) as r:
        assert [x.payload for x in r] == payloads


def test_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "packets.rec"
    _write(path, [b"a"])
    with pytest.raises(FileExistsError):
        RecordWriter(path, "natnet")
    with RecordReader(path) as r:
        assert [x.payload for x in r] == [b"a"]


def test_torn_tail_at_every_byte_of_last_record(tmp_path: Path) -> None:
    path = tmp_path / "full.rec"
    payloads = _payloads(20, seed=1) + [b"last-record-payload"]
    offsets = _write(path, payloads)
    data = path.read_bytes()
    last = offsets[-1]
    for cut in range(last, len(data)):
        torn = tmp_path / f"torn{cut}.rec"
        torn.write_bytes(data[:cut])
        with RecordReader(torn) as r:
            got = [x.payload for x in r]
            assert got == payloads[:-1], cut
            assert r.complete_records == len(payloads) - 1
            assert r.truncated_at == (last if cut > last else None), cut
        idx = read_index(torn)
        assert idx.offset.tolist() == offsets[:-1]
        rep = recover(torn)
        assert rep.new_size == last and rep.bytes_dropped == cut - last and rep.complete_records == len(payloads) - 1
        assert torn.stat().st_size == last
        assert recover(torn).bytes_dropped == 0  # idempotent
        torn.unlink()


def test_zero_filled_tail_is_torn(tmp_path: Path) -> None:
    path = tmp_path / "z.rec"
    offsets = _write(path, _payloads(5))
    size = path.stat().st_size
    with open(path, "ab") as f:
        f.write(b"\0" * 4096)  # what a power loss can leave after the last durable block
    with RecordReader(path) as r:
        assert len(list(r)) == 5 and r.truncated_at == size
    assert recover(path).bytes_dropped == 4096 and len(offsets) == 5


def _corrupt(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


def test_mid_file_corruption_named_with_offset(tmp_path: Path) -> None:
    path = tmp_path / "c.rec"
    payloads = _payloads(50, seed=2)
    payloads[10] = b"p" * 40
    offsets = _write(path, payloads)
    _corrupt(path, offsets[10] + RECORD_HEADER_SIZE + 3)  # a payload byte: CRC mismatch
    with RecordReader(path) as r:
        it = iter(r)
        for _ in range(10):
            next(it)
        with pytest.raises(RecordFileError) as exc:
            next(it)
    err = exc.value
    assert err.offset == offsets[10] and err.path == path
    assert str(path) in str(err) and str(offsets[10]) in str(err) and "CRC" in str(err)
    with pytest.raises(RecordFileError):
        read_index(path, verify_crc=True)
    size = path.stat().st_size
    with pytest.raises(RecordFileError):
        recover(path)
    assert path.stat().st_size == size  # recover changes nothing on corruption


def test_corrupt_length_is_not_mistaken_for_torn_tail(tmp_path: Path) -> None:
    path = tmp_path / "len.rec"
    offsets = _write(path, _payloads(30, seed=3))
    _corrupt(path, offsets[5] + 7)  # high byte of the length: record would run past EOF
    with pytest.raises(RecordFileError, match=f"offset {offsets[5]}"):
        list(RecordReader(path))
    with pytest.raises(RecordFileError):
        read_index(path)
    with pytest.raises(RecordFileError):
        recover(path)


def test_resync_skips_and_counts(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "r.rec"
    payloads = _payloads(40, seed=4)
    offsets = _write(path, payloads)
    _corrupt(path, offsets[7] + 1)  # sync word
    _corrupt(path, offsets[20] + RECORD_HEADER_SIZE - 1)  # CRC field
    with caplog.at_level("WARNING", logger="rig.store.records"), RecordReader(path, resync=True) as r:
        got = [x.payload for x in r]
        assert got == payloads[:7] + payloads[8:20] + payloads[21:]
        assert r.skipped_regions == [(offsets[7], offsets[8] - offsets[7]), (offsets[20], offsets[21] - offsets[20])]
        assert r.skipped_bytes == sum(n for _, n in r.skipped_regions)
        assert r.truncated_at is None
    assert "skipped" in caplog.text


def test_bad_file_header(tmp_path: Path) -> None:
    p = tmp_path / "x.rec"
    p.write_bytes(b"RIFF" + b"\0" * 60)
    with pytest.raises(RecordFileError, match="not a record file"):
        RecordReader(p)
    p.write_bytes(b"")
    with pytest.raises(RecordFileError, match="empty"):
        RecordReader(p)
    _write(q := tmp_path / "y.rec", [b"a"])
    q.write_bytes(q.read_bytes()[: FILE_HEADER_SIZE - 1])
    with pytest.raises(RecordFileError, match="incomplete"):
        RecordReader(q)


def test_thread_safe_appends_and_periodic_flush(tmp_path: Path) -> None:
    path = tmp_path / "t.rec"
    w = RecordWriter(path, "events", flush_interval=0.05)

    def worker(tid: int) -> None:
        for i in range(2000):
            w.append(bytes([tid]) * 17, recv_ns=tid, wall_ns=i)

    threads = [threading.Thread(target=worker, args=(t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    time.sleep(0.2)  # the flusher thread, not close(), must have put it on disk
    assert path.stat().st_size == w.bytes_written
    w.close()
    with pytest.raises(ValueError):
        w.append(b"late", 0, 0)
    with RecordReader(path) as r:
        recs = list(r)
    assert len(recs) == 8000
    for tid in range(4):
        mine = [x.wall_ns for x in recs if x.recv_ns == tid]
        assert mine == list(range(2000)) and all(x.payload == bytes([x.recv_ns]) * 17 for x in recs)


_CHILD = r"""
import sys, time
from rig.store.records import RecordWriter
w = RecordWriter(sys.argv[1], "natnet", flush_interval=float(sys.argv[2]))
i = 0
while True:
    w.append(i.to_bytes(8, "little") * 20, recv_ns=time.monotonic_ns(), wall_ns=time.time_ns())
    i += 1
    if i == 1:
        print("ready", flush=True)
    if i % 50 == 0:
        time.sleep(0.001)
"""


def test_kill_9_writer_loses_at_most_flush_interval(tmp_path: Path) -> None:
    flush_interval = 0.2
    for trial, delay in enumerate((0.35, 0.61)):
        path = tmp_path / f"k{trial}.rec"
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(flush_interval)], stdout=subprocess.PIPE)
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
            time.sleep(delay)
            killed_ns = time.time_ns()
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait()
        rep = recover(path)
        with RecordReader(path) as r:
            recs = list(r)
            assert r.truncated_at is None
        assert rep.complete_records == len(recs) > 0
        # consecutive, undamaged, and no more than flush_interval (+ scheduling slack) lost
        assert [int.from_bytes(x.payload[:8], "little") for x in recs] == list(range(len(recs)))
        lost_s = (killed_ns - recs[-1].wall_ns) / 1e9
        assert lost_s <= flush_interval + 0.1, lost_s


def test_close_during_iteration(tmp_path: Path) -> None:
    path = tmp_path / "b.rec"
    _write(path, _payloads(10))
    r = RecordReader(path)
    for _rec in r:
        break
    r.close()


def test_scan_damage_locates_bad_records_and_counts_them(tmp_path: Path) -> None:
    path = tmp_path / "packets.rec"
    payloads = [bytes([i]) * 100 for i in range(50)]
    offsets = _write(path, payloads)
    assert scan_damage(path).intact and scan_damage(path).valid_records == 50
    data = bytearray(path.read_bytes())
    data[offsets[10] + RECORD_HEADER_SIZE + 7] ^= 0x01  # a payload bit: the header still says where the next record is
    data[offsets[30] + 5] ^= 0x01  # a length bit: it does not
    data[offsets[31] + RECORD_HEADER_SIZE] ^= 0x01  # and the record after it: one region of two records
    data[offsets[49] + RECORD_HEADER_SIZE + 99] ^= 0x01  # the last record: what a reader calls a torn tail
    path.write_bytes(bytes(data))
    scan = scan_damage(path)
    assert scan.valid_records == 46 and len(scan.regions) == 3
    a, b, c = scan.regions
    assert (a.offset, a.length, a.valid_before, a.records, a.record_offsets, a.at_end) == (
        offsets[10], offsets[11] - offsets[10], 10, 1, (offsets[10],), False)
    assert (b.offset, b.length, b.valid_before, b.records, b.at_end) == (offsets[30], offsets[32] - offsets[30], 29, None, False)
    assert (c.offset, c.valid_before, c.records, c.at_end) == (offsets[49], 46, 1, True)
    with scan_records(path, resync=True) as records:  # the same from a scan already made
        assert records.damage() == scan
    idx = read_index(path, verify_crc=True, resync=True)  # every valid record, none of the bad ones
    assert list(idx.offset) == [o for i, o in enumerate(offsets) if i not in (10, 30, 31, 49)]
    with pytest.raises(RecordFileError):
        read_index(path, verify_crc=True)

