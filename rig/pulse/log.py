"""The pulse log of a take: one record per pulse the box reported, in ``pulse/events.rec``.

A :class:`rig.store.records.RecordWriter` file of kind ``"pulse-events"``; each record's
``recv_ns`` is the host's arrival time of the line (``perf_counter_ns``) and ``wall_ns``
its UTC time; the payload is :data:`PULSE_STRUCT`, little-endian, 20 bytes::

    int64  index    the box's pulse counter
    int64  box_us   the box's microsecond clock latched at the edge
    int32  boot     box restarts seen by the reader before this pulse (0 at first)

::

    >>> from rig.pulse.log import read_pulse_log                       # doctest: +SKIP
    >>> log = read_pulse_log(take / "pulse" / "events.rec")
    >>> log["index"][:3], log["box_us"][:3], log["host_ns"][:3]

Writing it is the pulse recorder's job (:mod:`rig.recorders.pulse`); reading it is
finalize's (the sync map's ``PulseLog``). Both use this one definition.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rig.store.records import RecordReader

from rig.pulse.errors import PulseError

KIND = "pulse-events"
PULSE_STRUCT = struct.Struct("<qqi")
PULSE_DTYPE = np.dtype([("index", "<i8"), ("box_us", "<i8"), ("boot", "<i4"), ("host_ns", "<i8"), ("wall_ns", "<i8")])


class PulseLogError(PulseError, ValueError):
    """A pulse log that is not one (wrong kind, wrong payload size), naming the file and offset."""


def encode_pulse(index: int, box_us: int, boot: int = 0) -> bytes:
    return PULSE_STRUCT.pack(index, box_us, boot)


def read_pulse_log(path: str | Path) -> np.ndarray:
    """Every complete pulse record as a :data:`PULSE_DTYPE` array (a torn tail left out, a corrupt record skipped)."""
    path = Path(path)
    rows = []
    with RecordReader(path, resync=True) as reader:  # a corrupt record (flipped bit) costs itself, logged
        if reader.kind != KIND:
            raise PulseLogError(f"{path}: record kind {reader.kind!r}, expected {KIND!r}")
        for record in reader:
            if len(record.payload) != PULSE_STRUCT.size:
                raise PulseLogError(
                    f"{path}: record at byte {record.offset} has {len(record.payload)} bytes, "
                    f"a pulse record has {PULSE_STRUCT.size}"
                )
            index, box_us, boot = PULSE_STRUCT.unpack(record.payload)
            rows.append((index, box_us, boot, record.recv_ns, record.wall_ns))
    return np.array(rows, dtype=PULSE_DTYPE)
