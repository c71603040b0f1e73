"""The frame of data: NAT_FRAMEOFDATA as typed objects over zero-copy record views.

The per-item sections of a frame (rigid bodies, skeleton bones, labeled markers) are
*record arrays* that the decoder creates as views over the datagram, with properties
that give the columns::

    >>> from rig.natnet import decode
    >>> frame = decode(datagram, version="4.1")          # doctest: +SKIP
    >>> frame.skeletons[0].bones.position.shape          # doctest: +SKIP
    (51, 3)
    >>> frame.labeled_markers.model_id[:3]               # doctest: +SKIP
    array([1, 1, 1], dtype=uint16)

Fields a version does not carry are ``None`` after decoding (e.g. ``timestamp`` before 2.6,
the camera timestamps before 3.0, the PTP timestamp before 4.1). The ids, flags and record
layouts these classes use are in :mod:`rig.natnet.messages`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .messages import (
    LABELED_MARKER_DTYPE,
    RIGID_BODY_DTYPE,
    VEC3_ITEM,
    FrameParams,
    MarkerParams,
    MessageId,
    RigidBodyParams,
    as_vec3,
    empty_vec3,
    split_id,
)

__all__ = [
    "RigidBodies",
    "RigidBodyMarkers",
    "LabeledMarkers",
    "MarkerSetData",
    "SkeletonData",
    "AssetData",
    "AnalogData",
    "FrameOfData",
    "format_timecode",
]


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
        return split_id(self.records["id"])[1]


@dataclass(eq=False, slots=True)
class RigidBodyMarkers:
    """The markers a rigid body carried in frames before NatNet 3.0.

    ``ids`` and ``sizes`` exist from NatNet 2.0 on (``None`` before).
    """

    positions: np.ndarray = field(default_factory=empty_vec3)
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
        return split_id(self.records["id"])[0]

    @property
    def marker_id(self) -> np.ndarray:
        return split_id(self.records["id"])[1]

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
    positions: np.ndarray = field(default_factory=empty_vec3)

    def __post_init__(self):
        p = self.positions
        if not (type(p) is np.ndarray and p.dtype is VEC3_ITEM and p.ndim == 2):  # the decoder's views pass as they are
            self.positions = as_vec3(p)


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
    legacy_markers: np.ndarray = field(default_factory=empty_vec3)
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
