"""finalize's one-pass mocap read (scan_records + index_frames + the streamed npz) against the per-record path.

Messy packets on purpose: malformed and truncated frames, non-frame messages (good and bad),
frames with analog data (left to decode), a change of skeleton bone list, duplicate and
reordered frame numbers, a server restart (a new run), a version change, corruption in the
middle of the record file and a torn tail, and several segments (one unreadable). motion.npz
must equal the per-record path's array by array (byte for byte, in fact), the mocap timing log
too, and the streamed npz writer must give np.savez's very bytes.
"""

from __future__ import annotations

import json
import random
import struct

import numpy as np
import pytest
from test_natnet_fuzz import frame_30, frame_41, model_definitions

from rig.natnet import Version
from rig.natnet.encode import encode
from motion_oracle import finalize_motion_per_record
from rig.natnet import LABELED_MARKER_DTYPE, LabeledMarkers
from rig.store.atomic import sha256_file
from rig.store.layout import JOURNAL, MANIFEST, MOCAP_DIR, MODELDEF, MOTION, PACKETS, STREAM, TakeLayout
from rig.store.npz import StreamingNpzWriter
from rig.store.record_scan import scan_records
from rig.store.records import RecordReader, RecordWriter
from rig.take import finalize, finalize_motion, scan_mocap, verify
from rig.take.logs import read_mocap_log

V41, V30 = Version(4, 1), Version(3, 0)


def _frame(number: int, version: Version, *, markers: int, analog: bool = False, bones_b: int = 2):
    f = frame_41() if version >= (4, 1) else frame_30()
    f.frame_number = number
    f.mid_exposure_ticks = 10**9 + 111_111 * number
    f.transmit_ticks = f.mid_exposure_ticks + 50_000
    f.timestamp = number / 90
    if not analog:
        f.force_plates, f.devices = [], []
    rng = np.random.default_rng(abs(number))
    ids = LabeledMarkers.make_id([1] * markers, list(range(1, markers + 1)))
    f.labeled_markers = LabeledMarkers.from_columns(ids, rng.normal(size=(markers, 3)).astype("<f4"), 0.014, 10, 0.0001)
    if bones_b != 2:
        sk = f.skeletons[1]
        sk.bones.records = sk.bones.records[:bones_b]
    return f


def _packets(version: Version, first: int, n: int, rng: random.Random) -> list[bytes]:
    out = []
    for i in range(n):
        number = first + i
        if i >= n // 2:
            number = first - 1000 + i - n // 2  # a server restart (numbers start again and go on): a new run
        data = encode(_frame(number, version, markers=rng.randrange(0, 7), analog=(i % 9 == 4), bones_b=1 if i % 13 == 6 else 2), version)
        kind = i % 7
        if kind == 3:  # malformed: a count patched
            b = bytearray(data)
            b[12:16] = struct.pack("<i", 10**6)
            data = bytes(b)
        elif kind == 5 and i % 2:
            data = data[: len(data) // 2]  # truncated (the header says more)
        out.append(data)
        if i % 10 == 2:
            out.append(encode(_frame(number, version, markers=1), version))  # a duplicate frame number
        if i % 17 == 8:
            out.append(b"\x03\x00\x05\x00hello")  # a response (decodes)
            out.append(b"\xff\x7f\x00\x00")  # unknown message id: malformed
            out.append(b"\x07\x00")  # too short to be anything
    return out


def _segment(d, packets, version, *, changes=(), modeldef=True, recv0=10_000):
    d.mkdir(parents=True, exist_ok=True)
    with RecordWriter(d / PACKETS, "natnet") as w:
        for i, p in enumerate(packets):
            w.append(p, recv0 + 1000 * i, recv0 + 1000 * i)
    with RecordWriter(d / MODELDEF, "natnet") as w:
        if modeldef:
            w.append(encode(model_definitions(version), version), recv0 - 1, recv0 - 1)
    stream = {"format": 1, "natnet_version": str(version), "clock_frequency": 10_000_000,
              "version_changes": [[i, str(v)] for i, v in changes]}  # fmt: skip
    (d / STREAM).write_text(json.dumps(stream))


def _corrupt(path, where: float, nbytes=5):
    data = bytearray(path.read_bytes())
    at = int(len(data) * where)
    data[at : at + nbytes] = b"\0" * nbytes
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def messy(tmp_path_factory):
    rng = random.Random(7)
    take = tmp_path_factory.mktemp("messy")
    mocap = take / "mocap"
    p0 = _packets(V41, 100, 60, rng)
    p0 += [encode(_frame(200 + i, V30, markers=i % 4), V30) for i in range(8)]  # after a version change
    _segment(mocap, p0, V41, changes=[(len(p0) - 8, V30)])
    _corrupt(mocap / PACKETS, 0.4)
    with open(mocap / PACKETS, "ab") as f:  # a torn tail
        f.write(b"\xa5RK\x5a\x10\x00\x00")
    _segment(mocap / "segment-1", _packets(V41, 300, 40, rng), V41, recv0=10**9)
    _segment(mocap / "segment-2", _packets(V30, 400, 30, rng), V30, recv0=2 * 10**9, modeldef=False)
    bad = mocap / "segment-3"
    _segment(bad, _packets(V41, 500, 5, rng), V41, recv0=3 * 10**9)
    raw = bytearray((bad / PACKETS).read_bytes())
    raw[0:4] = b"XXXX"  # an unreadable header
    (bad / PACKETS).write_bytes(bytes(raw))
    return take


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_scan_records_is_the_reader(messy):
    for path in sorted(messy.rglob("packets.rec"))[:3]:
        with RecordReader(path, resync=True) as r:
            recs = list(r)
            want = (r.truncated_at, r.skipped_bytes, r.skipped_regions, r.complete_records)
        with scan_records(path, resync=True) as s:
            assert [x.offset for x in recs] == s.offset.tolist()
            assert [x.recv_ns for x in recs] == s.recv_ns.tolist()
            assert [x.wall_ns for x in recs] == s.wall_ns.tolist()
            assert [x.payload for x in recs] == [s.payload(i) for i in range(len(s))]
            assert (s.truncated_at, s.skipped_bytes, s.skipped_regions, s.complete_records) == want
    path = messy / "mocap" / PACKETS
    with pytest.raises(Exception) as slow, RecordReader(path) as r:
        list(r)
    with pytest.raises(type(slow.value)) as fast:
        scan_records(path)
    assert str(fast.value) == str(slow.value)


def test_motion_equals_the_per_record_path(messy, tmp_path):
    segs = TakeLayout(messy).segments(MOCAP_DIR, PACKETS)
    ref = _arrays(finalize_motion_per_record(messy / "mocap", segments=segs))
    assert ref["malformed"] > 10 and ref["runs"] == 4 and (ref["segment_frames"] > 0).sum() == 3
    got = _arrays(finalize_motion(messy / "mocap", segments=segs))
    assert list(got) == list(ref)
    for k in ref:
        assert got[k].dtype == ref[k].dtype and got[k].shape == ref[k].shape and got[k].tobytes() == ref[k].tobytes(), k
    bytes_fast = (messy / "mocap" / MOTION).read_bytes()
    finalize_motion_per_record(messy / "mocap", segments=segs)
    assert (messy / "mocap" / MOTION).read_bytes() == bytes_fast


def test_mocap_log_equals_the_per_record_path(messy):
    segs = TakeLayout(messy).segments(MOCAP_DIR, PACKETS)
    for manifest in ({"rates": {"fps": 90}}, {"rates": {}}):
        w_slow, w_fast = [], []
        slow, s_sum = read_mocap_log(segs, manifest, w_slow)
        with scan_mocap(messy / "mocap", segs) as scan:
            fast, f_sum = read_mocap_log(segs, manifest, w_fast, scan=scan)
        assert s_sum == f_sum and w_slow == w_fast and len(w_fast) == 1
        for name in ("frame_number", "recv_ns", "mid_exposure_ticks", "transmit_ticks", "clock_frequency", "fps"):
            a, b = getattr(slow, name, None), getattr(fast, name, None)
            assert np.array_equal(np.asarray(a), np.asarray(b)), name


def test_unreadable_only_segment_raises_the_same(messy, tmp_path):
    bad = [messy / "mocap" / "segment-3"]
    with pytest.raises(Exception) as slow:
        read_mocap_log(bad, {}, [])
    with scan_mocap(messy / "mocap", bad) as scan, pytest.raises(type(slow.value)) as fast:
        read_mocap_log(bad, {}, [], scan=scan)
    assert str(fast.value) == str(slow.value)


def test_npz_writer_gives_savez_bytes(tmp_path):
    arrays = {"a/b": np.arange(10.0), "s": np.array(["x", "yy"]), "z": np.zeros((0, 3), np.float32),
              "m": np.frombuffer(bytes(range(52)), LABELED_MARKER_DTYPE), "n": np.asarray(3, np.int64)}  # fmt: skip
    np.savez(tmp_path / "ref.npz", **arrays)
    with StreamingNpzWriter(tmp_path / "got.npz") as w:
        for k, v in arrays.items():
            w.add(k, v)
    data = (tmp_path / "got.npz").read_bytes()
    assert data == (tmp_path / "ref.npz").read_bytes()
    import hashlib

    assert w.sha256 == hashlib.sha256(data).hexdigest()
    assert not (tmp_path / "got.npz.tmp").exists()


def test_finalize_with_messy_mocap_matches_serial_parts(messy, tmp_path):
    """finalize (threads, streamed npz) gives the manifest the serial parts give."""
    import shutil

    take = tmp_path / "S" / "T"
    shutil.copytree(messy, take)
    (take / MANIFEST).write_text(json.dumps({"format": 1, "state": "stopped", "rates": {"fps": 90}, "devices": {}}))
    m = finalize(take)
    assert m["motion"]["malformed"] == int(np.load(take / "mocap" / MOTION)["malformed"])
    assert any(w.startswith("mocap log: mocap/segment-3/packets.rec is unreadable") for w in m["warnings"])
    for rel, entry in m["files"].items():
        if rel != JOURNAL:
            assert entry["sha256"] == sha256_file(take / rel), rel
    assert verify(take).checked == len(m["files"])


def test_forged_frames_add_no_performer_and_no_frame(tmp_path):
    """A frame with a skeleton no model definition describes, and one with its tick counters out of
    range, as a sender that got past the client's source check (or a corrupted record) leaves them."""
    from rig.natnet import SkeletonData

    good = [encode(_frame(100 + i, V41, markers=2), V41) for i in range(20)]
    phantom = _frame(120, V41, markers=2)
    phantom.skeletons = [SkeletonData(77, phantom.skeletons[0].bones)]
    ticks = _frame(121, V41, markers=2)
    ticks.mid_exposure_ticks = ticks.transmit_ticks = 2**64 - 1
    take = tmp_path / "take"
    _segment(take / "mocap", good + [encode(phantom, V41), encode(ticks, V41)] + [encode(_frame(122, V41, markers=2), V41)], V41)
    described = {s.id for s in model_definitions(V41).skeletons}
    assert 77 not in described
    for decode_motion in (finalize_motion, finalize_motion_per_record):
        z = _arrays(decode_motion(take / "mocap"))
        ids = {int(z[k]) for k in z if k.endswith("/skeleton_id")}
        assert ids <= described, ids
        for k in (k for k in z if k.endswith("/frame_number")):
            assert 121 not in z[k].tolist()  # the frame with impossible ticks is malformed, not a frame
        assert int(z["malformed"]) == 1
    log = read_mocap_log([take / "mocap"], {"rates": {"fps": 90}}, [])[0]
    assert 121 not in log.frame_number.tolist() and log.frame_number.max() == 122
