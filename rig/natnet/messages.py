"""NatNet messages as typed objects.

Every message that crosses the wire between Motive and a client is one of the
dataclasses below. Array fields are numpy arrays; the per-item sections of a
frame (rigid bodies, skeleton bones, labeled markers) are *record arrays* that
the decoder creates as zero-copy views over the datagram, with properties that
give the columns::

    >>> from rig.natnet import decode
    >>> frame = decode(datagram, version="4.1")          # doctest: +SKIP
    >>> frame.skeletons[0].bones.position.shape          # doctest: +SKIP
    (51, 3)
    >>> frame.labeled_markers.model_id[:3]               # doctest: +SKIP
    array([1, 1, 1], dtype=uint16)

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

_VEC3_ITEM = np.dtype("<f4")


def _empty_vec3() -> np.ndarray:
    return np.zeros((0, 3), dtype="<f4")


def _as_vec3(values) -> np.ndarray:
    return np.asarray(values, dtype="<f4").reshape(-1, 3)


def _split_id(ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    unsigned = ids.view("<u4")
    return (unsigned >> 16).astype(np.uint16), (unsigned & 0xFFFF).astype(np.uint16)


# --------------------------------------------------------------------------- frame sections


class _Records:
    """Shared behaviour of the record-array sections: length, columns, building."""

    __slots__ = ("records",)
    dtype: np.dtype

    def __init__(self, records: np.ndarray | None = None):
        if records is None:
            records = np.zeros(0, dtype=self.dtype)
        elif records.dtype is not self.dtype and records.dtype != self.dtype:
            raise TypeError(f"{type(self).__name__} needs records of dtype {self.dtype}, got {records.dtype}")
        self.records = records

    def __len__(self) -> int:
        return len(self.records)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n={len(self.records)})"

    @property
    def id(self) -> np.ndarray:
        return self.records["id"]

    @property
    def position(self) -> np.ndarray:
        """Positions in metres (Motive's default unit), shape (n, 3)."""
        return self.records["position"]

    @property
    def params(self) -> np.ndarray:
        return self.records["params"]


class RigidBodies(_Records):
    """Rigid bodies of a frame (also the bones of a skeleton).

    ``records`` has :data:`RIGID_BODY_DTYPE`. For streams older than NatNet 3.0
    each body also carries its markers (``markers``, one :class:`RigidBodyMarkers`
    per body); from 3.0 on the markers are only in the model definition.

    Build one from columns with :meth:`from_columns`.
    """

    __slots__ = ("markers",)
    dtype = RIGID_BODY_DTYPE

    def __init__(self, records: np.ndarray | None = None, markers: tuple["RigidBodyMarkers", ...] | None = None):
        super().__init__(records)
        if markers is not None and len(markers) != len(self.records):
            raise ValueError(f"{len(markers)} marker lists for {len(self.records)} rigid bodies")
        self.markers = markers

    @classmethod
    def from_columns(cls, id, position, orientation, mean_error=0.0, params=1, markers=None) -> "RigidBodies":
        """Build from per-column values; ``orientation`` is (qx, qy, qz, qw)."""
        ids = np.asarray(id, dtype="<i4").reshape(-1)
        records = np.zeros(len(ids), dtype=RIGID_BODY_DTYPE)
        records["id"] = ids
        records["position"] = np.asarray(position, dtype="<f4").reshape(-1, 3)
        records["orientation"] = np.asarray(orientation, dtype="<f4").reshape(-1, 4)
        records["mean_error"] = mean_error
        records["params"] = params
        return cls(records, markers)

    @property
    def orientation(self) -> np.ndarray:
        """Quaternions (qx, qy, qz, qw), shape (n, 4)."""
        return self.records["orientation"]

    @property
    def mean_error(self) -> np.ndarray:
        """Mean marker error in metres."""
        return self.records["mean_error"]

    @property
    def tracking_valid(self) -> np.ndarray:
        return (self.records["params"] & RigidBodyParams.TRACKING_VALID) != 0

    @property
    def bone_id(self) -> np.ndarray:
        """For skeleton bones, ``id = skeleton_id << 16 | bone_id``: the low word."""
        return _split_id(self.records["id"])[1]


@dataclass(eq=False, slots=True)
class RigidBodyMarkers:
    """The markers a rigid body carried in frames before NatNet 3.0.

    ``ids`` and ``sizes`` exist from NatNet 2.0 on (``None`` before).
    """

    positions: np.ndarray = field(default_factory=_empty_vec3)
    ids: np.ndarray | None = None
    sizes: np.ndarray | None = None


class LabeledMarkers(_Records):
    """Labeled markers (also the markers of an asset), :data:`LABELED_MARKER_DTYPE`.

    ``id`` packs the model (asset) id in the high word and the marker id in the
    low word; :attr:`model_id` and :attr:`marker_id` split it. For streams before
    2.6 ``params`` is 0, before 3.0 ``residual`` is 0.
    """

    __slots__ = ()
    dtype = LABELED_MARKER_DTYPE

    @classmethod
    def from_columns(cls, id, position, size=0.014, params=0, residual=0.0) -> "LabeledMarkers":
        ids = np.asarray(id, dtype="<i4").reshape(-1)
        records = np.zeros(len(ids), dtype=LABELED_MARKER_DTYPE)
        records["id"] = ids
        records["position"] = np.asarray(position, dtype="<f4").reshape(-1, 3)
        records["size"] = size
        records["params"] = params
        records["residual"] = residual
        return cls(records)

    @staticmethod
    def make_id(model_id, marker_id) -> np.ndarray:
        """``model_id << 16 | marker_id`` as int32, the way Motive puts it on the wire."""
        combined = (np.asarray(model_id, dtype=np.int64) << 16) | np.asarray(marker_id, dtype=np.int64)
        return combined.astype(np.uint32).view(np.int32)

    @property
    def model_id(self) -> np.ndarray:
        return _split_id(self.records["id"])[0]

    @property
    def marker_id(self) -> np.ndarray:
        return _split_id(self.records["id"])[1]

    @property
    def size(self) -> np.ndarray:
        """Marker diameter in metres."""
        return self.records["size"]

    @property
    def residual(self) -> np.ndarray:
        """Mean ray residual in metres (NatNet >= 3.0)."""
        return self.records["residual"]

    @property
    def occluded(self) -> np.ndarray:
        return (self.records["params"] & MarkerParams.OCCLUDED) != 0


@dataclass(eq=False, slots=True)
class MarkerSetData:
    """The named marker positions of one marker set in a frame."""

    name: str
    positions: np.ndarray = field(default_factory=_empty_vec3)

    def __post_init__(self):
        p = self.positions
        if not (type(p) is np.ndarray and p.dtype is _VEC3_ITEM and p.ndim == 2):  # the decoder's views pass as they are
            self.positions = _as_vec3(p)


@dataclass(eq=False, slots=True)
class SkeletonData:
    """One skeleton's bones in a frame; bone ids are ``skeleton_id << 16 | bone``."""

    id: int
    bones: RigidBodies = field(default_factory=RigidBodies)


@dataclass(eq=False, slots=True)
class AssetData:
    """A trained marker set (NatNet >= 4.1): its rigid bodies and markers."""

    id: int
    rigid_bodies: RigidBodies = field(default_factory=RigidBodies)
    markers: LabeledMarkers = field(default_factory=LabeledMarkers)


@dataclass(eq=False, slots=True)
class AnalogData:
    """A force plate's or device's channels: per channel, the analog sub-frames (float32)."""

    id: int
    channels: tuple[np.ndarray, ...] = ()

    def __post_init__(self):
        self.channels = tuple(np.asarray(c, dtype="<f4").reshape(-1) for c in self.channels)


@dataclass(eq=False, slots=True)
class FrameOfData:
    """NAT_FRAMEOFDATA: one mocap frame.

    ``params`` is the suffix bit field (:class:`FrameParams`); the three camera
    timestamps are server high-resolution clock ticks (divide by the server's
    ``clock_frequency``). ``latency`` is the deprecated float of NatNet 2.x.
    """

    frame_number: int
    marker_sets: list[MarkerSetData] = field(default_factory=list)
    legacy_markers: np.ndarray = field(default_factory=_empty_vec3)
    rigid_bodies: RigidBodies = field(default_factory=RigidBodies)
    skeletons: list[SkeletonData] = field(default_factory=list)
    assets: list[AssetData] = field(default_factory=list)
    labeled_markers: LabeledMarkers = field(default_factory=LabeledMarkers)
    force_plates: list[AnalogData] = field(default_factory=list)
    devices: list[AnalogData] = field(default_factory=list)
    latency: float | None = None
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp: float | None = None
    mid_exposure_ticks: int | None = None
    data_received_ticks: int | None = None
    transmit_ticks: int | None = None
    precision_timestamp_secs: int | None = None
    precision_timestamp_frac: int | None = None
    params: int | None = None

    message_id = MessageId.FRAME_OF_DATA

    def _flag(self, bit: FrameParams) -> bool:
        return bool((self.params or 0) & bit)

    @property
    def recording(self) -> bool:
        return self._flag(FrameParams.RECORDING)

    @property
    def models_changed(self) -> bool:
        return self._flag(FrameParams.MODELS_CHANGED)

    @property
    def edit_mode(self) -> bool:
        return self._flag(FrameParams.EDIT_MODE)

    @property
    def bitstream_changed(self) -> bool:
        return self._flag(FrameParams.BITSTREAM_CHANGED)

    @property
    def timecode_string(self) -> str:
        """SMPTE ``HH:MM:SS:FF.sub`` as Motive's SDK prints it."""
        return format_timecode(self.timecode, self.timecode_subframe)


def format_timecode(timecode: int, subframe: int = 0) -> str:
    """Render the packed SMPTE timecode (``hh<<24 | mm<<16 | ss<<8 | ff``)."""
    tc = timecode & 0xFFFFFFFF
    return f"{(tc >> 24) & 0xFF:02d}:{(tc >> 16) & 0xFF:02d}:{(tc >> 8) & 0xFF:02d}:{tc & 0xFF:02d}.{subframe}"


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
    marker_positions: np.ndarray = field(default_factory=_empty_vec3)
    marker_required_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<i4"))
    marker_names: tuple[str, ...] | None = None

    type = DescriptionType.RIGID_BODY

    def __post_init__(self):
        self.offset = np.asarray(self.offset, dtype="<f4").reshape(3)
        if self.orientation_offset is not None:
            self.orientation_offset = np.asarray(self.orientation_offset, dtype="<f4").reshape(4)
        self.marker_positions = _as_vec3(self.marker_positions)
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
        fields = ("app_name", "app_version", "natnet_version", "clock_frequency", "data_port", "multicast", "multicast_group")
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
class _Empty:
    """A message without payload. Clients often append a NUL: ``padding`` keeps it."""

    padding: bytes = b""


@dataclass(eq=False, slots=True)
class RequestModelDef(_Empty):
    message_id = MessageId.REQUEST_MODEL_DEF


@dataclass(eq=False, slots=True)
class RequestFrame(_Empty):
    message_id = MessageId.REQUEST_FRAME


@dataclass(eq=False, slots=True)
class Disconnect(_Empty):
    message_id = MessageId.DISCONNECT


@dataclass(eq=False, slots=True)
class KeepAlive(_Empty):
    message_id = MessageId.KEEP_ALIVE


@dataclass(eq=False, slots=True)
class DisconnectByTimeout(_Empty):
    message_id = MessageId.DISCONNECT_BY_TIMEOUT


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
