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
decoding copies nothing but names.
"""

from __future__ import annotations

import struct

import numpy as np

from .errors import NatNetDecodeError
from .layout import Layout, as_version, layout_for
from .messages import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    AnalogData,
    AssetData,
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
    FrameOfData,
    KeepAlive,
    LabeledMarkers,
    MarkerDescription,
    MarkerSetData,
    MarkerSetDescription,
    MessageId,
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
from .version import Version

HEADER = struct.Struct("<HH")
HEADER_SIZE = HEADER.size
_I32 = struct.Struct("<i")
_I32x2 = struct.Struct("<ii")
_F32 = struct.Struct("<f")
_I16 = struct.Struct("<h")
_U64 = struct.Struct("<Q")
_U64x2 = struct.Struct("<QQ")
_SENDER = struct.Struct("<256s4B4B")
_SERVER_TAIL = struct.Struct("<QH?4B")
_CONNECT_OPTIONS = struct.Struct("<?4B")
_MARKER_DESC_TAIL = struct.Struct("<i3ffh")
_F32_DTYPE = np.dtype("<f4")
_I32_DTYPE = np.dtype("<i4")
_VEC3_DTYPE = np.dtype(("<f4", (3,)))
_RB_HEAD = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("orientation", "<f4", (4,))])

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

    def section(self, field: str, item_size: int, sizes: bool) -> tuple[int, int]:
        """Read a frame section head: the count and, from 4.1, the section's byte size.

        Returns ``(count, section_end)``.
        """
        count_pos = self.pos
        n = self.i32(field + ".count")
        section_end = self.end
        if sizes:
            size_pos = self.pos
            size = self.i32(field + ".size")
            if size < 0 or size > self.end - self.pos:
                raise self.fail(field + ".size", f"section size {size} exceeds the {self.end - self.pos} bytes left", size_pos)
            section_end = self.pos + size
        left = section_end - self.pos
        if n < 0 or n * item_size > left:
            raise self.fail(field + ".count", f"{n} items of at least {item_size} bytes do not fit in the {left} bytes left", count_pos)
        return n, section_end

    def close(self, field: str, section_end: int, sizes: bool) -> None:
        """End a 4.1 section: skip what this decoder did not read (newer fields)."""
        if sizes:
            if self.pos > section_end:  # pragma: no cover - items are bounded by section_end
                raise self.fail(field + ".size", f"items end {self.pos - section_end} bytes past the section size")
            self.pos = section_end


# --------------------------------------------------------------------------- header


def decode_header(data: bytes) -> tuple[int, int]:
    """``(message_id, payload_length)`` of a datagram, checked against its length."""
    if len(data) < HEADER_SIZE:
        raise NatNetDecodeError("header", "header", 0, f"datagram of {len(data)} bytes is shorter than the 4-byte header")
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
    if len(data) >= 8 and data[0] == MessageId.FRAME_OF_DATA and data[1] == 0:
        return _I32.unpack_from(data, 4)[0]
    return None


def frame_params_of(data: bytes) -> int | None:
    """The suffix ``params`` of a frame (NatNet >= 2.6) read from the end of the payload.

    The SDK's own rule: the params int16 sits 6 bytes before the payload's end,
    whatever the version's PTP question, so this needs no version.
    """
    if len(data) < 14 or data[0] != MessageId.FRAME_OF_DATA or data[1] != 0:
        return None
    length = HEADER.unpack_from(data)[1]
    end = min(len(data), HEADER_SIZE + length)
    return struct.unpack_from("<h", data, end - 6)[0]


# --------------------------------------------------------------------------- frames


def _rigid_bodies(r: _Reader, L: Layout, field: str, end: int) -> RigidBodies:
    n_item = 38 if not L.rigid_body_markers else 36 + (4 if L.rigid_body_marker_details else 0) + (2 if L.rigid_body_params else 0)
    pos = r.pos
    n = r.i32(field + ".count")
    left = end - r.pos
    if n < 0 or n * n_item > left:
        raise r.fail(field + ".count", f"{n} items of at least {n_item} bytes do not fit in the {left} bytes left", pos)
    return _rigid_body_items(r, L, field, n, end)


def _rigid_body_items(r: _Reader, L: Layout, field: str, n: int, end: int) -> RigidBodies:
    if not L.rigid_body_markers:
        return RigidBodies(r.array(RIGID_BODY_DTYPE, n, field))
    records = np.zeros(n, RIGID_BODY_DTYPE)
    markers = []
    for i in range(n):
        head = r.array(_RB_HEAD, 1, f"{field}[{i}]")
        for column in ("id", "position", "orientation"):
            records[column][i] = head[column][0]
        m = r.count(f"{field}[{i}].marker_count", 12 + (8 if L.rigid_body_marker_details else 0), end)
        positions = r.array(_VEC3_DTYPE, m, f"{field}[{i}].marker_positions")
        ids = sizes = None
        if L.rigid_body_marker_details:
            ids = r.array(_I32_DTYPE, m, f"{field}[{i}].marker_ids")
            sizes = r.array(_F32_DTYPE, m, f"{field}[{i}].marker_sizes")
            records["mean_error"][i] = r.unpack(_F32, f"{field}[{i}].mean_error")[0]
        if L.rigid_body_params:
            records["params"][i] = r.unpack(_I16, f"{field}[{i}].params")[0]
        markers.append(RigidBodyMarkers(positions, ids, sizes))
    return RigidBodies(records, tuple(markers))


def _labeled_markers(r: _Reader, L: Layout, n: int, field: str) -> LabeledMarkers:
    dtype = L.labeled_marker_dtype
    raw = r.array(dtype, n, field)
    if dtype is LABELED_MARKER_DTYPE:
        return LabeledMarkers(raw)
    records = np.zeros(n, LABELED_MARKER_DTYPE)
    for name in dtype.names:
        records[name] = raw[name]
    return LabeledMarkers(records)


def _analog(r: _Reader, n: int, field: str, end: int) -> list[AnalogData]:
    items = []
    for i in range(n):
        item_id = r.i32(f"{field}[{i}].id")
        n_channels = r.count(f"{field}[{i}].channel_count", 4, end)
        channels = []
        for c in range(n_channels):
            n_frames = r.count(f"{field}[{i}].channels[{c}].frame_count", 4, end)
            channels.append(r.array(_F32_DTYPE, n_frames, f"{field}[{i}].channels[{c}]"))
        items.append(AnalogData(item_id, tuple(channels)))
    return items


def decode_frame(payload: bytes, version: Version) -> FrameOfData:
    """Decode a NAT_FRAMEOFDATA payload (without the 4-byte header)."""
    L = layout_for(version)
    sizes = L.section_sizes
    r = _Reader(payload, "frame")
    frame = FrameOfData(r.i32("frame_number"))

    n, end = r.section("marker_sets", 5, sizes)
    marker_sets = frame.marker_sets
    for i in range(n):
        name = r.cstr(f"marker_sets[{i}].name")
        m = r.count(f"marker_sets[{i}].marker_count", 12, end)
        marker_sets.append(MarkerSetData(name, r.array(_VEC3_DTYPE, m, f"marker_sets[{i}].positions")))
    r.close("marker_sets", end, sizes)

    n, end = r.section("legacy_markers", 12, sizes)
    frame.legacy_markers = r.array(_VEC3_DTYPE, n, "legacy_markers")
    r.close("legacy_markers", end, sizes)

    if not L.rigid_body_markers:
        n, end = r.section("rigid_bodies", 38, sizes)
        frame.rigid_bodies = RigidBodies(r.array(RIGID_BODY_DTYPE, n, "rigid_bodies"))
        r.close("rigid_bodies", end, sizes)
    else:
        frame.rigid_bodies = _rigid_bodies(r, L, "rigid_bodies", r.end)

    if L.skeletons:
        n, end = r.section("skeletons", 8, sizes)
        skeletons = frame.skeletons
        for i in range(n):
            skeleton_id = r.i32(f"skeletons[{i}].id")
            bones = _rigid_bodies(r, L, f"skeletons[{i}].bones", end)
            skeletons.append(SkeletonData(skeleton_id, bones))
        r.close("skeletons", end, sizes)

    if L.assets:
        n, end = r.section("assets", 12, sizes)
        for i in range(n):
            asset_id = r.i32(f"assets[{i}].id")
            bodies = RigidBodies(r.array(RIGID_BODY_DTYPE, r.count(f"assets[{i}].rigid_body_count", 38, end), f"assets[{i}].rigid_bodies"))
            markers = LabeledMarkers(r.array(LABELED_MARKER_DTYPE, r.count(f"assets[{i}].marker_count", 26, end), f"assets[{i}].markers"))
            frame.assets.append(AssetData(asset_id, bodies, markers))
        r.close("assets", end, sizes)

    if L.labeled_markers:
        n, end = r.section("labeled_markers", L.labeled_marker_dtype.itemsize, sizes)
        frame.labeled_markers = _labeled_markers(r, L, n, "labeled_markers")
        r.close("labeled_markers", end, sizes)

    if L.force_plates:
        n, end = r.section("force_plates", 8, sizes)
        frame.force_plates = _analog(r, n, "force_plates", end)
        r.close("force_plates", end, sizes)

    if L.devices:
        n, end = r.section("devices", 8, sizes)
        frame.devices = _analog(r, n, "devices", end)
        r.close("devices", end, sizes)

    _suffix(r, L, frame)
    return frame


def _suffix(r: _Reader, L: Layout, frame: FrameOfData) -> None:
    tail = L.suffix.size + 4  # + EndOfData
    left = r.end - r.pos
    if left < tail:
        raise r.fail("suffix", f"the frame suffix of NatNet {L.version} needs {tail} bytes, {left} left")
    if left > tail:
        if not L.section_sizes:
            raise r.fail("suffix", f"{left - tail} bytes more than the NatNet {L.version} suffix; wrong version?")
        # A newer server's sections that 4.1 does not know: the suffix is at the end.
        r.pos = r.end - tail
    for name, value in zip(L.suffix_fields, L.suffix.unpack_from(r.buf, r.pos)):
        setattr(frame, name, value)
    r.pos = r.end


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
        return SkeletonDescription(name, skeleton_id, [_rigid_body_description(r, L, f"{field}.bones[{k}]") for k in range(n)])
    if kind == DescriptionType.FORCE_PLATE:
        plate_id = r.i32(field + ".id")
        serial = r.cstr(field + ".serial")
        fixed = r.array(_F32_DTYPE, 2 + 3 + 144 + 12, field + ".geometry")
        plate_type, data_type = r.unpack(_I32x2, field + ".plate_type")
        names = _names(r, r.count(field + ".channel_count", 1), field + ".channel_names")
        return ForcePlateDescription(
            plate_id, serial, float(fixed[0]), float(fixed[1]), fixed[2:5].copy(),
            fixed[5:149].copy(), fixed[149:161].copy(), plate_type, data_type, names,
        )  # fmt: skip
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
            marker_id, x, y, z, size, params = r.unpack(_MARKER_DESC_TAIL, f"{field}.markers[{k}]")
            markers.append(MarkerDescription(marker_name, marker_id, np.array([x, y, z], "<f4"), size, params))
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
        return cls(name=r.cstr("name") if b"\0" in payload else payload.decode("utf-8", "surrogateescape"), form=ConnectForm.PING, trailer=r.rest())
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


def decode(data: bytes, version: "Version | str | None" = None):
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
            MESSAGE_NAMES[message_id], "version", 0, "decoding this message needs the stream's NatNet version (server info or --version)"
        )
    return versioned(payload, as_version(version))
