"""XDF (the Lab Streaming Layer's file format) of a take: every stream on the genlock timeline.

::

    from rig.export.xdf import write_xdf
    info = write_xdf("T001.xdf", take)                  # take: rig.take.aligned.AlignedTake

    import pyxdf
    streams, header = pyxdf.load_xdf("T001.xdf", dejitter_timestamps=False)
    mocap = next(s for s in streams if s["info"]["type"][0] == "MoCap")
    mocap["time_stamps"][0]                             # == the sync map's genlock time of the first frame

No maintained XDF *writer* is on the package index (pyxdf, mne-xdf, liesl read it; LSL's
LabRecorder writes it in C++), so :class:`XdfWriter` writes XDF 1.0 by hand, after the
specification (sccn/xdf wiki "Specifications"; the byte layout is in
``shared/reference/sync-and-recording.md`` §1.6): the magic ``XDF:``, a FileHeader chunk,
per stream a StreamHeader (XML: ``name``, ``type``, ``channel_count``, ``nominal_srate``,
``channel_format``, ``source_id``, ``desc``), Samples chunks, ClockOffset chunks and a
StreamFooter (``first_timestamp``, ``last_timestamp``, ``sample_count``, ``clock_offsets``).

Streams (one XDF per take):

* ``<asset> mocap`` (type ``MoCap``), one per performer: per bone ``X Y Z`` (m) and ``QX QY QZ
  QW`` in **world** coordinates (Motive's axes: Y up), float32, ``nominal_srate`` = the
  mocap rate; a bone that is not tracked is NaN. Every frame carries its own timestamp, its
  genlock time from the sync map; frames the sync map could not time are left out, and a
  dropped frame is simply absent (the stamps say so). The description lists the bones, their
  parents and the participant.
* ``<participant> headset`` (type ``Audio``), one per participant in the cast: float32 mono,
  ``nominal_srate`` = 48000 (the take's rate), as recorded, and **regular** from the first
  recorded sample to the last: samples never recorded (an overflow, a recorder restart, as
  the sync map measures them) are zeros, as in the WAV, so the stamps stay exact and the
  effective rate is the nominal one; the description lists the gaps, the markers say them.
  Each Samples chunk (≤ 1 s) stamps its first sample; the others are implied.
* ``pulses`` (type ``Pulse``, irregular): the pulse box's pulses, int64 ``index``, ``box_us``,
  ``host_ns``, stamped by counting on the pulse grid (:func:`rig.export.timeline.pulse_times`;
  the description says whether the phase was snapped to a grid point, and by how much).
* ``markers`` (type ``Markers``, irregular): every entry of the take's ``events.jsonl``
  (operator marks, prompts, cues, device faults such as xruns and disconnects, recorder and
  lifecycle events), stamped from its host time (:class:`rig.export.timeline.HostClock`),
  and what the sync map knows to the sample or the frame: ``audio gap N samples``, ``mocap gap
  N frames``, ``motive restart (run k)``; two string channels: a short ``label`` and the
  entry as ``json``.

Chunks are written as LabRecorder writes them: the stream headers first, then every
stream's Samples chunks interleaved in time order (by their first stamp), a Boundary chunk
every 10 s of data, a ClockOffset chunk per stream at its start, every 5 s and at its end,
and the footers.

**Timestamps are genlock seconds** (the take's timeline, origin at its first pulse), not LSL
clock readings. Every ClockOffset is 0 (there is one clock), so pyxdf's clock
synchronisation leaves the stamps alone. **Read with ``dejitter_timestamps=False``**:
dejitter fits one straight line to a regular stream's stamps, which helps LSL's jittery push
times but can only blur exact counts, and pyxdf only splits the line at gaps longer than
``max(1 s, 500 samples)`` (5.6 s at 90 fps), so a few dropped frames would be smeared over
the whole segment (up to half the gap of error). The mocap streams (which leave out the
frames they do not have) also carry ``<desc><synchronization><can_drop_samples>true``, which
pyxdf ≥ 1.17.4 honours by skipping dejitter, so the defaults return the same stamps; the
audio streams have no gap to smear, so dejitter leaves them as they are.
"""

from __future__ import annotations

import heapq
import json
import logging
import os
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from rig.store.layout import PULSE_DIR, PULSE_LOG, TakeLayout
from rig.store.records import RecordReader
from rig.take.journal import read_events
from rig.take.manifest import Manifest

from .bvh import motive_bone_names, world_pose
from .timeline import AudioTimeline, HostClock, pulse_times

__all__ = ["XdfWriter", "XdfInfo", "write_xdf", "FORMATS"]

log = logging.getLogger(__name__)

#: XDF channel formats and their little-endian numpy types.
FORMATS = {
    "float32": "<f4",
    "double64": "<f8",
    "int8": "<i1",
    "int16": "<i2",
    "int32": "<i4",
    "int64": "<i8",
    "string": None,
}
_FILE_HEADER, _STREAM_HEADER, _SAMPLES, _CLOCK_OFFSET, _BOUNDARY, _STREAM_FOOTER = 1, 2, 3, 4, 5, 6
_BOUNDARY_UUID = bytes.fromhex("43A546DCCBF5410FB30ED5467383CBE4")
_PULSE_STRUCT = struct.Struct(
    "<qqi"
)  # rig.pulse.log's record: index, box_us, boot (rig.export may not import rig.pulse)
_PULSE_KIND = "pulse-events"


def _varlen(n: int) -> bytes:
    if n < 256:
        return struct.pack("<BB", 1, n)
    if n <= 0xFFFFFFFF:
        return struct.pack("<BI", 4, n)
    return struct.pack("<BQ", 8, n)


def _xml(tag: str, fields: dict[str, Any]) -> bytes:
    root = ET.Element(tag)
    _fill(root, fields)
    return b'<?xml version="1.0"?>' + ET.tostring(root, encoding="utf-8")


def _fill(node: ET.Element, value: Any) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            if isinstance(v, list):
                for item in v:
                    _fill(ET.SubElement(node, k), item)
            else:
                _fill(ET.SubElement(node, k), v)
    elif value is not None:
        node.text = repr(float(value)) if isinstance(value, (float, np.floating)) else str(value)


@dataclass
class _Stream:
    id: int
    fmt: str
    channels: int
    srate: float
    first: float | None = None
    last: float | None = None
    count: int = 0
    offsets: list[tuple[float, float]] = field(default_factory=list)


class XdfWriter:
    """Write an XDF 1.0 file stream by stream::

    with XdfWriter("out.xdf") as w:
        sid = w.add_stream("P01 headset", "Audio", 1, 48000.0, "float32", desc={...})
        w.samples(sid, values, stamps, stamp="first")    # (n, channels) and (n,) seconds
        w.clock_offset(sid, 0.0, 0.0)
    # footers written on close
    """

    def __init__(self, path: str | os.PathLike[str], *, header: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self._f: BinaryIO = open(self.path, "wb")
        self._streams: dict[int, _Stream] = {}
        self._f.write(b"XDF:")
        self._chunk(_FILE_HEADER, None, _xml("info", {"version": "1.0", **(header or {})}))

    def __enter__(self) -> "XdfWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _chunk(self, tag: int, stream_id: int | None, content: bytes) -> None:
        body = struct.pack("<H", tag) + (b"" if stream_id is None else struct.pack("<I", stream_id)) + content
        self._f.write(_varlen(len(body)))
        self._f.write(body)

    def add_stream(
        self,
        name: str,
        type_: str,
        channel_count: int,
        nominal_srate: float,
        channel_format: str,
        *,
        source_id: str = "",
        desc: dict[str, Any] | None = None,
    ) -> int:
        """Declare a stream (its StreamHeader); returns its id."""
        if channel_format not in FORMATS:
            raise ValueError(f"channel_format {channel_format!r} is not one of {', '.join(FORMATS)}")
        sid = len(self._streams) + 1
        info = {
            "name": name,
            "type": type_,
            "channel_count": int(channel_count),
            "nominal_srate": float(nominal_srate),
            "channel_format": channel_format,
            "source_id": source_id or name,
            "version": "1.1",
            "created_at": 0.0,
            "uid": f"{source_id or name}-{sid}",
            "desc": desc or {},
        }
        self._chunk(_STREAM_HEADER, sid, _xml("info", info))
        self._streams[sid] = _Stream(sid, channel_format, int(channel_count), float(nominal_srate))
        return sid

    def samples(self, stream_id: int, values, stamps, *, stamp: str = "all") -> None:
        """One Samples chunk: ``values`` (n, channels) (a list of lists of str for strings), ``stamps`` (n,) seconds.

        ``stamp="all"`` writes every sample's stamp; ``"first"`` only the first one's, the
        others being implied by the nominal rate (``stamps`` then need only the first).
        """
        s = self._streams[stream_id]
        stamps = np.asarray(stamps, dtype="<f8").reshape(-1)
        if s.fmt == "string":
            n = len(values)
            parts = [_varlen(n)]
            for i, row in enumerate(values):
                if len(row) != s.channels:
                    raise ValueError(
                        f"stream {stream_id}: sample {i} has {len(row)} values, the stream {s.channels} channels"
                    )
                if stamp == "all" or i == 0:
                    parts.append(b"\x08" + stamps[i].tobytes())
                else:
                    parts.append(b"\x00")
                for v in row:
                    b = str(v).encode("utf-8")
                    parts.append(_varlen(len(b)) + b)
            content = b"".join(parts)
        else:
            arr = np.ascontiguousarray(np.asarray(values), dtype=FORMATS[s.fmt]).reshape(-1, s.channels)
            n = len(arr)
            if stamp == "all":
                rec = np.empty(n, dtype=[("n", "u1"), ("t", "<f8"), ("v", FORMATS[s.fmt], (s.channels,))])
                rec["n"], rec["t"], rec["v"] = 8, stamps[:n], arr
                content = _varlen(n) + rec.tobytes()
            elif stamp == "first":
                head = np.empty(min(n, 1), dtype=[("n", "u1"), ("t", "<f8"), ("v", FORMATS[s.fmt], (s.channels,))])
                tail = np.empty(max(n - 1, 0), dtype=[("n", "u1"), ("v", FORMATS[s.fmt], (s.channels,))])
                if n:
                    head["n"], head["t"], head["v"] = 8, stamps[0], arr[:1]
                    tail["n"], tail["v"] = 0, arr[1:]
                content = _varlen(n) + head.tobytes() + tail.tobytes()
            else:
                raise ValueError(f"stamp must be 'all' or 'first', not {stamp!r}")
        if n == 0:
            return
        first = float(stamps[0])
        last = float(stamps[n - 1]) if stamp == "all" else first + (n - 1) / s.srate
        s.first = first if s.first is None else min(s.first, first)
        s.last = last if s.last is None else max(s.last, last)
        s.count += n
        self._chunk(_SAMPLES, stream_id, content)

    def clock_offset(self, stream_id: int, collection_time: float, offset: float) -> None:
        """A ClockOffset chunk: add ``offset`` to the stream's stamps near ``collection_time`` for the file's clock."""
        self._chunk(_CLOCK_OFFSET, stream_id, struct.pack("<dd", float(collection_time), float(offset)))
        self._streams[stream_id].offsets.append((float(collection_time), float(offset)))

    def boundary(self) -> None:
        """A Boundary chunk (a reader that meets damage resynchronises at the next one)."""
        self._chunk(_BOUNDARY, None, _BOUNDARY_UUID)

    def last_stamp(self, stream_id: int) -> float | None:
        """The last stamp written to the stream so far (None before its first sample)."""
        return self._streams[stream_id].last

    def close(self) -> None:
        if self._f.closed:
            return
        try:
            for s in self._streams.values():
                footer = {
                    "first_timestamp": s.first if s.first is not None else 0.0,
                    "last_timestamp": s.last if s.last is not None else 0.0,
                    "sample_count": s.count,
                    "clock_offsets": {"offset": [{"time": t, "value": v} for t, v in s.offsets]},
                }
                self._chunk(_STREAM_FOOTER, s.id, _xml("info", footer))
        finally:
            self._f.close()


@dataclass
class XdfInfo:
    path: Path
    streams: dict[str, dict[str, Any]]  # name -> {type, samples, first_timestamp, last_timestamp, duration_s}
    warnings: list[str] = field(default_factory=list)


def _sync_desc(*, drops: bool) -> dict[str, Any]:
    """The regular streams' synchronization block; ``drops``: the stream leaves out samples it does not have."""
    sync = {"clock": "genlock", "note": "stamps are genlock seconds, exact: dejitter_timestamps=False keeps them"}
    if drops:  # dejitter would smear the stamps over the frames left out (pyxdf >= 1.17.4 skips it for this flag)
        sync = {"can_drop_samples": "true", **sync}
    return {"synchronization": sync}


#: A chunk of one stream, written in time order with the others: (first stamp, stream id, values, stamps, stamp mode).
Chunk = tuple[float, int, Any, Any, str]


def _mocap_stream(w: XdfWriter, take, asset: str, motion, chunk: int = 1024):
    """Declare ``asset``'s mocap stream; ``(summary, chunks)`` (None if no frame is timed)."""
    from scipy.spatial.transform import Rotation

    order = np.flatnonzero(np.isfinite(motion.times))
    order = order[np.argsort(motion.times[order], kind="stable")]
    if not len(order):
        return None
    names = motive_bone_names(motion)
    labels = [
        {
            "label": f"{b}_{c}",
            "unit": "m" if c in "XYZ" else "",
            "type": "Position" + c if c in "XYZ" else "Orientation" + c[1],
        }
        for b in names
        for c in ("X", "Y", "Z", "QX", "QY", "QZ", "QW")
    ]
    bones = [
        {"name": b, "parent": names[p] if p >= 0 else "", "id": int(i)}
        for b, p, i in zip(names, motion.parents, motion.bone_ids)
    ]
    desc = {
        **_sync_desc(drops=True),
        "participant": motion.participant or "",
        "asset": asset,
        "coordinates": "world (Motive: metres, Y up), quaternions x y z w",
        "channels": {"channel": labels},
        "skeleton": {"bone": bones},
    }
    sid = w.add_stream(
        f"{asset} mocap",
        "MoCap",
        len(names) * 7,
        float(take.fps),
        "float32",
        source_id=f"{take.manifest.get('session')}/{take.manifest.get('take')}/{asset}",
        desc=desc,
    )
    B = len(names)

    def chunks():
        for a in range(0, len(order), chunk):
            rows = order[a : a + chunk]
            wr, wp, ok = world_pose(motion, rows=rows)
            quat = np.full(wr.shape[:2] + (4,), np.nan)
            if ok.any():
                quat[ok] = Rotation.from_matrix(wr[ok]).as_quat()
            values = np.concatenate([wp, quat], axis=-1).reshape(len(rows), B * 7)
            yield float(motion.times[rows[0]]), sid, values, motion.times[rows], "all"

    first, last = float(motion.times[order[0]]), float(motion.times[order[-1]])
    summary = {
        "type": "MoCap",
        "samples": len(order),
        "first_timestamp": first,
        "last_timestamp": last,
        "duration_s": last - first + 1.0 / take.fps,
    }
    return summary, chunks()


def _audio_stream(w: XdfWriter, take, who: str, timeline: AudioTimeline, chunk_s: float):
    """Declare ``who``'s headset stream; ``(summary, chunks)``.

    The stream is regular from the first recorded sample to the last: samples never recorded
    (an overflow, a recorder restart) are zeros, as in the WAV, so its stamps stay exact and
    its rate 48 kHz; the gaps are in its description and in the markers stream.
    """
    column = take.channel(who)
    sr = timeline.sample_rate
    v_start, v_stop = timeline.recorded_span()
    if v_stop <= v_start:
        return None
    gaps = _audio_gaps(timeline)
    desc = {
        **_sync_desc(drops=False),
        "participant": who,
        "input_channel": column + 1,
        "channels": {"channel": [{"label": f"{who} headset", "unit": "full scale", "type": "Audio"}]},
        "gaps": {"gap": [{"start": t, "samples": n, "filled": "zeros"} for t, n in gaps]},
    }
    sid = w.add_stream(
        f"{who} headset",
        "Audio",
        1,
        float(sr),
        "float32",
        source_id=f"{take.manifest.get('session')}/{take.manifest.get('take')}/audio{column + 1}",
        desc=desc,
    )
    step = max(1, int(chunk_s * sr))

    def chunks():
        for a in range(v_start, v_stop, step):
            b = min(v_stop, a + step)
            x, _ = timeline.read(take, column, a, b)
            yield (a - timeline.offset) / sr, sid, x[:, None], [(a - timeline.offset) / sr], "first"

    first, last = (v_start - timeline.offset) / sr, (v_stop - 1 - timeline.offset) / sr
    summary = {
        "type": "Audio",
        "samples": v_stop - v_start,
        "first_timestamp": first,
        "last_timestamp": last,
        "duration_s": last - first + 1.0 / sr,
        "gaps": len(gaps),
    }
    return summary, chunks()


def _audio_gaps(timeline: AudioTimeline) -> list[tuple[float, int]]:
    """(genlock s, samples) of every run of timeline positions no recorded sample fills."""
    out = []
    for (r0, r1, v0), (_, _, v1) in zip(timeline.stretches, timeline.stretches[1:]):
        missing = v1 - (v0 + r1 - r0)
        if missing > 0:
            out.append(((v0 + r1 - r0 - timeline.offset) / timeline.sample_rate, int(missing)))
    return out


def _pulse_records(take_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    index, box, host = [], [], []
    for d in TakeLayout(take_dir).segments(PULSE_DIR):
        path = d / PULSE_LOG
        if not path.exists():
            continue
        try:
            with RecordReader(path) as reader:
                if reader.kind != _PULSE_KIND:
                    log.warning("%s: record kind %r is not %r: left out", path, reader.kind, _PULSE_KIND)
                    continue
                for rec in reader:
                    if len(rec.payload) != _PULSE_STRUCT.size:
                        continue
                    i, us, _boot = _PULSE_STRUCT.unpack(rec.payload)
                    index.append(i)
                    box.append(us)
                    host.append(rec.recv_ns)
        except Exception as exc:  # a damaged pulse log costs only the pulse stream
            log.warning("%s: unreadable pulse log (%s): left out", path, exc)
    return np.array(index, np.int64), np.array(box, np.int64), np.array(host, np.int64)


def _pulse_stream(w: XdfWriter, take, clock: HostClock, warnings: list[str]):
    """Declare the pulse box's stream; ``(summary, chunks)`` (None without pulses or a host clock)."""
    index, box, host = _pulse_records(take.path)
    if not len(index):
        return None
    divider = Manifest(take.manifest).rates.pulse_divider
    times, how = pulse_times(index, host, clock, divider / float(take.fps), box_us=box)
    ok = np.isfinite(times)
    if not ok.any():
        warnings.append("pulses: no host clock to place them on the genlock timeline; stream left out")
        return None
    if "not_snapped" in how:
        warnings.append(f"pulses: {how['not_snapped']}: the stream keeps the measured phase")
    desc = {
        "channels": {
            "channel": [{"label": "index"}, {"label": "box_us", "unit": "us"}, {"label": "host_ns", "unit": "ns"}]
        },
        "timing": {k: v for k, v in how.items()},
    }
    sid = w.add_stream(
        "pulses",
        "Pulse",
        3,
        0.0,
        "int64",
        source_id=f"{take.manifest.get('session')}/{take.manifest.get('take')}/pulses",
        desc=desc,
    )
    values, stamps = np.column_stack([index, box, host])[ok], times[ok]
    step = 4096
    chunks = (
        (float(stamps[a]), sid, values[a : a + step], stamps[a : a + step], "all") for a in range(0, len(stamps), step)
    )
    summary = {
        "type": "Pulse",
        "samples": int(ok.sum()),
        "first_timestamp": float(stamps[0]),
        "last_timestamp": float(stamps[-1]),
    }
    return summary, chunks


def _label(event: dict) -> str:
    kind = str(event.get("kind", "event"))
    if kind == "mark":
        return str(event.get("label", "mark"))
    extra = event.get("label") or event.get("name") or event.get("fault") or event.get("reason")
    return f"{kind} {extra}" if extra else kind


def _sync_markers(take, timeline: AudioTimeline | None) -> list[tuple[float, str, dict]]:
    """What the sync map knows to the sample or the frame: audio gaps, mocap gaps, Motive restarts."""
    out: list[tuple[float, str, dict]] = []
    if timeline is not None:
        for t, n in _audio_gaps(timeline):
            out.append((t, f"audio gap {n} samples", {"kind": "audio_gap", "samples": n, "filled": "zeros"}))
    sync = take.sync
    if sync is None:
        return out
    t = sync.genlock_time
    for gap in sync.gaps:
        if gap.get("stream") != "mocap":
            continue
        rows = np.flatnonzero((sync.mocap_segment == gap.get("run")) & (sync.frame_number == gap.get("after_frame")))
        if len(rows) and np.isfinite(t[rows[0]]):
            n = int(gap.get("missing_frames") or 0)
            at = float(t[rows[0]]) + 1.0 / float(sync.fps)
            out.append((at, f"mocap gap {n} frames", {"kind": "mocap_gap", **gap}))
    starts = np.flatnonzero(np.diff(sync.mocap_segment) != 0) + 1
    for row in starts:
        if np.isfinite(t[row]):
            run = int(sync.mocap_segment[row])
            info = {"kind": "motive_restart", "run": run, "first_frame": int(sync.frame_number[row])}
            out.append((float(t[row]), f"motive restart (run {run})", info))
    return out


def _marker_stream(w: XdfWriter, take, clock: HostClock, timeline: AudioTimeline | None, warnings: list[str]):
    """Declare the markers stream: the journal's entries (host time) and the sync map's gaps and restarts."""
    rows: list[tuple[float, str, str]] = []
    events = [e for e in read_events(take.path) if isinstance(e.get("host_ns"), int)]
    if events:
        times = np.asarray(clock.genlock([e["host_ns"] for e in events]), dtype=float)
        if not np.isfinite(times).any():
            warnings.append("markers: no host clock to place the journal's events on the genlock timeline")
        rows += [
            (float(t), _label(e), json.dumps(e, sort_keys=True, default=str))
            for t, e in zip(times, events)
            if np.isfinite(t)
        ]
    rows += [
        (t, label, json.dumps(info, sort_keys=True, default=str)) for t, label, info in _sync_markers(take, timeline)
    ]
    if not rows:
        return None
    rows.sort(key=lambda r: r[0])
    desc = {
        "channels": {"channel": [{"label": "label"}, {"label": "json"}]},
        "timing": {"journal": clock.source, "gaps_and_restarts": "the sync map (to the sample or the frame)"},
    }
    sid = w.add_stream(
        "markers",
        "Markers",
        2,
        0.0,
        "string",
        source_id=f"{take.manifest.get('session')}/{take.manifest.get('take')}/events",
        desc=desc,
    )
    stamps = [r[0] for r in rows]
    chunks = ((r[0], sid, [[r[1], r[2]]], [r[0]], "all") for r in rows)  # one sample per chunk, as LabRecorder
    summary = {"type": "Markers", "samples": len(rows), "first_timestamp": stamps[0], "last_timestamp": stamps[-1]}
    return summary, chunks


#: As LabRecorder writes: a Boundary chunk every 10 s of data, a ClockOffset per stream every 5 s.
BOUNDARY_S = 10.0
CLOCK_OFFSET_S = 5.0


def write_xdf(path: str | os.PathLike[str], take, *, audio_chunk_s: float = 1.0, software: str = "") -> XdfInfo:
    """Write the take's mocap, audio, pulses and markers as one XDF (module docstring)."""
    path = Path(path)
    warnings: list[str] = []
    m = take.manifest
    header = {
        "datetime": m.get("started_utc") or "",
        "session": m.get("session") or "",
        "take": m.get("take") or "",
        "clock": "genlock seconds (origin at the take's first pulse)",
        "writer": software or "rig.export.xdf",
    }
    clock = HostClock.of(take)
    timeline = None
    declared: dict[str, tuple[dict, Any]] = {}
    with XdfWriter(path, header=header) as w:
        for asset, motion in take.performers.items():
            s = _mocap_stream(w, take, asset, motion)
            if s is None:
                warnings.append(f"{asset}: no frame has a genlock time; its mocap stream is left out")
            else:
                declared[f"{asset} mocap"] = s
        if take.has_audio:
            try:
                timeline = AudioTimeline.of(take)
            except ValueError as exc:
                warnings.append(f"audio left out: {exc}")
            else:
                for who in take.cast:
                    s = _audio_stream(w, take, who, timeline, audio_chunk_s)
                    if s is not None:
                        declared[f"{who} headset"] = s
        else:
            warnings.append("the take has no audio: no headset streams")
        for name, s in (
            ("pulses", _pulse_stream(w, take, clock, warnings)),
            ("markers", _marker_stream(w, take, clock, timeline, warnings)),
        ):
            if s is not None:
                declared[name] = s
        _interleave(w, [chunks for _, chunks in declared.values()])
    for msg in warnings:
        log.warning("%s: %s", path, msg)
    return XdfInfo(path, {name: summary for name, (summary, _) in declared.items()}, warnings)


def _interleave(w: XdfWriter, streams: list) -> None:
    """Every stream's chunks in the order of their first stamps, with Boundary and ClockOffset chunks between.

    All stamps are on one clock (genlock seconds), so every ClockOffset is 0; each stream gets one at
    its first chunk, then at least every :data:`CLOCK_OFFSET_S` of its data, and one at its end.
    """
    last_offset: dict[int, float] = {}
    last_stamp: dict[int, float] = {}
    next_boundary = None
    for first, sid, values, stamps, mode in heapq.merge(*streams, key=lambda c: c[0]):
        if next_boundary is None:
            next_boundary = first + BOUNDARY_S
        elif first >= next_boundary:
            w.boundary()
            next_boundary = first + BOUNDARY_S
        if sid not in last_offset or first - last_offset[sid] >= CLOCK_OFFSET_S:
            w.clock_offset(sid, first, 0.0)
            last_offset[sid] = first
        w.samples(sid, values, stamps, stamp=mode)
        last_stamp[sid] = w.last_stamp(sid)
    for sid, t in last_stamp.items():
        if t != last_offset.get(sid):
            w.clock_offset(sid, t, 0.0)
