"""What each NatNet version puts on the wire.

One :class:`Layout` per bitstream version gathers the version gates of the
protocol (``../shared/reference/natnet-protocol.md`` §5.5, §6) so that the
decoder and the encoder read them from one place::

    >>> layout_for(Version(3, 0)).suffix.format
    '<IIdQQQh'
    >>> layout_for(Version(4, 1)).section_sizes
    True
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .messages import LABELED_MARKER_DTYPE, LABELED_MARKER_DTYPE_23, LABELED_MARKER_DTYPE_26
from .version import Version

# Frame suffix layouts and the message fields they fill, oldest first.
_SUFFIXES = (
    ((2, 6), "<fII", ("latency", "timecode", "timecode_subframe")),
    ((2, 7), "<fIIfh", ("latency", "timecode", "timecode_subframe", "timestamp", "params")),
    ((3, 0), "<fIIdh", ("latency", "timecode", "timecode_subframe", "timestamp", "params")),
    (
        (4, 1),
        "<IIdQQQh",
        (
            "timecode",
            "timecode_subframe",
            "timestamp",
            "mid_exposure_ticks",
            "data_received_ticks",
            "transmit_ticks",
            "params",
        ),
    ),
    (
        None,
        "<IIdQQQIIh",
        (
            "timecode",
            "timecode_subframe",
            "timestamp",
            "mid_exposure_ticks",
            "data_received_ticks",
            "transmit_ticks",
            "precision_timestamp_secs",
            "precision_timestamp_frac",
            "params",
        ),
    ),
)

SUFFIX_FIELDS = _SUFFIXES[-1][2] + ("latency",)


@dataclass(frozen=True)
class Layout:
    """The version gates of one NatNet bitstream version."""

    version: Version
    # frames
    section_sizes: bool  # 4.1: a byte count after every section count
    skeletons: bool  # 2.1
    labeled_markers: bool  # 2.3
    labeled_marker_dtype: np.dtype
    force_plates: bool  # 2.9
    devices: bool  # 2.11
    assets: bool  # 4.1
    rigid_body_markers: bool  # before 3.0 frames carry each body's markers
    rigid_body_marker_details: bool  # 2.0: marker ids and sizes, mean error
    rigid_body_params: bool  # 2.6
    suffix: struct.Struct
    suffix_fields: tuple[str, ...]
    # model definitions
    description_sizes: bool  # 4.1: a byte count after every description type
    description_names: bool  # 2.0: rigid body descriptions carry a name
    description_markers: bool  # 3.0: rigid body descriptions carry marker arrays
    description_marker_names: bool  # 4.0
    description_orientation: bool  # 4.2: rigid body descriptions carry a quaternion offset


@lru_cache(maxsize=64)
def layout_for(version: Version) -> Layout:
    """The layout of ``version`` (``0.x`` and versions newer than known use the latest)."""
    v = tuple(Version(*version).effective())[:2]
    for until, fmt, names in _SUFFIXES:
        if until is None or v < until:
            suffix, suffix_fields = struct.Struct(fmt), names
            break
    if v >= (3, 0):
        lm_dtype = LABELED_MARKER_DTYPE
    elif v >= (2, 6):
        lm_dtype = LABELED_MARKER_DTYPE_26
    else:
        lm_dtype = LABELED_MARKER_DTYPE_23
    return Layout(
        version=Version(*version),
        section_sizes=v >= (4, 1),
        skeletons=v >= (2, 1),
        labeled_markers=v >= (2, 3),
        labeled_marker_dtype=lm_dtype,
        force_plates=v >= (2, 9),
        devices=v >= (2, 11),
        assets=v >= (4, 1),
        rigid_body_markers=v < (3, 0),
        rigid_body_marker_details=v >= (2, 0),
        rigid_body_params=v >= (2, 6),
        suffix=suffix,
        suffix_fields=suffix_fields,
        description_sizes=v >= (4, 1),
        description_names=v >= (2, 0),
        description_markers=v >= (3, 0),
        description_marker_names=v >= (4, 0),
        description_orientation=v >= (4, 2),
    )


def as_version(version: "Version | str | tuple[int, ...]") -> Version:
    """Accept ``Version``, ``"4.1"`` or ``(4, 1)``."""
    if isinstance(version, Version):
        return version
    if isinstance(version, str):
        return Version.parse(version)
    return Version(*version)


#: Motive's tick counters (uint64 on the wire) are QueryPerformanceCounter values: far below 2**63
#: on any real host. A larger value is a forged or corrupted frame; it would overflow every
#: signed 64-bit clock computation downstream, so the frame is malformed.
TICK_FIELDS = ("mid_exposure_ticks", "data_received_ticks", "transmit_ticks")
TICK_LIMIT = 1 << 63


def tick_offsets(L: Layout) -> list[int]:
    """Byte offsets of the tick counters in the version's frame suffix."""
    out, at = [], 0
    for name, code in zip(L.suffix_fields, L.suffix.format.lstrip("<")):
        if name in TICK_FIELDS:
            out.append(at)
        at += struct.calcsize("<" + code)
    return out
