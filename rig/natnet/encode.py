"""Encode message objects into NatNet datagrams, for any bitstream version.

::

    >>> from rig.natnet import encode, decode, FrameOfData
    >>> data = encode(FrameOfData(42, timestamp=0.5, params=0), version="4.1")
    >>> decode(data, version="4.1").frame_number
    42

The simulated Motive depends on this module, so it writes exactly what Motive
writes: the section sizes of 4.1, the rigid-body description quaternion of 4.2,
the per-body marker arrays before 3.0, and so on (:mod:`rig.natnet.layout`).

What a version cannot carry: a *field* it lacks (say the residual of a labeled
marker before 3.0, or the PTP timestamp before 4.1) is left out; a non-empty
*section* it lacks (assets before 4.1, skeletons before 2.1) raises
:class:`NatNetEncodeError`, because leaving it out would silently lose data.
Name fields are padded with zeros unless the message keeps Motive's own
``name_padding``.
"""

from __future__ import annotations

import struct

import numpy as np

from .errors import NatNetEncodeError
from .frames import (
    AnalogData,
    FrameOfData,
    RigidBodies,
)
from .layout import Layout, as_version, layout_for
from .messages import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    AssetDescription,
    CameraDescription,
    Connect,
    ConnectForm,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
    EmptyMessage,
    ForcePlateDescription,
    MarkerSetDescription,
    MessageString,
    ModelDefinitions,
    Request,
    Response,
    RigidBodyDescription,
    ServerInfo,
    SkeletonDescription,
    UnknownDescription,
    UnrecognizedRequest,
)
from .version import Version

HEADER = struct.Struct("<HH")
MAX_PAYLOAD = 0xFFFF
_I32 = struct.Struct("<i")
_I32x2 = struct.Struct("<ii")
_F32 = struct.Struct("<f")
_I16 = struct.Struct("<h")
_RB_HEAD_DTYPE = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("orientation", "<f4", (4,))])
_SENDER_VERSIONS = struct.Struct("<4B4B")
_SERVER_TAIL = struct.Struct("<QH?4B")
_CONNECT_OPTIONS = struct.Struct("<?4B")
_MARKER_DESC_DTYPE = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("size", "<f4"), ("params", "<i2")])
_IDENTITY = np.array([0, 0, 0, 1], dtype="<f4")


def _cstr(text: str, what: str) -> bytes:
    raw = text.encode("utf-8", "surrogateescape")
    if b"\0" in raw:
        raise NatNetEncodeError(f"{what}: {text!r} contains a NUL byte")
    return raw + b"\0"


def _f32(values) -> bytes:
    return np.ascontiguousarray(values, dtype="<f4").tobytes()


def _pack_fields(fmt: struct.Struct, names: tuple[str, ...], values: list, what: str) -> bytes:
    """``fmt.pack(*values)``, naming the field whose value does not fit."""
    try:
        return fmt.pack(*values)
    except struct.error:
        codes = fmt.format.lstrip("<")
        for name, code, value in zip(names, codes, values):
            try:
                struct.pack("<" + code, value)
            except struct.error as exc:
                raise NatNetEncodeError(
                    f"{what}: {name}={value!r} does not fit its wire type {code!r}: {exc}"
                ) from None
        raise


def _section(count: int, body: bytes, L: Layout) -> bytes:
    if L.section_sizes:
        return _I32x2.pack(count, len(body)) + body
    return _I32.pack(count) + body


def _require_empty(items, what: str, L: Layout) -> None:
    if len(items):
        raise NatNetEncodeError(f"NatNet {L.version} has no {what}; refusing to drop {len(items)} of them")


# --------------------------------------------------------------------------- frames


def _rigid_bodies(bodies: RigidBodies, L: Layout, what: str) -> bytes:
    records = bodies.records
    if records.dtype != RIGID_BODY_DTYPE:
        raise NatNetEncodeError(f"{what}: records have dtype {records.dtype}, need RIGID_BODY_DTYPE")
    if not L.rigid_body_markers:
        if bodies.markers is not None and any(len(m.positions) for m in bodies.markers):
            raise NatNetEncodeError(
                f"{what}: NatNet {L.version} frames carry no rigid-body markers (they are in the model definitions)"
            )
        return records.tobytes()
    parts = []
    # Through numpy, not Python floats, so that every float32 keeps its bits (NaN payloads included).
    heads = np.zeros(len(records), _RB_HEAD_DTYPE)
    for column in ("id", "position", "orientation"):
        heads[column] = records[column]
    for i in range(len(records)):
        markers = bodies.markers[i] if bodies.markers is not None else None
        positions = np.zeros((0, 3), "<f4") if markers is None else np.asarray(markers.positions, "<f4").reshape(-1, 3)
        m = len(positions)
        parts.append(heads[i : i + 1].tobytes())
        parts.append(_I32.pack(m))
        parts.append(positions.tobytes())
        if L.rigid_body_marker_details:
            ids = np.zeros(m, "<i4") if markers is None or markers.ids is None else markers.ids
            sizes = np.zeros(m, "<f4") if markers is None or markers.sizes is None else markers.sizes
            parts.append(np.asarray(ids, "<i4").reshape(m).tobytes())
            parts.append(np.asarray(sizes, "<f4").reshape(m).tobytes())
            parts.append(records["mean_error"][i : i + 1].tobytes())
        if L.rigid_body_params:
            parts.append(records["params"][i : i + 1].tobytes())
    return b"".join(parts)


def _labeled_markers(records: np.ndarray, L: Layout) -> bytes:
    dtype = L.labeled_marker_dtype
    if records.dtype != LABELED_MARKER_DTYPE:
        raise NatNetEncodeError(f"labeled markers: records have dtype {records.dtype}, need LABELED_MARKER_DTYPE")
    if dtype is LABELED_MARKER_DTYPE:
        return records.tobytes()
    out = np.zeros(len(records), dtype)
    for name in dtype.names:
        out[name] = records[name]
    return out.tobytes()


def _analog(items: list[AnalogData]) -> bytes:
    parts = []
    for item in items:
        parts.append(_I32x2.pack(item.id, len(item.channels)))
        for channel in item.channels:
            parts.append(_I32.pack(len(channel)))
            parts.append(_f32(channel))
    return b"".join(parts)


def encode_frame(frame: FrameOfData, version: Version) -> bytes:
    """The payload (no header) of a NAT_FRAMEOFDATA in ``version``."""
    L = layout_for(version)
    parts = [_I32.pack(frame.frame_number)]
    sets = b"".join(
        _cstr(s.name, "marker set name") + _I32.pack(len(s.positions)) + _f32(s.positions) for s in frame.marker_sets
    )
    parts.append(_section(len(frame.marker_sets), sets, L))
    parts.append(_section(len(frame.legacy_markers), _f32(frame.legacy_markers), L))
    parts.append(_section(len(frame.rigid_bodies), _rigid_bodies(frame.rigid_bodies, L, "rigid bodies"), L))
    if L.skeletons:
        body = b"".join(
            _I32x2.pack(s.id, len(s.bones)) + _rigid_bodies(s.bones, L, f"skeleton {s.id}") for s in frame.skeletons
        )
        parts.append(_section(len(frame.skeletons), body, L))
    else:
        _require_empty(frame.skeletons, "skeletons", L)
    if L.assets:
        body = b"".join(
            _I32x2.pack(a.id, len(a.rigid_bodies))
            + _rigid_bodies(a.rigid_bodies, L, f"asset {a.id}")
            + _I32.pack(len(a.markers))
            + a.markers.records.tobytes()
            for a in frame.assets
        )
        parts.append(_section(len(frame.assets), body, L))
    else:
        _require_empty(frame.assets, "assets", L)
    if L.labeled_markers:
        parts.append(_section(len(frame.labeled_markers), _labeled_markers(frame.labeled_markers.records, L), L))
    else:
        _require_empty(frame.labeled_markers, "labeled markers", L)
    for present, items, what in (
        (L.force_plates, frame.force_plates, "force plates"),
        (L.devices, frame.devices, "devices"),
    ):
        if present:
            parts.append(_section(len(items), _analog(items), L))
        else:
            _require_empty(items, what, L)
    values = [0 if (value := getattr(frame, name)) is None else value for name in L.suffix_fields]
    parts.append(_pack_fields(L.suffix, L.suffix_fields, values, "frame suffix"))
    parts.append(b"\0\0\0\0")  # EndOfData
    return b"".join(parts)


# --------------------------------------------------------------------------- model definitions


def _rigid_body_description(d: RigidBodyDescription, L: Layout) -> bytes:
    parts = [_cstr(d.name, "rigid body name")] if L.description_names else []
    parts.append(_I32x2.pack(d.id, d.parent_id))
    parts.append(_f32(d.offset))
    if L.description_orientation:
        parts.append(_f32(_IDENTITY if d.orientation_offset is None else d.orientation_offset))
    if L.description_markers:
        m = len(d.marker_positions)
        parts.append(_I32.pack(m))
        parts.append(_f32(d.marker_positions))
        parts.append(np.asarray(d.marker_required_labels, "<i4").tobytes())
        if L.description_marker_names:
            names = d.marker_names if d.marker_names is not None else ("",) * m
            if len(names) != m:
                raise NatNetEncodeError(f"rigid body {d.name!r}: {len(names)} marker names for {m} markers")
            parts.extend(_cstr(n, "marker name") for n in names)
    return b"".join(parts)


def _marker_description_tail(m) -> bytes:
    tail = np.zeros(1, _MARKER_DESC_DTYPE)
    tail["id"], tail["position"], tail["params"] = m.id, m.position, m.params
    with np.errstate(invalid="ignore", over="ignore"):
        tail["size"] = np.asarray(m.size, "<f4")  # a float32 stays bit-exact
    return tail.tobytes()


def _names(names) -> bytes:
    return _I32.pack(len(names)) + b"".join(_cstr(n, "name") for n in names)


def _description_body(d, L: Layout) -> bytes:
    if isinstance(d, MarkerSetDescription):
        return _cstr(d.name, "marker set name") + _names(d.marker_names)
    if isinstance(d, RigidBodyDescription):
        return _rigid_body_description(d, L)
    if isinstance(d, SkeletonDescription):
        bones = b"".join(_rigid_body_description(b, L) for b in d.bones)
        return _cstr(d.name, "skeleton name") + _I32x2.pack(d.id, len(d.bones)) + bones
    if isinstance(d, ForcePlateDescription):
        with np.errstate(invalid="ignore", over="ignore"):
            fixed = np.concatenate(
                [np.array([d.width, d.length], "<f4"), d.origin, np.ravel(d.calibration_matrix), np.ravel(d.corners)]
            ).astype("<f4")
        return (
            _I32.pack(d.id)
            + _cstr(d.serial, "force plate serial")
            + fixed.tobytes()
            + _I32x2.pack(d.plate_type, d.channel_data_type)
            + _names(d.channel_names)
        )
    if isinstance(d, DeviceDescription):
        return (
            _I32.pack(d.id)
            + _cstr(d.name, "device name")
            + _cstr(d.serial, "device serial")
            + _I32x2.pack(d.device_type, d.channel_data_type)
            + _names(d.channel_names)
        )
    if isinstance(d, CameraDescription):
        return _cstr(d.name, "camera name") + _f32(d.position) + _f32(d.orientation)
    if isinstance(d, AssetDescription):
        if not L.description_sizes:
            raise NatNetEncodeError(f"NatNet {L.version} has no asset descriptions (from 4.1)")
        bodies = b"".join(_rigid_body_description(b, L) for b in d.rigid_bodies)
        markers = b"".join(_cstr(m.name, "marker name") + _marker_description_tail(m) for m in d.markers)
        return (
            _cstr(d.name, "asset name")
            + _I32x2.pack(d.asset_type, d.id)
            + _I32.pack(len(d.rigid_bodies))
            + bodies
            + _I32.pack(len(d.markers))
            + markers
        )
    if isinstance(d, UnknownDescription):
        if not L.description_sizes:
            raise NatNetEncodeError(f"an unknown description (type {d.type}) needs the sizes of NatNet >= 4.1")
        return d.data
    raise NatNetEncodeError(f"not a data description: {type(d).__name__}")


def encode_model_definitions(defs: ModelDefinitions, version: Version) -> bytes:
    """The payload (no header) of a NAT_MODELDEF in ``version``."""
    L = layout_for(version)
    parts = [_I32.pack(len(defs.descriptions))]
    for d in defs.descriptions:
        body = _description_body(d, L)
        parts.append(_I32x2.pack(int(d.type), len(body)) if L.description_sizes else _I32.pack(int(d.type)))
        parts.append(body)
    return b"".join(parts)


# --------------------------------------------------------------------------- handshake and small messages


def _name_field(name: str, padding: bytes) -> bytes:
    raw = _cstr(name, "name")
    if len(raw) == 257 and not padding:
        return raw[:256]  # a name filling the whole field, without NUL, as it was received
    if len(raw) > 256:
        raise NatNetEncodeError(f"name {name!r} is longer than the 255 bytes of the name field")
    return (raw + padding)[:256].ljust(256, b"\0")


def _sender(name: str, padding: bytes, app: Version, natnet: Version) -> bytes:
    return _name_field(name, padding) + _SENDER_VERSIONS.pack(*Version(*app), *Version(*natnet))


def _connect(m: Connect) -> bytes:
    if m.form is ConnectForm.EMPTY:
        return b""
    if m.form is ConnectForm.PING:
        return _cstr(m.name, "connect name") + m.trailer
    sender = _sender(m.name, m.name_padding, m.app_version, m.natnet_version)
    if m.form is ConnectForm.SENDER:
        return sender + m.trailer
    return sender + _CONNECT_OPTIONS.pack(m.subscribed_data_only, *Version(*m.bitstream_version)) + m.trailer


def _server_info(m: ServerInfo) -> bytes:
    sender = _sender(m.app_name, m.name_padding, m.app_version, m.natnet_version)
    if Version(*m.natnet_version).effective() < (3, 0):
        return sender
    group = [int(b) for b in (m.multicast_group or "239.255.42.99").split(".")]
    if len(group) != 4 or not all(0 <= b <= 255 for b in group):
        raise NatNetEncodeError(f"multicast group {m.multicast_group!r} is not an IPv4 address")
    return sender + _SERVER_TAIL.pack(
        m.clock_frequency or 0, 1511 if m.data_port is None else m.data_port, bool(m.multicast), *group
    )


def encode_payload(message, version: "Version | str | None" = None) -> bytes:
    """The payload of ``message`` without the header."""
    if isinstance(message, FrameOfData):
        return encode_frame(message, _need_version(message, version))
    if isinstance(message, ModelDefinitions):
        return encode_model_definitions(message, _need_version(message, version))
    if isinstance(message, Connect):
        return _connect(message)
    if isinstance(message, ServerInfo):
        return _server_info(message)
    if isinstance(message, Request):
        return _cstr(message.command, "command")
    if isinstance(message, MessageString):
        return _cstr(message.text, "message string")
    if isinstance(message, (Response, UnrecognizedRequest)):
        return bytes(message.data)
    if isinstance(message, EchoRequest):
        return struct.pack("<Q", message.timestamp)
    if isinstance(message, EchoResponse):
        return struct.pack("<QQ", message.request_timestamp, message.received_ticks)
    if isinstance(message, EmptyMessage):
        return bytes(message.padding)
    raise NatNetEncodeError(f"not a NatNet message: {type(message).__name__}")


def _need_version(message, version) -> Version:
    if version is None:
        raise NatNetEncodeError(f"encoding {type(message).__name__} needs a NatNet version")
    return as_version(version)


def encode(message, version: "Version | str | None" = None) -> bytes:
    """One datagram (4-byte header + payload) for ``message``.

    ``version`` is required for frames and model definitions. Raises
    :class:`NatNetEncodeError` when the payload would exceed the 65,535 bytes
    the header can announce.
    """
    try:
        payload = encode_payload(message, version)
    except struct.error as exc:
        raise NatNetEncodeError(f"{type(message).__name__}: a value does not fit its wire field: {exc}") from exc
    if len(payload) > MAX_PAYLOAD:
        raise NatNetEncodeError(
            f"{type(message).__name__} payload of {len(payload)} bytes exceeds the 65535 a NatNet header can announce"
        )
    return HEADER.pack(int(message.message_id), len(payload)) + payload
