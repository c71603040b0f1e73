"""Benchmark: decoding NAT_FRAMEOFDATA with rig.natnet vs a per-field struct decoder.

    python bench/natnet_decode.py [--seconds S] [--repeats R] [--cpu N] [--check]

Two frames are built with :func:`rig.natnet.encode`:

* ``two-performer 4.1``: what the lab streams -- 2 skeletons of 51 bones (21 body +
  30 finger bones), 3 marker sets (one per performer + ``all``), ~150 labeled
  markers, 2 rigid bodies, every suffix field set (≈10 KB);
* ``one-performer 3.0``: 1 skeleton of 51 bones, 2 marker sets, ~75 labeled
  markers, 1 rigid body.

Each is decoded on one core by ``rig.natnet.decode`` (numpy record views) and by
:class:`PerFieldDecoder` below, written in the style of the OptiTrack SDK's Python
sample ``NatNetClient.py``: one ``struct.unpack`` / ``int.from_bytes`` per field on
memoryview slices, one Python object per marker / bone / rigid body, nested loops,
but without the sample's per-frame printing. Before timing, both decoders are
checked to agree (frame number, counts, ids, positions, suffix), so the comparison
is of equal work.

Timing: ``time.perf_counter`` around a loop of many decodes; each measurement
takes ``--seconds`` split into ``--repeats`` runs, the best run counts. The
garbage collector stays enabled (as in a client). Targets for the two-performer
frame: >= 50,000 frames/s and >= 20x the per-field decoder. Exit status is 0
(it is a measurement) unless ``--check`` is given, then 1 on any FAIL.

Pure stdlib + numpy + rig.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import struct
import sys
import time

import numpy as np

from rig.natnet import (
    AnalogData,
    AssetData,
    FrameOfData,
    LabeledMarkers,
    MarkerSetData,
    RigidBodies,
    SkeletonData,
    Version,
    decode,
    encode,
)

TARGET_FPS = 50_000
TARGET_RATIO = 20.0

V30 = Version(3, 0)
V41 = Version(4, 1)

# --------------------------------------------------------------------------- realistic frames

# Motive's "Baseline + fingers" style skeleton: 21 body bones, then 15 finger bones per hand.
# Rest positions (metres, Y up, performer facing +Z), Motive bone order.
_BODY = np.array(
    [
        (0.00, 0.95, 0.00),  # 1 Hips
        (0.00, 1.05, 0.00),  # 2 Ab
        (0.00, 1.25, 0.00),  # 3 Chest
        (0.00, 1.50, 0.00),  # 4 Neck
        (0.00, 1.62, 0.02),  # 5 Head
        (0.04, 1.45, 0.00),  # 6 LShoulder
        (0.18, 1.42, 0.00),  # 7 LUArm
        (0.45, 1.42, 0.00),  # 8 LFArm
        (0.70, 1.42, 0.00),  # 9 LHand
        (-0.04, 1.45, 0.00),  # 10 RShoulder
        (-0.18, 1.42, 0.00),  # 11 RUArm
        (-0.45, 1.42, 0.00),  # 12 RFArm
        (-0.70, 1.42, 0.00),  # 13 RHand
        (0.09, 0.92, 0.00),  # 14 LThigh
        (0.09, 0.50, 0.00),  # 15 LShin
        (0.09, 0.08, 0.00),  # 16 LFoot
        (-0.09, 0.92, 0.00),  # 17 RThigh
        (-0.09, 0.50, 0.00),  # 18 RShin
        (-0.09, 0.08, 0.00),  # 19 RFoot
        (0.09, 0.02, 0.12),  # 20 LToe
        (-0.09, 0.02, 0.12),  # 21 RToe
    ],
    dtype=np.float64,
)
N_BONES = 51
# Suffix values shared by the frames (timestamp and camera ticks follow the frame number).
SUFFIX = dict(
    timecode=(10 << 24) | (42 << 16) | (7 << 8) | 19,  # 10:42:07:19
    timecode_subframe=1,
    precision_timestamp_secs=1_733_400_123,  # PTP (4.1 only)
    precision_timestamp_frac=2_147_483_648,
    params=0x01,  # recording
)


def _fingers(hand: np.ndarray, side: float) -> np.ndarray:
    """15 phalanx positions of one hand (thumb .. pinky, 3 each)."""
    out = []
    for f in range(5):
        spread = (f - 2) * 0.02
        for p in range(3):
            out.append(hand + (side * (0.04 + 0.025 * p), -0.005 * p, spread + (0.02 if f == 0 else 0.0)))
    return np.array(out)


def _skeleton_pose(rng: np.random.Generator, origin: np.ndarray, facing: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (51, 3) and unit quaternions (51, 4) of one performer."""
    body = _BODY.copy()
    hands = np.vstack([_fingers(body[8], +1.0), _fingers(body[12], -1.0)])
    rest = np.vstack([body, hands])
    rest[:, 0] *= facing
    rest[:, 2] *= facing
    positions = rest + origin + rng.normal(0.0, 0.01, rest.shape)
    # small random rotations around the rest orientation (yaw of the performer)
    half = np.radians(90.0 if facing < 0 else 0.0)
    noise = rng.normal(0, 0.08, (N_BONES, 4))
    q = noise + (0.0, np.sin(half), 0.0, np.cos(half))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return positions, q


def _markers_near(rng: np.random.Generator, bones: np.ndarray, n: int) -> np.ndarray:
    """``n`` marker positions a few cm off the bones (cycling through them)."""
    idx = np.arange(n) % len(bones)
    return bones[idx] + rng.normal(0.0, 0.04, (n, 3))


def build_frame(
    n_performers: int, markers_per_performer: int, n_unlabeled: int, n_rigid_bodies: int, frame_number: int, seed: int = 7
) -> FrameOfData:
    rng = np.random.default_rng(seed)
    skeletons, marker_sets = [], []
    lm_ids, lm_pos, lm_params = [], [], []
    for s in range(n_performers):
        skeleton_id = s + 1
        origin = np.array([0.0, 0.0, -0.7 if s == 0 else 0.7])
        positions, quats = _skeleton_pose(rng, origin, +1.0 if s == 0 else -1.0)
        bone_ids = [(skeleton_id << 16) | k for k in range(1, N_BONES + 1)]
        bones = RigidBodies.from_columns(bone_ids, positions, quats, mean_error=0.0, params=1)
        skeletons.append(SkeletonData(skeleton_id, bones))
        markers = _markers_near(rng, positions, markers_per_performer)
        marker_sets.append(MarkerSetData(f"Performer_{'AB'[s]}", markers))
        lm_ids += [(skeleton_id << 16) | (k + 1) for k in range(markers_per_performer)]
        lm_pos.append(markers)
        params = np.full(markers_per_performer, 0x0A)  # point-cloud solved | has model
        params[rng.choice(markers_per_performer, 2, replace=False)] = 0x0D  # occluded, model-solved
        lm_params.append(params)

    rb_ids = [10 + b for b in range(n_rigid_bodies)]
    rb_pos = np.array([(0.0, 0.76, 0.0), (0.3, 0.80, 0.1)][:n_rigid_bodies]).reshape(-1, 3)
    rb_quat = np.tile([0.0, 0.0, 0.0, 1.0], (n_rigid_bodies, 1))
    rigid_bodies = RigidBodies.from_columns(rb_ids, rb_pos, rb_quat, mean_error=0.00031, params=1)
    rb_markers = []
    for b, rb_id in enumerate(rb_ids):
        m = rb_pos[b] + rng.normal(0, 0.05, (4, 3))
        rb_markers.append(m)
        lm_ids += [(rb_id << 16) | (k + 1) for k in range(4)]
        lm_pos.append(m)
        lm_params.append(np.full(4, 0x0A))

    all_markers = np.vstack([ms.positions for ms in marker_sets] + rb_markers)
    marker_sets.append(MarkerSetData("all", all_markers))

    lm_ids += [50_000 + k for k in range(n_unlabeled)]  # model 0 = unlabeled, point-cloud ids
    lm_pos.append(rng.uniform((-1.5, 0.0, -1.5), (1.5, 2.0, 1.5), (n_unlabeled, 3)))
    lm_params.append(np.full(n_unlabeled, 0x12))  # point-cloud solved | unlabeled
    n_lm = len(lm_ids)
    labeled = LabeledMarkers.from_columns(
        lm_ids,
        np.vstack(lm_pos),
        size=rng.uniform(0.0135, 0.0145, n_lm),
        params=np.concatenate(lm_params),
        residual=rng.uniform(0.0001, 0.0004, n_lm),
    )

    freq = 3_579_545  # typical QueryPerformanceFrequency
    mid = 8_000_000_000 + frame_number * (freq // 120)
    return FrameOfData(
        frame_number,
        marker_sets=marker_sets,
        rigid_bodies=rigid_bodies,
        skeletons=skeletons,
        labeled_markers=labeled,
        timecode=SUFFIX["timecode"],
        timecode_subframe=SUFFIX["timecode_subframe"],
        timestamp=frame_number / 120.0,
        mid_exposure_ticks=mid,
        data_received_ticks=mid + int(0.0046 * freq),
        transmit_ticks=mid + int(0.0055 * freq),
        precision_timestamp_secs=SUFFIX["precision_timestamp_secs"],
        precision_timestamp_frac=SUFFIX["precision_timestamp_frac"],
        params=SUFFIX["params"],
    )


def build_feature_frame(frame_number: int) -> FrameOfData:
    """A small frame with the sections the lab frames leave empty (legacy markers, assets,
    force plates, devices): only for checking the per-field decoder, not timed."""
    frame = build_frame(1, 6, 2, 1, frame_number, seed=11)
    frame.skeletons[0].bones = RigidBodies(frame.skeletons[0].bones.records[:5].copy())
    frame.legacy_markers = np.arange(9, dtype="<f4").reshape(3, 3) / 10
    frame.assets = [
        AssetData(
            5,
            RigidBodies.from_columns([(5 << 16) | 1], [(0.1, 0.2, 0.3)], [(0, 0, 0, 1)], 0.0002, 1),
            LabeledMarkers.from_columns([(5 << 16) | 1, (5 << 16) | 2], [(0, 1, 2), (3, 4, 5)], 0.015, 0x0A, 0.0002),
        )
    ]
    frame.force_plates = [AnalogData(1, [np.arange(4), np.arange(4) * 2, np.zeros(4)])]
    frame.devices = [AnalogData(2, [np.linspace(0, 1, 8)])]
    return frame


# --------------------------------------------------------------------------- per-field decoder (SDK sample style)

# As in the SDK sample: module-level Struct objects, one unpack per field.
Vector3 = struct.Struct("<fff")
Quaternion = struct.Struct("<ffff")
FloatValue = struct.Struct("<f")
DoubleValue = struct.Struct("<d")
ShortValue = struct.Struct("<h")


class FramePrefixData:
    def __init__(self, frame_number):
        self.frame_number = frame_number


class MarkerData:
    def __init__(self, model_name, marker_pos_list):
        self.model_name = model_name
        self.marker_pos_list = marker_pos_list


class MarkerSetData_:
    def __init__(self):
        self.marker_data_list = []

    def add_marker_data(self, marker_data):
        self.marker_data_list.append(marker_data)


class LegacyMarkerData:
    def __init__(self):
        self.marker_pos_list = []


class RigidBody:
    def __init__(self, new_id, pos, rot):
        self.id_num = new_id
        self.pos = pos
        self.rot = rot
        self.error = 0.0
        self.tracking_valid = False


class RigidBodyData:
    def __init__(self):
        self.rigid_body_list = []

    def add_rigid_body(self, rigid_body):
        self.rigid_body_list.append(rigid_body)


class Skeleton:
    def __init__(self, new_id):
        self.id_num = new_id
        self.rigid_body_list = []

    def add_rigid_body(self, rigid_body):
        self.rigid_body_list.append(rigid_body)


class SkeletonData_:
    def __init__(self):
        self.skeleton_list = []


class LabeledMarker:
    def __init__(self, new_id, pos, size=0.0, param=0, residual=0.0):
        self.id_num = new_id
        self.model_id = new_id >> 16
        self.marker_id = new_id & 0x0000FFFF
        self.pos = pos
        self.size = size
        self.param = param
        self.residual = residual


class LabeledMarkerData:
    def __init__(self):
        self.labeled_marker_list = []


class Asset:
    def __init__(self, new_id):
        self.asset_id = new_id
        self.rigid_body_list = []
        self.marker_list = []


class AssetData_:
    def __init__(self):
        self.asset_list = []


class AnalogChannel:
    def __init__(self):
        self.frame_list = []


class AnalogItem:  # the SDK's ForcePlate and Device (same wire layout)
    def __init__(self, new_id):
        self.id_num = new_id
        self.channel_data_list = []


class FrameSuffixData:
    def __init__(self):
        self.timecode = 0
        self.timecode_sub = 0
        self.timestamp = 0.0
        self.stamp_camera_mid_exposure = 0
        self.stamp_data_received = 0
        self.stamp_transmit = 0
        self.precision_timestamp_sec = None
        self.precision_timestamp_frac_sec = None
        self.param = 0
        self.is_recording = False
        self.tracked_models_changed = False


class MoCapData:
    def __init__(self):
        self.prefix_data = None
        self.marker_set_data = None
        self.legacy_marker_data = None
        self.rigid_body_data = None
        self.skeleton_data = None
        self.asset_data = None
        self.labeled_marker_data = None
        self.force_plate_data = None
        self.device_data = None
        self.suffix_data = None


class PerFieldDecoder:
    """NAT_FRAMEOFDATA decoding the way ``NatNetClient.py`` does it, for NatNet 3.0 and 4.1.

    Every ``__unpack_*`` takes the memoryview at its section and returns the bytes it
    consumed, as in the sample. One deviation, in the sample's favour: names are
    found with ``bytes.find`` on the datagram instead of the sample's
    ``bytes(data[offset:]).partition(b'\\0')`` (which copies the rest of the packet
    for every marker-set name).
    """

    def __init__(self, version: Version):
        self.major, self.minor = version.major, version.minor
        if (self.major, self.minor) not in ((3, 0), (4, 1)):
            raise ValueError(f"the per-field decoder handles NatNet 3.0 and 4.1 only, not {version}")
        self.sizes = (self.major, self.minor) >= (4, 1)

    def decode(self, packet: bytes) -> MoCapData:
        data = memoryview(packet)
        message_id = int.from_bytes(data[0:2], byteorder="little", signed=True)
        packet_size = int.from_bytes(data[2:4], byteorder="little", signed=False)
        if message_id != 7:
            raise ValueError(f"not a frame of data: message id {message_id}")
        self._packet = packet
        return self.__unpack_mocap_data(data[4 : 4 + packet_size], 4)

    # -- sections --------------------------------------------------------------------------

    def __unpack_section_size(self, data, offset):
        if self.sizes:  # 4.1: int32 byte count of the section after its count
            size_in_bytes = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)  # noqa: F841
            offset += 4
        return offset

    def __unpack_frame_prefix_data(self, data):
        frame_number = int.from_bytes(data[0:4], byteorder="little", signed=True)
        return 4, FramePrefixData(frame_number)

    def __unpack_marker_set_data(self, data, base):
        marker_set_data = MarkerSetData_()
        offset = 0
        marker_set_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        packet = self._packet
        for i in range(marker_set_count):
            nul = packet.find(b"\0", base + offset)
            model_name = packet[base + offset : nul].decode("utf-8")
            offset = nul - base + 1
            marker_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
            offset += 4
            marker_pos_list = []
            for j in range(marker_count):
                pos = Vector3.unpack(data[offset : offset + 12])
                offset += 12
                marker_pos_list.append(pos)
            marker_set_data.add_marker_data(MarkerData(model_name, marker_pos_list))
        return offset, marker_set_data

    def __unpack_legacy_other_markers(self, data):
        legacy = LegacyMarkerData()
        offset = 0
        other_marker_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for j in range(other_marker_count):
            pos = Vector3.unpack(data[offset : offset + 12])
            offset += 12
            legacy.marker_pos_list.append(pos)
        return offset, legacy

    def __unpack_rigid_body(self, data):
        # NatNet >= 3.0: id, position, orientation, mean error, params (no marker arrays)
        offset = 0
        new_id = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        pos = Vector3.unpack(data[offset : offset + 12])
        offset += 12
        rot = Quaternion.unpack(data[offset : offset + 16])
        offset += 16
        rigid_body = RigidBody(new_id, pos, rot)
        (marker_error,) = FloatValue.unpack(data[offset : offset + 4])
        offset += 4
        rigid_body.error = marker_error
        (param,) = ShortValue.unpack(data[offset : offset + 2])
        offset += 2
        rigid_body.tracking_valid = (param & 0x01) != 0
        return offset, rigid_body

    def __unpack_rigid_body_data(self, data):
        rigid_body_data = RigidBodyData()
        offset = 0
        rigid_body_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for i in range(rigid_body_count):
            offset_tmp, rigid_body = self.__unpack_rigid_body(data[offset:])
            offset += offset_tmp
            rigid_body_data.add_rigid_body(rigid_body)
        return offset, rigid_body_data

    def __unpack_skeleton(self, data):
        offset = 0
        new_id = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        skeleton = Skeleton(new_id)
        rigid_body_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        for rb_num in range(rigid_body_count):
            offset_tmp, rigid_body = self.__unpack_rigid_body(data[offset:])
            skeleton.add_rigid_body(rigid_body)
            offset += offset_tmp
        return offset, skeleton

    def __unpack_skeleton_data(self, data):
        skeleton_data = SkeletonData_()
        offset = 0
        skeleton_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for _ in range(skeleton_count):
            rel_offset, skeleton = self.__unpack_skeleton(data[offset:])
            offset += rel_offset
            skeleton_data.skeleton_list.append(skeleton)
        return offset, skeleton_data

    def __unpack_labeled_marker(self, data):
        offset = 0
        tmp_id = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        pos = Vector3.unpack(data[offset : offset + 12])
        offset += 12
        (size,) = FloatValue.unpack(data[offset : offset + 4])
        offset += 4
        (param,) = ShortValue.unpack(data[offset : offset + 2])
        offset += 2
        (residual,) = FloatValue.unpack(data[offset : offset + 4])
        offset += 4
        return offset, LabeledMarker(tmp_id, pos, size, param, residual)

    def __unpack_asset_data(self, data):
        asset_data = AssetData_()
        offset = 0
        asset_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for _ in range(asset_count):
            asset = Asset(int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True))
            offset += 4
            rigid_body_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
            offset += 4
            for _ in range(rigid_body_count):
                offset_tmp, rigid_body = self.__unpack_rigid_body(data[offset:])
                offset += offset_tmp
                asset.rigid_body_list.append(rigid_body)
            marker_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
            offset += 4
            for _ in range(marker_count):
                offset_tmp, marker = self.__unpack_labeled_marker(data[offset:])
                offset += offset_tmp
                asset.marker_list.append(marker)
            asset_data.asset_list.append(asset)
        return offset, asset_data

    def __unpack_labeled_marker_data(self, data):
        labeled_marker_data = LabeledMarkerData()
        offset = 0
        labeled_marker_count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for _ in range(labeled_marker_count):
            offset_tmp, marker = self.__unpack_labeled_marker(data[offset:])
            offset += offset_tmp
            labeled_marker_data.labeled_marker_list.append(marker)
        return offset, labeled_marker_data

    def __unpack_analog_data(self, data):
        # force plates and devices: id, channel count, per channel frame count + float32 frames
        items = []
        offset = 0
        count = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        offset = self.__unpack_section_size(data, offset)
        for _ in range(count):
            item = AnalogItem(int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True))
            offset += 4
            n_channels = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
            offset += 4
            for _ in range(n_channels):
                channel = AnalogChannel()
                n_frames = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
                offset += 4
                for _ in range(n_frames):
                    (value,) = FloatValue.unpack(data[offset : offset + 4])
                    offset += 4
                    channel.frame_list.append(value)
                item.channel_data_list.append(channel)
            items.append(item)
        return offset, items

    def __unpack_frame_suffix_data(self, data):
        suffix = FrameSuffixData()
        offset = 0
        suffix.timecode = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=False)
        offset += 4
        suffix.timecode_sub = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=False)
        offset += 4
        (suffix.timestamp,) = DoubleValue.unpack(data[offset : offset + 8])
        offset += 8
        suffix.stamp_camera_mid_exposure = int.from_bytes(data[offset : offset + 8], byteorder="little", signed=False)
        offset += 8
        suffix.stamp_data_received = int.from_bytes(data[offset : offset + 8], byteorder="little", signed=False)
        offset += 8
        suffix.stamp_transmit = int.from_bytes(data[offset : offset + 8], byteorder="little", signed=False)
        offset += 8
        if self.sizes:  # 4.1: PTP seconds and fraction before params
            suffix.precision_timestamp_sec = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=False)
            offset += 4
            suffix.precision_timestamp_frac_sec = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=False)
            offset += 4
        (param,) = ShortValue.unpack(data[offset : offset + 2])
        offset += 2
        suffix.param = param
        suffix.is_recording = (param & 0x01) != 0
        suffix.tracked_models_changed = (param & 0x02) != 0
        return offset, suffix

    def __unpack_mocap_data(self, data, base):
        mocap_data = MoCapData()
        offset = 0
        rel_offset, mocap_data.prefix_data = self.__unpack_frame_prefix_data(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.marker_set_data = self.__unpack_marker_set_data(data[offset:], base + offset)
        offset += rel_offset
        rel_offset, mocap_data.legacy_marker_data = self.__unpack_legacy_other_markers(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.rigid_body_data = self.__unpack_rigid_body_data(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.skeleton_data = self.__unpack_skeleton_data(data[offset:])
        offset += rel_offset
        if self.sizes:
            rel_offset, mocap_data.asset_data = self.__unpack_asset_data(data[offset:])
            offset += rel_offset
        rel_offset, mocap_data.labeled_marker_data = self.__unpack_labeled_marker_data(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.force_plate_data = self.__unpack_analog_data(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.device_data = self.__unpack_analog_data(data[offset:])
        offset += rel_offset
        rel_offset, mocap_data.suffix_data = self.__unpack_frame_suffix_data(data[offset:])
        offset += rel_offset
        end_of_data = int.from_bytes(data[offset : offset + 4], byteorder="little", signed=True)
        offset += 4
        if end_of_data != 0 or offset != len(data):
            raise ValueError(f"frame did not end where expected: offset {offset} of {len(data)}, EOD {end_of_data}")
        return mocap_data


# --------------------------------------------------------------------------- agreement check


def _bodies_agree(ours: RigidBodies, theirs: list, what: str) -> None:
    assert len(ours) == len(theirs), f"{what}: {len(ours)} vs {len(theirs)}"
    if not theirs:
        return
    assert ours.id.tolist() == [b.id_num for b in theirs], f"{what}: ids differ"
    assert np.array_equal(ours.position, np.array([b.pos for b in theirs], dtype="<f4")), f"{what}: positions differ"
    assert np.array_equal(ours.orientation, np.array([b.rot for b in theirs], dtype="<f4")), f"{what}: orientations differ"
    assert np.array_equal(ours.mean_error, np.array([b.error for b in theirs], dtype="<f4")), f"{what}: errors differ"
    assert ours.tracking_valid.tolist() == [b.tracking_valid for b in theirs], f"{what}: tracking flags differ"


def _markers_agree(ours: LabeledMarkers, theirs: list, what: str) -> None:
    assert len(ours) == len(theirs), f"{what}: {len(ours)} vs {len(theirs)}"
    if not theirs:
        return
    assert ours.id.tolist() == [m.id_num for m in theirs], f"{what}: ids differ"
    assert ours.model_id.tolist() == [m.model_id for m in theirs], f"{what}: model ids differ"
    assert ours.marker_id.tolist() == [m.marker_id for m in theirs], f"{what}: marker ids differ"
    assert np.array_equal(ours.position, np.array([m.pos for m in theirs], dtype="<f4")), f"{what}: positions differ"
    assert np.array_equal(ours.size, np.array([m.size for m in theirs], dtype="<f4")), f"{what}: sizes differ"
    assert ours.params.tolist() == [m.param for m in theirs], f"{what}: params differ"
    assert np.array_equal(ours.residual, np.array([m.residual for m in theirs], dtype="<f4")), f"{what}: residuals differ"


def _analog_agree(ours: list[AnalogData], theirs: list, what: str) -> None:
    assert len(ours) == len(theirs), f"{what}: {len(ours)} vs {len(theirs)}"
    for a, b in zip(ours, theirs):
        assert a.id == b.id_num and len(a.channels) == len(b.channel_data_list), f"{what} {a.id}"
        for ca, cb in zip(a.channels, b.channel_data_list):
            assert np.array_equal(ca, np.array(cb.frame_list, dtype="<f4")), f"{what} {a.id}: channel differs"


def check_agreement(datagram: bytes, version: Version, expected: FrameOfData) -> tuple[FrameOfData, MoCapData]:
    """Decode with both decoders and assert they (and the encoded frame) agree."""
    ours = decode(datagram, version=version)
    theirs = PerFieldDecoder(version).decode(datagram)

    assert ours.frame_number == theirs.prefix_data.frame_number == expected.frame_number, "frame number"

    sets = theirs.marker_set_data.marker_data_list
    names = [s.name for s in ours.marker_sets]
    assert names == [s.model_name for s in sets] == [s.name for s in expected.marker_sets], "marker set names"
    for a, b in zip(ours.marker_sets, sets):
        assert np.array_equal(a.positions, np.array(b.marker_pos_list, dtype="<f4").reshape(-1, 3)), f"marker set {a.name}"
    assert np.array_equal(ours.legacy_markers, np.array(theirs.legacy_marker_data.marker_pos_list, dtype="<f4").reshape(-1, 3))

    _bodies_agree(ours.rigid_bodies, theirs.rigid_body_data.rigid_body_list, "rigid bodies")

    skeletons = theirs.skeleton_data.skeleton_list
    assert [s.id for s in ours.skeletons] == [s.id_num for s in skeletons] == [s.id for s in expected.skeletons], "skeleton ids"
    for a, b, e in zip(ours.skeletons, skeletons, expected.skeletons):
        assert len(a.bones) == len(b.rigid_body_list) == len(e.bones), f"skeleton {a.id}: bone count"
        _bodies_agree(a.bones, b.rigid_body_list, f"skeleton {a.id} bones")

    if version >= (4, 1):
        assets = theirs.asset_data.asset_list
        assert [a.id for a in ours.assets] == [a.asset_id for a in assets], "asset ids"
        for a, b in zip(ours.assets, assets):
            _bodies_agree(a.rigid_bodies, b.rigid_body_list, f"asset {a.id} rigid bodies")
            _markers_agree(a.markers, b.marker_list, f"asset {a.id} markers")

    assert len(ours.labeled_markers) == len(expected.labeled_markers), "labeled marker count"
    _markers_agree(ours.labeled_markers, theirs.labeled_marker_data.labeled_marker_list, "labeled markers")
    _analog_agree(ours.force_plates, theirs.force_plate_data, "force plates")
    _analog_agree(ours.devices, theirs.device_data, "devices")

    s = theirs.suffix_data
    pairs = [
        ("timecode", ours.timecode, s.timecode),
        ("timecode_subframe", ours.timecode_subframe, s.timecode_sub),
        ("timestamp", ours.timestamp, s.timestamp),
        ("mid_exposure_ticks", ours.mid_exposure_ticks, s.stamp_camera_mid_exposure),
        ("data_received_ticks", ours.data_received_ticks, s.stamp_data_received),
        ("transmit_ticks", ours.transmit_ticks, s.stamp_transmit),
        ("params", ours.params, s.param),
    ]
    if version >= (4, 1):
        pairs += [
            ("precision_timestamp_secs", ours.precision_timestamp_secs, s.precision_timestamp_sec),
            ("precision_timestamp_frac", ours.precision_timestamp_frac, s.precision_timestamp_frac_sec),
        ]
    for name, a, b in pairs:
        assert a == b == getattr(expected, name), f"suffix {name}: rig {a!r}, per-field {b!r}, sent {getattr(expected, name)!r}"
    return ours, theirs


# --------------------------------------------------------------------------- timing


def frames_per_second(fn, arg, seconds: float, repeats: int) -> float:
    """Best-of-``repeats`` decode rate; each repeat runs about ``seconds / repeats``."""
    n, elapsed = 1, 0.0
    while True:  # calibrate: grow the loop until it takes >= 50 ms
        t0 = time.perf_counter()
        for _ in range(n):
            fn(arg)
        elapsed = time.perf_counter() - t0
        if elapsed >= 0.05:
            break
        n *= 2
    n = max(1, round(n * (seconds / repeats) / elapsed))
    best = math.inf
    rng = range(n)
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in rng:
            fn(arg)
        best = min(best, time.perf_counter() - t0)
    return n / best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement (default 3)")
    parser.add_argument("--repeats", type=int, default=5, help="runs per measurement; the best counts (default 5)")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this CPU (Linux)")
    parser.add_argument("--check", action="store_true", help="exit 1 when a target FAILs")
    args = parser.parse_args(argv)
    if args.cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {args.cpu})

    two = build_frame(n_performers=2, markers_per_performer=50, n_unlabeled=40, n_rigid_bodies=2, frame_number=162_734)
    one = build_frame(n_performers=1, markers_per_performer=50, n_unlabeled=21, n_rigid_bodies=1, frame_number=269_007)
    one.precision_timestamp_secs = one.precision_timestamp_frac = None  # not on the 3.0 wire
    cases = [
        ("two-performer", V41, two, encode(two, version=V41)),
        ("one-performer", V30, one, encode(one, version=V30)),
    ]

    impl = f"{platform.python_implementation()} {platform.python_version()}"
    print(f"{impl}, numpy {np.__version__}, {platform.machine()}, {os.cpu_count()} CPUs")
    print(f"{args.seconds:g} s per measurement, best of {args.repeats} runs, gc enabled\n")
    print("frames:")
    for label, version, frame, data in cases:
        n_bones = sum(len(s.bones) for s in frame.skeletons)
        n_set = sum(len(s.positions) for s in frame.marker_sets)
        print(
            f"  {label:14s} NatNet {version}: {len(data):6d} bytes  "
            f"{len(frame.skeletons)} skeletons / {n_bones} bones, {len(frame.marker_sets)} marker sets / {n_set} positions, "
            f"{len(frame.labeled_markers)} labeled markers, {len(frame.rigid_bodies)} rigid bodies"
        )

    # agreement (also of the sections the lab frames leave empty)
    for version in (V41, V30):
        feature = build_feature_frame(1000)
        if version < (4, 1):
            feature.assets = []
            feature.precision_timestamp_secs = feature.precision_timestamp_frac = None
        check_agreement(encode(feature, version=version), version, feature)
    for label, version, frame, data in cases:
        check_agreement(data, version, frame)
    print("  both decoders agree on every field of both frames (and on legacy markers, assets, force plates, devices)\n")

    results = []
    for label, version, frame, data in cases:
        per_field = PerFieldDecoder(version).decode
        rig_fps = frames_per_second(lambda d, v=version: decode(d, version=v), data, args.seconds, args.repeats)
        pf_fps = frames_per_second(per_field, data, args.seconds, args.repeats)
        results.append((label, version, len(data), rig_fps, pf_fps))

    print(f"{'frame':18s} {'bytes':>6s}  {'decoder':10s} {'frames/s':>10s} {'MB/s':>7s} {'us/frame':>9s}")
    print("-" * 66)
    for label, version, size, rig_fps, pf_fps in results:
        first, size_col = f"{label} {version}", str(size)
        for name, fps in (("rig.natnet", rig_fps), ("per-field", pf_fps)):
            print(f"{first:18s} {size_col:>6s}  {name:10s} {fps:10,.0f} {fps * size / 1e6:7.1f} {1e6 / fps:9.2f}")
            first = size_col = ""
        print(f"{'':18s} {'':6s}  {'ratio':10s} {rig_fps / pf_fps:9.1f}x")
    print()

    label, version, size, rig_fps, pf_fps = results[0]
    targets = [
        (f"{label} rig.natnet >= {TARGET_FPS:,} frames/s", rig_fps >= TARGET_FPS, f"{rig_fps:,.0f} frames/s"),
        (f"{label} rig.natnet >= {TARGET_RATIO:g}x per-field", rig_fps / pf_fps >= TARGET_RATIO, f"{rig_fps / pf_fps:.1f}x"),
    ]
    print("targets:")
    for text, ok, value in targets:
        print(f"  {'PASS' if ok else 'FAIL'}  {text:42s} ({value})")
    failed = not all(ok for _, ok, _ in targets)
    return 1 if (args.check and failed) else 0


if __name__ == "__main__":
    sys.exit(main())
