"""Messages as plain JSON-ready dictionaries (the schema of ``rig natnet decode``).

::

    >>> from rig.natnet import ServerInfo, Version
    >>> info = ServerInfo("Motive", Version(3, 1), Version(4, 1), 10_000_000, 1511, True, "239.255.42.99")
    >>> to_jsonable(info)["natnet_version"]
    '4.1'

Every object has a ``message`` key naming its type (the names of
:data:`rig.natnet.decode.MESSAGE_NAMES`). Versions are strings, vectors are
lists, float32 values are given exactly (as the nearest float64). The README
documents the keys.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .decode import MESSAGE_NAMES
from .frames import (
    FrameOfData,
    LabeledMarkers,
    RigidBodies,
)
from .messages import (
    AssetDescription,
    CameraDescription,
    Connect,
    DescriptionType,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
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


def _list(array: np.ndarray | None) -> list | None:
    return None if array is None else array.tolist()


def rigid_bodies(bodies: RigidBodies) -> list[dict[str, Any]]:
    out = [
        {
            "id": int(r["id"]),
            "position": r["position"].tolist(),
            "orientation": r["orientation"].tolist(),
            "mean_error": float(r["mean_error"]),
            "params": int(r["params"]),
            "tracking_valid": bool(r["params"] & 1),
        }
        for r in bodies.records
    ]
    if bodies.markers is not None:
        for item, markers in zip(out, bodies.markers):
            item["markers"] = {
                "positions": markers.positions.tolist(),
                "ids": _list(markers.ids),
                "sizes": _list(markers.sizes),
            }
    return out


def labeled_markers(markers: LabeledMarkers) -> list[dict[str, Any]]:
    model_ids, marker_ids = markers.model_id.tolist(), markers.marker_id.tolist()
    return [
        {
            "id": int(r["id"]),
            "model_id": model_ids[i],
            "marker_id": marker_ids[i],
            "position": r["position"].tolist(),
            "size": float(r["size"]),
            "params": int(r["params"]),
            "residual": float(r["residual"]),
        }
        for i, r in enumerate(markers.records)
    ]


def frame(f: FrameOfData) -> dict[str, Any]:
    return {
        "frame_number": f.frame_number,
        "marker_sets": [{"name": s.name, "positions": s.positions.tolist()} for s in f.marker_sets],
        "legacy_markers": f.legacy_markers.tolist(),
        "rigid_bodies": rigid_bodies(f.rigid_bodies),
        "skeletons": [{"id": s.id, "bones": rigid_bodies(s.bones)} for s in f.skeletons],
        "assets": [
            {"id": a.id, "rigid_bodies": rigid_bodies(a.rigid_bodies), "markers": labeled_markers(a.markers)}
            for a in f.assets
        ],
        "labeled_markers": labeled_markers(f.labeled_markers),
        "force_plates": [{"id": p.id, "channels": [c.tolist() for c in p.channels]} for p in f.force_plates],
        "devices": [{"id": d.id, "channels": [c.tolist() for c in d.channels]} for d in f.devices],
        "latency": f.latency,
        "timecode": f.timecode,
        "timecode_subframe": f.timecode_subframe,
        "timecode_string": f.timecode_string,
        "timestamp": f.timestamp,
        "mid_exposure_ticks": f.mid_exposure_ticks,
        "data_received_ticks": f.data_received_ticks,
        "transmit_ticks": f.transmit_ticks,
        "precision_timestamp_secs": f.precision_timestamp_secs,
        "precision_timestamp_frac": f.precision_timestamp_frac,
        "params": f.params,
        "recording": f.recording,
        "models_changed": f.models_changed,
        "edit_mode": f.edit_mode,
        "bitstream_changed": f.bitstream_changed,
    }


def _rigid_body_description(d: RigidBodyDescription) -> dict[str, Any]:
    return {
        "type": "rigid_body",
        "name": d.name,
        "id": d.id,
        "parent_id": d.parent_id,
        "offset": d.offset.tolist(),
        "orientation_offset": _list(d.orientation_offset),
        "marker_positions": d.marker_positions.tolist(),
        "marker_required_labels": d.marker_required_labels.tolist(),
        "marker_names": None if d.marker_names is None else list(d.marker_names),
    }


def description(d) -> dict[str, Any]:
    if isinstance(d, MarkerSetDescription):
        return {"type": "marker_set", "name": d.name, "id": None, "marker_names": list(d.marker_names)}
    if isinstance(d, RigidBodyDescription):
        return _rigid_body_description(d)
    if isinstance(d, SkeletonDescription):
        return {"type": "skeleton", "name": d.name, "id": d.id, "bones": [_rigid_body_description(b) for b in d.bones]}
    if isinstance(d, ForcePlateDescription):
        return {
            "type": "force_plate",
            "name": d.serial,
            "id": d.id,
            "serial": d.serial,
            "width": float(d.width),
            "length": float(d.length),
            "origin": d.origin.tolist(),
            "calibration_matrix": d.calibration_matrix.tolist(),
            "corners": d.corners.tolist(),
            "plate_type": d.plate_type,
            "channel_data_type": d.channel_data_type,
            "channel_names": list(d.channel_names),
        }
    if isinstance(d, DeviceDescription):
        return {
            "type": "device",
            "name": d.name,
            "id": d.id,
            "serial": d.serial,
            "device_type": d.device_type,
            "channel_data_type": d.channel_data_type,
            "channel_names": list(d.channel_names),
        }
    if isinstance(d, CameraDescription):
        return {
            "type": "camera",
            "name": d.name,
            "id": None,
            "position": d.position.tolist(),
            "orientation": d.orientation.tolist(),
        }
    if isinstance(d, AssetDescription):
        return {
            "type": "asset",
            "name": d.name,
            "id": d.id,
            "asset_type": d.asset_type,
            "rigid_bodies": [_rigid_body_description(b) for b in d.rigid_bodies],
            "markers": [
                {"name": m.name, "id": m.id, "position": m.position.tolist(), "size": float(m.size), "params": m.params}
                for m in d.markers
            ],
        }
    if isinstance(d, UnknownDescription):
        return {"type": "unknown", "type_id": d.type, "name": None, "id": None, "data": d.data.hex()}
    raise TypeError(f"not a data description: {type(d).__name__}")


def _finite(value):
    """Strict JSON has no NaN: Motive leaves NaN in unused float fields; write them as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def to_jsonable(message) -> dict[str, Any]:
    """A strict-JSON-ready dictionary of ``message`` with its ``message`` name first.

    Non-finite floats become ``None``.
    """
    return _finite(_jsonable(message))


def _jsonable(message) -> dict[str, Any]:
    out: dict[str, Any] = {"message": MESSAGE_NAMES[message.message_id]}
    if isinstance(message, FrameOfData):
        out.update(frame(message))
    elif isinstance(message, ModelDefinitions):
        out["descriptions"] = [description(d) for d in message.descriptions]
    elif isinstance(message, ServerInfo):
        out.update(
            app_name=message.app_name,
            app_version=str(message.app_version),
            natnet_version=str(message.natnet_version),
            clock_frequency=message.clock_frequency,
            data_port=message.data_port,
            multicast=message.multicast,
            multicast_group=message.multicast_group,
        )
    elif isinstance(message, Connect):
        out.update(
            name=message.name,
            app_version=str(message.app_version),
            natnet_version=str(message.natnet_version),
            form=message.form.value,
            subscribed_data_only=message.subscribed_data_only,
            bitstream_version=str(message.bitstream_version),
        )
    elif isinstance(message, Request):
        out["command"] = message.command
    elif isinstance(message, Response):
        out.update(data=message.data.hex(), int=message.int_value, float=message.float_value, text=message.text)
    elif isinstance(message, UnrecognizedRequest):
        out["length"] = len(message.data)
    elif isinstance(message, MessageString):
        out["text"] = message.text
    elif isinstance(message, EchoRequest):
        out["timestamp"] = message.timestamp
    elif isinstance(message, EchoResponse):
        out.update(request_timestamp=message.request_timestamp, received_ticks=message.received_ticks)
    return out


__all__ = ["to_jsonable", "frame", "description", "rigid_bodies", "labeled_markers", "DescriptionType"]
