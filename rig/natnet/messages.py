"""NatNet messages as typed objects: ids and flags, record layouts, model definitions, handshake and commands.

Every message that crosses the wire between Motive and a client is one of the
dataclasses below, or the frame of data (:class:`~rig.natnet.frames.FrameOfData`,
in :mod:`rig.natnet.frames`, with its sections). Array fields are numpy arrays::

    >>> from rig.natnet import decode
    >>> info = decode(datagram)                          # doctest: +SKIP
    >>> info.app_name, info.natnet_version >= (3, 0)     # doctest: +SKIP
    ('Motive', True)

The classes hold values, not layout: which fields reach the wire is decided by
the NatNet version given to :func:`rig.natnet.encode`. Fields a version does not
carry are ``None`` after decoding (e.g. ``timestamp`` before 2.6, the camera
timestamps before 3.0, the PTP timestamp before 4.1).

Name fields: fixed 256-byte name fields (server info, connect) keep the bytes
after the terminating NUL in ``name_padding`` so that a real packet re-encodes
byte for byte; Motive leaves stale memory there. New messages leave it empty and
the encoder pads with zeros. Variable-length names are NUL-terminated strings,
decoded as UTF-8 with ``surrogateescape`` so that any byte string round-trips.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from .version import Version

__all__ = [
    "MessageId",
    "FrameParams",
    "MarkerParams",
    "RigidBodyParams",
    "DescriptionType",
    "RIGID_BODY_DTYPE",
    "LABELED_MARKER_DTYPE",
    "LABELED_MARKER_DTYPE_26",
    "LABELED_MARKER_DTYPE_23",
    "MarkerSetDescription",
    "RigidBodyDescription",
    "SkeletonDescription",
    "ForcePlateDescription",
    "DeviceDescription",
    "CameraDescription",
    "MarkerDescription",
    "AssetDescription",
    "UnknownDescription",
    "Description",
    "ModelDefinitions",
    "ConnectForm",
    "Connect",
    "Discovery",
    "ServerInfo",
    "Request",
    "Response",
    "UnrecognizedRequest",
    "MessageString",
    "EchoRequest",
    "EchoResponse",
    "RequestModelDef",
    "RequestFrame",
    "Disconnect",
    "KeepAlive",
    "DisconnectByTimeout",
]

# --------------------------------------------------------------------------- ids and flags


class MessageId(enum.IntEnum):
    """The ``iMessage`` field of the packet header (``NatNetTypes.h``)."""

    CONNECT = 0
    SERVER_INFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODEL_DEF = 4
    MODEL_DEF = 5
    REQUEST_FRAME = 6
    FRAME_OF_DATA = 7
    MESSAGE_STRING = 8
    DISCONNECT = 9
    KEEP_ALIVE = 10
    DISCONNECT_BY_TIMEOUT = 11
    ECHO_REQUEST = 12
    ECHO_RESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


class FrameParams(enum.IntFlag):
    """Bits of the frame suffix ``params`` field."""

    RECORDING = 0x01
    MODELS_CHANGED = 0x02  # the client should request model definitions again
    EDIT_MODE = 0x04  # 0 = Live, 1 = Edit
    BITSTREAM_CHANGED = 0x08


class MarkerParams(enum.IntFlag):
    """Bits of a labeled marker's ``params`` (bits 0x08-0x20 from NatNet 3.0)."""

    OCCLUDED = 0x01
    POINT_CLOUD_SOLVED = 0x02
    MODEL_SOLVED = 0x04
    HAS_MODEL = 0x08
    UNLABELED = 0x10
    ACTIVE = 0x20
    ESTABLISHED = 0x40
    MEASUREMENT = 0x80


class RigidBodyParams(enum.IntFlag):
    """Bits of a rigid body's ``params``."""

    TRACKING_VALID = 0x01


class DescriptionType(enum.IntEnum):
    """The type tag of a data description in a model definitions message."""

    MARKER_SET = 0
    RIGID_BODY = 1
    SKELETON = 2
    FORCE_PLATE = 3
    DEVICE = 4
    CAMERA = 5
    ASSET = 6


# --------------------------------------------------------------------------- record layouts

#: One rigid body (or skeleton bone, or asset rigid body) in NatNet >= 3.0, 38 bytes.
RIGID_BODY_DTYPE = np.dtype(
    [("id", "<i4"), ("position", "<f4", (3,)), ("orientation", "<f4", (4,)), ("mean_error", "<f4"), ("params", "<i2")]
)
#: One labeled marker (or asset marker) in NatNet >= 3.0, 26 bytes.
LABELED_MARKER_DTYPE = np.dtype(
    [("id", "<i4"), ("position", "<f4", (3,)), ("size", "<f4"), ("params", "<i2"), ("residual", "<f4")]
)
#: Labeled markers in NatNet 2.6-2.x (22 bytes) and 2.3-2.5 (20 bytes).
LABELED_MARKER_DTYPE_26 = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("size", "<f4"), ("params", "<i2")])
LABELED_MARKER_DTYPE_23 = np.dtype([("id", "<i4"), ("position", "<f4", (3,)), ("size", "<f4")])

#: The item dtype of every (n, 3) position array (float32 on the wire).
VEC3_ITEM = np.dtype("<f4")


def empty_vec3() -> np.ndarray:
    """An empty (0, 3) float32 position array."""
    return np.zeros((0, 3), dtype="<f4")


def as_vec3(values) -> np.ndarray:
    """``values`` as an (n, 3) float32 position array."""
    return np.asarray(values, dtype="<f4").reshape(-1, 3)


def split_id(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A marker's or bone's packed int32 id as ``(model_id, member_id)`` (the high and low 16 bits)."""
    unsigned = ids.view("<u4")
    return (unsigned >> 16).astype(np.uint16), (unsigned & 0xFFFF).astype(np.uint16)


# --------------------------------------------------------------------------- model definitions


@dataclass(eq=False, slots=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()

    type = DescriptionType.MARKER_SET


@dataclass(eq=False, slots=True)
class RigidBodyDescription:
    """A rigid body asset or a skeleton bone.

    ``offset`` is relative to the parent; ``orientation_offset`` (qx, qy, qz, qw)
    exists from NatNet 4.2; the marker arrays from 3.0 and the names from 4.0.
    """

    name: str
    id: int
    parent_id: int = -1
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype="<f4"))
    orientation_offset: np.ndarray | None = None
    marker_positions: np.ndarray = field(default_factory=empty_vec3)
    marker_required_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<i4"))
    marker_names: tuple[str, ...] | None = None

    type = DescriptionType.RIGID_BODY

    def __post_init__(self):
        self.offset = np.asarray(self.offset, dtype="<f4").reshape(3)
        if self.orientation_offset is not None:
            self.orientation_offset = np.asarray(self.orientation_offset, dtype="<f4").reshape(4)
        self.marker_positions = as_vec3(self.marker_positions)
        self.marker_required_labels = np.asarray(self.marker_required_labels, dtype="<i4").reshape(-1)
        if len(self.marker_required_labels) != len(self.marker_positions):
            raise ValueError(
                f"rigid body {self.name!r}: {len(self.marker_positions)} marker positions but "
                f"{len(self.marker_required_labels)} required labels"
            )


@dataclass(eq=False, slots=True)
class SkeletonDescription:
    name: str
    id: int
    bones: list[RigidBodyDescription] = field(default_factory=list)

    type = DescriptionType.SKELETON


@dataclass(eq=False, slots=True)
class ForcePlateDescription:
    """A force plate; ``width`` and ``length`` keep the float32 they had on the wire."""

    id: int
    serial: str
    width: float = 0.0
    length: float = 0.0
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype="<f4"))
    calibration_matrix: np.ndarray = field(default_factory=lambda: np.zeros((12, 12), dtype="<f4"))
    corners: np.ndarray = field(default_factory=lambda: np.zeros((4, 3), dtype="<f4"))
    plate_type: int = 0
    channel_data_type: int = 0
    channel_names: tuple[str, ...] = ()

    type = DescriptionType.FORCE_PLATE

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype="<f4").reshape(3)
        self.calibration_matrix = np.asarray(self.calibration_matrix, dtype="<f4").reshape(12, 12)
        self.corners = np.asarray(self.corners, dtype="<f4").reshape(4, 3)


@dataclass(eq=False, slots=True)
class DeviceDescription:
    id: int
    name: str
    serial: str = ""
    device_type: int = 0
    channel_data_type: int = 0
    channel_names: tuple[str, ...] = ()

    type = DescriptionType.DEVICE


@dataclass(eq=False, slots=True)
class CameraDescription:
    name: str
    position: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype="<f4"))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 1], dtype="<f4"))

    type = DescriptionType.CAMERA

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype="<f4").reshape(3)
        self.orientation = np.asarray(self.orientation, dtype="<f4").reshape(4)


@dataclass(eq=False, slots=True)
class MarkerDescription:
    """A marker of an asset description (NatNet >= 4.1); ``params`` bit 0 = active."""

    name: str
    id: int
    position: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype="<f4"))
    size: float = 0.0
    params: int = 0

    def __post_init__(self):
        self.position = np.asarray(self.position, dtype="<f4").reshape(3)


@dataclass(eq=False, slots=True)
class AssetDescription:
    name: str
    asset_type: int
    id: int
    rigid_bodies: list[RigidBodyDescription] = field(default_factory=list)
    markers: list[MarkerDescription] = field(default_factory=list)

    type = DescriptionType.ASSET


@dataclass(eq=False, slots=True)
class UnknownDescription:
    """A description type this package does not know, kept as raw bytes.

    Only NatNet >= 4.1 says how long a description is, so only there can an
    unknown one be skipped (and re-encoded unchanged).
    """

    type: int
    data: bytes = b""


Description = (
    MarkerSetDescription
    | RigidBodyDescription
    | SkeletonDescription
    | ForcePlateDescription
    | DeviceDescription
    | CameraDescription
    | AssetDescription
    | UnknownDescription
)


@dataclass(eq=False, slots=True)
class ModelDefinitions:
    """NAT_MODELDEF: every asset Motive streams, in the order it sent them."""

    descriptions: list[Description] = field(default_factory=list)

    message_id = MessageId.MODEL_DEF

    def of_type(self, cls: type) -> list:
        return [d for d in self.descriptions if isinstance(d, cls)]

    @property
    def skeletons(self) -> list[SkeletonDescription]:
        return self.of_type(SkeletonDescription)

    @property
    def rigid_bodies(self) -> list[RigidBodyDescription]:
        return self.of_type(RigidBodyDescription)

    @property
    def marker_sets(self) -> list[MarkerSetDescription]:
        return self.of_type(MarkerSetDescription)


# --------------------------------------------------------------------------- handshake


class ConnectForm(enum.Enum):
    """The payload variants that clients send with NAT_CONNECT / NAT_DISCOVERY."""

    EMPTY = "empty"  # SDK 3.1 C++ PacketClient: no payload
    PING = "ping"  # "Ping\\0" (SDK 2.x/3.x Python sample and many others)
    SENDER = "sender"  # 264-byte sSender (NatNetLib 2.10 / 3.0)
    SENDER_OPTIONS = "sender_options"  # sSender + subscribedDataOnly + BitstreamVersion (SDK 4.x)


@dataclass(eq=False, slots=True)
class Connect:
    """NAT_CONNECT: a client asks for server info and, in unicast, for the stream.

    In the :attr:`ConnectForm.SENDER_OPTIONS` form ``bitstream_version`` asks
    for a bitstream (0.0.0.0 = the server's own); Motive honours it in unicast.
    ``trailer`` keeps the bytes after the options, which differ per SDK.
    """

    name: str = "NatNetLib"
    app_version: Version = Version(0)
    natnet_version: Version = Version(0)
    form: ConnectForm = ConnectForm.SENDER
    subscribed_data_only: bool = False
    bitstream_version: Version = Version(0)
    name_padding: bytes = b""
    trailer: bytes = b""

    message_id = MessageId.CONNECT


@dataclass(eq=False, slots=True)
class Discovery(Connect):
    """NAT_DISCOVERY: the same payload as :class:`Connect`, sent by broadcast."""

    message_id = MessageId.DISCOVERY


@dataclass(eq=False, slots=True)
class ServerInfo:
    """NAT_SERVERINFO: who the server is and which NatNet version it streams.

    The connection fields (``clock_frequency`` … ``multicast_group``) exist from
    NatNet 3.0 on; they are ``None`` in the 264-byte 2.x form.
    """

    app_name: str
    app_version: Version
    natnet_version: Version
    clock_frequency: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_group: str | None = None
    name_padding: bytes = b""

    message_id = MessageId.SERVER_INFO

    def same_server(self, other: "ServerInfo") -> bool:
        """True when ``other`` describes the same server run (ignoring name padding)."""
        fields = (
            "app_name",
            "app_version",
            "natnet_version",
            "clock_frequency",
            "data_port",
            "multicast",
            "multicast_group",
        )
        return all(getattr(self, f) == getattr(other, f) for f in fields)


# --------------------------------------------------------------------------- commands


@dataclass(eq=False, slots=True)
class Request:
    """NAT_REQUEST: a string command such as ``"FrameRate"`` or ``"SetRecordTakeName,T1"``."""

    command: str

    message_id = MessageId.REQUEST


@dataclass(eq=False, slots=True)
class Response:
    """NAT_RESPONSE: the reply to a :class:`Request`.

    Four bytes are an int32 result code or a float32 (per command: ``FrameRate``
    and ``UnitsToMillimeters`` answer floats); anything else is a NUL-terminated
    string or opaque binary. The reply does not say which: the client knows the
    command it sent and reads the reply with :attr:`int_value`,
    :attr:`float_value` or :attr:`text`. Build replies with :meth:`of_int`,
    :meth:`of_float`, :meth:`of_text`.
    """

    data: bytes = b""

    message_id = MessageId.RESPONSE

    @classmethod
    def of_int(cls, value: int) -> "Response":
        return cls(int(value).to_bytes(4, "little", signed=True))

    @classmethod
    def of_float(cls, value: float) -> "Response":
        return cls(np.float32(value).astype("<f4").tobytes())

    @classmethod
    def of_text(cls, text: str) -> "Response":
        return cls(text.encode("utf-8", "surrogateescape") + b"\0")

    @property
    def int_value(self) -> int | None:
        return int.from_bytes(self.data, "little", signed=True) if len(self.data) == 4 else None

    @property
    def float_value(self) -> float | None:
        return float(np.frombuffer(self.data, "<f4")[0]) if len(self.data) == 4 else None

    @property
    def text(self) -> str:
        return self.data.split(b"\0", 1)[0].decode("utf-8", "surrogateescape")


@dataclass(eq=False, slots=True)
class UnrecognizedRequest:
    """NAT_UNRECOGNIZED_REQUEST (id 100): Motive did not know the command.

    Motive fills the payload with stale memory; it carries no meaning.
    """

    data: bytes = b""

    message_id = MessageId.UNRECOGNIZED_REQUEST


@dataclass(eq=False, slots=True)
class MessageString:
    """NAT_MESSAGESTRING: a text message from the server."""

    text: str

    message_id = MessageId.MESSAGE_STRING


@dataclass(eq=False, slots=True)
class EchoRequest:
    """NAT_ECHOREQUEST: any 64-bit value of the client's, echoed back."""

    timestamp: int

    message_id = MessageId.ECHO_REQUEST


@dataclass(eq=False, slots=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the request's value and the server clock (ticks) at reception."""

    request_timestamp: int
    received_ticks: int

    message_id = MessageId.ECHO_RESPONSE


@dataclass(eq=False, slots=True)
class EmptyMessage:
    """A message without payload. Clients often append a NUL: ``padding`` keeps it."""

    padding: bytes = b""


@dataclass(eq=False, slots=True)
class RequestModelDef(EmptyMessage):
    message_id = MessageId.REQUEST_MODEL_DEF


@dataclass(eq=False, slots=True)
class RequestFrame(EmptyMessage):
    message_id = MessageId.REQUEST_FRAME


@dataclass(eq=False, slots=True)
class Disconnect(EmptyMessage):
    message_id = MessageId.DISCONNECT


@dataclass(eq=False, slots=True)
class KeepAlive(EmptyMessage):
    message_id = MessageId.KEEP_ALIVE


@dataclass(eq=False, slots=True)
class DisconnectByTimeout(EmptyMessage):
    message_id = MessageId.DISCONNECT_BY_TIMEOUT
