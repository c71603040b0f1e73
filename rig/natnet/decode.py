"""Decode NatNet datagrams into message objects.

::

    >>> from rig.natnet import decode
    >>> info = decode(open("serverinfo.bin", "rb").read())      # doctest: +SKIP
    >>> frame = decode(datagram, version=info.natnet_version)   # doctest: +SKIP

Frames and model definitions need the stream's NatNet version (from the
server info, or the reply to ``Bitstream``); every other message decodes
without one.

Every count read from the wire is checked against the bytes that are left
before anything is allocated or looped over, so a corrupt datagram costs at
most its own length in work. Anything that does not parse raises
:class:`NatNetDecodeError` with the message, the field and the byte offset.

For speed, the fixed-size records of a frame (rigid bodies, bones, labeled
markers, marker positions) become numpy views over the datagram's bytes:
decoding copies nothing but names. For many frames at once (finalize),
:func:`rig.natnet.frame_index.index_frames` walks all of them in lockstep with numpy and says where
their skeletons and labeled markers are, leaving anything unusual to
:func:`decode`.
"""

from __future__ import annotations

import struct

import numpy as np

from .errors import NatNetDecodeError
from .frames import (
    AnalogData,
    AssetData,
    FrameOfData,
    LabeledMarkers,
    MarkerSetData,
    RigidBodies,
    RigidBodyMarkers,
    SkeletonData,
)
from .layout import TICK_FIELDS, TICK_LIMIT, Layout, as_version, layout_for
from .messages import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    AssetDescription,
    CameraDescription,
    Connect,
    ConnectForm,
    DescriptionType,
    DeviceDescription,
    Disconnect,
    DisconnectByTimeout,
    Discovery,
    EchoRequest,
    EchoResponse,
    ForcePlateDescription,
    KeepAlive,
    MarkerDescription,
    MarkerSetDescription,
    MessageId,
    MessageString,
    ModelDefinitions,
    Request,
    RequestFrame,
    RequestModelDef,
    Response,
    RigidBodyDescription,
    ServerInfo,
    SkeletonDescription,
    UnknownDescription,
    UnrecognizedRequest,
)
from .version import Version

HEADER = struct.Struct("<HH")
HEADER_SIZE = HEADER.size
_I32 = struct.Struct("<i")
_I32x2 = struct.Struct("<ii")
_I16 = struct.Struct("<h")
_U64 = struct.Struct("<Q")
_U64x2 = struct.Struct("<QQ")
_SENDER = struct.Struct("<256s4B4B")
_SERVER_TAIL = struct.Struct("<QH?4B")
_CONNECT_OPTIONS = struct.Struct("<?4B")
_MARKER_DESC_DTYPE = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("size", "<f4"), ("params", "<i2")])
_F32_DTYPE = np.dtype("<f4")
_I32_DTYPE = np.dtype("<i4")
_VEC3_DTYPE = np.dtype(("<f4", (3,)))
_RB_HEAD = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("orientation", "<f4", (4,))])

#: Every message a datagram decodes to (:func:`decode`'s result).
Message = (
    Connect
    | Discovery
    | ServerInfo
    | Request
    | Response
    | RequestModelDef
    | ModelDefinitions
    | RequestFrame
    | FrameOfData
    | MessageString
    | Disconnect
    | KeepAlive
    | DisconnectByTimeout
    | EchoRequest
    | EchoResponse
    | UnrecognizedRequest
)

# Names of the messages in errors and in the CLI's JSON (``message`` key).
MESSAGE_NAMES = {
    MessageId.CONNECT: "connect",
    MessageId.SERVER_INFO: "server_info",
    MessageId.REQUEST: "request",
    MessageId.RESPONSE: "response",
    MessageId.REQUEST_MODEL_DEF: "request_model_definitions",
    MessageId.MODEL_DEF: "model_definitions",
    MessageId.REQUEST_FRAME: "request_frame",
    MessageId.FRAME_OF_DATA: "frame",
    MessageId.MESSAGE_STRING: "message_string",
    MessageId.DISCONNECT: "disconnect",
    MessageId.KEEP_ALIVE: "keep_alive",
    MessageId.DISCONNECT_BY_TIMEOUT: "disconnect_by_timeout",
    MessageId.ECHO_REQUEST: "echo_request",
    MessageId.ECHO_RESPONSE: "echo_response",
    MessageId.DISCOVERY: "discovery",
    MessageId.UNRECOGNIZED_REQUEST: "unrecognized_request",
}


class _Reader:
    """A cursor over one payload that names what it reads when it fails.

    Offsets in errors are datagram offsets (the 4-byte header included).
    """

    __slots__ = ("buf", "pos", "end", "message")

    def __init__(self, buf: bytes, message: str, pos: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end
        self.message = message

    def fail(self, field: str, reason: str, pos: int | None = None) -> NatNetDecodeError:
        return NatNetDecodeError(self.message, field, (self.pos if pos is None else pos) + HEADER_SIZE, reason)

    def need(self, nbytes: int, field: str) -> int:
        pos = self.pos
        if nbytes > self.end - pos:
            raise self.fail(field, f"needs {nbytes} bytes, {self.end - pos} left")
        self.pos = pos + nbytes
        return pos

    def unpack(self, fmt: struct.Struct, field: str) -> tuple:
        return fmt.unpack_from(self.buf, self.need(fmt.size, field))

    def i32(self, field: str) -> int:
        return _I32.unpack_from(self.buf, self.need(4, field))[0]

    def count(self, field: str, item_size: int, end: int | None = None) -> int:
        """An int32 item count, checked against the bytes left (``item_size`` = least bytes per item)."""
        pos = self.pos
        n = self.i32(field)
        left = (self.end if end is None else end) - self.pos
        if n < 0 or n * item_size > left:
            raise self.fail(field, f"{n} items of at least {item_size} bytes do not fit in the {left} bytes left", pos)
        return n

    def array(self, dtype: np.dtype, n: int, field: str) -> np.ndarray:
        return np.frombuffer(self.buf, dtype, n, self.need(n * dtype.itemsize, field))

    def cstr(self, field: str) -> str:
        pos = self.pos
        nul = self.buf.find(b"\0", pos, self.end)
        if nul < 0:
            raise self.fail(field, "string has no terminating NUL before the end of its section")
        self.pos = nul + 1
        return self.buf[pos:nul].decode("utf-8", "surrogateescape")

    def rest(self) -> bytes:
        data = self.buf[self.pos : self.end]
        self.pos = self.end
        return data


# --------------------------------------------------------------------------- header


def decode_header(data: bytes) -> tuple[int, int]:
    """``(message_id, payload_length)`` of a datagram, checked against its length."""
    if len(data) < HEADER_SIZE:
        raise NatNetDecodeError(
            "header", "header", 0, f"datagram of {len(data)} bytes is shorter than the 4-byte header"
        )
    message_id, length = HEADER.unpack_from(data)
    if length > len(data) - HEADER_SIZE:
        raise NatNetDecodeError(
            MESSAGE_NAMES.get(message_id, "header"),
            "header.payload_length",
            2,
            f"header announces {length} payload bytes, datagram carries {len(data) - HEADER_SIZE}",
        )
    return message_id, length


def frame_number_of(data: bytes) -> int | None:
    """The frame number of a NAT_FRAMEOFDATA datagram without decoding it (else ``None``)."""
    if len(data) < 8 or data[0] != MessageId.FRAME_OF_DATA or data[1] != 0:
        return None
    if HEADER.unpack_from(data)[1] < 4:
        return None
    return _I32.unpack_from(data, 4)[0]


def frame_params_of(data: bytes) -> int | None:
    """The suffix ``params`` of a frame (NatNet >= 2.6) read from the end of the payload.

    The SDK's own rule: the params int16 sits 6 bytes before the payload's end,
    whatever the version's PTP question, so this needs no version. ``None`` when
    the datagram is not a frame or too short to hold one.
    """
    if len(data) < 8 or data[0] != MessageId.FRAME_OF_DATA or data[1] != 0:
        return None
    length = HEADER.unpack_from(data)[1]
    if length < 10 or length > len(data) - HEADER_SIZE:
        return None
    return _I16.unpack_from(data, HEADER_SIZE + length - 6)[0]


def frame_suffix_of(data: bytes, version: "Version | str") -> dict | None:
    """A frame's suffix fields (timecode, timestamp, camera ticks, params …) read from its end.

    The suffix has a fixed size per version and ends 4 bytes (EndOfData) before
    the payload does, so timing can be read from every frame of a long take
    without decoding the bodies. ``None`` for a datagram that is not a frame;
    :class:`NatNetDecodeError` when the header or the length cannot hold one.
    """
    if len(data) < HEADER_SIZE or data[0] != MessageId.FRAME_OF_DATA or data[1] != 0:
        return None
    _, length = decode_header(data)
    L = layout_for(as_version(version))
    tail = L.suffix.size + 4
    if length < 4 + tail:
        raise NatNetDecodeError(
            "frame",
            "suffix",
            HEADER_SIZE,
            f"{length} payload bytes cannot hold the {tail}-byte NatNet {L.version} suffix",
        )
    at = HEADER_SIZE + length - tail
    return dict(_checked_suffix(L, L.suffix.unpack_from(data, at), at))


# --------------------------------------------------------------------------- frames


def _frame_error(field: str, pos: int, reason: str) -> NatNetDecodeError:
    return NatNetDecodeError("frame", field, pos + HEADER_SIZE, reason)


def _section_head(buf: bytes, pos: int, end: int, sizes: bool, item_size: int, field: str) -> tuple[int, int, int]:
    """A frame section's count (and 4.1 byte size): ``(count, items_pos, section_end)``.

    The field names are only formatted on failure: this runs eight times a frame.
    """
    if end - pos < (8 if sizes else 4):
        raise _frame_error(field + ".count", pos, f"section head needs {8 if sizes else 4} bytes, {end - pos} left")
    if sizes:
        n, size = _I32x2.unpack_from(buf, pos)
        if size < 0 or size > end - pos - 8:
            raise _frame_error(field + ".size", pos + 4, f"section size {size} exceeds the {end - pos - 8} bytes left")
        items, section_end = pos + 8, pos + 8 + size
    else:
        n = _I32.unpack_from(buf, pos)[0]
        items, section_end = pos + 4, end
    if n < 0 or n * item_size > section_end - items:
        raise _frame_error(
            field + ".count",
            pos,
            f"{n} items of at least {item_size} bytes do not fit in the {section_end - items} bytes left",
        )
    return n, items, section_end


def _records_in(buf: bytes, pos: int, end: int, dtype: np.dtype, field: str) -> tuple[np.ndarray, int]:
    """An int32 count then that many fixed-size records, as a view: ``(records, next_pos)``."""
    if end - pos < 4:
        raise _frame_error(field + ".count", pos, f"needs 4 bytes, {end - pos} left")
    n = _I32.unpack_from(buf, pos)[0]
    pos += 4
    if n < 0 or n * dtype.itemsize > end - pos:
        raise _frame_error(
            field + ".count", pos - 4, f"{n} items of {dtype.itemsize} bytes do not fit in the {end - pos} bytes left"
        )
    return np.frombuffer(buf, dtype, n, pos), pos + n * dtype.itemsize


def _legacy_rigid_bodies(buf: bytes, pos: int, end: int, L: Layout, field: str) -> tuple[RigidBodies, int]:
    """Rigid bodies before NatNet 3.0: each with its own variable-length marker arrays."""
    r = _Reader(buf, "frame", pos, end)
    details = L.rigid_body_marker_details
    n = r.count(field + ".count", 36 + (4 if details else 0) + (2 if L.rigid_body_params else 0))
    records = np.zeros(n, RIGID_BODY_DTYPE)
    markers = []
    for i in range(n):
        head = r.array(_RB_HEAD, 1, f"{field}[{i}]")
        for column in ("id", "position", "orientation"):
            records[column][i] = head[column][0]
        m = r.count(f"{field}[{i}].marker_count", 12 + (8 if details else 0))
        positions = r.array(_VEC3_DTYPE, m, f"{field}[{i}].marker_positions")
        ids = sizes = None
        if details:
            ids = r.array(_I32_DTYPE, m, f"{field}[{i}].marker_ids")
            sizes = r.array(_F32_DTYPE, m, f"{field}[{i}].marker_sizes")
            records["mean_error"][i] = r.array(_F32_DTYPE, 1, f"{field}[{i}].mean_error")[0]  # keeps NaN bits
        if L.rigid_body_params:
            records["params"][i] = r.unpack(_I16, f"{field}[{i}].params")[0]
        markers.append(RigidBodyMarkers(positions, ids, sizes))
    return RigidBodies(records, tuple(markers)), r.pos


def _bodies(buf: bytes, pos: int, end: int, L: Layout, field: str) -> tuple[RigidBodies, int]:
    if L.rigid_body_markers:
        return _legacy_rigid_bodies(buf, pos, end, L, field)
    records, pos = _records_in(buf, pos, end, RIGID_BODY_DTYPE, field)
    return RigidBodies(records), pos


def _analog(buf: bytes, pos: int, n: int, end: int, field: str) -> tuple[list[AnalogData], int]:
    r = _Reader(buf, "frame", pos, end)
    items = []
    for i in range(n):
        item_id = r.i32(f"{field}[{i}].id")
        n_channels = r.count(f"{field}[{i}].channel_count", 4)
        channels = []
        for c in range(n_channels):
            n_frames = r.count(f"{field}[{i}].channels[{c}].frame_count", 4)
            channels.append(r.array(_F32_DTYPE, n_frames, f"{field}[{i}].channels[{c}]"))
        items.append(AnalogData(item_id, tuple(channels)))
    return items, r.pos


def decode_frame(buf: bytes, version: Version) -> FrameOfData:
    """Decode a NAT_FRAMEOFDATA payload (without the 4-byte header).

    Written for speed (a two-performer 4.1 frame at 360 fps is the load): the
    fixed-size records become numpy views, counts are checked inline, and
    error texts are only formatted when something is wrong.
    """
    L = layout_for(version)
    sizes = L.section_sizes
    end = len(buf)
    if end < 4:
        raise _frame_error("frame_number", 0, f"needs 4 bytes, {end} left")
    frame_number = _I32.unpack_from(buf, 0)[0]

    n, pos, section_end = _section_head(buf, 4, end, sizes, 5, "marker_sets")
    marker_sets = []
    for i in range(n):
        nul = buf.find(b"\0", pos, section_end)
        if nul < 0:
            raise _frame_error(
                f"marker_sets[{i}].name", pos, "string has no terminating NUL before the end of its section"
            )
        name = buf[pos:nul].decode("utf-8", "surrogateescape")
        positions, pos = _records_in(buf, nul + 1, section_end, _VEC3_DTYPE, f"marker_sets[{i}].markers")
        marker_sets.append(MarkerSetData(name, positions))
    if sizes:
        pos = section_end

    n, pos, section_end = _section_head(buf, pos, end, sizes, 12, "legacy_markers")
    legacy_markers = np.frombuffer(buf, _VEC3_DTYPE, n, pos)
    pos = section_end if sizes else pos + 12 * n

    if L.rigid_body_markers:
        rigid_bodies, pos = _legacy_rigid_bodies(buf, pos, end, L, "rigid_bodies")
    else:
        n, pos, section_end = _section_head(buf, pos, end, sizes, 38, "rigid_bodies")
        rigid_bodies = RigidBodies(np.frombuffer(buf, RIGID_BODY_DTYPE, n, pos))
        pos = section_end if sizes else pos + 38 * n

    skeletons = []
    if L.skeletons:
        n, pos, section_end = _section_head(buf, pos, end, sizes, 8, "skeletons")
        for i in range(n):
            if section_end - pos < 4:
                raise _frame_error(f"skeletons[{i}].id", pos, f"needs 4 bytes, {section_end - pos} left")
            skeleton_id = _I32.unpack_from(buf, pos)[0]
            bones, pos = _bodies(buf, pos + 4, section_end, L, f"skeletons[{i}].bones")
            skeletons.append(SkeletonData(skeleton_id, bones))
        if sizes:
            pos = section_end

    assets = []
    if L.assets:
        n, pos, section_end = _section_head(buf, pos, end, sizes, 12, "assets")
        for i in range(n):
            if section_end - pos < 4:
                raise _frame_error(f"assets[{i}].id", pos, f"needs 4 bytes, {section_end - pos} left")
            asset_id = _I32.unpack_from(buf, pos)[0]
            bodies, pos = _records_in(buf, pos + 4, section_end, RIGID_BODY_DTYPE, f"assets[{i}].rigid_bodies")
            markers, pos = _records_in(buf, pos, section_end, LABELED_MARKER_DTYPE, f"assets[{i}].markers")
            assets.append(AssetData(asset_id, RigidBodies(bodies), LabeledMarkers(markers)))
        pos = section_end

    labeled_markers = LabeledMarkers()
    if L.labeled_markers:
        dtype = L.labeled_marker_dtype
        n, pos, section_end = _section_head(buf, pos, end, sizes, dtype.itemsize, "labeled_markers")
        raw = np.frombuffer(buf, dtype, n, pos)
        if dtype is not LABELED_MARKER_DTYPE:
            raw = _widen_markers(raw)
        labeled_markers = LabeledMarkers(raw)
        pos = section_end if sizes else pos + dtype.itemsize * n

    analog = [[], []]
    for k, (present, field) in enumerate(((L.force_plates, "force_plates"), (L.devices, "devices"))):
        if present:
            n, pos, section_end = _section_head(buf, pos, end, sizes, 8, field)
            if n:
                analog[k], pos = _analog(buf, pos, n, section_end, field)
            if sizes:
                pos = section_end

    suffix = L.suffix
    tail = suffix.size + 4  # + EndOfData
    left = end - pos
    if left != tail:
        if left < tail:
            raise _frame_error("suffix", pos, f"the frame suffix of NatNet {L.version} needs {tail} bytes, {left} left")
        if not sizes:
            raise _frame_error(
                "suffix", pos, f"{left - tail} bytes more than the NatNet {L.version} suffix; wrong version?"
            )
        pos = end - tail  # a newer server's sections that this version does not know: the suffix is at the end
    frame = FrameOfData(
        frame_number, marker_sets, legacy_markers, rigid_bodies, skeletons, assets, labeled_markers, *analog
    )
    for name, value in _checked_suffix(L, suffix.unpack_from(buf, pos), pos + HEADER_SIZE):
        setattr(frame, name, value)
    return frame


def _checked_suffix(L, values: tuple, offset: int) -> list[tuple[str, object]]:
    """The suffix's ``(field, value)`` pairs; :class:`NatNetDecodeError` for a value out of range."""
    pairs = list(zip(L.suffix_fields, values))
    for name, value in pairs:
        if name in TICK_FIELDS and value >= TICK_LIMIT:
            raise NatNetDecodeError("frame", name, offset, f"{value} is out of range for a tick counter (>= 2**63)")
    return pairs


def _widen_markers(raw: np.ndarray) -> np.ndarray:
    """Labeled markers of NatNet < 3.0 in the 3.0 record layout (missing fields 0)."""
    records = np.zeros(len(raw), LABELED_MARKER_DTYPE)
    for name in raw.dtype.names:
        records[name] = raw[name]
    return records


# --------------------------------------------------------------------------- model definitions


def _rigid_body_description(r: _Reader, L: Layout, field: str) -> RigidBodyDescription:
    name = r.cstr(field + ".name") if L.description_names else ""
    body_id, parent_id = r.unpack(_I32x2, field + ".id")
    offset = r.array(_F32_DTYPE, 3, field + ".offset").copy()
    orientation = r.array(_F32_DTYPE, 4, field + ".orientation_offset").copy() if L.description_orientation else None
    desc = RigidBodyDescription(name, body_id, parent_id, offset, orientation)
    if L.description_markers:
        m = r.count(field + ".marker_count", 16 + (1 if L.description_marker_names else 0))
        desc.marker_positions = r.array(_VEC3_DTYPE, m, field + ".marker_positions").copy()
        desc.marker_required_labels = r.array(_I32_DTYPE, m, field + ".marker_required_labels").copy()
        if L.description_marker_names:
            desc.marker_names = tuple(r.cstr(f"{field}.marker_names[{k}]") for k in range(m))
    return desc


def _names(r: _Reader, n: int, field: str) -> tuple[str, ...]:
    return tuple(r.cstr(f"{field}[{k}]") for k in range(n))


def _description(r: _Reader, L: Layout, kind: int, field: str):
    if kind == DescriptionType.MARKER_SET:
        name = r.cstr(field + ".name")
        return MarkerSetDescription(name, _names(r, r.count(field + ".marker_count", 1), field + ".marker_names"))
    if kind == DescriptionType.RIGID_BODY:
        return _rigid_body_description(r, L, field)
    if kind == DescriptionType.SKELETON:
        name = r.cstr(field + ".name")
        skeleton_id = r.i32(field + ".id")
        n = r.count(field + ".bone_count", 21)
        return SkeletonDescription(
            name, skeleton_id, [_rigid_body_description(r, L, f"{field}.bones[{k}]") for k in range(n)]
        )
    if kind == DescriptionType.FORCE_PLATE:
        plate_id = r.i32(field + ".id")
        serial = r.cstr(field + ".serial")
        fixed = r.array(_F32_DTYPE, 2 + 3 + 144 + 12, field + ".geometry")
        plate_type, data_type = r.unpack(_I32x2, field + ".plate_type")
        names = _names(r, r.count(field + ".channel_count", 1), field + ".channel_names")
        return ForcePlateDescription(
            plate_id,
            serial,
            fixed[0],
            fixed[1],
            fixed[2:5].copy(),
            fixed[5:149].copy(),
            fixed[149:161].copy(),
            plate_type,
            data_type,
            names,
        )
    if kind == DescriptionType.DEVICE:
        device_id = r.i32(field + ".id")
        name = r.cstr(field + ".name")
        serial = r.cstr(field + ".serial")
        device_type, data_type = r.unpack(_I32x2, field + ".device_type")
        names = _names(r, r.count(field + ".channel_count", 1), field + ".channel_names")
        return DeviceDescription(device_id, name, serial, device_type, data_type, names)
    if kind == DescriptionType.CAMERA:
        name = r.cstr(field + ".name")
        pose = r.array(_F32_DTYPE, 7, field + ".pose")
        return CameraDescription(name, pose[:3].copy(), pose[3:].copy())
    if kind == DescriptionType.ASSET:
        name = r.cstr(field + ".name")
        asset_type, asset_id = r.unpack(_I32x2, field + ".asset_type")
        n = r.count(field + ".rigid_body_count", 21)
        bodies = [_rigid_body_description(r, L, f"{field}.rigid_bodies[{k}]") for k in range(n)]
        markers = []
        for k in range(r.count(field + ".marker_count", 23)):
            marker_name = r.cstr(f"{field}.markers[{k}].name")
            tail = r.array(_MARKER_DESC_DTYPE, 1, f"{field}.markers[{k}]")[0]  # numpy keeps float32 bits
            markers.append(
                MarkerDescription(
                    marker_name, int(tail["id"]), tail["position"].copy(), tail["size"], int(tail["params"])
                )
            )
        return AssetDescription(name, asset_type, asset_id, bodies, markers)
    raise r.fail(field + ".type", f"unknown description type {kind}; NatNet {L.version} gives no size to skip it")


def decode_model_definitions(payload: bytes, version: Version) -> ModelDefinitions:
    """Decode a NAT_MODELDEF payload (without the 4-byte header)."""
    L = layout_for(version)
    r = _Reader(payload, "model_definitions")
    n = r.count("description_count", 8 if L.description_sizes else 5)
    result = ModelDefinitions()
    for i in range(n):
        field = f"descriptions[{i}]"
        kind = r.i32(field + ".type")
        if not L.description_sizes:
            result.descriptions.append(_description(r, L, kind, field))
            continue
        size_pos = r.pos
        size = r.i32(field + ".size")
        if size < 0 or size > r.end - r.pos:
            raise r.fail(field + ".size", f"description size {size} exceeds the {r.end - r.pos} bytes left", size_pos)
        body_end = r.pos + size
        if kind not in DescriptionType._value2member_map_:
            result.descriptions.append(UnknownDescription(kind, payload[r.pos : body_end]))
            r.pos = body_end
            continue
        body = _Reader(payload, "model_definitions", r.pos, body_end)
        result.descriptions.append(_description(body, L, kind, field))
        r.pos = body_end  # a newer version's extra fields are skipped
    if r.pos != r.end:
        raise r.fail("end", f"{r.end - r.pos} bytes after the last of {n} descriptions")
    return result


# --------------------------------------------------------------------------- handshake and small messages


def _sender(r: _Reader, field: str) -> tuple[str, bytes, Version, Version]:
    raw, *versions = r.unpack(_SENDER, field)
    nul = raw.find(b"\0")
    name_bytes, padding = (raw, b"") if nul < 0 else (raw[:nul], raw[nul + 1 :])
    if not padding.strip(b"\0"):
        padding = b""
    return name_bytes.decode("utf-8", "surrogateescape"), padding, Version(*versions[:4]), Version(*versions[4:])


def _connect(payload: bytes, cls: type) -> Connect:
    r = _Reader(payload, "connect" if cls is Connect else "discovery")
    size = len(payload)
    if size == 0:
        return cls(name="", form=ConnectForm.EMPTY)
    if size < _SENDER.size:
        if b"\0" not in payload:
            return cls(name=payload.decode("utf-8", "surrogateescape"), form=ConnectForm.PING)
        return cls(name=r.cstr("name"), form=ConnectForm.PING, trailer=r.rest())
    name, padding, app, natnet = _sender(r, "sender")
    if size < _SENDER.size + _CONNECT_OPTIONS.size:
        return cls(name, app, natnet, ConnectForm.SENDER, name_padding=padding, trailer=r.rest())
    subscribed, *bitstream = r.unpack(_CONNECT_OPTIONS, "options")
    return cls(name, app, natnet, ConnectForm.SENDER_OPTIONS, bool(subscribed), Version(*bitstream), padding, r.rest())


def _server_info(payload: bytes) -> ServerInfo:
    r = _Reader(payload, "server_info")
    name, padding, app, natnet = _sender(r, "sender")
    info = ServerInfo(name, app, natnet, name_padding=padding)
    if r.end - r.pos >= _SERVER_TAIL.size:
        freq, port, multicast, *group = r.unpack(_SERVER_TAIL, "connection_info")
        info.clock_frequency, info.data_port, info.multicast = freq, port, bool(multicast)
        info.multicast_group = ".".join(str(b) for b in group)
    return info


def _text(payload: bytes) -> str:
    return payload.split(b"\0", 1)[0].decode("utf-8", "surrogateescape")


def _echo_request(payload: bytes) -> EchoRequest:
    return EchoRequest(*_Reader(payload, "echo_request").unpack(_U64, "timestamp"))


def _echo_response(payload: bytes) -> EchoResponse:
    return EchoResponse(*_Reader(payload, "echo_response").unpack(_U64x2, "timestamps"))


_SIMPLE = {
    MessageId.CONNECT: lambda p: _connect(p, Connect),
    MessageId.DISCOVERY: lambda p: _connect(p, Discovery),
    MessageId.SERVER_INFO: _server_info,
    MessageId.REQUEST: lambda p: Request(_text(p)),
    MessageId.RESPONSE: Response,
    MessageId.MESSAGE_STRING: lambda p: MessageString(_text(p)),
    MessageId.ECHO_REQUEST: _echo_request,
    MessageId.ECHO_RESPONSE: _echo_response,
    MessageId.UNRECOGNIZED_REQUEST: UnrecognizedRequest,
    MessageId.REQUEST_MODEL_DEF: RequestModelDef,
    MessageId.REQUEST_FRAME: RequestFrame,
    MessageId.DISCONNECT: Disconnect,
    MessageId.KEEP_ALIVE: KeepAlive,
    MessageId.DISCONNECT_BY_TIMEOUT: DisconnectByTimeout,
}

_VERSIONED = {
    MessageId.FRAME_OF_DATA: decode_frame,
    MessageId.MODEL_DEF: decode_model_definitions,
}


def decode(data: bytes, version: "Version | str | None" = None) -> Message:
    """Decode one datagram (header + payload) into its message object.

    ``version`` is the stream's NatNet version; frames and model definitions
    need it. Bytes after the payload the header announces are ignored (some
    clients append a NUL). Raises :class:`NatNetDecodeError`.
    """
    data = bytes(data)
    message_id, length = decode_header(data)
    payload = data[HEADER_SIZE : HEADER_SIZE + length]
    simple = _SIMPLE.get(message_id)
    if simple is not None:
        return simple(payload)
    versioned = _VERSIONED.get(message_id)
    if versioned is None:
        raise NatNetDecodeError("header", "header.message_id", 0, f"unknown message id {message_id}")
    if version is None:
        raise NatNetDecodeError(
            MESSAGE_NAMES[message_id],
            "version",
            0,
            "decoding this message needs the stream's NatNet version (server info or --version)",
        )
    return versioned(payload, as_version(version))
