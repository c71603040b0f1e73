"""Fuzz the NatNet decoder: corrupt packets must raise NatNetDecodeError, never anything else.

The seeds are every real packet in ``../shared/fixtures/natnet/`` plus packets built with
:func:`rig.natnet.encode` that exercise what no capture has (NatNet 3.0 and 4.x frames with
every section, 4.x model definitions with every description type, 4.1 server info, the small
messages). Hypothesis mutates them (truncate, flip / overwrite / insert / delete bytes, patch
int32 counts with huge or negative values, append bytes), optionally repairs the header's
payload length so the mutation reaches the payload decoder, and decodes the result with a
random NatNet version. Properties:

* ``decode`` returns a message or raises :class:`NatNetDecodeError` — nothing else
  (no ``struct.error``, ``IndexError``, ``MemoryError``, numpy errors ...);
* no single decode takes more than 0.5 s (a corrupt count must not cause a long loop);
* a decoded message re-encodes in the same version or raises :class:`NatNetEncodeError`,
  and its JSON view serialises.

The hypothesis tests run 5,000 + 4,000 examples; the deterministic sweeps below them
truncate every seed at every offset and patch every offset with huge/negative int32s.
(5,000 mutations, not 20,000: with the sweeps, the file reaches the same lines, branches and
raise sites of the decoder at 5,000 as at 20,000 under every seed tried, derandomized as in
CI included; at 2,000 one seed missed an error path of the frame suffix.)
"""

from __future__ import annotations

import gc
import json
import random
import struct
import time

import numpy as np
import pytest
from conftest import natnet_fixture_files, natnet_fixture_version
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.natnet import (
    SUPPORTED,
    AnalogData,
    AssetData,
    AssetDescription,
    CameraDescription,
    Connect,
    ConnectForm,
    DeviceDescription,
    Discovery,
    EchoRequest,
    EchoResponse,
    ForcePlateDescription,
    FrameOfData,
    KeepAlive,
    LabeledMarkers,
    MarkerDescription,
    MarkerSetData,
    MarkerSetDescription,
    MessageString,
    ModelDefinitions,
    NatNetDecodeError,
    NatNetEncodeError,
    Request,
    Response,
    RigidBodies,
    RigidBodyDescription,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    UnknownDescription,
    Version,
    decode,
    encode,
)
from rig.natnet.jsonview import to_jsonable

MAX_DECODE_SECONDS = 0.5
VERSIONS = (*SUPPORTED, Version(0, 0), Version(4, 3))

# --------------------------------------------------------------------------- seed packets built with encode


def frame_41() -> FrameOfData:
    """A NatNet 4.1 frame with something in every section and every suffix field set."""
    make_id = LabeledMarkers.make_id
    bodies = RigidBodies.from_columns([1, 2], [[0.1, 0.2, 0.3], [1, 2, 3]], [[0, 0, 0, 1], [0.5, 0.5, 0.5, 0.5]], 0.001, 1)
    bones_a = RigidBodies.from_columns(make_id([1] * 3, [1, 2, 3]), np.arange(9).reshape(3, 3), [[0, 0, 0, 1]] * 3, 0.0, 1)
    bones_b = RigidBodies.from_columns(make_id([2] * 2, [1, 2]), np.arange(6).reshape(2, 3), [[0, 0, 0, 1]] * 2, 0.0, 0)
    asset = AssetData(
        7,
        RigidBodies.from_columns([70001], [[1, 1, 1]], [[0, 0, 0, 1]], 0.0005, 1),
        LabeledMarkers.from_columns(make_id([7, 7], [1, 2]), [[1, 2, 3], [4, 5, 6]], 0.014, 10, 0.0001),
    )
    return FrameOfData(
        frame_number=123456,
        marker_sets=[MarkerSetData("RigidBody 1", [[1, 2, 3], [4, 5, 6]]), MarkerSetData("all", [[1, 2, 3]])],
        legacy_markers=np.array([[0.5, 0.5, 0.5]], "<f4"),
        rigid_bodies=bodies,
        skeletons=[SkeletonData(1, bones_a), SkeletonData(2, bones_b)],
        assets=[asset],
        labeled_markers=LabeledMarkers.from_columns(
            make_id([1, 1, 0], [1, 2, 7637]), np.arange(9).reshape(3, 3) / 10, 0.014, [10, 10, 18], 0.0002
        ),
        force_plates=[AnalogData(1, (np.arange(3), np.arange(3) + 10))],
        devices=[AnalogData(2, (np.arange(2),)), AnalogData(3, ())],
        timecode=0x01020304,
        timecode_subframe=5,
        timestamp=1028.8,
        mid_exposure_ticks=1416497730518,
        data_received_ticks=1416497745808,
        transmit_ticks=1416497748722,
        precision_timestamp_secs=1_700_000_000,
        precision_timestamp_frac=123_456_789,
        params=0x03,
    )


def frame_30() -> FrameOfData:
    frame = frame_41()
    frame.assets = []
    frame.precision_timestamp_secs = frame.precision_timestamp_frac = None
    return frame


def frame_29() -> FrameOfData:
    """A 2.9 frame: per-body marker arrays, float32 latency, force plates but no devices."""
    frame = frame_30()
    frame.devices = []
    frame.latency = 1.25
    frame.mid_exposure_ticks = frame.data_received_ticks = frame.transmit_ticks = None
    return frame


def model_definitions(version: Version) -> ModelDefinitions:
    """Every description type the version can carry (all of them, plus an unknown one, from 4.1)."""
    names = version >= (4, 0)
    rb = RigidBodyDescription(
        "RB", 1, -1, [0.1, 0.2, 0.3], [0, 0, 0, 1], [[1, 2, 3], [4, 5, 6]], [0, 7], ("m1", "m2") if names else None
    )
    bones = [
        RigidBodyDescription("Sk_Hip", 1, 0, [0, 0.8, 0], [0, 0, 0, 1], [], [], () if names else None),
        RigidBodyDescription("Sk_Ab", 2, 1, [0, 0.1, 0], [0, 0, 0.1, 0.99], [], [], () if names else None),
    ]
    descriptions = [
        MarkerSetDescription("all", ("a", "b", "c")),
        rb,
        SkeletonDescription("Sk", 3, bones),
        ForcePlateDescription(1, "FP-1", 0.4, 0.6, [1, 2, 3], np.eye(12), np.arange(12).reshape(4, 3), 4, 0, ("Fx", "Fy", "Fz")),
        DeviceDescription(2, "NI-DAQ", "SN1", 1, 1, ("ch1", "ch2")),
        CameraDescription("Prime 13 #1", [1, 2, 3], [0, 0, 0, 1]),
    ]
    if version >= (4, 1):
        asset_rb = RigidBodyDescription("a_rb", 90001, -1, [0, 0, 0], [0, 0, 0, 1], [[1, 1, 1]], [0], ("x",))
        markers = [MarkerDescription("am1", 1, [1, 2, 3], 0.014, 1), MarkerDescription("am2", 2, [4, 5, 6], 0.014, 0)]
        descriptions.append(AssetDescription("Trained", 1, 9, [asset_rb], markers))
        descriptions.append(UnknownDescription(42, b"\x01\x02\x03\x04hello\0"))
    return ModelDefinitions(descriptions)


def encoded_seeds() -> list[tuple[str, bytes, Version | None]]:
    v41, v42, v30, v29 = Version(4, 1), Version(4, 2), Version(3, 0), Version(2, 9)
    return [
        ("frame 4.1", encode(frame_41(), v41), v41),
        ("frame 3.0", encode(frame_30(), v30), v30),
        ("frame 2.9", encode(frame_29(), v29), v29),
        ("model definitions 4.2", encode(model_definitions(v42), v42), v42),
        ("model definitions 4.1", encode(model_definitions(v41), v41), v41),
        ("model definitions 3.0", encode(model_definitions(v30), v30), v30),
        ("server info 4.1", encode(ServerInfo("Motive", Version(3, 1, 0, 1), v41, 10_000_000, 1511, True, "239.255.42.99")),
         None),  # fmt: skip
        ("connect 4.1", encode(Connect("NatNetLib", Version(4, 1), v41, ConnectForm.SENDER_OPTIONS, True, v30)), None),
        ("discovery ping", encode(Discovery("Ping", form=ConnectForm.PING)), None),
        ("request", encode(Request("SetRecordTakeName,Take 1")), None),
        ("response", encode(Response.of_float(120.0)), None),
        ("message string", encode(MessageString("Motive is recording")), None),
        ("echo request", encode(EchoRequest(278554190)), None),
        ("echo response", encode(EchoResponse(278554190, 1416498545924)), None),
        ("keep alive", encode(KeepAlive(b"\0")), None),
    ]


def fixture_seeds() -> list[tuple[str, bytes, Version | None]]:
    seeds = []
    for path in natnet_fixture_files():
        data = path.read_bytes()
        seeds.append((path.name, data, natnet_fixture_version(path.name, data)))
    return seeds


SEEDS = fixture_seeds() + encoded_seeds()
SEED_IDS = [name for name, _, _ in SEEDS]


def _count_like_offsets(data: bytes) -> tuple[int, ...]:
    """Offsets of int32 values 0..256: where the counts (and sizes) of a packet are likely to be."""
    offsets = [i for i in range(4, len(data) - 3) if 0 <= struct.unpack_from("<i", data, i)[0] <= 256]
    return tuple(offsets) or (4,)


COUNT_OFFSETS = [_count_like_offsets(data) for _, data, _ in SEEDS]


@pytest.mark.parametrize("index", range(len(SEEDS)), ids=SEED_IDS)
def test_every_seed_decodes_and_round_trips(index):
    name, data, version = SEEDS[index]
    assert encode(decode(data, version), version) == data


def test_the_real_fixtures_are_among_the_seeds():
    assert len(SEEDS) - len(encoded_seeds()) == 16, "the shared NatNet fixtures are missing"


# --------------------------------------------------------------------------- mutations

#: Values a corrupt count is likely to have: huge, negative, just past a boundary.
HUGE_OR_NEGATIVE = (10**6, 2**31 - 1, -1, -(2**31), 2**16, 2**15 - 1, 2**20 + 3, 0, 1, 2, 255, 65535)
OPS = ("truncate", "flip", "overwrite", "insert", "delete", "patch_i32", "extend")

#: One mutation as four integers (cheap for hypothesis to draw and shrink):
#: (operation, position spread over the current length, value, length 1..64).
MUTATION = st.tuples(st.integers(0, len(OPS) - 1), st.integers(0, 1 << 16), st.integers(-(2**31), 2**31 - 1), st.integers(1, 64))


def _noise(value: int, length: int) -> bytes:
    return random.Random(value).randbytes(length)


def _spread(pos: int, n: int) -> int:
    """``pos`` mapped onto 0..n-1 so that hypothesis' preference for small integers still hits the whole packet."""
    return (pos * 0x9E3779B1) % n


def mutate(data: bytes, count_offsets: tuple[int, ...], mutations, fix_header: bool) -> bytes:
    """Apply ``mutations``; ``fix_header`` then sets the payload length to what is there (if >= 4 bytes)."""
    buf = bytearray(data)
    for op_index, pos, value, length in mutations:
        op, n = OPS[op_index], len(buf)
        if op == "truncate":
            del buf[_spread(pos, n + 1) :]
        elif op == "flip" and n:
            buf[_spread(pos, n)] ^= 1 << (value & 7)
        elif op == "overwrite" and n:
            i = _spread(pos, n)
            buf[i : i + 1 + length % 8] = _noise(value, 1 + length % 8)[: n - i]
        elif op == "insert":
            i = _spread(pos, n + 1)
            buf[i:i] = _noise(value, length)
        elif op == "delete" and n:
            i = _spread(pos, n)
            del buf[i : i + length]
        elif op == "patch_i32" and n >= 8:
            # odd lengths aim at an int32 that looks like a count, even ones anywhere
            i = count_offsets[_spread(pos, len(count_offsets))] if length & 1 else 4 + _spread(pos, n - 7)
            patch = HUGE_OR_NEGATIVE[length % len(HUGE_OR_NEGATIVE)] if length < 40 else value
            if i + 4 <= n:
                buf[i : i + 4] = struct.pack("<i", patch)
        elif op == "extend":
            buf += _noise(value, length)
    if fix_header and len(buf) >= 4:  # let the mutation reach the payload decoder
        buf[2:4] = struct.pack("<H", min(len(buf) - 4, 0xFFFF))
    return bytes(buf)


def check_decode(data: bytes, version, *, json_view: bool = True) -> object | None:
    """The fuzz property for one datagram; returns the decoded message (or None)."""
    gc_was_enabled = gc.isenabled()
    gc.disable()  # time the decoder, not a collection of hypothesis' garbage
    start = time.perf_counter()
    try:
        message = decode(data, version)
    except NatNetDecodeError as error:
        assert isinstance(error.message, str) and isinstance(error.field, str) and error.field
        assert isinstance(error.offset, int) and 0 <= error.offset <= max(len(data), 4)
        message = None
    finally:
        elapsed = time.perf_counter() - start
        if gc_was_enabled:
            gc.enable()
        TIMINGS.append(elapsed)
    assert elapsed < MAX_DECODE_SECONDS, f"decode took {elapsed:.3f} s on {len(data)} bytes (version {version})"
    if message is not None:
        try:
            encode(message, version)
        except NatNetEncodeError:
            pass
        if json_view:
            json.dumps(to_jsonable(message))
    return message


TIMINGS: list[float] = []


@pytest.fixture(scope="module", autouse=True)
def _report_slowest_decode():
    yield
    if TIMINGS:
        print(f"\nfuzz: {len(TIMINGS)} decodes, slowest {max(TIMINGS) * 1e3:.2f} ms")
        assert max(TIMINGS) < MAX_DECODE_SECONDS


FUZZ_SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# Re-encoding a force-plate description whose geometry holds a signalling NaN makes numpy warn
# (see test_signalling_nan_survives_a_round_trip below); the property here is only "no exception".
IGNORE_NAN_CAST = pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")


# Frames and model definitions have the most structure: draw them three times as often.
WEIGHTED_SEEDS = tuple(i for i, (_, data, _) in enumerate(SEEDS) for _ in range(3 if data[0] in (5, 7) else 1))
# Half the time the seed's own version (mutations then reach deep into the payload), else any.
OWN = "own"
VERSION_CHOICES = (OWN,) * len(VERSIONS) + VERSIONS


@IGNORE_NAN_CAST
@settings(max_examples=5_000, **FUZZ_SETTINGS)
@given(
    seed=st.sampled_from(WEIGHTED_SEEDS),
    mutations=st.lists(MUTATION, min_size=1, max_size=4),
    fix_header=st.sampled_from((True, True, True, False)),
    version=st.sampled_from(VERSION_CHOICES),
)
def test_mutated_packets_decode_or_raise_decode_error(seed, mutations, fix_header, version):
    _, data, own_version = SEEDS[seed]
    check_decode(mutate(data, COUNT_OFFSETS[seed], mutations, fix_header), own_version if version == OWN else version)


@IGNORE_NAN_CAST
@settings(max_examples=4_000, **FUZZ_SETTINGS)
@given(
    message_id=st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 100, 0xFFFF]),
    payload=st.binary(max_size=600),
    version=st.sampled_from((None, *VERSIONS)),
)
def test_random_payloads_decode_or_raise_decode_error(message_id, payload, version):
    check_decode(struct.pack("<HH", message_id, len(payload)) + payload, version)


# --------------------------------------------------------------------------- deterministic sweeps


@pytest.mark.parametrize("index", range(len(SEEDS)), ids=SEED_IDS)
def test_every_truncation_of_every_seed(index):
    """Cut the payload at every offset (header repaired): frames and model definitions must fail."""
    _, data, version = SEEDS[index]
    versioned = data[0] in (5, 7)
    for cut in range(4, len(data)):
        datagram = data[:2] + struct.pack("<H", cut - 4) + data[4:cut]
        message = check_decode(datagram, version, json_view=False)
        if versioned:
            assert message is None, f"a {cut - 4}-byte prefix of the payload decoded"


@IGNORE_NAN_CAST
@pytest.mark.parametrize("index", range(len(SEEDS)), ids=SEED_IDS)
def test_every_offset_patched_with_huge_and_negative_int32(index):
    _, data, version = SEEDS[index]
    for offset in range(4, len(data) - 3):
        for value in (10**6, -1):
            check_decode(data[:offset] + struct.pack("<i", value) + data[offset + 4 :], version, json_view=False)


@pytest.mark.parametrize("version", VERSIONS, ids=str)
def test_every_seed_in_every_version(version):
    for _, data, _ in SEEDS:
        check_decode(data, version)


# --------------------------------------------------------------------------- what the fuzzer found

SIGNALLING_NAN = struct.pack("<I", 0x7F800001)  # float32 sNaN; through a Python float it becomes 0x7FC00001


def _patched_after(data: bytes, marker: bytes, skip: int) -> bytes:
    i = data.index(marker) + len(marker) + skip
    return data[:i] + SIGNALLING_NAN + data[i + 4 :]


def _snan_cases():
    fixture = {name: data for name, data, _ in SEEDS}.get("frame-motive-1.9.0-001.bin")
    v30, v41 = Version(3, 0), Version(4, 1)
    defs30, defs41 = encode(model_definitions(v30), v30), encode(model_definitions(v41), v41)
    cases = []
    if fixture is not None:
        # the rigid body of the 2.9 frame: id 2, then x (offset 117), ..., mean error at offset 209
        cases.append(pytest.param(fixture[:117] + SIGNALLING_NAN + fixture[121:], Version(2, 9), id="2.9 frame rigid body x"))
        cases.append(
            pytest.param(fixture[:209] + SIGNALLING_NAN + fixture[213:], Version(2, 9), id="2.9 frame rigid body mean error")
        )
    cases += [
        pytest.param(_patched_after(defs30, b"FP-1\0", 0), v30, id="3.0 force plate width"),
        pytest.param(_patched_after(defs30, b"FP-1\0", 24), v30, id="3.0 force plate calibration"),
        pytest.param(_patched_after(defs41, b"am1\0", 4), v41, id="4.1 asset marker x"),
        pytest.param(_patched_after(defs41, b"am1\0", 16), v41, id="4.1 asset marker size"),
    ]
    return cases


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")
@pytest.mark.parametrize("data, version", _snan_cases())
def test_signalling_nan_survives_a_round_trip(data, version):
    assert encode(decode(data, version), version) == data


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_encoding_a_force_plate_with_a_signalling_nan_does_not_warn():
    v = Version(3, 0)
    data = _patched_after(encode(model_definitions(v), v), b"FP-1\0", 24)
    encode(decode(data, v), v)


@pytest.mark.parametrize("version", ["4.1", "4.2"])
@pytest.mark.parametrize("field", ["mid_exposure_ticks", "data_received_ticks", "transmit_ticks"])
def test_a_tick_counter_out_of_range_makes_the_frame_malformed(version, field):
    # uint64 on the wire, QueryPerformanceCounter values in practice: 2**63 and up would overflow every
    # signed clock computation of a take, so the frame is refused where it is read, by both readers
    from rig.natnet import FrameOfData, NatNetDecodeError, decode, encode
    from rig.natnet.decode import frame_suffix_of

    frame = FrameOfData(1234, mid_exposure_ticks=10, data_received_ticks=11, transmit_ticks=12)
    assert decode(encode(frame, version), version).transmit_ticks == 12
    setattr(frame, field, 2**64 - 1)
    packet = encode(frame, version)
    for read in (lambda: decode(packet, version), lambda: frame_suffix_of(packet, version)):
        with pytest.raises(NatNetDecodeError, match=field):
            read()
    setattr(frame, field, 2**63 - 1)  # the largest it may be
    assert getattr(decode(encode(frame, version), version), field) == 2**63 - 1
