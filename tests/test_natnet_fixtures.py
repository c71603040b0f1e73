"""The NatNet codec against real packets captured from Motive and NatNetLib.

The packets are in ``../shared/fixtures/natnet/`` (see its README); the values asserted
here are the ones the original projects' tests assert (``../shared/reference/natnet-clients.md``
§3.2 for ``mje-nz/python_natnet``, §3.3 for ``ikbenmacje/python-optirx``), plus facts that
follow from them (e.g. ``timestamp == frame_number / 120`` and cross-checks between the
frames and the model definitions of the same Motive session).
"""

from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
from conftest import NATNET_FIXTURES, natnet_fixture_stream_version, natnet_fixture_version

from rig.natnet import (
    SUPPORTED,
    CameraDescription,
    Connect,
    ConnectForm,
    FrameOfData,
    MarkerSetDescription,
    ModelDefinitions,
    NatNetDecodeError,
    NatNetEncodeError,
    RequestModelDef,
    RigidBodyDescription,
    ServerInfo,
    SkeletonDescription,
    Version,
    decode,
    encode,
    frame_number_of,
    frame_params_of,
)
from rig.natnet.jsonview import to_jsonable
from rig.natnet.layout import layout_for

# --------------------------------------------------------------------------- inventory

#: name -> (bytes, sha256[:16]) from natnet-clients.md §3.2/§3.3.
FIXTURES = {
    "connect_packet_v2.bin": (268, "11d844dfcb245561"),
    "serverinfo_packet_v2.bin": (268, "df192ecf4952b0a6"),
    "requestmodeldef_packet_v2.bin": (4, "fb5e512425fc9449"),
    "mocapframe_packet_v2.bin": (3061, "91f23404c389bb32"),
    "modeldef_packet_v2.bin": (2088, "4b56c3598acd8509"),
    "modeldef_packet_skeleton_v3.bin": (1670, "1b0f62af299c6513"),
    "modeldef_packet_v3_2.bin": (511, "eb616c6580544ad3"),
    "frame-motive-1.5.0-000.bin": (268, "c704d1d815ab7252"),
    "frame-motive-1.5.0-001.bin": (325, "5e3c44e77d446e98"),
    "frame-motive-1.5.0-002.bin": (325, "641a3f35f211f805"),
    "frame-motive-1.7.2-000.bin": (268, "feee86109d97d192"),
    "frame-motive-1.7.2-001.bin": (343, "9f30d0ee238bd55d"),
    "frame-motive-1.7.2-002.bin": (343, "0d7981b61cb13d1e"),
    "frame-motive-1.9.0-000.bin": (268, "78d7c51c4944cfe1"),
    "frame-motive-1.9.0-001.bin": (319, "a129a5e5e701654c"),
    "frame-motive-1.9.0-002.bin": (319, "3050e4d61fb07233"),
}
ALL = sorted(FIXTURES)
FRAMES = [n for n in ALL if n.startswith("mocapframe") or (n.startswith("frame-motive") and not n.endswith("-000.bin"))]
MODEL_DEFS = [n for n in ALL if n.startswith("modeldef")]
VERSIONED = FRAMES + MODEL_DEFS

#: Versions to try a packet with: every supported one, a few older layouts, "0.x" (= latest) and one newer than known.
ALL_VERSIONS = [Version(1, 0), Version(2, 0), Version(2, 1), Version(2, 3), *SUPPORTED, Version(0, 0), Version(4, 3)]

# The Motive 21-bone baseline skeleton, in stream order, with each bone's parent (by name suffix).
BONES = [
    ("Hip", None), ("Ab", "Hip"), ("Chest", "Ab"), ("Neck", "Chest"), ("Head", "Neck"),
    ("LShoulder", "Chest"), ("LUArm", "LShoulder"), ("LFArm", "LUArm"), ("LHand", "LFArm"),
    ("RShoulder", "Chest"), ("RUArm", "RShoulder"), ("RFArm", "RUArm"), ("RHand", "RFArm"),
    ("LThigh", "Hip"), ("LShin", "LThigh"), ("LFoot", "LShin"),
    ("RThigh", "Hip"), ("RShin", "RThigh"), ("RFoot", "RShin"),
    ("LToe", "LFoot"), ("RToe", "RFoot"),
]  # fmt: skip

# The 37 markers of Motive's baseline skeleton marker set (python_natnet tests), in stream order.
BASELINE_MARKERS = [
    "WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack", "BackTop", "Chest", "BackLeft",
    "BackRight", "HeadTop", "HeadFront", "HeadSide", "LShoulderBack", "LShoulderTop",
    "LElbowOut", "LUArmHigh", "LHandOut", "LWristOut", "LWristIn", "RShoulderBack",
    "RShoulderTop", "RElbowOut", "RUArmHigh", "RHandOut", "RWristOut", "RWristIn",
    "LKneeOut", "LThigh", "LAnkleOut", "LShin", "LToeOut", "LToeIn", "RKneeOut", "RThigh",
    "RAnkleOut", "RShin", "RToeOut", "RToeIn",
]  # fmt: skip


def load(name: str) -> bytes:
    path = NATNET_FIXTURES / name
    if not path.is_file():
        pytest.skip(f"fixture {path} not found")
    return path.read_bytes()


def version_of(name: str) -> Version | None:
    return natnet_fixture_version(name, load(name))


def decoded(name: str):
    return decode(load(name), version_of(name))


def assert_almost(actual, expected, decimal: int) -> None:
    """optirx's ``assert_almost_equal``: every element within half a unit of the ``decimal``-th place."""
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    assert actual.shape == expected.shape
    diff = np.abs(actual - expected)
    assert np.all(diff < 0.5 * 10.0**-decimal), f"not equal to {decimal} decimals:\n{actual}\n{expected}\ndiff {diff.max():.2e}"


def approx(values, abs=0.005):
    return pytest.approx(np.asarray(values, dtype=float).tolist(), abs=abs)


def with_payload(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


# --------------------------------------------------------------------------- every fixture


def test_fixture_directory_holds_exactly_the_known_packets():
    # deliberately not the skipping ``fixtures_dir`` fixture: a missing directory must fail here, once
    assert NATNET_FIXTURES.is_dir(), f"NatNet fixtures not found at {NATNET_FIXTURES}"
    assert sorted(p.name for p in NATNET_FIXTURES.glob("*.bin")) == ALL


def test_fixtures_dir_fixture_points_at_the_shared_packets(fixtures_dir):
    assert fixtures_dir == NATNET_FIXTURES
    assert (fixtures_dir / "README.md").is_file()


@pytest.mark.parametrize("name", ALL)
def test_fixture_is_byte_identical_to_the_reference(name):
    data = load(name)
    size, sha = FIXTURES[name]
    assert len(data) == size
    assert hashlib.sha256(data).hexdigest()[:16] == sha
    message_id, length = struct.unpack_from("<HH", data)
    assert length == len(data) - 4


@pytest.mark.parametrize("name", ALL)
def test_encode_of_decode_is_byte_identical(name):
    data = load(name)
    version = version_of(name)
    assert encode(decode(data, version), version) == data


@pytest.mark.parametrize("name", ALL)
def test_bytes_after_the_announced_payload_are_ignored(name):
    data = load(name)
    version = version_of(name)
    assert encode(decode(data + b"\0\xff", version), version) == data


@pytest.mark.parametrize("name", ALL)
def test_version_is_needed_exactly_for_frames_and_model_definitions(name):
    data = load(name)
    if name in VERSIONED:
        assert version_of(name) == natnet_fixture_stream_version(name)
        with pytest.raises(NatNetDecodeError) as info:
            decode(data)
        assert info.value.field == "version"
        assert info.value.message == ("frame" if name in FRAMES else "model_definitions")
    else:
        assert version_of(name) is None
        message = decode(data)
        # ... and the stream's version changes nothing for them
        again = decode(data, natnet_fixture_stream_version(name))
        assert type(again) is type(message)
        assert encode(again) == encode(message) == data


# --------------------------------------------------------------------------- JSON view

FRAME_KEYS = {
    "message", "frame_number", "marker_sets", "rigid_bodies", "skeletons", "labeled_markers", "timecode",
    "timecode_subframe", "timestamp", "mid_exposure_ticks", "data_received_ticks", "transmit_ticks", "params",
}  # fmt: skip
RIGID_BODY_KEYS = {"id", "position", "orientation", "mean_error", "tracking_valid"}
LABELED_MARKER_KEYS = {"id", "model_id", "marker_id", "position", "size", "params", "residual"}
SERVER_INFO_KEYS = {
    "message", "app_name", "app_version", "natnet_version", "clock_frequency", "data_port", "multicast", "multicast_group",
}  # fmt: skip


@pytest.mark.parametrize("name", ALL)
def test_json_view_is_serialisable_and_has_the_promised_keys(name):
    message = decoded(name)
    view = to_jsonable(message)
    text = json.dumps(view)
    back = json.loads(text)
    assert isinstance(back["message"], str) and back["message"]
    if isinstance(message, ServerInfo):
        assert back["message"] == "server_info"
        assert SERVER_INFO_KEYS <= back.keys()
        assert back["app_name"] == message.app_name
        assert back["natnet_version"] == str(message.natnet_version)
    elif isinstance(message, ModelDefinitions):
        assert back["message"] == "model_definitions"
        assert len(back["descriptions"]) == len(message.descriptions)
        for d in back["descriptions"]:
            assert {"type", "name", "id"} <= d.keys()
    elif isinstance(message, FrameOfData):
        assert back["message"] == "frame"
        assert FRAME_KEYS <= back.keys()
        assert back["frame_number"] == message.frame_number
        assert len(back["rigid_bodies"]) == len(message.rigid_bodies)
        for body in back["rigid_bodies"]:
            assert RIGID_BODY_KEYS <= body.keys()
            assert len(body["position"]) == 3 and len(body["orientation"]) == 4
        assert len(back["skeletons"]) == len(message.skeletons)
        for skeleton in back["skeletons"]:
            assert {"id", "bones"} <= skeleton.keys()
            for bone in skeleton["bones"]:
                assert RIGID_BODY_KEYS <= bone.keys()
        assert len(back["labeled_markers"]) == len(message.labeled_markers)
        for marker in back["labeled_markers"]:
            assert LABELED_MARKER_KEYS <= marker.keys()
            assert marker["id"] & 0xFFFFFFFF == (marker["model_id"] << 16) | marker["marker_id"]
        for s, s_json in zip(message.marker_sets, back["marker_sets"]):
            assert s_json["name"] == s.name and len(s_json["positions"]) == len(s.positions)
    else:
        assert back["message"] in {"connect", "request_model_definitions"}


def test_json_view_of_the_v2_frame_carries_its_values():
    view = json.loads(json.dumps(to_jsonable(decoded("mocapframe_packet_v2.bin"))))
    assert view["frame_number"] == 109238
    assert [s["name"] for s in view["marker_sets"]] == ["RigidBody 1", "Karlie", "all"]
    assert view["rigid_bodies"][0]["id"] == 1 and view["rigid_bodies"][0]["tracking_valid"] is False
    assert view["skeletons"][0]["id"] == 4 and len(view["skeletons"][0]["bones"]) == 21
    first, last = view["labeled_markers"][0], view["labeled_markers"][43]
    assert (first["model_id"], first["marker_id"]) == (4, 5)
    assert (last["model_id"], last["marker_id"]) == (0, 7637)
    assert view["timestamp"] == pytest.approx(910.32, abs=0.005)
    assert view["params"] == 0 and view["recording"] is False and view["models_changed"] is False


def test_json_view_of_a_real_frame_is_strict_json():
    json.dumps(to_jsonable(decoded("mocapframe_packet_v2.bin")), allow_nan=False)


# --------------------------------------------------------------------------- handshake packets


@pytest.mark.parametrize(
    "name, version",
    [
        ("frame-motive-1.5.0-000.bin", Version(2, 5, 0, 0)),
        ("frame-motive-1.7.2-000.bin", Version(2, 7, 0, 0)),
        ("frame-motive-1.9.0-000.bin", Version(2, 9, 0, 0)),
    ],
)
def test_optirx_server_info(name, version):
    info = decode(load(name))
    assert isinstance(info, ServerInfo)
    assert info.app_name == "NatNetLib"
    assert info.app_version == version
    assert info.natnet_version == version
    # the 264-byte 2.x form carries no connection info
    assert info.clock_frequency is None and info.data_port is None
    assert info.multicast is None and info.multicast_group is None


def test_serverinfo_packet_v2():
    info = decode(load("serverinfo_packet_v2.bin"))
    assert isinstance(info, ServerInfo)
    assert info.app_name == "Motive"
    assert info.app_version == Version(1, 10)
    assert info.natnet_version == Version(2, 10)
    assert info.clock_frequency is None
    assert info.data_port is None and info.multicast is None and info.multicast_group is None


def test_connect_packet_v2():
    connect = decode(load("connect_packet_v2.bin"))
    assert type(connect) is Connect
    assert connect.name == "NatNetLib"
    assert connect.app_version == Version(2, 10)
    assert connect.natnet_version == Version(2, 10)
    assert connect.form is ConnectForm.SENDER


def test_requestmodeldef_packet_v2():
    data = load("requestmodeldef_packet_v2.bin")
    request = decode(data)
    assert isinstance(request, RequestModelDef)
    assert data == b"\x04\x00\x00\x00"
    assert request.padding == b""


# --------------------------------------------------------------------------- frames: NatNet 2.5 (Motive 1.5.0)

RB_150 = [(-0.3015673756599426, 0.08478303998708725, 1.1143304109573364),
          (-0.23079043626785278, 0.04755447059869766, 1.1353150606155396),
          (-0.25711703300476074, -0.014958729967474937, 1.1209092140197754)]  # fmt: skip
OTHER_150 = [(-0.24560749530792236, 0.1687806248664856, 1.2753326892852783),
             (-0.11109362542629242, 0.1273186355829239, 1.2400494813919067)]  # fmt: skip


@pytest.mark.parametrize("name, frame_number", [("frame-motive-1.5.0-001.bin", 92881), ("frame-motive-1.5.0-002.bin", 92882)])
def test_frames_natnet_2_5(name, frame_number):
    frame = decode(load(name), Version(2, 5))
    assert isinstance(frame, FrameOfData)
    assert frame.frame_number == frame_number
    sets = {s.name: s.positions for s in frame.marker_sets}
    assert set(sets) == {"all", "Rigid Body 1"}
    assert_almost(sets["Rigid Body 1"], RB_150, 4)
    assert len(frame.rigid_bodies) == 1
    assert frame.rigid_bodies.id.tolist() == [1]
    assert frame.rigid_bodies.markers[0].ids.tolist() == [1, 2, 3]
    assert_almost(frame.rigid_bodies.markers[0].positions, RB_150, 3)
    assert len(frame.legacy_markers) == 2
    assert_almost(frame.legacy_markers, OTHER_150, 3)
    assert frame.skeletons == []
    assert len(frame.labeled_markers) == 3
    assert frame.labeled_markers.id.tolist() == [1, 2, 3]  # no model id in the high word before Motive 1.9
    assert_almost(frame.labeled_markers.position, sets["Rigid Body 1"], 6)
    # NatNet 2.5 has no frame timestamp and no params (natnet-decode: ``timestamp.is_none()``)
    assert frame.timestamp is None
    assert frame.params is None
    assert frame.mid_exposure_ticks is None and frame.data_received_ticks is None and frame.transmit_ticks is None
    assert frame.force_plates == [] and frame.devices == [] and frame.assets == []
    assert not frame.recording and not frame.models_changed
    assert frame.timecode == 0 and frame.timecode_subframe == 0


# --------------------------------------------------------------------------- frames: NatNet 2.7 (Motive 1.7.2)

RB_172 = [(-0.053690, 0.099419, -1.398518), (0.047905, 0.115714, -1.436263), (0.023839, 0.072290, -1.388070)]
OTHER_172 = [(-0.254053, 0.055445, -1.432309), (-0.281266, 0.049510, -1.421349)]


@pytest.mark.parametrize("name, frame_number", [("frame-motive-1.7.2-001.bin", 411213), ("frame-motive-1.7.2-002.bin", 411214)])
def test_frames_natnet_2_7(name, frame_number):
    frame = decode(load(name), Version(2, 7))
    assert frame.frame_number == frame_number
    sets = {s.name: s.positions for s in frame.marker_sets}
    assert set(sets) == {"all", "Rigid Body 1"}
    assert_almost(sets["Rigid Body 1"], RB_172, 4)
    assert frame.rigid_bodies.id.tolist() == [1]
    assert frame.rigid_bodies.markers[0].ids.tolist() == [1, 2, 3]
    assert frame.rigid_bodies.tracking_valid.tolist() == [True]
    assert len(frame.legacy_markers) == 2
    assert_almost(frame.legacy_markers, OTHER_172, 3)
    assert frame.skeletons == []
    assert len(frame.labeled_markers) == 3
    assert frame.labeled_markers.id.tolist() == [1, 2, 3]
    # timestamp (double from 2.7) and params are present; Motive runs at 120 Hz here
    assert frame.timestamp == pytest.approx(frame_number / 120, abs=1e-9)
    assert frame.params == 0
    assert not frame.recording and not frame.models_changed
    # fLatency carries the timestamp in Motive 1.7 (float32)
    assert frame.latency == pytest.approx(frame.timestamp, rel=1e-6)


def test_frame_natnet_2_7_timestamp():
    assert decode(load("frame-motive-1.7.2-001.bin"), "2.7").timestamp == pytest.approx(3426.775, abs=1e-6)


# --------------------------------------------------------------------------- frames: NatNet 2.9 (Motive 1.9.0)

TRIANGLE_190 = [(0.344206, 0.015133, 0.150544), (0.193836, 0.015162, 0.155252), (0.200077, 0.016285, 0.355402)]


@pytest.mark.parametrize(
    "name, frame_number", [("frame-motive-1.9.0-001.bin", 11823217), ("frame-motive-1.9.0-002.bin", 11823218)]
)
def test_frames_natnet_2_9(name, frame_number):
    frame = decode(load(name), Version(2, 9))
    assert frame.frame_number == frame_number
    sets = {s.name: s.positions for s in frame.marker_sets}
    assert set(sets) == {"all", "Triangle"}
    assert_almost(sets["Triangle"], TRIANGLE_190, 4)
    assert frame.rigid_bodies.markers[0].ids.tolist() == [1, 2, 3]
    assert len(frame.legacy_markers) == 0
    assert frame.skeletons == []
    markers = frame.labeled_markers
    assert len(markers) == 3
    assert markers.id.tolist() == [(2 << 16) | 1, (2 << 16) | 2, (2 << 16) | 3]
    assert markers.model_id.tolist() == [2, 2, 2]
    assert markers.marker_id.tolist() == [1, 2, 3]
    assert markers.params.tolist() == [10, 10, 10]  # point-cloud solved | has model
    assert not markers.occluded.any()
    # the markers' model is the rigid body
    assert frame.rigid_bodies.id.tolist() == [2]
    assert frame.rigid_bodies.tracking_valid.tolist() == [True]
    assert_almost(markers.position, sets["Triangle"], 6)
    # the force-plate count (from 2.9) is there and 0
    assert frame.force_plates == []
    assert frame.timestamp == pytest.approx(frame_number / 120, abs=1e-9)
    assert frame.latency == pytest.approx(frame.timestamp, rel=1e-6)
    assert frame.params == 0
    assert not frame.recording and not frame.models_changed


# --------------------------------------------------------------------------- frame: NatNet 2.10 (Motive 1.10)


@pytest.fixture(scope="module")
def frame_v2() -> FrameOfData:
    return decode(load("mocapframe_packet_v2.bin"), Version(2, 10))


def test_frame_v2_header_and_marker_sets(frame_v2):
    assert frame_v2.frame_number == 109238
    assert [s.name for s in frame_v2.marker_sets] == ["RigidBody 1", "Karlie", "all"]
    assert [len(s.positions) for s in frame_v2.marker_sets] == [3, 37, 40]
    # 'all' is the concatenation of the other sets
    all_positions = np.concatenate([frame_v2.marker_sets[0].positions, frame_v2.marker_sets[1].positions])
    np.testing.assert_array_equal(frame_v2.marker_sets[2].positions, all_positions)


def test_frame_v2_rigid_body(frame_v2):
    bodies = frame_v2.rigid_bodies
    assert len(bodies) == 1
    assert bodies.id.tolist() == [1]
    assert bodies.position[0].tolist() == approx((1.38, 1.21, 1.62))
    assert bodies.orientation[0].tolist() == approx((-0.74, 0.51, 0.12, -0.42))
    assert float(bodies.mean_error[0]) == pytest.approx(0.0)
    assert bodies.tracking_valid.tolist() == [False]
    assert bodies.markers[0].ids.tolist() == [1, 2, 3]
    np.testing.assert_array_equal(bodies.markers[0].positions, frame_v2.marker_sets[0].positions)


def test_frame_v2_skeleton(frame_v2):
    assert len(frame_v2.skeletons) == 1
    skeleton = frame_v2.skeletons[0]
    assert skeleton.id == 4
    bones = skeleton.bones
    assert len(bones) == 21
    assert int(bones.id[0]) == 262145
    assert int(bones.id[20]) == 262165
    assert sorted(bones.id.tolist()) == list(range(262145, 262166))  # (4 << 16) | 1..21
    assert sorted(bones.bone_id.tolist()) == list(range(1, 22))
    assert set((bones.id.view("<u4") >> 16).tolist()) == {4}
    assert bones.position[0].tolist() == approx((0.50, 0.85, 0.43))
    assert bones.orientation[0].tolist() == approx((0.02, 0.80, 0.01, 0.60))
    assert bones.position[20].tolist() == approx((-0.00, -0.06, 0.13))
    assert bones.orientation[20].tolist() == approx((-0.00, 0.00, 0.00, -1.00))
    # 2.x bones carry marker arrays; Motive sends none
    assert [len(m.positions) for m in bones.markers] == [0] * 21


def test_frame_v2_labeled_markers(frame_v2):
    markers = frame_v2.labeled_markers
    assert len(markers) == 44
    assert (int(markers.model_id[0]), int(markers.marker_id[0])) == (4, 5)
    assert markers.position[0].tolist() == approx((0.54, 0.93, 0.28))
    assert float(markers.size[0]) == pytest.approx(0.02, abs=0.005)
    assert (int(markers.model_id[43]), int(markers.marker_id[43])) == (0, 7637)
    assert markers.position[43].tolist() == approx((1.13, 1.48, 1.42))
    assert float(markers.size[43]) == pytest.approx(0.01, abs=0.005)
    for i in (0, 43):  # point-cloud solved, not occluded, not model solved
        assert markers.params[i] & 0x02
        assert not markers.params[i] & 0x01
        assert not markers.params[i] & 0x04
    assert markers.residual.tolist() == [0.0] * 44  # no residual before 3.0


def test_frame_v2_suffix(frame_v2):
    assert frame_v2.force_plates == []
    assert frame_v2.devices == []  # no device section before 2.11
    assert frame_v2.timecode == 0
    assert frame_v2.timecode_subframe == 0
    assert frame_v2.timecode_string == "00:00:00:00.0"
    assert frame_v2.timestamp == pytest.approx(910.32, abs=0.005)
    assert frame_v2.timestamp == pytest.approx(109238 / 120, abs=1e-9)
    assert frame_v2.latency == pytest.approx(1.249, abs=0.001)
    assert frame_v2.params == 0
    assert not frame_v2.recording
    assert not frame_v2.models_changed
    assert not frame_v2.edit_mode and not frame_v2.bitstream_changed
    assert frame_v2.mid_exposure_ticks is None and frame_v2.transmit_ticks is None


def test_frame_v2_agrees_with_the_model_definitions_of_its_session(frame_v2):
    defs = decode(load("modeldef_packet_v2.bin"), Version(2, 10))
    assert [(s.name, len(s.marker_names)) for s in defs.marker_sets] == [
        (s.name, len(s.positions)) for s in frame_v2.marker_sets
    ]
    (skeleton,) = defs.skeletons
    assert skeleton.id == frame_v2.skeletons[0].id
    assert [b.id for b in skeleton.bones] == frame_v2.skeletons[0].bones.bone_id.tolist()
    assert [b.id for b in defs.rigid_bodies] == frame_v2.rigid_bodies.id.tolist()


# --------------------------------------------------------------------------- model definitions


def assert_baseline_skeleton(skeleton: SkeletonDescription, prefix: str) -> None:
    assert [b.name for b in skeleton.bones] == [prefix + bone for bone, _ in BONES]
    assert sorted(b.id for b in skeleton.bones) == list(range(1, 22))
    ids = {b.name: b.id for b in skeleton.bones}
    for bone, (suffix, parent) in zip(skeleton.bones, BONES):
        assert bone.parent_id == (0 if parent is None else ids[prefix + parent]), bone.name
        assert len(bone.marker_positions) == 0


def test_modeldef_packet_v2():
    defs = decode(load("modeldef_packet_v2.bin"), Version(2, 10))
    assert isinstance(defs, ModelDefinitions)
    d = defs.descriptions
    assert [type(x) for x in d] == [RigidBodyDescription, MarkerSetDescription, SkeletonDescription,
                                    MarkerSetDescription, MarkerSetDescription]  # fmt: skip
    rb = d[0]
    assert (rb.name, rb.id, rb.parent_id) == ("RigidBody 1", 1, -1)
    assert rb.offset.tolist() == [0.0, 0.0, 0.0]
    assert len(rb.marker_positions) == 0 and rb.marker_names is None  # no marker arrays before 3.0
    assert rb.orientation_offset is None
    assert d[1].name == "RigidBody 1"
    assert d[1].marker_names == ("Marker1", "Marker2", "Marker3")
    skeleton = d[2]
    assert (skeleton.name, skeleton.id) == ("Karlie", 4)
    assert len(skeleton.bones) == 21
    assert skeleton.bones[0].name == "Karlie_Hip" and skeleton.bones[-1].name == "Karlie_RToe"
    assert_baseline_skeleton(skeleton, "Karlie_")
    assert d[3].name == "Karlie"
    assert len(d[3].marker_names) == 37
    assert d[3].marker_names == tuple("Karlie_" + m for m in BASELINE_MARKERS)
    assert d[4].name == "all"
    assert len(d[4].marker_names) == 40
    assert d[4].marker_names == ("RigidBody 1_1", "RigidBody 1_2", "RigidBody 1_3") + d[3].marker_names


def test_modeldef_packet_skeleton_v3():
    defs = decode(load("modeldef_packet_skeleton_v3.bin"), Version(3, 0))
    d = defs.descriptions
    assert [type(x) for x in d] == [SkeletonDescription, MarkerSetDescription, MarkerSetDescription]
    skeleton = d[0]
    assert (skeleton.name, skeleton.id) == ("Skeleton 002", 3)
    assert len(skeleton.bones) == 21
    assert skeleton.bones[0].name == "Skeleton 002_Hip" and skeleton.bones[0].parent_id == 0
    assert skeleton.bones[-1].name == "Skeleton 002_RToe"
    assert_baseline_skeleton(skeleton, "Skeleton 002_")  # includes nMarkers == 0 for every bone
    assert all(len(b.marker_required_labels) == 0 for b in skeleton.bones)
    assert d[1].name == "Skeleton 002"
    assert d[1].marker_names == tuple(BASELINE_MARKERS)
    assert d[2].name == "all"
    assert d[2].marker_names == d[1].marker_names


CAMERAS_V3_2 = [
    # name, position, orientation (qx, qy, qz, qw); #28108 from natnet-clients.md §3.3, the others read at 4 dp
    ("Prime 13 #28108", (-1.6858, 2.5821, -3.4731), (0.0703, 0.9203, 0.2235, -0.3132)),
    ("Prime 13 #28107", (2.9151, 2.5611, -3.3611), (-0.0568, 0.9257, 0.2066, 0.3116)),
    ("Prime 13 #28105", (2.8537, 2.5932, 3.6284), (-0.2954, 0.3570, 0.1149, 0.8787)),
    ("Prime 13 #28106", (-1.7635, 2.6477, 3.7783), (-0.2456, -0.2883, -0.0831, 0.9218)),
]


def test_modeldef_packet_v3_2():
    defs = decode(load("modeldef_packet_v3_2.bin"), Version(3, 0))
    d = defs.descriptions
    assert len(d) == 7
    assert [type(x) for x in d] == [RigidBodyDescription, MarkerSetDescription, MarkerSetDescription] + [CameraDescription] * 4
    rb = d[0]
    assert (rb.name, rb.id, rb.parent_id) == ("crossbow", 54, -1)
    assert rb.marker_positions.shape == (7, 3)
    assert rb.marker_required_labels.tolist() == [0] * 7
    assert rb.marker_names is None  # names from 4.0
    assert np.all(np.linalg.norm(rb.marker_positions, axis=1) < 0.5)  # offsets of a hand-held object
    assert (d[1].name, d[1].marker_names) == ("crossbow", tuple(f"Marker{i}" for i in range(1, 8)))
    assert (d[2].name, d[2].marker_names) == ("all", tuple(f"crossbow_{i}" for i in range(1, 8)))
    for camera, (name, position, orientation) in zip(d[3:], CAMERAS_V3_2):
        assert camera.name == name
        assert camera.position.tolist() == approx(position, abs=1e-4)
        assert camera.orientation.tolist() == approx(orientation, abs=1e-4)
        assert float(np.linalg.norm(camera.orientation)) == pytest.approx(1.0, abs=1e-4)


# --------------------------------------------------------------------------- version sniffing helpers


@pytest.mark.parametrize("name", ALL)
def test_frame_number_and_params_without_decoding(name):
    data = load(name)
    message = decoded(name)
    if isinstance(message, FrameOfData):
        assert frame_number_of(data) == message.frame_number
        if message.params is not None:  # NatNet >= 2.6
            assert frame_params_of(data) == message.params
    else:
        assert frame_number_of(data) is None
        assert frame_params_of(data) is None


@pytest.mark.parametrize("length", [0, 2, 5])
def test_frame_params_of_a_frame_too_short_for_a_suffix_is_none(length):
    data = struct.pack("<HH", 7, length) + b"\xaa" * 12
    assert frame_params_of(data) is None


@pytest.mark.parametrize("length", [0, 3])
def test_frame_number_of_a_frame_without_a_frame_number_is_none(length):
    data = struct.pack("<HH", 7, length) + b"\xaa" * 8
    assert frame_number_of(data) is None


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("name", FRAMES)
def test_truncated_frame_raises_a_located_decode_error(name):
    data = load(name)
    version = version_of(name)
    payload = data[4:]
    for cut in range(len(payload)):
        datagram = with_payload(7, payload[:cut])  # a consistent header over a cut payload
        with pytest.raises(NatNetDecodeError) as info:
            decode(datagram, version)
        error = info.value
        assert error.message == "frame", cut
        assert isinstance(error.field, str) and error.field, cut
        assert type(error.offset) is int and 0 <= error.offset <= len(datagram), (cut, error.offset)
        assert f"{error.field} at byte {error.offset}" in str(error)


@pytest.mark.parametrize("name", FRAMES)
@pytest.mark.parametrize("keep", [4, 5, 8, 9, 100, -100, -7, -1])
def test_cut_datagram_raises_on_its_header(name, keep):
    data = load(name)
    with pytest.raises(NatNetDecodeError) as info:
        decode(data[:keep], version_of(name))
    assert info.value.message == "frame"
    assert info.value.field == "header.payload_length"
    assert info.value.offset == 2


def _labeled_marker_count_offset(data: bytes, version: Version) -> tuple[int, int]:
    """(offset, count) of the labeled-marker count of a 2.x frame without force plates or devices."""
    L = layout_for(version)
    n = len(decode(data, version).labeled_markers)
    tail = L.suffix.size + 4 + (4 if L.force_plates else 0) + (4 if L.devices else 0)
    offset = len(data) - tail - n * L.labeled_marker_dtype.itemsize - 4
    assert struct.unpack_from("<i", data, offset)[0] == n
    return offset, n


@pytest.mark.parametrize("name", ["mocapframe_packet_v2.bin", "frame-motive-1.9.0-001.bin", "frame-motive-1.5.0-001.bin"])
@pytest.mark.parametrize("count", [10**6, 2**31 - 1, -1, -(2**31)])
def test_huge_or_negative_labeled_marker_count_raises_before_allocating(name, count):
    data = load(name)
    version = version_of(name)
    offset, n = _labeled_marker_count_offset(data, version)
    patched = data[:offset] + struct.pack("<i", count) + data[offset + 4 :]
    with pytest.raises(NatNetDecodeError) as info:
        decode(patched, version)
    assert info.value.field == "labeled_markers.count"
    assert info.value.offset == offset
    assert str(count) in str(info.value)


@pytest.mark.parametrize("name", ["mocapframe_packet_v2.bin", "frame-motive-1.9.0-001.bin"])
@pytest.mark.parametrize("delta", [-1, 1])
def test_labeled_marker_count_off_by_one_raises(name, delta):
    data = load(name)
    version = version_of(name)
    offset, n = _labeled_marker_count_offset(data, version)
    patched = data[:offset] + struct.pack("<i", n + delta) + data[offset + 4 :]
    with pytest.raises(NatNetDecodeError):
        decode(patched, version)


@pytest.mark.parametrize("version", ALL_VERSIONS, ids=str)
@pytest.mark.parametrize("name", VERSIONED)
def test_wrong_version_raises_a_decode_error_or_decodes(name, version):
    data = load(name)
    try:
        message = decode(data, version)
    except NatNetDecodeError as error:
        assert error.message in {"frame", "model_definitions"}
        assert isinstance(error.field, str) and error.field
        assert 0 <= error.offset <= len(data)
        return
    assert isinstance(message, FrameOfData if name in FRAMES else ModelDefinitions)
    try:
        encode(message, version)
    except NatNetEncodeError:
        pass


@pytest.mark.parametrize("version", [v for v in ALL_VERSIONS if v.effective() >= (3, 0)], ids=str)
@pytest.mark.parametrize("name", FRAMES)
def test_a_2x_frame_is_not_mistaken_for_a_3x_or_4x_frame(name, version):
    with pytest.raises(NatNetDecodeError):
        decode(load(name), version)


@pytest.mark.parametrize("message_id", [15, 16, 99, 101, 255, 0x1234, 0xFFFF])
@pytest.mark.parametrize("payload", [b"", b"abc", bytes(300)])
def test_unknown_message_id_raises(message_id, payload):
    with pytest.raises(NatNetDecodeError) as info:
        decode(with_payload(message_id, payload), Version(3, 0))
    assert info.value.field == "header.message_id"
    assert str(message_id) in str(info.value)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("extra", [1, 2, 1000, "max"])
def test_header_announcing_more_bytes_than_present_raises(name, extra):
    data = load(name)
    length = 0xFFFF if extra == "max" else len(data) - 4 + extra
    lying = data[:2] + struct.pack("<H", length) + data[4:]
    with pytest.raises(NatNetDecodeError) as info:
        decode(lying, version_of(name))
    assert info.value.field == "header.payload_length"
    assert info.value.offset == 2
    assert str(length) in str(info.value)


@pytest.mark.parametrize("data", [b"", b"\x07", b"\x07\x00", b"\x07\x00\x00"])
def test_datagram_shorter_than_the_header_raises(data):
    with pytest.raises(NatNetDecodeError) as info:
        decode(data, Version(3, 0))
    assert info.value.message == "header"
    assert info.value.offset == 0



@pytest.mark.parametrize("name", ["frame-motive-1.5.0-001.bin", "frame-motive-1.7.2-001.bin", "frame-motive-1.9.0-002.bin",
                                  "mocapframe_packet_v2.bin"])
def test_frame_suffix_read_from_the_end_matches_the_full_decode(name):
    from rig.natnet import frame_suffix_of

    data = (NATNET_FIXTURES / name).read_bytes()
    version = version_of(name)
    frame = decode(data, version)
    suffix = frame_suffix_of(data, version)
    assert suffix and all(getattr(frame, key) == value for key, value in suffix.items())
    assert frame_suffix_of((NATNET_FIXTURES / "serverinfo_packet_v2.bin").read_bytes(), version) is None
    with pytest.raises(NatNetDecodeError):
        frame_suffix_of(data[:4] + data[4:12], version)  # the header announces more than is there
