"""Damage tolerance on a real take: a bad record costs that record, never the take.

One take is recorded once for the module with the whole simulated rig (NatNet multicast, JACK
through PortAudio, the pulse box's pty: ~2 s, so every record file a take has is there) and
finalized by the coordinator. Each test damages a copy of it the way a disk or a bad copy
does (one flipped bit, one flipped byte, a crafted take.json) and checks what verify says,
what the consumers' loader (:func:`rig.take.aligned.open_aligned`) does, and what a
re-finalize (``recover(force=True)``, the honest way to finalize a finished take again)
decodes.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rig_config import sim_rig_toml

from rig.cli.common import running_rig, wait_ready
from rig.coordinator.config import load_config
from rig.natnet.decode import frame_number_of
from rig.store.records import RECORD_HEADER_SIZE, RecordReader
from rig.take.aligned import TakeNotReadyError, open_aligned
from rig.take import info, read_manifest, recover, verify
from rig.store.layout import MANIFEST
from rig.take.syncmap import SyncMap

pytestmark = pytest.mark.network

CAST = {"P01": {"asset": "Performer1", "channel": 1}, "P02": {"asset": "Performer2", "channel": 2}}
FRAME = 7  # NatNet FRAME_OF_DATA


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> Path:
    """One finalized take of the simulated rig (mocap, audio, pulse box)."""
    tmp = tmp_path_factory.mktemp("damage")
    cfg = sim_rig_toml(tmp, tmp / "takes", "dmg")
    with running_rig(load_config(cfg)) as coordinator:
        wait_ready(coordinator)
        started = coordinator.start_take("T001", participants=tuple(CAST), cast=CAST)
        time.sleep(2.0)
        manifest = coordinator.stop_take(wait=True)
    assert manifest["state"] == "ready", manifest
    path = Path(started.path)
    for rel in ("mocap/packets.rec", "mocap/modeldef.rec", "audio/blocks.rec", "pulse/events.rec"):
        assert (path / rel).exists(), rel
    return path


def copy_of(take: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "S01" / take.name
    shutil.copytree(take, dst)
    return dst


def offsets(path: Path) -> list[int]:
    with RecordReader(path) as reader:
        return [r.offset for r in reader]


def flip(path: Path, at: int, mask: int = 0x10) -> None:
    """Flip bits of one byte in place (the file keeps its size, as on a disk)."""
    with open(path, "r+b") as f:
        f.seek(at)
        byte = f.read(1)[0]
        f.seek(at)
        f.write(bytes([byte ^ mask]))


def motion_of(take: Path) -> dict[str, np.ndarray]:
    with np.load(take / "mocap" / "motion.npz") as mz:
        return {str(p): mz[f"{p}/frame_number"].copy() for p in mz["performers"]} | {
            f"{p}/bone_names": mz[f"{p}/bone_names"].copy() for p in mz["performers"]}


def rig_take(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", "take", *map(str, args)], capture_output=True, text=True, timeout=60, check=False)


def test_an_intact_take_verifies_and_its_record_counts_are_kept(take):
    m = read_manifest(take)
    for rel, entry in m["files"].items():
        if rel.endswith(".rec"):
            assert entry["records"] == len(offsets(take / rel)) and "bad_regions" not in entry, (rel, entry)
    report = verify(take)
    assert report.ok and report.status == "ok" and report.usable and not report.damaged, str(report)
    assert info(take)["damaged_records"] == {}


def test_a_flipped_bit_in_packets_costs_one_frame(take, tmp_path, caplog):
    copy = copy_of(take, tmp_path)
    path = copy / "mocap" / "packets.rec"
    offs = offsets(path)
    with RecordReader(path) as reader:
        records = list(reader)
    k = next(i for i in range(len(records) // 2, len(records)) if records[i].payload[0] == FRAME)
    lost_frame = frame_number_of(records[k].payload)
    flip(path, offs[k] + RECORD_HEADER_SIZE + 100)  # inside the frame's skeleton data

    report = verify(copy)
    assert not report.ok and report.usable and report.status == "damaged", str(report)
    assert report.damaged_records == 1 and list(report.damaged) == ["mocap/packets.rec"]
    (region,) = report.damaged["mocap/packets.rec"]
    assert region["first_record"] == k and region["offset"] == offs[k] and region["records"] == 1
    assert region["record_offsets"] == [offs[k]] and region["bytes"] == offs[k + 1] - offs[k]
    assert region["since"] == "after finalize"
    assert f"mocap/packets.rec: record {k} at byte {offs[k]}" in str(report) and "usable: 1 damaged record" in str(report)
    assert info(copy)["damaged_records"] == {"mocap/packets.rec": 1}

    # The consumers' loader opens it (motion.npz was decoded before the damage), with a warning and the count.
    caplog.set_level(logging.WARNING, logger="rig.take.aligned")
    before = open_aligned(take)
    aligned = open_aligned(copy)
    assert any("1 damaged record(s) in mocap/packets.rec" in w for w in aligned.warnings), aligned.warnings
    assert any("1 damaged record(s)" in r.getMessage() for r in caplog.records if r.name == "rig.take.aligned")
    assert aligned.damaged == report.damaged
    for asset, motion in aligned.performers.items():
        assert np.array_equal(motion.frame_number, before.performers[asset].frame_number)

    # Decoded again, the motion has exactly that frame fewer; the damage stays on record.
    frames = motion_of(take)
    m = recover(copy, force=True)
    assert any("damaged: mocap/packets.rec: record" in w for w in m["warnings"]), m["warnings"]
    again = motion_of(copy)
    for asset in m["motion"]["performers"]:
        assert len(again[asset]) == len(frames[asset]) - 1
        assert np.array_equal(again[asset], frames[asset][frames[asset] != lost_frame])
    assert m["files"]["mocap/packets.rec"]["records"] == len(offs) - 1
    after = verify(copy)
    assert after.usable and after.damaged_records == 1 and after.damaged["mocap/packets.rec"][0]["since"] == "at finalize"
    assert open_aligned(copy).damaged == after.damaged


def test_a_flipped_length_field_is_located_by_the_count(take, tmp_path):
    copy = copy_of(take, tmp_path)
    path = copy / "mocap" / "packets.rec"
    offs = offsets(path)
    k = len(offs) // 3
    flip(path, offs[k] + 5, 0x01)  # the payload length: the headers no longer say where the next record starts
    report = verify(copy)
    assert report.usable and report.damaged_records == 1, str(report)
    (region,) = report.damaged["mocap/packets.rec"]
    assert region["first_record"] == k and region["offset"] == offs[k] and region["records"] == 1
    assert region["bytes"] == offs[k + 1] - offs[k]


def test_the_last_record_damaged_is_not_a_torn_tail(take, tmp_path):
    copy = copy_of(take, tmp_path)
    path = copy / "mocap" / "packets.rec"
    offs = offsets(path)
    size = path.stat().st_size
    flip(path, offs[-1] + 24)  # its CRC (the last datagram may be a short one: an echo response)
    report = verify(copy)
    assert report.usable and report.damaged["mocap/packets.rec"][0]["first_record"] == len(offs) - 1, str(report)
    recover(copy, force=True)  # a finished take's bad last record is damage: kept, never cut as a torn tail
    assert path.stat().st_size == size
    assert verify(copy).damaged_records == 1


def test_a_lost_audio_block_record_does_not_shift_the_audio(take, tmp_path):
    sync = SyncMap.load(take)
    blocks = read_manifest(take)["audio_summary"]["blocks"]
    for k in (None, 0):  # a block in the middle; the first block (the file's origin)
        copy = copy_of(take, tmp_path / f"b{k}")
        path = copy / "audio" / "blocks.rec"
        offs = offsets(path)
        k = len(offs) // 2 if k is None else k
        flip(path, offs[k] + RECORD_HEADER_SIZE + 2)  # first_sample: read without its CRC, it would move the block
        report = verify(copy)
        assert report.usable and report.damaged["audio/blocks.rec"][0]["first_record"] == k, str(report)
        m = recover(copy, force=True)
        assert m["audio_summary"]["blocks"] == blocks - 1 and m["sync"]["verdict"] == read_manifest(take)["sync"]["verdict"]
        assert any("audio/blocks.rec: 1 damaged region(s) skipped" in w for w in m["warnings"]), m["warnings"]
        again = SyncMap.load(copy)
        common, ia, ic = np.intersect1d(sync.frame_number, again.frame_number, return_indices=True)
        assert len(common) == len(sync.frame_number)
        ok = np.isfinite(sync.audio_sample[ia]) & np.isfinite(again.audio_sample[ic])
        assert ok.sum() >= len(common) - 4
        np.testing.assert_allclose(again.audio_sample[ic][ok], sync.audio_sample[ia][ok], atol=0.01)  # samples


def test_a_lost_pulse_record_costs_that_pulse(take, tmp_path):
    copy = copy_of(take, tmp_path)
    path = copy / "pulse" / "events.rec"
    offs = offsets(path)
    k = len(offs) // 2
    flip(path, offs[k] + RECORD_HEADER_SIZE + 3)
    report = verify(copy)
    assert report.usable and report.damaged_records == 1 and report.damaged["pulse/events.rec"][0]["offset"] == offs[k]
    from rig.pulse.log import read_pulse_log

    assert len(read_pulse_log(path)) == len(offs) - 1  # read around, not refused
    before = read_manifest(take)["sync"]
    m = recover(copy, force=True)
    assert m["sync"]["verdict"] == before["verdict"] and m["sync"]["mapped_frames"] == before["mapped_frames"]
    np.testing.assert_allclose(SyncMap.load(copy).audio_sample, SyncMap.load(take).audio_sample, atol=1e-6)


def test_lost_model_definitions_keep_the_skeletons_from_another_copy(take, tmp_path):
    """modeldef.rec holds the definitions current at the start and every one received during the take (also in
    packets.rec): losing both of its records still leaves the copy in packets.rec."""
    copy = copy_of(take, tmp_path)
    path = copy / "mocap" / "modeldef.rec"
    offs = offsets(path)
    with RecordReader(copy / "mocap" / "packets.rec") as reader:
        assert any(r.payload[0] == 5 for r in reader), "the take has no MODEL_DEF in packets.rec"
    for off in offs:
        flip(path, off + RECORD_HEADER_SIZE + 200)
    report = verify(copy)
    assert report.usable and report.damaged_records == len(offs), str(report)
    before = motion_of(take)
    m = recover(copy, force=True)
    after = motion_of(copy)
    assert m["motion"]["performers"] == read_manifest(take)["motion"]["performers"]
    for key, value in before.items():
        assert np.array_equal(after[key], value), key
    assert verify(copy).damaged_records == len(offs)


@pytest.mark.parametrize("rel", ["audio/input.rf64", "mocap/motion.npz", "sync.npz"])
def test_a_flipped_byte_outside_record_files_fails(take, tmp_path, rel):
    copy = copy_of(take, tmp_path)
    path = copy / rel
    flip(path, path.stat().st_size * 2 // 3, 0xFF)
    report = verify(copy)
    assert report.status == "failed" and not report.usable and f"{rel}: sha256 mismatch" in report.problems, str(report)
    with pytest.raises(TakeNotReadyError, match="failed verification"):
        open_aligned(copy)


def test_damage_the_crcs_cannot_explain_fails(take, tmp_path):
    """A record rewritten with a valid CRC, a resized file, or a manifest from before record counts: failures."""
    import zlib

    copy = copy_of(take, tmp_path)
    path = copy / "pulse" / "events.rec"
    k = offsets(path)[5]
    data = bytearray(path.read_bytes())
    data[k + RECORD_HEADER_SIZE] ^= 1
    n = struct.unpack_from("<I", data, k + 4)[0]
    crc = zlib.crc32(bytes(data[k + RECORD_HEADER_SIZE : k + RECORD_HEADER_SIZE + n]), zlib.crc32(bytes(data[k : k + 24])))
    struct.pack_into("<I", data, k + 24, crc)
    path.write_bytes(bytes(data))
    report = verify(copy)
    assert report.status == "failed" and any("pulse/events.rec: sha256 mismatch not confined" in p for p in report.problems)

    copy = copy_of(take, tmp_path / "b")
    with open(copy / "mocap" / "packets.rec", "ab") as f:
        f.write(b"\0" * 10)
    assert any("mocap/packets.rec: size" in p for p in verify(copy).problems)

    copy = copy_of(take, tmp_path / "c")
    m = json.loads((copy / MANIFEST).read_text())
    for entry in m["files"].values():
        entry.pop("records", None)  # as finalize wrote it before record counts
    (copy / MANIFEST).write_text(json.dumps(m))
    path = copy / "mocap" / "packets.rec"
    flip(path, offsets(path)[10] + 24)  # a record CRC
    report = verify(copy)
    assert report.status == "failed" and "mocap/packets.rec: sha256 mismatch" in report.problems, str(report)


def test_cli_says_damaged_and_exits_0_failed_exits_1(take, tmp_path):
    copy = copy_of(take, tmp_path)
    path = copy / "audio" / "blocks.rec"
    flip(path, offsets(path)[3] + RECORD_HEADER_SIZE + 20)
    out = rig_take("verify", copy)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "status: damaged" in out.stdout and "audio/blocks.rec: record 3 at byte" in out.stdout
    js = json.loads(rig_take("verify", copy, "--json").stdout)
    assert js["status"] == "damaged" and js["usable"] and js["damaged_records"] == 1 and js["problems"] == []
    assert js["damaged"]["audio/blocks.rec"][0]["first_record"] == 3
    assert json.loads(rig_take("info", copy, "--json").stdout)["damaged_records"] == {"audio/blocks.rec": 1}
    flip(copy / "audio" / "input.rf64", 5000, 0xFF)
    bad = rig_take("verify", copy)
    assert bad.returncode == 1 and "status: failed" in bad.stdout and "audio/input.rf64: sha256 mismatch" in bad.stdout


@pytest.mark.parametrize("how", ["garbled", "truncated", "bad version", "missing"])
def test_finalize_survives_a_lost_stream_json(take, tmp_path, how):
    copy = copy_of(take, tmp_path)
    stream = copy / "mocap" / "stream.json"
    text = stream.read_text()
    if how == "garbled":
        stream.write_bytes(bytes([text.encode()[0] ^ 0x40]) + text.encode()[1:])
    elif how == "truncated":
        stream.write_text(text[: len(text) // 2])
    elif how == "bad version":
        stream.write_text(text.replace('"natnet_version": "4.1"', '"natnet_version": "4>1"', 1))
    else:
        stream.unlink()
    assert not verify(copy).usable  # stream.json is no record file: any change fails
    m = recover(copy, force=True)
    note = next((w for w in m["warnings"] if w.startswith("mocap: mocap/stream.json ")), None)
    assert note is not None, m["warnings"]
    assert ("is missing" if how == "missing" else "is unreadable") in note
    assert "re-derived from the datagrams: NatNet 4.1" in note and "clock frequency 10000000 Hz" in note
    before = read_manifest(take)
    assert m["motion"] == before["motion"] and m["mocap"]["frames"] == before["mocap"]["frames"]
    assert m["sync"]["verdict"] == before["sync"]["verdict"]
    for key, value in motion_of(take).items():
        assert np.array_equal(motion_of(copy)[key], value), key
    np.testing.assert_allclose(SyncMap.load(copy).audio_sample, SyncMap.load(take).audio_sample, atol=1e-6)
    assert verify(copy).ok  # re-finalized: the take as it is now, with the warning saying what was lost


CRAFTED = {
    "not json": lambda m: "{not json",
    "a list": lambda m: [m],
    "unknown state": lambda m: m | {"state": "shipped"},
    "size not an int": lambda m: m | {"files": m["files"] | {"sync.json": m["files"]["sync.json"] | {"size": "1426"}}},
    "bad sha256": lambda m: m | {"files": m["files"] | {"sync.json": m["files"]["sync.json"] | {"sha256": "xyz"}}},
    "escaping path": lambda m: m | {"files": m["files"] | {"../../etc/passwd": {"size": 1, "sha256": "0" * 64}}},
    "absolute path": lambda m: m | {"files": m["files"] | {"/etc/passwd": {"size": 1, "sha256": "0" * 64}}},
    "entry not an object": lambda m: m | {"files": m["files"] | {"sync.json": 5}},
    "files a list": lambda m: m | {"files": list(m["files"])},
    "records not a count": lambda m: m | {"files": m["files"] | {"audio/blocks.rec": m["files"]["audio/blocks.rec"] | {"records": -1}}},
    "bad participant": lambda m: m | {"participants": ["../x"]},
}


@pytest.mark.parametrize("how", list(CRAFTED))
def test_a_malformed_take_json_is_a_clean_problem(take, tmp_path, how):
    copy = copy_of(take, tmp_path)
    crafted = CRAFTED[how](json.loads((copy / MANIFEST).read_text()))
    (copy / MANIFEST).write_text(crafted if isinstance(crafted, str) else json.dumps(crafted))
    report = verify(copy)
    assert report.status == "failed" and report.problems, str(report)
    assert all(MANIFEST in p for p in report.problems if "sha256" not in p or how == "bad sha256"), report.problems
    if how in ("escaping path", "absolute path"):
        assert any("not a path inside the take" in p for p in report.problems), report.problems
    if how in ("not json", "escaping path", "size not an int"):  # the CLI too: a message, never a traceback
        out = rig_take("verify", copy)
        assert out.returncode in (1, 2) and "Traceback" not in out.stderr and MANIFEST in out.stdout + out.stderr, out.stderr
    with pytest.raises(TakeNotReadyError if how not in ("not json", "a list", "unknown state", "bad participant") else Exception):
        open_aligned(copy)


def test_a_listed_symlink_out_of_the_take_is_a_problem(take, tmp_path):
    copy = copy_of(take, tmp_path)
    outside = tmp_path / "outside.json"
    outside.write_text("{}")
    (copy / "sync.json").unlink()
    os.symlink(outside, copy / "sync.json")
    report = verify(copy)
    assert any("sync.json" in p and "outside the take" in p for p in report.problems), report.problems
