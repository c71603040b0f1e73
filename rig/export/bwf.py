"""Broadcast WAV metadata for an exported WAV: a ``bext`` chunk (EBU Tech 3285) and an ``iXML`` chunk.

::

    meta = BwfMetadata(description="S01 T003 P01 headset", originator_reference="S01/T003/P01",
                       origination=datetime(2026, 12, 18, 14, 2, 7), time_reference=1_728_115_200,
                       sample_rate=48_000, bits=24, project="lab", scene="S01", take="T003",
                       tracks=["P01 headset (input 1)"], timecode_rate="30", drop_frame=False)
    add_bwf_chunks("P01.wav", meta)     # the file libsndfile wrote, rewritten with both chunks before its data

libsndfile writes the samples (any WAV subtype) but has no way, through python-soundfile, to
write either chunk, and no maintained Python package writes them (``wavinfo`` reads them: the
tests use it, and ffprobe, as the independent readers). So the two chunks are laid out here
from their specifications and put between ``fmt `` and ``data``, where readers that stop at
``data`` still find them.

``bext`` (version 1): Description (256 bytes), Originator (32), OriginatorReference (32),
OriginationDate ``yyyy-mm-dd`` (10), OriginationTime ``hh:mm:ss`` (8), TimeReference (the
file's first sample counted in samples since midnight, 64-bit little-endian), Version (2
bytes), UMID (64, zero: none), reserved (190 zero bytes), then the CodingHistory lines
(EBU R 98: ``A=PCM,F=48000,W=24,M=mono,T=…``, CR LF terminated). Text fields are ASCII,
NUL-padded. The iXML chunk is UTF-8 XML (``BWFXML``): PROJECT, SCENE, TAKE, NOTE, a
``SPEED`` block (timecode rate and flag, file sample rate, bit depth, the time stamp as
samples since midnight, high and low 32 bits) and a ``TRACK_LIST`` naming each channel.
"""

from __future__ import annotations

import os
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

import rig

__all__ = [
    "BwfMetadata",
    "BwfError",
    "add_bwf_chunks",
    "bext_chunk",
    "ixml_chunk",
    "take_wav_metadata",
    "time_of_day_s",
]

BEXT_VERSION = 1
IXML_VERSION = "2.10"
_RIFF_LIMIT = 0xFFFFFFFF


class BwfError(ValueError):
    """The WAV cannot carry the chunks: not a RIFF/WAVE file libsndfile wrote, or beyond 4 GiB."""


@dataclass(frozen=True)
class BwfMetadata:
    """What the two chunks say of one exported WAV (see the module docstring)."""

    description: str
    originator_reference: str
    origination: datetime
    time_reference: int  # the first sample, in samples since midnight
    sample_rate: int
    bits: int
    project: str
    scene: str
    take: str
    tracks: list[str] = field(default_factory=list)
    timecode_rate: str | None = None  # "30", "25", "24", "30000/1001"; None: no timecode
    drop_frame: bool = False
    note: str = ""
    originator: str = "talking-hands-rig"
    coding_history: str = ""


def _ascii(text: str, size: int) -> bytes:
    """A fixed-size ASCII field: cut to ``size``, NUL-padded (what is not ASCII becomes ``?``)."""
    return text.encode("ascii", "replace")[:size].ljust(size, b"\0")


def bext_chunk(meta: BwfMetadata) -> bytes:
    """The ``bext`` chunk's body (without its 8-byte header)."""
    if not 0 <= meta.time_reference < 1 << 64:
        raise BwfError(f"bext TimeReference {meta.time_reference} does not fit 64 bits")
    return b"".join(
        [
            _ascii(meta.description, 256),
            _ascii(meta.originator, 32),
            _ascii(meta.originator_reference, 32),
            _ascii(meta.origination.strftime("%Y-%m-%d"), 10),
            _ascii(meta.origination.strftime("%H:%M:%S"), 8),
            struct.pack("<QH", meta.time_reference, BEXT_VERSION),
            bytes(64),  # UMID: none
            bytes(190),  # reserved (version 1)
            meta.coding_history.encode("ascii", "replace"),
        ]
    )


def ixml_chunk(meta: BwfMetadata) -> bytes:
    """The ``iXML`` chunk's body: UTF-8 XML."""
    root = ET.Element("BWFXML")
    for tag, text in (
        ("IXML_VERSION", IXML_VERSION),
        ("PROJECT", meta.project),
        ("SCENE", meta.scene),
        ("TAKE", meta.take),
        ("NOTE", meta.note),
    ):
        ET.SubElement(root, tag).text = text
    speed = ET.SubElement(root, "SPEED")
    stamp = meta.time_reference
    items = [
        ("FILE_SAMPLE_RATE", str(meta.sample_rate)),
        ("AUDIO_BIT_DEPTH", str(meta.bits)),
        ("TIMESTAMP_SAMPLE_RATE", str(meta.sample_rate)),
        ("TIMESTAMP_SAMPLES_SINCE_MIDNIGHT_HI", str(stamp >> 32)),
        ("TIMESTAMP_SAMPLES_SINCE_MIDNIGHT_LO", str(stamp & 0xFFFFFFFF)),
    ]
    if meta.timecode_rate:
        rate = meta.timecode_rate if "/" in meta.timecode_rate else f"{meta.timecode_rate}/1"
        items = [("TIMECODE_RATE", rate), ("TIMECODE_FLAG", "DF" if meta.drop_frame else "NDF")] + items
    for tag, text in items:
        ET.SubElement(speed, tag).text = text
    tracks = ET.SubElement(root, "TRACK_LIST")
    ET.SubElement(tracks, "TRACK_COUNT").text = str(len(meta.tracks))
    for i, name in enumerate(meta.tracks, start=1):
        track = ET.SubElement(tracks, "TRACK")
        ET.SubElement(track, "CHANNEL_INDEX").text = str(i)
        ET.SubElement(track, "INTERLEAVE_INDEX").text = str(i)
        ET.SubElement(track, "NAME").text = name
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _chunks(f, size: int, path: Path) -> list[tuple[bytes, int, int]]:
    """(id, body offset, body size) of every top-level chunk after ``WAVE``."""
    out, at = [], 12
    while at + 8 <= size:
        f.seek(at)
        cid, n = struct.unpack("<4sI", f.read(8))
        if at + 8 + n > size:
            raise BwfError(f"{path}: byte {at}: chunk {cid!r} of {n} bytes runs past the end ({size} bytes)")
        out.append((cid, at + 8, n))
        at += 8 + n + (n & 1)
    return out


def add_bwf_chunks(path: str | os.PathLike[str], meta: BwfMetadata) -> None:
    """Rewrite the WAV at ``path`` with ``bext`` and ``iXML`` right after ``fmt `` (replacing any there were)."""
    path = Path(path)
    size = path.stat().st_size
    extra = [(b"bext", bext_chunk(meta)), (b"iXML", ixml_chunk(meta))]
    tmp = path.with_name(f".{path.name}.bwf")
    with open(path, "rb") as src:
        head = src.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            raise BwfError(f"{path}: not a RIFF/WAVE file (starts {head[:12]!r})")
        chunks = [c for c in _chunks(src, size, path) if c[0] not in (b"bext", b"iXML")]
        if not any(c[0] == b"fmt " for c in chunks) or not any(c[0] == b"data" for c in chunks):
            raise BwfError(f"{path}: no fmt or data chunk")
        total = 4 + sum(8 + n + (n & 1) for _, _, n in chunks) + sum(8 + len(b) + (len(b) & 1) for _, b in extra)
        if total > _RIFF_LIMIT:
            raise BwfError(f"{path}: {total} bytes with the metadata: beyond what a RIFF WAV can hold (4 GiB)")
        with open(tmp, "wb") as dst:
            dst.write(b"RIFF" + struct.pack("<I", total) + b"WAVE")
            for cid, at, n in chunks:
                dst.write(cid + struct.pack("<I", n))
                src.seek(at)
                _copy(src, dst, n + (n & 1))
                if cid == b"fmt ":
                    for eid, body in extra:
                        dst.write(eid + struct.pack("<I", len(body)) + body + (b"\0" if len(body) & 1 else b""))
            dst.flush()
            os.fsync(dst.fileno())
    os.replace(tmp, path)


def _copy(src, dst, n: int) -> None:
    """``n`` bytes from ``src`` to ``dst`` (a pad byte missing at the very end of the file is written as 0)."""
    left = n
    while left:
        block = src.read(min(left, 1 << 20))
        if not block:
            dst.write(bytes(left))
            return
        dst.write(block)
        left -= len(block)


# ---------------------------------------------------------------------------- a take's WAV

_DAY_S = 86_400
_BITS = {"PCM_16": 16, "PCM_24": 24, "PCM_32": 32, "FLOAT": 32, "DOUBLE": 64}


def time_of_day_s(take, genlock_s: float) -> tuple[float, str]:
    """Seconds since midnight at genlock time ``genlock_s``, and where that comes from.

    ``"timecode"``: the SMPTE timecode Motive stamped on the frames (``sync.json``'s
    ``time_of_day``, to the frame). ``"host clock"``: the take's UTC start, placed by the
    first mapped frame (for a take whose frames carry no timecode; to the take's start-up
    latency, tens of ms).
    """
    tod = (take.sync.stats or {}).get("time_of_day") if take.sync is not None else None
    if isinstance(tod, dict) and tod.get("offset_s") is not None:
        return (genlock_s + float(tod["offset_s"])) % _DAY_S, "timecode"
    started = datetime.fromisoformat(str(take.manifest.get("started_utc")))
    midnight = started.replace(hour=0, minute=0, second=0, microsecond=0)
    first = None
    if take.sync is not None:
        finite = take.sync.genlock_time[np.isfinite(take.sync.genlock_time)]
        first = float(finite[0]) if len(finite) else None
    since = genlock_s - first if first is not None else 0.0
    return ((started - midnight).total_seconds() + since) % _DAY_S, "host clock"


def take_wav_metadata(take, who: str, info, subtype: str) -> BwfMetadata:
    """The bext and iXML of participant ``who``'s exported WAV (``info``: its :class:`rig.export.wav.WavInfo`)."""
    m = take.manifest
    session, name = str(m.get("session") or ""), str(m.get("take") or take.path.name)
    tod, source = time_of_day_s(take, info.start_time)
    tc = (take.sync.stats or {}).get("time_of_day") if take.sync is not None else None
    started = datetime.fromisoformat(str(m.get("started_utc")))
    track = f"{who} headset (input {info.channel})"
    bits = _BITS.get(subtype.upper(), 24)
    history = f"A=PCM,F={info.sample_rate},W={bits},M=mono,T=talking-hands-rig {rig.__version__}; {subtype}\r\n"
    return BwfMetadata(
        description=f"{session} {name} {track}; time reference from the {source}"[:256],
        originator_reference=f"{session}/{name}/{who}"[:32],
        origination=started,
        time_reference=int(round(tod * info.sample_rate)),
        sample_rate=info.sample_rate,
        bits=bits,
        project=take.path.parent.parent.name,
        scene=session,
        take=name,
        tracks=[track],
        timecode_rate=tc.get("timecode_rate") if isinstance(tc, dict) else None,
        drop_frame=bool(tc.get("drop_frame")) if isinstance(tc, dict) else False,
        note=f"participant {who}; WAV sample 0 is half a frame before BVH frame 0's mid-exposure",
        coding_history=history,
    )
