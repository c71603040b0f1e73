"""Property tests of the NatNet codec: encode -> decode -> encode, for every supported version.

For a random valid message ``m`` of version ``v`` (``natnet_strategies``)::

    p = encode(m, v); m2 = decode(p, v)
    encode(m2, v) == p                      # byte for byte
    to_jsonable(m2) == to_jsonable(m)       # value for value (floats compared exactly)

plus the fixed facts of ``shared/reference/natnet-protocol.md``: sections a
version lacks are refused, 4.1 frames skip sections a newer server adds,
unknown 4.1 descriptions survive, and the minimum frame sizes of Appendix A.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from natnet_strategies import connects, frames, messages, model_definitions, server_infos, small_messages
from rig.natnet import (
    SUPPORTED,
    NatNetEncodeError,
    Version,
    decode,
    decode_header,
    encode,
    AnalogData,
    AssetData,
    AssetDescription,
    ConnectForm,
    DeviceDescription,
    FrameOfData,
    LabeledMarkers,
    MarkerSetDescription,
    ModelDefinitions,
    RigidBodies,
    RigidBodyDescription,
    RigidBodyMarkers,
    SkeletonData,
    UnknownDescription,
)
from rig.natnet.jsonview import to_jsonable
from rig.natnet.layout import SUFFIX_FIELDS

VERSIONS = pytest.mark.parametrize("v", SUPPORTED, ids=str)
MAX_PAYLOAD = 0xFFFF

# deadline=None: the first examples pay numpy/hypothesis warm-up. too_slow: the
# force-plate calibration matrix (144 floats) makes some draws large.
def examples(n: int) -> settings:
    return settings(max_examples=n, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def exact(value):
    """``value`` with every float replaced by its hex form: exact, sign-aware, NaN == NaN.

    The message objects hold float32 arrays (and float32-exact Python floats),
    so the JSON views of a message and of its decoded copy must agree to the
    last bit; ``float.hex`` keeps that strict while letting a NaN (a 4-byte
    ``Response`` read as float) compare equal to itself.
    """
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, dict):
        return {k: exact(x) for k, x in value.items()}
    if isinstance(value, (list, tuple)):
        return [exact(x) for x in value]
    return value


def assert_roundtrip(m, v):
    p = encode(m, v)
    message_id, length = decode_header(p)
    assert message_id == int(m.message_id)
    assert length == len(p) - 4 < MAX_PAYLOAD
    m2 = decode(p, v)
    assert type(m2) is type(m)
    assert encode(m2, v) == p
    assert exact(to_jsonable(m2)) == exact(to_jsonable(m))
    return p, m2


# --------------------------------------------------------------------------- properties


@VERSIONS
@examples(80)
@given(data=st.data())
def test_frame_roundtrip(v, data):
    assert_roundtrip(data.draw(frames(v), label="frame"), v)


@VERSIONS
@examples(50)
@given(data=st.data())
def test_model_definitions_roundtrip(v, data):
    assert_roundtrip(data.draw(model_definitions(v), label="model_definitions"), v)


@VERSIONS
@examples(15)
@given(data=st.data())
def test_server_info_roundtrip(v, data):
    info = data.draw(server_infos(v), label="server_info")
    _, info2 = assert_roundtrip(info, v)
    assert info2.same_server(info)
    assert (info2.clock_frequency is None) == (v < (3, 0))


@examples(150)
@given(m=connects())
def test_connect_roundtrip(m):
    _, m2 = assert_roundtrip(m, None)
    assert m2.form is m.form
    assert m2.trailer == m.trailer


@examples(150)
@given(m=small_messages())
def test_small_message_roundtrip(m):
    assert_roundtrip(m, None)


@VERSIONS
@examples(25)
@given(data=st.data())
def test_any_message_roundtrip(v, data):
    assert_roundtrip(data.draw(messages(v), label="message"), v)


@pytest.mark.parametrize("v", [Version(4, 1), Version(4, 2)], ids=str)
@examples(30)
@given(data=st.data())
def test_future_frame_section_is_skipped(v, data):
    """A 4.1 reader skips a section that a newer server puts before the suffix (§5.1 size fields)."""
    frame = data.draw(frames(v), label="frame")
    p = encode(frame, v)
    tail = 50 + 4  # suffix '<IIdQQQIIh' + EndOfData
    extra = struct.pack("<ii", 0, 4) + b"\xde\xad\xbe\xef"  # count=0, size=4, 4 bytes
    injected = struct.pack("<HH", 7, len(p) - 4 + len(extra)) + p[4:-tail] + extra + p[-tail:]
    decoded = decode(injected, v)
    for name in SUFFIX_FIELDS:
        assert getattr(decoded, name) == getattr(frame, name), name
    assert exact(to_jsonable(decoded)) == exact(to_jsonable(frame))
    assert encode(decoded, v) == p  # the unknown section is dropped, nothing else


# --------------------------------------------------------------------------- fixed facts


@pytest.mark.parametrize(
    ("v", "frame", "what"),
    [
        ("3.0", FrameOfData(1, assets=[AssetData(1)]), "assets"),
        ("4.0", FrameOfData(1, assets=[AssetData(1)]), "assets"),
        ("2.0", FrameOfData(1, skeletons=[SkeletonData(1)]), "skeletons"),
        ("2.2", FrameOfData(1, labeled_markers=LabeledMarkers.from_columns([1], [[0, 0, 0]])), "labeled markers"),
        ("2.7", FrameOfData(1, force_plates=[AnalogData(1)]), "force plates"),
        ("2.10", FrameOfData(1, devices=[AnalogData(1)]), "devices"),
        (
            "3.0",
            FrameOfData(1, rigid_bodies=RigidBodies.from_columns([1], [[0, 0, 0]], [[0, 0, 0, 1]], markers=(RigidBodyMarkers([[1, 2, 3]]),))),
            "rigid-body markers",
        ),
    ],
    ids=lambda x: x if isinstance(x, str) else "",
)
def test_section_the_version_lacks_is_refused(v, frame, what):
    with pytest.raises(NatNetEncodeError):
        encode(frame, v)


def test_empty_sections_the_version_lacks_are_fine():
    assert decode(encode(FrameOfData(5, assets=[], skeletons=[]), "2.0"), "2.0").frame_number == 5


@pytest.mark.parametrize("v", ["2.5", "3.0", "4.0"])
def test_asset_and_unknown_descriptions_need_41(v):
    for d in (AssetDescription("a", 1, 2), UnknownDescription(7, b"xyz")):
        with pytest.raises(NatNetEncodeError):
            encode(ModelDefinitions([d]), v)


@pytest.mark.parametrize("v", ["4.1", "4.2"])
def test_unknown_description_roundtrips_in_41(v):
    defs = ModelDefinitions(
        [
            MarkerSetDescription("all", ("a", "b")),
            UnknownDescription(7, b"\x01\x02\x03\x00\xff"),
            RigidBodyDescription("rb", 3, -1, [0.5, 0.25, 0.125], marker_positions=[[1, 2, 3]], marker_required_labels=[0], marker_names=("m",)),
            UnknownDescription(1234, b""),
            DeviceDescription(9, "dev", "SN1", 1, 0, ("ch",)),
        ]
    )
    if v == "4.2":
        defs.descriptions[2].orientation_offset = np.array([0, 0, 0, 1], "<f4")
    p, defs2 = assert_roundtrip(defs, v)
    unknown = defs2.of_type(UnknownDescription)
    assert [(d.type, d.data) for d in unknown] == [(7, b"\x01\x02\x03\x00\xff"), (1234, b"")]
    assert [type(d).__name__ for d in defs2.descriptions] == [type(d).__name__ for d in defs.descriptions]
    # the size field of the unknown one: type 7, 5 bytes
    assert struct.pack("<ii", 7, 5) + b"\x01\x02\x03\x00\xff" in p


# Appendix A gives 3.0-4.0 and >= 4.1; the 2.x sizes follow from §5.1 (section
# counts) and §5.4 (suffix): prefix 4 + 4 per section + suffix + EndOfData 4.
MIN_FRAME_PAYLOAD = {
    "2.5": 4 + 5 * 4 + 12 + 4,
    "2.6": 4 + 5 * 4 + 18 + 4,
    "2.7": 4 + 5 * 4 + 22 + 4,
    "2.9": 4 + 6 * 4 + 22 + 4,
    "2.10": 4 + 6 * 4 + 22 + 4,
    "3.0": 78,
    "3.1": 78,
    "4.0": 78,
    "4.1": 122,
    "4.2": 122,
}


@VERSIONS
def test_minimum_empty_frame_payload(v):
    p = encode(FrameOfData(0), v)
    assert len(p) - 4 == MIN_FRAME_PAYLOAD[str(v)]
    assert decode_header(p) == (7, MIN_FRAME_PAYLOAD[str(v)])
    assert p.endswith(b"\0\0\0\0")
    f = decode(p, v)
    assert f.frame_number == 0 and len(f.rigid_bodies) == 0 and f.assets == []


def test_connect_forms_cover_every_form():
    seen = set()

    @settings(max_examples=200, deadline=None, derandomize=True)  # every form, every run: not by luck
    @given(m=connects())
    def collect(m):
        seen.add((type(m).__name__, m.form))

    collect()
    assert {form for _, form in seen} == set(ConnectForm)
    assert {name for name, _ in seen} == {"Connect", "Discovery"}


# --------------------------------------------------------------------------- known codec defects (rig/ is not ours to edit)
#
# Outside the valid-object round trip above: real datagrams with odd content
# (signalling NaNs in stale memory, names without NUL) still come back byte for byte.

_SNAN = struct.pack("<I", 0x7F800001)  # a signalling float32 NaN (quiet bit clear)


def _frame_210_with_one_body() -> bytes:
    bodies = RigidBodies.from_columns(
        [1], [[0, 0, 0]], [[0, 0, 0, 1]], markers=(RigidBodyMarkers(np.zeros((0, 3), "<f4"), np.zeros(0, "<i4"), np.zeros(0, "<f4")),)
    )
    return encode(FrameOfData(1, rigid_bodies=bodies, latency=0.0, timestamp=0.0, params=0), "2.10")


def test_pre30_rigid_body_head_keeps_float32_bits():
    p = bytearray(_frame_210_with_one_body())
    x = 4 + 16 + 4  # header, frame number + 3 counts, body id -> position x
    p[x : x + 4] = _SNAN
    frame = decode(bytes(p), "2.10")
    assert frame.rigid_bodies.position.view("<u4")[0, 0] == 0x7F800001  # the decoder keeps it
    assert encode(frame, "2.10") == bytes(p)


def test_pre30_rigid_body_mean_error_keeps_float32_bits():
    p = bytearray(_frame_210_with_one_body())
    e = 4 + 16 + 32 + 4  # header, frame number + 3 counts, body head (32), marker count -> mean error
    p[e : e + 4] = _SNAN
    frame = decode(bytes(p), "2.10")
    assert encode(frame, "2.10") == bytes(p)


def test_ping_without_nul_has_no_trailer():
    m = decode(struct.pack("<HH", 0, 4) + b"Ping")
    assert m.form is ConnectForm.PING and m.name == "Ping"
    assert m.trailer == b""


def test_server_info_with_unterminated_name_reencodes():
    d = struct.pack("<HH", 1, 264) + b"M" * 256 + bytes([3, 1, 0, 0, 2, 10, 0, 0])
    assert encode(decode(d)) == d


@pytest.mark.parametrize("version", [Version(3, 0), Version(4, 0), Version(4, 1), Version(4, 2)])
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_frame_suffix_of_agrees_with_decode(version, data):
    from rig.natnet import frame_suffix_of

    frame = data.draw(frames(version))
    packet = encode(frame, version)
    decoded = decode(packet, version)
    assert all(getattr(decoded, key) == value for key, value in frame_suffix_of(packet, version).items())
