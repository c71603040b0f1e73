"""A mocap segment's stream parameters: what ``stream.json`` says, or what its datagrams show.

``stream.json`` (written by :mod:`rig.recorders.mocap` at start and whenever the stream
changes) holds the NatNet version, its changes during the take and the server's clock
frequency. When it is missing or unreadable, what decoding needs is re-derived from the
segment's own datagrams (``packets.rec``), and :class:`StreamInfo` ``note`` says what::

    info = read_stream_info(take / "mocap")
    info.natnet_version, info.clock_frequency, info.note
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.natnet.decode import HEADER, decode
from rig.natnet.errors import NatNetDecodeError
from rig.natnet.messages import MessageId
from rig.natnet.version import SUPPORTED, Version
from rig.store.atomic import stat_key
from rig.store.layout import MODELDEF, PACKETS, STREAM
from rig.store.records import RecordFileError, RecordReader

__all__ = ["StreamInfo", "message_id", "read_records", "read_stream_info"]

log = logging.getLogger(__name__)

_FRAME = MessageId.FRAME_OF_DATA
_MODEL_DEF = MessageId.MODEL_DEF

# Re-deriving reads packets.rec: done once per segment and file state (finalize asks from several places).
_DERIVED: dict[tuple, StreamInfo] = {}
_SAMPLE_FRAMES = 64  # frames decoded per candidate version when re-deriving it
_CLOCK_SNAP = (1_000_000, 3_579_545, 10_000_000, 14_318_180, 24_000_000, 100_000_000, 1_000_000_000)


def message_id(data: bytes) -> int:
    return HEADER.unpack_from(data)[0] if len(data) >= 4 else -1


def read_records(path: Path) -> tuple[list, int | None]:
    """All complete records of a record file (torn tail and corruption skipped, logged), and where its tail tore."""
    if not path.exists():
        log.warning("%s is missing", path)
        return [], None
    try:
        with RecordReader(path, resync=True) as reader:
            records = list(reader)
            return records, reader.truncated_at
    except RecordFileError as exc:  # an unreadable header: nothing in the file can be trusted
        log.error("%s", exc)
        return [], None


@dataclass(frozen=True)
class StreamInfo:
    """What a mocap segment's ``stream.json`` says, or what was re-derived without it.

    ``natnet_version``: the version the segment's datagrams decode with (until the first of
    ``version_changes``, ``[(first record index, version)]``); ``clock_frequency``: the
    server's tick rate (Hz) of the frames' mid-exposure/transmit counters; ``raw``: the JSON
    object as written (empty when it was unreadable). ``note`` is ``None`` when stream.json
    was read; else it says that it was missing or unreadable and what was re-derived
    (``"stream.json is unreadable (...): re-derived from the datagrams: NatNet 4.1 ..."``).
    """

    natnet_version: Version | None
    version_changes: list[tuple[int, Version]] = field(default_factory=list)
    clock_frequency: int | None = None
    raw: dict = field(default_factory=dict)
    note: str | None = None


def read_stream_info(segment: str | os.PathLike[str]) -> StreamInfo:
    """A mocap segment's stream facts: from its ``stream.json``, else re-derived from its datagrams.

    A ``stream.json`` that is missing, not JSON, not an object, or names a version that does
    not parse is "unreadable": then the NatNet version is the one under which the segment's
    model definitions (``modeldef.rec`` and any in ``packets.rec``) and a sample of its frames
    decode (the newest such, when several layouts read them alike), and the clock frequency is
    the frames' mid-exposure ticks over their timestamps (snapped to a usual counter rate
    within 200 ppm; it only scales the server's exposure-to-transmit latency). A version
    change during the take cannot be re-derived: frames after one are counted malformed.
    """
    segment = Path(segment)
    path = segment / STREAM
    if path.exists():
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(raw, dict):
                raise ValueError(f"a JSON {type(raw).__name__}, not an object")
            base = Version.parse(raw["natnet_version"]) if raw.get("natnet_version") else None
            changes = sorted((int(i), Version.parse(v)) for i, v in raw.get("version_changes") or [])
            clock = raw.get("clock_frequency")
            if clock is not None and (not isinstance(clock, int) or isinstance(clock, bool) or clock <= 0):
                raise ValueError(f"clock_frequency {clock!r} is not a positive integer")
            return StreamInfo(base, changes, clock, raw)
        except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError) as exc:  # JSONDecodeError is a ValueError
            problem = f"is unreadable ({type(exc).__name__}: {exc})"
    else:
        problem = "is missing"
    key = (str(segment), problem) + tuple(stat_key(segment / name) for name in (STREAM, PACKETS, MODELDEF))
    if key not in _DERIVED:
        _DERIVED.clear()  # one take at a time: keep the cache small
        _DERIVED[key] = _derive_stream(segment, problem)
    return _DERIVED[key]


def _derive_stream(segment: Path, problem: str) -> StreamInfo:
    """:func:`read_stream_info` without a readable stream.json: the version and clock from the datagrams."""
    from rig.natnet.decode import frame_suffix_of

    packets, _ = read_records(segment / PACKETS) if (segment / PACKETS).exists() else ([], None)
    defs_raw, _ = read_records(segment / MODELDEF) if (segment / MODELDEF).exists() else ([], None)
    defs = list(dict.fromkeys(r.payload for r in defs_raw + packets if message_id(r.payload) == _MODEL_DEF))  # distinct
    frames = [r for r in packets if message_id(r.payload) == _FRAME]
    step = max(1, len(frames) // _SAMPLE_FRAMES)
    sample = frames[::step][:_SAMPLE_FRAMES]
    where = STREAM  # the caller names the segment
    if not defs and not sample:
        log.warning("%s %s, and no datagram says the NatNet version", segment / STREAM, problem)
        return StreamInfo(
            None, note=f"{where} {problem}: no model definition or frame to re-derive the NatNet version from"
        )

    def score(v: Version) -> tuple[int, int]:
        good_defs = good_frames = 0
        for d in defs:
            try:
                decode(d, v)
                good_defs += 1
            except NatNetDecodeError:
                pass
        for r in sample:
            try:
                decode(r.payload, v)
                good_frames += 1
            except NatNetDecodeError:
                pass
        return good_defs, good_frames

    scores = {v: score(v) for v in SUPPORTED}
    best = max(scores.values())
    version = max(v for v, sc in scores.items() if sc == best)  # several alike: the newest (they decode the same)
    if best == (0, 0):
        log.warning("%s %s, and no NatNet version decodes its datagrams", segment / STREAM, problem)
        return StreamInfo(None, note=f"{where} {problem}: no NatNet version decodes its datagrams")
    clock = None
    ticks, stamps = [], []
    for r in frames[:: max(1, len(frames) // 2000)]:
        try:
            suffix = frame_suffix_of(r.payload, version) or {}
        except NatNetDecodeError:
            continue
        if suffix.get("mid_exposure_ticks") and suffix.get("timestamp") is not None:
            ticks.append(suffix["mid_exposure_ticks"])
            stamps.append(suffix["timestamp"])
    if len(ticks) >= 3:
        dt, dk = np.diff(np.asarray(stamps, np.float64)), np.diff(np.asarray(ticks, np.float64))
        ok = (dt > 0) & (dk > 0)
        if ok.sum() >= 2:
            measured = float(np.median(dk[ok] / dt[ok]))
            near = min(_CLOCK_SNAP, key=lambda f: abs(f - measured))
            clock = near if abs(near - measured) <= 2e-4 * near else int(round(measured))
    note = (
        f"{where} {problem}: re-derived from the datagrams: NatNet {version} (model definitions "
        f"{best[0]}/{len(defs)} and frames {best[1]}/{len(sample)} decode with it), clock frequency "
        + (f"{clock} Hz (mid-exposure ticks over frame timestamps)" if clock else "unknown (latency not corrected)")
        + "; the server info and any version change during the take are lost"
    )
    log.warning("%s", note)
    return StreamInfo(version, [], clock, {}, note)
