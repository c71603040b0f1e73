"""index_frames (the bulk frame walk finalize uses) agrees with decode, datagram by datagram.

Property: for every datagram ``index_frames`` marks ``ok``, :func:`rig.natnet.decode` succeeds
and gives the same frame number, skeleton ids, bone records and labeled-marker records (the
bytes at the places the index names). A datagram it does not mark ``ok`` is left to
``decode``; what that says (a frame or an error) is finalize's business, so here the only
requirement on those is that well-formed 3.0+ frames without analog data *are* marked ok
(the fast path is taken when it should be).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from natnet_strategies import frames
from test_natnet_fuzz import COUNT_OFFSETS, FUZZ_SETTINGS, IGNORE_NAN_CAST, MUTATION, SEEDS, mutate

from rig.natnet import SUPPORTED, NatNetDecodeError, Version, decode
from rig.natnet.frame_index import index_frames
from rig.natnet.encode import encode
from rig.natnet.messages import LABELED_MARKER_DTYPE, RIGID_BODY_DTYPE

VERSIONS = (*SUPPORTED, Version(0, 0), Version(4, 3))
FRAME_SEEDS = [i for i, (_, data, v) in enumerate(SEEDS) if data[:2] == b"\x07\x00" and v is not None]


def _pack(datagrams: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The datagrams in one buffer (after 40 bytes of filler, as in a record file), and where each is."""
    starts, out, pos = [], bytearray(b"\xee" * 40), 40
    for d in datagrams:
        out += b"\xee" * 3  # unaligned, like record payloads
        pos += 3
        starts.append(pos)
        out += d
        pos += len(d)
    starts = np.array(starts, np.int64)
    return np.frombuffer(bytes(out), np.uint8), starts, starts + np.array([len(d) for d in datagrams], np.int64)


def check_agrees(datagrams: list[bytes], version) -> np.ndarray:
    buf, starts, stops = _pack(datagrams)
    idx = index_frames(buf, starts, stops, version)
    for i, data in enumerate(datagrams):
        if not idx.ok[i]:
            continue
        frame = decode(data, version)  # must not raise
        assert frame.frame_number == idx.frame_number[i]
        assert len(frame.skeletons) == idx.skeleton_count[i]
        for k, sk in enumerate(frame.skeletons):
            assert sk.id == idx.skeleton_id[i, k]
            got = np.frombuffer(buf, RIGID_BODY_DTYPE, int(idx.bone_count[i, k]), int(idx.bones_at[i, k]))
            assert got.tobytes() == sk.bones.records.tobytes()
        got = np.frombuffer(buf, LABELED_MARKER_DTYPE, int(idx.marker_count[i]), int(idx.markers_at[i]))
        assert got.tobytes() == frame.labeled_markers.records.tobytes()
    return idx.ok


def _plain(v: Version) -> bool:
    """Frames this version can be walked in bulk: 3.0+ (fixed-size rigid bodies)."""
    return tuple(v.effective())[:2] >= (3, 0)


# 150 examples, not 300: they reach the same lines and branches of rig.natnet (every section
# of index_frames and decode, assets included) as 300 under every seed tried and derandomized
# as in CI; 100 sometimes drew no 4.1+ frame with assets.
@IGNORE_NAN_CAST
@settings(max_examples=150, **FUZZ_SETTINGS)
@given(data=st.data(), version=st.sampled_from(VERSIONS), n=st.integers(1, 4))
def test_valid_frames_agree_and_take_the_fast_path(data, version, n):
    fs = [data.draw(frames(version)) for _ in range(n)]  # varying marker counts, empty sections, assets, analog
    datagrams = [encode(f, version) for f in fs]
    ok = check_agrees(datagrams, version)
    for f, good in zip(fs, ok):
        analog = bool(getattr(f, "force_plates", None)) or bool(getattr(f, "devices", None))
        assert good == (_plain(version) and not analog)


@IGNORE_NAN_CAST
@settings(max_examples=3000, **FUZZ_SETTINGS)
@given(
    seed=st.sampled_from(FRAME_SEEDS),
    mutations=st.lists(MUTATION, min_size=1, max_size=4),
    fix_header=st.sampled_from((True, True, True, False)),
    version=st.sampled_from(("own",) + VERSIONS),
)
def test_mutated_frames_are_located_only_when_decode_agrees(seed, mutations, fix_header, version):
    _, data, own = SEEDS[seed]
    version = own if version == "own" else version
    good = encode(decode(data, own), own)
    check_agrees([good, mutate(data, COUNT_OFFSETS[seed], mutations, fix_header), good], version)


@pytest.mark.parametrize("index", FRAME_SEEDS, ids=[SEEDS[i][0] for i in FRAME_SEEDS])
def test_every_truncation_and_wrong_header(index):
    _, data, version = SEEDS[index]
    cut = [data[:k] for k in range(len(data))]
    patched = [data[:2] + (len(data) - 4 + d).to_bytes(2, "little") + data[4:] for d in (1, 2, 100) if len(data) - 4 + d < 65536]
    ok = check_agrees(cut + patched + [data[:k] + bytes([data[k] ^ 0xFF]) + data[k + 1 :] for k in range(len(data))], version)
    assert not ok[: len(cut) + len(patched)].any()
    for d in cut + patched:
        with pytest.raises(NatNetDecodeError):
            decode(d, version)


def test_not_frames_are_not_ok():
    datagrams = [b"", b"\x07", b"\x07\x00\x00\x00", b"\x05\x00\x04\x00abcd", b"\x07\x01\x04\x00abcd"]
    assert not check_agrees(datagrams, Version(4, 1)).any()
