"""Hypothesis strategies for random, *valid* NatNet message objects.

"Valid for version v" means: the object carries exactly what the v bitstream
carries, so that ``decode(encode(m, v), v)`` must give back the same values
(and re-encode to the same bytes). The version gates here are written from
``shared/reference/natnet-protocol.md`` §5-§6 independently of
``rig/natnet/layout.py``, so that a wrong gate in the layout shows up as a
failed round trip instead of being copied into the test:

frames
    skeletons >= 2.1, labeled markers >= 2.3, force plates >= 2.9, devices >=
    2.11 (so 3.0 among the supported versions), assets >= 4.1; per-body
    rigid-body markers only < 3.0 (marker ids, sizes and mean error from 2.0,
    body params from 2.6); labeled-marker params from 2.6 (else 0), residual
    from 3.0 (else 0); suffix: latency < 3.0, timestamp >= 2.6 (float32 in 2.6,
    float64 from 2.7), three HPC tick counters >= 3.0, PTP seconds/fraction >=
    4.1, params >= 2.6 (int16). A field the version lacks is ``None``.
model definitions
    rigid-body orientation offset >= 4.2, marker arrays >= 3.0, marker names >=
    4.0; asset and unknown (type id >= 7) descriptions >= 4.1. The codec does not
    gate force plate, device and camera descriptions; following the spec (§6)
    they are generated from 2.9 (force plates, as in frames), 3.0 (devices,
    cameras).

Every float32 value is finite and float32-representable (Python floats given
for float32 wire fields are exact float32 values), so the objects compare
exactly after a round trip. Names are short texts without NUL and without
surrogates. Sizes are kept small so one example encodes in well under a
millisecond and every payload stays far below the 65,535 bytes a header can
announce.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rig.natnet import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    AnalogData,
    AssetData,
    AssetDescription,
    CameraDescription,
    Connect,
    ConnectForm,
    DeviceDescription,
    Disconnect,
    DisconnectByTimeout,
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
    Request,
    RequestFrame,
    RequestModelDef,
    Response,
    RigidBodies,
    RigidBodyDescription,
    RigidBodyMarkers,
    ServerInfo,
    SkeletonData,
    SkeletonDescription,
    UnknownDescription,
    UnrecognizedRequest,
)
from rig.natnet.layout import as_version
from rig.natnet.version import Version

__all__ = [
    "frames",
    "model_definitions",
    "server_infos",
    "connects",
    "small_messages",
    "messages",
    "rigid_bodies",
    "labeled_markers",
    "rigid_body_descriptions",
    "names",
    "f32",
]

# --------------------------------------------------------------------------- scalars

INT16 = st.integers(-(2**15), 2**15 - 1)
INT32 = st.integers(-(2**31), 2**31 - 1)
UINT8 = st.integers(0, 255)
UINT16 = st.integers(0, 2**16 - 1)
UINT32 = st.integers(0, 2**32 - 1)
UINT64 = st.integers(0, 2**64 - 1)
TICKS = st.integers(0, (1 << 63) - 1)  # uint64 on the wire; from 2**63 a frame is malformed (rig.natnet.decode)

#: A finite float32 value as a Python float (exactly representable in float32).
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
#: A finite float64 value (the double timestamp of NatNet >= 2.7).
F64 = st.floats(allow_nan=False, allow_infinity=False)

_NAME_CHARS = st.characters(exclude_categories=("Cs",), exclude_characters="\0")


def names(max_size: int = 8) -> st.SearchStrategy[str]:
    """Short texts without NUL and surrogates (at most 4 UTF-8 bytes a character)."""
    return st.text(_NAME_CHARS, max_size=max_size)


def _name_tuples(max_items: int = 3) -> st.SearchStrategy[tuple[str, ...]]:
    return st.lists(names(), max_size=max_items).map(tuple)


def _f32_array(shape) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.dtype("<f4"), shape, elements=f32)


def _i32_array(n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.dtype("<i4"), n, elements=INT32)


def _i16_array(n: int) -> st.SearchStrategy[np.ndarray]:
    return hnp.arrays(np.dtype("<i2"), n, elements=INT16)


def _vec3s(max_items: int) -> st.SearchStrategy[np.ndarray]:
    return st.integers(0, max_items).flatmap(lambda n: _f32_array((n, 3)))


versions = st.builds(Version, UINT8, UINT8, UINT8, UINT8)


def _v(version) -> tuple[int, int]:
    """(major, minor) of the layout that applies to ``version``."""
    return tuple(as_version(version).effective())[:2]


# --------------------------------------------------------------------------- frame sections


@st.composite
def rigid_bodies(draw, version, max_items: int = 3, markers: bool | None = None) -> RigidBodies:
    """Rigid bodies (or bones) of a ``version`` frame.

    ``markers=None`` follows the version (< 3.0: one :class:`RigidBodyMarkers`
    per body); assets pass ``False`` (their bodies are 38-byte records always).
    """
    v = _v(version)
    per_body_markers = v < (3, 0) if markers is None else markers
    n = draw(st.integers(0, max_items))
    records = np.zeros(n, RIGID_BODY_DTYPE)
    records["id"] = draw(_i32_array(n))
    records["position"] = draw(_f32_array((n, 3)))
    records["orientation"] = draw(_f32_array((n, 4)))
    if not per_body_markers or v >= (2, 0):
        records["mean_error"] = draw(_f32_array(n))
    if not per_body_markers or v >= (2, 6):
        records["params"] = draw(_i16_array(n))
    body_markers = None
    if per_body_markers:
        body_markers = []
        for _ in range(n):
            m = draw(st.integers(0, 3))
            positions = draw(_f32_array((m, 3)))
            ids = draw(_i32_array(m)) if v >= (2, 0) else None
            sizes = draw(_f32_array(m)) if v >= (2, 0) else None
            body_markers.append(RigidBodyMarkers(positions, ids, sizes))
        body_markers = tuple(body_markers)
    return RigidBodies(records, body_markers)


@st.composite
def labeled_markers(draw, version, max_items: int = 4, full: bool = False) -> LabeledMarkers:
    """Labeled markers of a ``version`` frame (``full``: asset markers, all 26 bytes)."""
    v = _v(version)
    n = draw(st.integers(0, max_items))
    records = np.zeros(n, LABELED_MARKER_DTYPE)
    model_ids = draw(hnp.arrays(np.dtype("<u2"), n))
    marker_ids = draw(hnp.arrays(np.dtype("<u2"), n))
    packed = LabeledMarkers.make_id(model_ids, marker_ids)
    raw = draw(_i32_array(n))
    use_raw = draw(hnp.arrays(np.bool_, n))
    records["id"] = np.where(use_raw, raw, packed)
    records["position"] = draw(_f32_array((n, 3)))
    records["size"] = draw(_f32_array(n))
    if full or v >= (2, 6):
        records["params"] = draw(_i16_array(n))
    if full or v >= (3, 0):
        records["residual"] = draw(_f32_array(n))
    return LabeledMarkers(records)


@st.composite
def analog_data(draw) -> AnalogData:
    channels = draw(st.lists(st.integers(0, 3).flatmap(lambda k: _f32_array(k)), max_size=3))
    return AnalogData(draw(INT32), tuple(channels))


def marker_set_data() -> st.SearchStrategy[MarkerSetData]:
    return st.builds(MarkerSetData, names(), _vec3s(3))


def skeleton_data(version) -> st.SearchStrategy[SkeletonData]:
    return st.builds(SkeletonData, INT32, rigid_bodies(version))


def asset_data(version) -> st.SearchStrategy[AssetData]:
    return st.builds(AssetData, INT32, rigid_bodies(version, markers=False), labeled_markers(version, full=True))


@st.composite
def frames(draw, version) -> FrameOfData:
    """A NAT_FRAMEOFDATA that ``version`` can carry without loss."""
    v = _v(version)
    f = FrameOfData(draw(INT32))
    f.marker_sets = draw(st.lists(marker_set_data(), max_size=2))
    f.legacy_markers = draw(_vec3s(3))
    f.rigid_bodies = draw(rigid_bodies(version))
    if v >= (2, 1):
        f.skeletons = draw(st.lists(skeleton_data(version), max_size=2))
    if v >= (4, 1):
        f.assets = draw(st.lists(asset_data(version), max_size=2))
    if v >= (2, 3):
        f.labeled_markers = draw(labeled_markers(version))
    if v >= (2, 9):
        f.force_plates = draw(st.lists(analog_data(), max_size=2))
    if v >= (2, 11):
        f.devices = draw(st.lists(analog_data(), max_size=2))
    # suffix
    f.timecode = draw(UINT32)
    f.timecode_subframe = draw(UINT32)
    if v < (3, 0):
        f.latency = draw(f32)
    if v >= (2, 6):
        f.timestamp = draw(f32 if v < (2, 7) else F64)
        f.params = draw(INT16)
    if v >= (3, 0):
        f.mid_exposure_ticks = draw(TICKS)
        f.data_received_ticks = draw(TICKS)
        f.transmit_ticks = draw(TICKS)
    if v >= (4, 1):
        f.precision_timestamp_secs = draw(UINT32)
        f.precision_timestamp_frac = draw(UINT32)
    return f


# --------------------------------------------------------------------------- model definitions


@st.composite
def rigid_body_descriptions(draw, version) -> RigidBodyDescription:
    v = _v(version)
    d = RigidBodyDescription(draw(names()), draw(INT32), draw(INT32), draw(_f32_array(3)))
    if v >= (4, 2):
        d.orientation_offset = draw(_f32_array(4))
    if v >= (3, 0):
        m = draw(st.integers(0, 3))
        d.marker_positions = draw(_f32_array((m, 3)))
        d.marker_required_labels = draw(_i32_array(m))
        if v >= (4, 0):
            d.marker_names = tuple(draw(st.lists(names(), min_size=m, max_size=m)))
    return d


def marker_set_descriptions() -> st.SearchStrategy[MarkerSetDescription]:
    return st.builds(MarkerSetDescription, names(), _name_tuples())


def skeleton_descriptions(version) -> st.SearchStrategy[SkeletonDescription]:
    return st.builds(SkeletonDescription, names(), INT32, st.lists(rigid_body_descriptions(version), max_size=3))


def force_plate_descriptions() -> st.SearchStrategy[ForcePlateDescription]:
    return st.builds(
        ForcePlateDescription,
        id=INT32,
        serial=names(),
        width=f32,
        length=f32,
        origin=_f32_array(3),
        calibration_matrix=_f32_array((12, 12)),
        corners=_f32_array((4, 3)),
        plate_type=INT32,
        channel_data_type=INT32,
        channel_names=_name_tuples(),
    )


def device_descriptions() -> st.SearchStrategy[DeviceDescription]:
    return st.builds(DeviceDescription, INT32, names(), names(), INT32, INT32, _name_tuples())


def camera_descriptions() -> st.SearchStrategy[CameraDescription]:
    return st.builds(CameraDescription, names(), _f32_array(3), _f32_array(4))


def marker_descriptions() -> st.SearchStrategy[MarkerDescription]:
    return st.builds(MarkerDescription, names(), INT32, _f32_array(3), f32, INT16)


def asset_descriptions(version) -> st.SearchStrategy[AssetDescription]:
    return st.builds(
        AssetDescription,
        names(),
        INT32,
        INT32,
        st.lists(rigid_body_descriptions(version), max_size=2),
        st.lists(marker_descriptions(), max_size=3),
    )


def unknown_descriptions() -> st.SearchStrategy[UnknownDescription]:
    """A description type this package does not know (type id >= 7, only skippable from 4.1)."""
    return st.builds(UnknownDescription, st.one_of(st.integers(7, 16), st.integers(7, 2**31 - 1)), st.binary(max_size=24))


def descriptions(version) -> st.SearchStrategy:
    v = _v(version)
    options = [marker_set_descriptions(), rigid_body_descriptions(version)]
    if v >= (2, 1):
        options.append(skeleton_descriptions(version))
    if v >= (2, 9):
        options.append(force_plate_descriptions())
    if v >= (3, 0):
        options += [device_descriptions(), camera_descriptions()]
    if v >= (4, 1):
        options += [asset_descriptions(version), unknown_descriptions()]
    return st.one_of(options)


def model_definitions(version) -> st.SearchStrategy[ModelDefinitions]:
    """A NAT_MODELDEF that ``version`` can carry without loss."""
    return st.builds(ModelDefinitions, st.lists(descriptions(version), max_size=4))


# --------------------------------------------------------------------------- handshake

_PADDING = st.one_of(st.just(b""), st.binary(max_size=8), st.binary(min_size=250, max_size=300))
_MULTICAST_GROUP = st.tuples(UINT8, UINT8, UINT8, UINT8).map(lambda g: ".".join(map(str, g)))


@st.composite
def server_infos(draw, version) -> ServerInfo:
    """A NAT_SERVERINFO of a server streaming ``version`` (its natnet_version decides the layout)."""
    v = as_version(version)
    natnet = Version(v.major, v.minor, draw(UINT8), draw(UINT8))
    info = ServerInfo(draw(names(16)), draw(versions), natnet, name_padding=draw(_PADDING))
    if _v(natnet) >= (3, 0):
        info.clock_frequency = draw(UINT64)
        info.data_port = draw(UINT16)
        info.multicast = draw(st.booleans())
        info.multicast_group = draw(_MULTICAST_GROUP)
    return info


@st.composite
def connects(draw) -> Connect:
    """A NAT_CONNECT or NAT_DISCOVERY in any :class:`ConnectForm`.

    The form is told by the payload length alone (0 / < 264 / 264-268 / >= 269
    bytes), so a valid object keeps its trailer within its form's range and the
    fields its form does not carry at their defaults.
    """
    cls = draw(st.sampled_from([Connect, Discovery]))
    form = draw(st.sampled_from(list(ConnectForm)))
    if form is ConnectForm.EMPTY:
        return cls(name="", form=form)
    if form is ConnectForm.PING:
        # name (<= 64 bytes) + NUL + trailer (<= 32 bytes) stays below the 264 of an sSender
        return cls(name=draw(names(16)), form=form, trailer=draw(st.binary(max_size=32)))
    common = dict(
        name=draw(names(16)),
        app_version=draw(versions),
        natnet_version=draw(versions),
        form=form,
        name_padding=draw(_PADDING),
    )
    if form is ConnectForm.SENDER:
        return cls(**common, trailer=draw(st.binary(max_size=4)))
    return cls(**common, subscribed_data_only=draw(st.booleans()), bitstream_version=draw(versions), trailer=draw(st.binary(max_size=8)))


# --------------------------------------------------------------------------- commands and the rest

_EMPTY_CLASSES = (RequestModelDef, RequestFrame, Disconnect, KeepAlive, DisconnectByTimeout)

_RESPONSE_DATA = st.one_of(
    st.binary(max_size=16),
    st.binary(min_size=4, max_size=4),
    INT32.map(lambda i: Response.of_int(i).data),
    f32.map(lambda x: Response.of_float(x).data),
    names(16).map(lambda t: Response.of_text(t).data),
)


def small_messages() -> st.SearchStrategy:
    """Request, Response, MessageString, echo, unrecognized and the payload-less messages."""
    return st.one_of(
        st.builds(Request, names(24)),
        st.builds(Response, _RESPONSE_DATA),
        st.builds(MessageString, names(24)),
        st.builds(EchoRequest, UINT64),
        st.builds(EchoResponse, UINT64, UINT64),
        st.builds(UnrecognizedRequest, st.binary(max_size=32)),
        st.sampled_from(_EMPTY_CLASSES).flatmap(lambda cls: st.builds(cls, st.sampled_from([b"", b"\0", b"\0\0"]))),
    )


def messages(version) -> st.SearchStrategy:
    """Any message a ``version`` stream can carry."""
    return st.one_of(frames(version), model_definitions(version), server_infos(version), connects(), small_messages())
