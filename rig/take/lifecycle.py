"""The take lifecycle: create → recording → stop → finalize → ready; verify; recover; info.

::

    from rig.take.lifecycle import create_take, finalize, verify, recover, info

    take = create_take("/data/rig", "S01", "T003", participants=("P01", "P02"),
                       devices={"mocap": "natnet://10.0.0.5", "audio": "sounddevice://OctaMic?channels=1,2,3&sync=3"},
                       rates={"fps": 90, "sample_rate": 48_000})
    take.event("mark", label="topic 2")          # one JSON line in events.jsonl, flushed
    ...                                          # the recorders write take.path/mocap, audio, pulse
    take.stop()                                  # state "stopped", stop times
    manifest = finalize(take.path)               # motion.npz, sync.npz/json, checksums → "ready"
    verify(take.path).ok                         # every listed file as finalize saw it
    verify(take.path).status                     # "ok" | "damaged" (bad records cost only themselves) | "failed"
    recover(path)                                # after kill -9 / power loss → "recovered", finalized
    read_audio(take.path, a, b)                  # audio positions a..b (sync map's audio_sample), any segment

``take.json`` (the manifest; written atomically: tmp + fsync + ``os.replace``)::

    format              1
    session, take       the validated names
    participants        list of validated names
    protocol_step       free text or null
    devices             {role: URL}, e.g. {"mocap": "natnet://…", "audio": "sounddevice://…"}
    rates               {"fps": …, "sample_rate": …, "pulse_divider": …} as configured
    audio               {"sync_column": int | null, "ltc_column": int | null, "ltc_rate": str | null}:
                        0-based columns of input.rf64 holding the genlock pulse and the SMPTE LTC,
                        and the LTC's rate ("24", "25", "29.97df", "30"; null: detected); from the
                        ``audio`` argument, else the audio URL's ``sync=``, ``ltc=``, ``ltc_rate=``
    state               recording | stopped | ready | recovered | failed
    started_utc, started_utc_ns, started_host_ns        (host_ns: time.perf_counter_ns)
    stopped_utc, stopped_utc_ns, stopped_host_ns        (set by stop, null before)
    software            {"name": "talking-hands-rig", "version": rig.__version__}
    --- written by finalize:
    finalized_utc
    files               {relative path: {"size": bytes, "sha256": hex}} of every file but take.json; a record file
                        (``*.rec``) also has ``"records"``: its valid records, and ``"bad_regions"``:
                        [[offset, length, records or null], ...] if some of it did not read back (finalize
                        read around it):
                        what :func:`verify` localizes later damage with
    motion              {"frames": {performer: n}, "performers": [...], "malformed": n} or null
    mocap               {"datagrams": n, "frames": n, "fps": f, "fps_source": ...} or null
    audio_summary       {"sample_rate", "channels", "frames", "seconds", "blocks", "overflows", "sync_edges", "ltc_frames",
                        "files": [{"path": "audio/input.rf64", "first_position": 0, "frames": n}, ...]} or null
                        (``frames`` is the total over ``files``; ``overflows`` counts the interface's flags;
                        ``ltc_frames``: LTC frames decoded on the LTC column, null without one)
    sync                {"method", "verdict", "frames", "mapped_frames", "warnings"} or null
    segments            {role: [segment dirs]}, e.g. {"mocap": ["mocap", "mocap/segment-1"], "audio": ["audio"],
                        "pulse": []}: every recorder segment found (see below)
    warnings            what went wrong in a part (no audio, no mocap, a recorder restart, ...): finalize
                        never raises for those, never deletes data
    recovery            (recover only) {"at_utc", "previous_state", "records": {file: {...}}, "audio": {...}}

Every reader of ``take.json`` (:func:`read_manifest`: verify, finalize, recover, info and the
consumers' :func:`rig.take.aligned.open_aligned`) holds it to the rules its values are made with
(:func:`check_manifest`, the same checks :func:`create_take` applies to its arguments): at most
16 MiB (a bounded read) and 32 levels deep, finite numbers only, no unknown top-level key, names
by :func:`rig.store.validate_name`, at most 16 participants, a protocol step of at most 4000
characters, the cast's assets names and channels 1 to 256, ``devices`` roles names and URLs of
at most 8192 characters, rates in rig.toml's ranges, the audio columns within the audio's
channels, and every path (``segments``, ``audio_summary.files``, ``files``) relative, normalised,
inside the take. A violation is a :class:`TakeError` naming take.json, the key path and the
problem (``take.json: cast.P01.channel: 99999999999 is not an audio input (1 to 256)``).

``events.jsonl`` is an append-only journal: one JSON object a line, ``{"utc", "host_ns",
"kind", ...}``, flushed per line. It is checksummed as of finalize; :func:`verify` accepts
later appended lines (the listed prefix must still match), any other file must match exactly.

Damage (a flipped bit on a disk, a bad copy): every record of a record file has its own CRC,
so a bad record costs that record. :func:`verify` scans a record file whose checksum no
longer matches and, when the damage is confined to whole records (the count finalize kept
is accounted for), reports it as ``damaged`` (which records, at which byte offsets) instead of
failing; the take stays usable with a warning (:func:`rig.take.aligned.open_aligned`).
Readers skip bad records (``resync``). A lost or unreadable ``mocap/stream.json`` is
re-derived from the datagrams at finalize (:func:`rig.take.motion.read_stream_info`), with a
warning saying what.

Recorder segments: a recorder that crashes during a take is restarted by the supervisor
into ``<role>/segment-1/``, ``segment-2/`` ... (segment 0 is ``<role>/`` itself; order by the
numeric N: :func:`rig.take.motion.segment_dirs`). Finalize reads every segment of every role
in order: the mocap segments into one ``motion.npz`` and one frame log (Motive's frame
numbers run on across a recorder restart: the restart is a gap of missing frames), the pulse
segments concatenated (the box's index runs on), the audio segments as below. Each restart
is a warning (``"mocap: recorder restarted 1 time(s): 2 segments"``).

Finalize's work is spread over the machine's two cores (it runs after the take, when the
recorders are idle): the recorders' files are hashed and the sync channel's edges found (and
the LTC decoded) on worker threads while the motion decodes, and motion.npz is written (and hashed) by a thread
while the sync map is computed. Each result is used only if it still describes the file on
disk (inode, size, mtime), so the manifest is the one a serial run would write.

Audio positions (the sync map's ``audio_sample``, ``audio_summary.files``, :func:`read_audio`)
index the **concatenation** of the segments' ``input.rf64`` files in order, segment 0 first
(:func:`rig.take.audio_files.audio_segments`). Within one file a position is the block log's
``first_sample`` minus that of the file's first block (overflowed blocks are not counted by
the capture, so the two agree) plus the frames of the earlier files: each restarted
recorder's PortAudio stream counts from its own origin. The first block of every later
segment is marked like an overflow (``AudioLog.block_overflow``): samples were lost there,
and the sync map measures how many from the pulse train (``sync.json`` ``gaps``).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fractions import Fraction

import numpy as np

import rig
from rig.natnet.decode import frame_number_of, frame_suffix_of
from rig.natnet.errors import NatNetDecodeError
from rig.store import InvalidNameError, RecordFileError, RecordReader, create_take_dir, validate_name
from rig.store.textfile import read_text_file
from rig.store import recover as recover_records
from rig.store.records import DamageScan, scan_damage

from .audio_files import AUDIO_DIR, AUDIO_FILE, AudioSegment, audio_segments, read_audio, read_column
from .audio_files import _scan as _scan_audio
from .motion import (MOTION, PACKETS, SEGMENT_PREFIX, MocapScan, finalize_motion, frame_runs, read_stream_info, scan_mocap, segment_dirs,
                     start_finalize_motion)
from .journal import device_fault_warnings, read_events
from .sync import AudioLog, MocapLog, PulseLog, SyncInputs, compute_sync_map

log = logging.getLogger(__name__)

__all__ = ["MANIFEST", "EVENTS", "STATES", "sync_inputs", "sync_summary", "AudioSegment", "Take", "TakeError", "VerifyReport", "audio_segments",
           "check_manifest", "create_take", "finalize", "info", "open_take", "read_audio", "read_manifest", "recover", "segment_dirs",
           "verify"]  # fmt: skip

MANIFEST = "take.json"
EVENTS = "events.jsonl"
FORMAT = 1
STATES = ("recording", "stopped", "ready", "recovered", "failed")
BLOCK_LOG = "blocks.rec"
PULSE_EVENTS = "events.rec"
CHUNK_S = 10.0  # the sync channel is read in chunks of this many seconds
# Motive's frame rates, and their NTSC (×1000/1001) variants: a measured rate snaps to one of these.
_NOMINAL_FPS = [30, 50, 60, 90, 100, 120, 180, 240, 250, 360]
_NOMINAL_FPS = sorted({float(f) for f in _NOMINAL_FPS} | {round(f * 1000 / 1001, 2) for f in _NOMINAL_FPS})


class TakeError(Exception):
    """The path is not a take (no readable take.json), or the manifest is not valid."""


# ---------------------------------------------------------------------------- small helpers


def _utc(ns: int) -> str:
    return _dt.datetime.fromtimestamp(ns / 1e9, _dt.timezone.utc).isoformat()


def _write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(obj, f, indent=2, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    if os.name == "posix":
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def read_manifest(take_dir: str | os.PathLike[str]) -> dict:
    """The manifest of a take, or :class:`TakeError` saying why the path is not a take.

    The manifest is held to the rules its values were made with (:func:`check_manifest`): a
    crafted ``take.json`` is refused here, before verify or a consumer uses it, with the key
    path and the problem (``take.json: cast.P01.channel: 99999999999 is not an audio input (1 to 256)``).
    """
    take_dir = Path(take_dir)
    path = take_dir / MANIFEST
    if not take_dir.is_dir():
        raise TakeError(f"{str(take_dir)!r} is not a take: not a directory")
    if not path.is_file():
        raise TakeError(f"{str(take_dir)!r} is not a take: it has no {MANIFEST}")
    try:  # bounded: a regular file of at most MANIFEST_LIMIT bytes
        text = read_text_file(path, limit=MANIFEST_LIMIT)
    except (OSError, ValueError) as exc:
        raise TakeError(f"{path}: unreadable manifest: {exc}") from None
    from rig.bus.messages import json_depth  # here: rig.bus (pyzmq) only for a reader of manifests

    depth = json_depth(text.encode("utf-8", "surrogatepass"))
    if depth > MANIFEST_MAX_DEPTH:
        raise TakeError(f"{path}: unreadable manifest: it nests {depth} levels deep (at most {MANIFEST_MAX_DEPTH})")
    try:
        manifest = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, NaN/Infinity, an integer of too many digits
        raise TakeError(f"{path}: unreadable manifest: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("state") not in STATES:
        raise TakeError(f"{path}: not a take manifest (format {FORMAT}, state one of {', '.join(STATES)})")
    _check_names(path, manifest)
    try:
        check_manifest(manifest)
    except ValueError as exc:
        raise TakeError(f"{path}: {exc}") from None
    return manifest


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number a manifest holds (every number is finite)")


def _check_names(path: Path, manifest: dict) -> None:
    """The names a manifest gives that become paths downstream (exports, features), by the rules they were made with."""
    checks = [("session", "session", manifest.get("session")), ("take", "take", manifest.get("take"))]
    participants = manifest.get("participants") or []
    cast = manifest.get("cast") or {}
    if not isinstance(participants, list) or not isinstance(cast, dict):
        raise TakeError(f"{path}: participants must be a list and cast an object")
    if len(participants) > MAX_PARTICIPANTS:
        raise TakeError(f"{path}: participants: at most {MAX_PARTICIPANTS} in one take, not {len(participants)}")
    checks += [(f"participants[{i}]", "participant", p) for i, p in enumerate(participants)]
    checks += [(f"cast key {k!r}", "participant", k) for k in cast]
    for field_name, kind, value in checks:
        if value is None and field_name in ("session", "take"):
            continue
        try:
            validate_name(kind, value)
        except InvalidNameError as exc:
            raise TakeError(f"{path}: {field_name}: {exc}") from None


# ---------------------------------------------------------------------------- the manifest's values

#: take.json is tens of kB (the file list, the warnings): read at most this much of one.
MANIFEST_LIMIT = 16 << 20
#: Nesting of take.json (the deepest the rig writes: files → entry → bad_regions → region, 4).
MANIFEST_MAX_DEPTH = 32
# The limits start_take holds its arguments to (rig.coordinator.coordinator.check_take_args holds
# the bus's to these; restated there: rig.take sits below rig.coordinator and cannot import it).
#: Participants of one take, at most.
MAX_PARTICIPANTS = 16
#: A take's protocol step, at most (characters).
MAX_PROTOCOL_STEP = 4000
# The ranges rig.toml's loader holds ``[rates]`` and audio channels to (rig.coordinator.config:
# MAX_FPS, MIN_SAMPLE_RATE, MAX_SAMPLE_RATE, MAX_PULSE_DIVIDER, MAX_AUDIO_CHANNEL), restated.
MAX_FPS = 1000.0
MIN_SAMPLE_RATE, MAX_SAMPLE_RATE = 8_000, 768_000
MAX_PULSE_DIVIDER = 1000
MAX_AUDIO_CHANNEL = 256
#: ``devices``: a rig has a few recorders; a URL is a host, a path and a few options.
MAX_DEVICES = 64
MAX_DEVICE_URL = 8192
#: A path in the manifest (a segment directory, an audio file, a listed file), at most (characters).
MAX_PATH = 4096
#: The top-level keys of a manifest (module docstring); any other is refused.
MANIFEST_KEYS = frozenset({
    "format", "session", "take", "participants", "protocol_step", "devices", "rates", "audio", "state",
    "started_utc", "started_utc_ns", "started_host_ns", "stopped_utc", "stopped_utc_ns", "stopped_host_ns",
    "software", "cast", "finalized_utc", "files", "motion", "mocap", "audio_summary", "sync", "segments",
    "warnings", "recovery", "recovery_warnings",
})  # fmt: skip
_RATES = ("fps", "sample_rate", "pulse_divider", "audio_delay_ms", "box_delay_ms")
_AUDIO_KEYS = ("sync_column", "ltc_column", "ltc_rate")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({type(value).__name__} of {len(value) if hasattr(value, '__len__') else '?'})"


def _path_problem(rel: Any) -> str | None:
    """Why ``rel`` is not a normalised relative path inside a take (POSIX separators), or None."""
    if not isinstance(rel, str) or not rel or "\\" in rel or "\0" in rel:
        return "not a relative path"
    if len(rel) > MAX_PATH:
        return f"a path of {len(rel)} characters (at most {MAX_PATH})"
    if rel.startswith("/") or (len(rel) > 1 and rel[1] == ":") or any(p in ("", ".", "..") for p in rel.split("/")):
        return "not a path inside the take (absolute, or with '', '.' or '..' parts)"
    return None


def _check_path(key: str, rel: Any) -> None:
    bad = _path_problem(rel)
    if bad is not None:
        raise ValueError(f"{key}: {_short(rel)} is {bad}" if bad.startswith("not") else f"{key}: {bad}")


def _check_object(key: str, value: Any, *, optional: bool = True) -> dict:
    if value is None and optional:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{key}: a JSON {type(value).__name__}, not an object")
    return value


def _check_text(key: str, value: Any, limit: int, *, optional: bool = True) -> None:
    if value is None and optional:
        return
    if not isinstance(value, str) or len(value) > limit:
        what = f"{len(value)} characters" if isinstance(value, str) else f"a JSON {type(value).__name__}"
        raise ValueError(f"{key}: text of at most {limit} characters, not {what}")


def _check_range(key: str, value: Any, low: float, high: float, what: str, *, integer: bool) -> None:
    ok = (_is_int(value) if integer else _is_number(value)) and low <= value <= high
    if not ok:
        raise ValueError(f"{key}: {_short(value)} is not {what} ({low:g} to {high:g})")


def _check_protocol_step(step: Any) -> None:
    _check_text("protocol_step", step, MAX_PROTOCOL_STEP)


def _check_devices(devices: Any) -> None:
    devices = _check_object("devices", devices)
    if len(devices) > MAX_DEVICES:
        raise ValueError(f"devices: at most {MAX_DEVICES}, not {len(devices)}")
    for role, url in devices.items():
        try:
            validate_name("device role", role)
        except InvalidNameError as exc:
            raise ValueError(f"devices: {exc}") from None
        if not isinstance(url, str) or len(url) > MAX_DEVICE_URL or "\0" in url:
            raise ValueError(f"devices.{role}: {_short(url)} is not a device URL (text of at most {MAX_DEVICE_URL} characters)")


def _check_rates(rates: Any) -> None:
    rates = _check_object("rates", rates)
    for key in rates:
        if key not in _RATES:
            raise ValueError(f"rates: unknown key {_short(key)} (the rates are {', '.join(_RATES)})")
    checks = {"fps": (1.0, MAX_FPS, "frames per second", False), "sample_rate": (MIN_SAMPLE_RATE, MAX_SAMPLE_RATE, "a sample rate in Hz", True),
              "pulse_divider": (1, MAX_PULSE_DIVIDER, "frames per pulse", True),
              "audio_delay_ms": (0.0, 100.0, "an audio delay in ms", False), "box_delay_ms": (-100.0, 100.0, "a box delay in ms", False)}  # fmt: skip
    for key, (low, high, what, integer) in checks.items():
        if rates.get(key) is not None:
            _check_range(f"rates.{key}", rates[key], low, high, what, integer=integer)


def _check_audio(audio: Any, channels: int | None = None, warnings: Any = ()) -> None:
    """``audio``: the sync and LTC columns are columns of the audio (of its ``channels`` when known), the LTC rate a rate.

    A column the audio file turned out not to have is kept in a finalized manifest when finalize
    said so in its warnings (it then used none): that is a take the rig made.
    """
    from rig.pulse.ltc import LTC_RATES

    audio = _check_object("audio", audio)
    for key in audio:
        if key not in _AUDIO_KEYS:
            raise ValueError(f"audio: unknown key {_short(key)} (it holds {', '.join(_AUDIO_KEYS)})")
    for key, name in (("sync_column", "sync column"), ("ltc_column", "LTC column")):
        column = audio.get(key)
        if column is None:
            continue
        _check_range(f"audio.{key}", column, 0, MAX_AUDIO_CHANNEL - 1, "a 0-based audio column", integer=True)
        said = f"{name} {column} is not among the {channels} channels of {AUDIO_FILE}"
        if channels is not None and column >= channels and not (isinstance(warnings, list) and said in warnings):
            raise ValueError(f"audio.{key}: {column} is not a column of the take's audio (0 to {channels - 1}: {channels} channels)")
    rate = audio.get("ltc_rate")
    if rate is not None and rate not in LTC_RATES:
        raise ValueError(f"audio.ltc_rate: {_short(rate)} is not an LTC rate ({', '.join(LTC_RATES)})")


def _check_audio_summary(summary: Any) -> int | None:
    """``audio_summary`` (the audio files and their layout); returns its channel count (None when it has none)."""
    if summary is None:
        return None
    summary = _check_object("audio_summary", summary)
    channels = summary.get("channels")
    if channels is not None:
        _check_range("audio_summary.channels", channels, 1, MAX_AUDIO_CHANNEL, "a channel count", integer=True)
    rate = summary.get("sample_rate")
    if rate is not None:
        _check_range("audio_summary.sample_rate", rate, MIN_SAMPLE_RATE, MAX_SAMPLE_RATE, "a sample rate in Hz", integer=True)
    files = summary.get("files", [])
    if not isinstance(files, list):
        raise ValueError(f"audio_summary.files: a JSON {type(files).__name__}, not a list")
    for i, entry in enumerate(files):
        key = f"audio_summary.files[{i}]"
        entry = _check_object(key, entry, optional=False)
        _check_path(f"{key}.path", entry.get("path"))
        for count in ("first_position", "frames"):
            if count in entry and not _is_count(entry[count]):
                raise ValueError(f"{key}.{count}: {_short(entry[count])} is not a count of frames")
    return channels


def _check_segments(segments: Any) -> None:
    for role, dirs in _check_object("segments", segments).items():
        try:
            validate_name("device role", role)
        except InvalidNameError as exc:
            raise ValueError(f"segments: {exc}") from None
        if not isinstance(dirs, list):
            raise ValueError(f"segments.{role}: a JSON {type(dirs).__name__}, not a list of segment directories")
        for i, rel in enumerate(dirs):
            _check_path(f"segments.{role}[{i}]", rel)


def _check_warnings(key: str, warnings: Any) -> None:
    if warnings is None:
        return
    if not isinstance(warnings, list) or not all(isinstance(w, str) for w in warnings):
        raise ValueError(f"{key}: a list of texts, not {_short(warnings)}")


def check_manifest(manifest: dict) -> None:
    """Raise :class:`ValueError` (``key path: problem``) for a manifest value outside the rules it is made with.

    The rules of :func:`create_take` (names, the cast, protocol_step, devices, rates, audio
    columns) and of finalize's summaries (``audio_summary.files`` and ``segments``: paths inside
    the take; ``sync_column`` within the audio's channels; ``files``: paths inside the take,
    each checked further by :func:`verify`); an unknown top-level key is refused. Numbers are
    finite and the nesting bounded where the file is read (:func:`read_manifest`).
    """
    unknown = sorted(k for k in manifest if k not in MANIFEST_KEYS)
    if unknown:
        raise ValueError(f"unknown key {_short(unknown[0])}" + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
                         + " (not a key a take manifest has)")  # fmt: skip
    participants = manifest.get("participants") or []
    if not isinstance(participants, list) or len(participants) > MAX_PARTICIPANTS:
        raise ValueError(f"participants: a list of at most {MAX_PARTICIPANTS} participant names")
    _validate_cast(_check_object("cast", manifest.get("cast")), participants)
    _check_protocol_step(manifest.get("protocol_step"))
    _check_devices(manifest.get("devices"))
    _check_rates(manifest.get("rates"))
    channels = _check_audio_summary(manifest.get("audio_summary"))
    _check_audio(manifest.get("audio"), channels, manifest.get("warnings"))
    _check_segments(manifest.get("segments"))
    _check_warnings("warnings", manifest.get("warnings"))
    _check_warnings("recovery_warnings", manifest.get("recovery_warnings"))
    for key in ("software", "motion", "mocap", "sync", "recovery"):
        _check_object(key, manifest.get(key))
    mocap_fps = (manifest.get("mocap") or {}).get("fps")
    if mocap_fps is not None:
        _check_range("mocap.fps", mocap_fps, 1.0, MAX_FPS, "frames per second", integer=False)
    _check_warnings("sync.warnings", (manifest.get("sync") or {}).get("warnings"))
    for key in ("started_utc", "stopped_utc", "finalized_utc"):
        _check_text(key, manifest.get(key), 64)
    for key in ("started_utc_ns", "started_host_ns", "stopped_utc_ns", "stopped_host_ns"):
        value = manifest.get(key)
        if value is not None and not (_is_int(value) and 0 <= value < 2**63):
            raise ValueError(f"{key}: {_short(value)} is not a time in ns")
    files = manifest.get("files")
    if isinstance(files, dict):  # its entries: verify (a problem per entry); the paths: here, for every reader
        for rel in files:
            bad = _path_problem(rel)
            if bad is not None:
                raise ValueError(f"files[{_short(rel)}]: {bad}")


def _append_event(take_dir: Path, kind: str, **fields: Any) -> None:
    now = time.time_ns()
    line = json.dumps({"utc": _utc(now), "host_ns": time.perf_counter_ns(), "kind": kind, **fields}, default=str)
    with open(take_dir / EVENTS, "a", encoding="utf-8") as f:
        f.write(line + "\n")
        f.flush()


def _sha256(path: Path, limit: int | None = None) -> str:
    h = hashlib.sha256()
    left = limit
    with open(path, "rb") as f:
        while True:
            n = 1 << 20 if left is None else min(1 << 20, left)
            if n == 0:
                break
            chunk = f.read(n)
            if not chunk:
                break
            h.update(chunk)
            if left is not None:
                left -= len(chunk)
    return h.hexdigest()


def _data_files(take_dir: Path) -> list[str]:
    """Every file of the take but the manifest (and leftover temporaries), as sorted relative paths."""
    out = []
    for path in take_dir.rglob("*"):
        if path.is_file() and path.name not in (MANIFEST, MANIFEST + ".tmp") and not path.name.endswith(".tmp"):
            out.append(path.relative_to(take_dir).as_posix())
    return sorted(out)


def _audio_spec(manifest: dict):
    url = (manifest.get("devices") or {}).get("audio")
    if not url:
        return None
    try:
        from rig.audio.url import parse_audio_url

        return parse_audio_url(url)
    except Exception:  # a sim:// or unknown URL says nothing about columns
        return None


def _audio_field(manifest: dict, key: str, cast):
    """``manifest["audio"][key]`` if set, else the audio URL's attribute of that name (None when neither says)."""
    audio = manifest.get("audio") or {}
    if audio.get(key) is not None:
        return cast(audio[key])
    spec = _audio_spec(manifest)
    return None if spec is None else getattr(spec, key)


def _sync_column(manifest: dict) -> int | None:
    """0-based column of input.rf64 carrying the genlock pulse: ``audio.sync_column``, else the URL's ``sync=``."""
    return _audio_field(manifest, "sync_column", int)


def _ltc_column(manifest: dict) -> int | None:
    """0-based column of input.rf64 carrying LTC: the manifest's ``audio.ltc_column``, else the URL's ``ltc=``."""
    return _audio_field(manifest, "ltc_column", int)


def _ltc_rate(manifest: dict) -> str | None:
    """The LTC rate the manifest or the URL's ``ltc_rate=`` gives, or None (detect it)."""
    return _audio_field(manifest, "ltc_rate", str)


# ---------------------------------------------------------------------------- create / stop


class Take:
    """A take being recorded: its directory, its manifest, its event journal."""

    def __init__(self, path: Path, manifest: dict):
        self.path = Path(path)
        self.manifest = manifest
        self._events = open(self.path / EVENTS, "a", encoding="utf-8")

    def event(self, kind: str, **fields: Any) -> dict:
        """Append one event (``{"utc", "host_ns", "kind", **fields}``) to events.jsonl, flushed."""
        now = time.time_ns()
        entry = {"utc": _utc(now), "host_ns": time.perf_counter_ns(), "kind": str(kind), **fields}
        self._events.write(json.dumps(entry, default=str) + "\n")
        self._events.flush()
        return entry

    def stop(self) -> dict:
        """Mark the take stopped (stop times in UTC and host monotonic); returns the manifest."""
        utc_ns, host_ns = time.time_ns(), time.perf_counter_ns()
        self.manifest.update(state="stopped", stopped_utc=_utc(utc_ns), stopped_utc_ns=utc_ns, stopped_host_ns=host_ns)
        _write_json_atomic(self.path / MANIFEST, self.manifest)
        self.event("stop")
        return self.manifest

    def close(self) -> None:
        if not self._events.closed:
            self._events.close()

    def __enter__(self) -> "Take":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Take({str(self.path)!r}, state={self.manifest.get('state')!r})"


def create_take(root: str | os.PathLike[str], session: str, take: str, *, participants=(), protocol_step: str | None = None,
                devices: dict[str, str] | None = None, rates: dict | None = None, audio: dict | None = None,
                cast: dict[str, dict] | None = None) -> Take:
    """Create ``<root>/<session>/<take>/`` exclusively, write its manifest (state "recording"), open its journal.

    Names (session, take, every participant) must match ``[A-Za-z0-9_-]{1,64}``
    (:class:`rig.store.InvalidNameError`); an existing take raises :class:`rig.store.TakeExistsError`.
    ``audio`` may give ``{"sync_column": k, "ltc_column": m, "ltc_rate": "30"}`` (0-based
    columns of input.rf64); otherwise the audio URL's ``sync=``, ``ltc=`` and ``ltc_rate=`` say. ``cast`` says who is who:
    ``{participant: {"asset": "Performer1", "channel": 1}}`` (the Motive skeleton asset and the
    1-based audio column of the participant's headset), for the consumers of the take.
    """
    participants = [validate_name("participant", p) for p in participants]
    if len(participants) > MAX_PARTICIPANTS:
        raise ValueError(f"participants: at most {MAX_PARTICIPANTS} in one take, not {len(participants)}")
    cast = _validate_cast(cast or {}, participants)
    _check_protocol_step(protocol_step)  # the rules read_manifest holds take.json to (check_manifest)
    _check_devices(devices)
    _check_rates(rates)
    _check_audio(audio)
    path = create_take_dir(root, session, take)  # validates session and take first
    utc_ns, host_ns = time.time_ns(), time.perf_counter_ns()
    manifest = {
        "format": FORMAT, "session": session, "take": take, "participants": participants,
        "protocol_step": protocol_step, "devices": dict(devices or {}), "rates": dict(rates or {}),
        "audio": dict(audio or {}), "state": "recording",
        "started_utc": _utc(utc_ns), "started_utc_ns": utc_ns, "started_host_ns": host_ns,
        "stopped_utc": None, "stopped_utc_ns": None, "stopped_host_ns": None,
        "software": {"name": "talking-hands-rig", "version": rig.__version__}, "cast": cast,
    }  # fmt: skip
    manifest["audio"].setdefault("sync_column", _sync_column(manifest))
    manifest["audio"].setdefault("ltc_column", _ltc_column(manifest))
    if manifest["audio"]["ltc_column"] is not None:
        manifest["audio"].setdefault("ltc_rate", _ltc_rate(manifest))
    _write_json_atomic(path / MANIFEST, manifest)
    t = Take(path, manifest)
    t.event("create", session=session, take=take)
    return t


def _validate_cast(cast: dict, participants: list[str]) -> dict[str, dict]:
    """The cast (``{participant: {"asset": name, "channel": 1..256}}``) or :class:`ValueError` naming the key path.

    The rules a protocol's participants are held to (``sessions.protocol``): the asset is a name
    (it becomes part of exported file names), the channel a 1-based input of an audio interface.
    """
    out = {}
    for who, role in cast.items():
        if who not in participants:
            raise ValueError(f"cast: {_short(who)} is not one of the take's participants ({', '.join(map(str, participants)) or 'none'})")
        if not isinstance(role, dict):
            raise ValueError(f"cast.{who}: a JSON {type(role).__name__}, not an object {{asset, channel}}")
        asset, channel = role.get("asset"), role.get("channel")
        try:
            validate_name("Motive skeleton asset", asset)
        except InvalidNameError as exc:
            raise ValueError(f"cast.{who}.asset: {_short(asset)} is not a skeleton asset name: {exc}") from None
        if not _is_int(channel) or not 1 <= channel <= MAX_AUDIO_CHANNEL:
            raise ValueError(f"cast.{who}.channel: {_short(channel)} is not an audio input (1 to {MAX_AUDIO_CHANNEL})")
        out[who] = {"asset": asset, "channel": channel}
    return out


def open_take(take_dir: str | os.PathLike[str]) -> Take:
    """An existing take (to add events or stop it)."""
    return Take(Path(take_dir), read_manifest(take_dir))


# ---------------------------------------------------------------------------- finalize


def _snap_fps(fps: float) -> float:
    best = min(_NOMINAL_FPS, key=lambda f: abs(f - fps))
    return best if abs(best - fps) <= 5e-4 * best else round(fps, 3)


def _mocap_log(segment_paths: list[Path], manifest: dict, warnings: list[str], scan: MocapScan | None = None) -> tuple[MocapLog, dict]:
    """One MocapLog over the mocap segments in order (recv_ns is host monotonic: one clock for all processes).

    ``scan`` (:func:`rig.take.motion.scan_mocap` of the same segments) saves reading the
    packets again: its frame log gives what the datagram-by-datagram loop below would.
    """
    numbers, recv, mid, transmit, stamps, tcs, subs = [], [], [], [], [], [], []
    datagrams = undecodable = 0
    clock = None
    frame_log = None
    if scan is not None and [Path(s.path) for s in scan.segments] == [Path(p) for p in segment_paths]:
        frame_log = scan.frame_log()
    for s_i, segment in enumerate(segment_paths):
        stream = read_stream_info(segment)  # re-derived from the datagrams when stream.json is unreadable
        base = stream.natnet_version
        changes = stream.version_changes  # this segment's indices
        clock = clock or stream.clock_frequency
        if frame_log is not None:
            entry = frame_log[s_i]
            if entry["open_error"] is not None:
                if len(segment_paths) == 1:
                    raise entry["open_error"]
                warnings.append(f"mocap log: {_rel(segment)}/{PACKETS} is unreadable, its frames are left out: {entry['open_error']}")
                continue
            datagrams += entry["datagrams"]
            undecodable += entry["undecodable"]
            numbers.append(entry["frame_number"])
            recv.append(entry["recv_ns"])
            mid.append(entry["mid_exposure_ticks"])
            transmit.append(entry["transmit_ticks"])
            stamps.append(entry["timestamp"])
            tcs.append(entry["timecode"])
            subs.append(entry["timecode_subframe"])
            continue
        try:
            reader = RecordReader(segment / PACKETS, resync=True)
        except RecordFileError as exc:
            if len(segment_paths) == 1:
                raise
            warnings.append(f"mocap log: {_rel(segment)}/{PACKETS} is unreadable, its frames are left out: {exc}")
            continue
        s_numbers, s_recv, s_mid, s_transmit, s_stamps, s_tc, s_sub = [], [], [], [], [], [], []
        with reader:
            for index, record in enumerate(reader):
                datagrams += 1
                number = frame_number_of(record.payload)
                if number is None:
                    continue
                version = base
                for first, changed in changes:
                    if first <= index:
                        version = changed
                try:  # timing only: the suffix, read from the end (finalize_motion decodes the bodies)
                    suffix = frame_suffix_of(record.payload, version)
                except NatNetDecodeError:  # malformed: counted, skipped (finalize_motion logs where)
                    undecodable += 1
                    continue
                s_numbers.append(number)
                s_recv.append(record.recv_ns)
                s_mid.append(suffix.get("mid_exposure_ticks") or 0)
                s_transmit.append(suffix.get("transmit_ticks") or 0)
                stamp = suffix.get("timestamp")
                s_stamps.append(np.nan if stamp is None else stamp)
                s_tc.append(suffix.get("timecode") or 0)
                s_sub.append(suffix.get("timecode_subframe") or 0)
        numbers.append(np.asarray(s_numbers, np.int64))
        recv.append(np.asarray(s_recv, np.int64))
        mid.append(np.asarray(s_mid, np.int64))
        transmit.append(np.asarray(s_transmit, np.int64))
        stamps.append(np.asarray(s_stamps, np.float64))
        tcs.append(np.asarray(s_tc, np.int64))
        subs.append(np.asarray(s_sub, np.int64))
    join = (lambda parts, dtype: np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype))
    numbers, recv, mid, transmit, stamps = (join(numbers, np.int64), join(recv, np.int64), join(mid, np.int64),
                                            join(transmit, np.int64), join(stamps, np.float64))  # fmt: skip
    timecode, subframe = join(tcs, np.int64), join(subs, np.int64)
    # Frames out of sequence (a forged frame number nothing continued) are left out, as finalize_motion does.
    in_seq = frame_runs(numbers, recv)[1]
    out_of_sequence = int(in_seq.size - np.count_nonzero(in_seq))
    if out_of_sequence:
        numbers, recv, mid, transmit, stamps = numbers[in_seq], recv[in_seq], mid[in_seq], transmit[in_seq], stamps[in_seq]
        timecode, subframe = timecode[in_seq], subframe[in_seq]
    fn = np.asarray(numbers, np.int64)
    fps, source = (manifest.get("rates") or {}).get("fps"), "manifest"
    if not fps:
        ts = np.asarray(stamps, np.float64)
        dn, dt = np.diff(fn), np.diff(ts)
        ok = (dn > 0) & (dn <= 16) & np.isfinite(dt) & (dt > 0)
        if ok.sum() >= 3:
            fps, source = _snap_fps(float(1.0 / np.median(dt[ok] / dn[ok]))), "frame timestamps"
        else:
            dr = np.diff(np.asarray(recv, np.float64))
            ok = (dn > 0) & (dn <= 16)
            if ok.sum() < 3:
                raise ValueError("too few frames to measure the frame rate")
            fps, source = _snap_fps(float(1e9 / np.median(dr[ok] / dn[ok]))), "receive times"
    has_ticks = clock and bool(np.any(mid))
    tc_rate = _timecode_rate(manifest, float(fps), subframe) if np.any(timecode) else None
    m = MocapLog(fn, np.asarray(recv, np.int64), float(fps),
                 np.asarray(mid, np.int64) if has_ticks else None, np.asarray(transmit, np.int64) if has_ticks else None,
                 int(clock) if has_ticks else None, timecode if tc_rate else None, subframe if tc_rate else None, tc_rate)  # fmt: skip
    return m, {"datagrams": datagrams, "frames": len(fn), "undecodable_frames": undecodable, "out_of_sequence_frames": out_of_sequence,
                "fps": float(fps), "fps_source": source}  # fmt: skip


def _timecode_rate(manifest: dict, fps: float, subframe: np.ndarray) -> Fraction | None:
    """The rate of the frames' SMPTE timecode: the audio URL's ``ltc_rate`` (the same LTC feeds the eSync), else
    what the subframes say (``fps / (largest subframe + 1)`` when that is a timecode rate); None if it cannot be told."""
    from rig.pulse.ltc import ltc_rate
    from rig.timebase.counting import exact_rate

    named = (manifest.get("audio") or {}).get("ltc_rate")
    if named:
        try:
            return ltc_rate(named)[2]
        except ValueError:
            return None
    per = int(np.max(subframe)) + 1 if len(subframe) else 0
    if per < 1:
        return None
    rate = exact_rate(fps) / per
    for candidate in (Fraction(24), Fraction(25), Fraction(30), Fraction(30_000, 1001)):
        if rate == candidate:
            return candidate
    return None


def _sync_edges(path: Path, column: int, sample_rate: int, offset: int) -> np.ndarray:
    """Rising edges of the sync column of one audio file, as positions ``offset + frame``.

    Only that column is read (:func:`rig.take.audio_files.read_column`: the values soundfile
    gives), in chunks of ``CHUNK_S`` seconds.
    """
    from rig.pulse.edges import EdgeDetector

    detector = EdgeDetector(sample_rate)  # a fresh detector per file: the signal is not continuous across a seam
    found, pos = [], offset
    for chunk in read_column(path, column, int(CHUNK_S * sample_rate)):
        found.append(detector.feed(chunk, pos))
        pos += len(chunk)
    found.append(detector.flush())
    return np.concatenate(found)


def _all_sync_edges(files: list[AudioSegment], column: int) -> np.ndarray:
    return np.concatenate([_sync_edges(f.path, column, f.sample_rate, f.first_position) for f in files])


def _edges_key(files: list[AudioSegment], column: int) -> tuple:
    return tuple((str(f.path), f.first_position, f.frames, f.sample_rate, f.channels, _stat_key(f.path)) for f in files), column


def _prefetch_sync_edges(pool: ThreadPoolExecutor, take_dir: Path, manifest: dict):
    """Start the sync edges of the take's audio files on ``pool``: ``(key, future)``, or None if there are none to find."""
    try:
        files, _ = _scan_audio(take_dir)
        column = _sync_column(manifest)
    except Exception:  # _audio_log meets the same problem and reports it
        return None
    if not files or column is None or not 0 <= column < files[0].channels:
        return None
    return _edges_key(files, column), pool.submit(_all_sync_edges, files, column)


def _ltc_frames(path: Path, column: int, sample_rate: int, offset: int, rate: str | None):
    """The LTC frames on the LTC column of one audio file, at positions ``offset + frame`` (like :func:`_sync_edges`)."""
    from rig.pulse.ltc import LtcDecoder, LtcFrames

    found, pos = [], offset
    with LtcDecoder(sample_rate, rate) as decoder:  # a fresh decoder per file: the LTC is not continuous across a seam
        for chunk in read_column(path, column, int(CHUNK_S * sample_rate)):
            found.append(decoder.feed(chunk, pos))
            pos += len(chunk)
        found.append(decoder.flush())
        stats = decoder.stats
    if stats.jumps or stats.invalid:
        log.info("%s: LTC: %d frames, %d jumps, %d invalid labels", path, stats.frames, stats.jumps, stats.invalid)
    return LtcFrames.concatenate(found)


def _all_ltc_frames(files: list[AudioSegment], column: int, rate: str | None):
    """The LTC of every audio file, concatenated; a rate detected in the first file is kept for the others."""
    from rig.pulse.ltc import LtcFrames

    parts = []
    for f in files:
        part = _ltc_frames(f.path, column, f.sample_rate, f.first_position, rate)
        if rate is None and part.rate is not None:
            rate = "29.97df" if part.drop_frame else str(part.nominal)
        parts.append(part)
    return LtcFrames.concatenate(parts)


def _prefetch_ltc(pool: ThreadPoolExecutor, take_dir: Path, manifest: dict):
    """Start decoding the LTC column of the take's audio files on ``pool``: ``(key, future)``, or None."""
    try:
        files, _ = _scan_audio(take_dir)
        column, rate = _ltc_column(manifest), _ltc_rate(manifest)
    except Exception:  # _audio_log meets the same problem and reports it
        return None
    if not files or column is None or not 0 <= column < files[0].channels:
        return None
    return (_edges_key(files, column), rate), pool.submit(_all_ltc_frames, files, column, rate)


def _stat_key(path: Path) -> tuple | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _hash_if_unchanged(path: Path) -> tuple[tuple | None, str]:
    before = _stat_key(path)
    digest = _sha256(path)
    return (before if _stat_key(path) == before else None), digest


def _prefetch_checksums(pool: ThreadPoolExecutor, take_dir: Path, rels: list[str]) -> dict:
    """sha256 of files on ``pool``, biggest first: {rel: future of (stat key or None, hex)}."""
    rels = sorted(rels, key=lambda r: -((_stat_key(take_dir / r) or (0, 0))[1]))
    return {rel: pool.submit(_hash_if_unchanged, take_dir / rel) for rel in rels if rel != EVENTS}


def _checksum(path: Path, job) -> str:
    """sha256 of ``path``: from ``job`` if it hashed the file as it is now, else computed here."""
    if job is not None:
        try:
            key, digest = job if isinstance(job, tuple) else job.result()
        except Exception:
            key = None
        if key is not None and key == _stat_key(path):
            return digest
    return _sha256(path)


def _audio_log(take_dir: Path, manifest: dict, warnings: list[str], edges_job=None, ltc_job=None) -> tuple[AudioLog, dict]:
    """One AudioLog over the audio segments: positions in the concatenation of their files (module docstring).

    ``edges_job`` (:func:`_prefetch_sync_edges`) has the sync edges computed already, if it
    was started on these very files and column; ``ltc_job`` (:func:`_prefetch_ltc`) the LTC.
    """
    from rig.audio.blocklog import INPUT_OVERFLOW, read_block_log

    audio = take_dir / AUDIO_DIR
    files, problems = _scan_audio(take_dir)
    by_dir = {f.path.parent: f for f in files}
    with_blocks = [d for d in segment_dirs(audio) if (d / BLOCK_LOG).exists()]
    only = len(with_blocks) == 1 and len(segment_dirs(audio)) == 1  # one recorder process: the single-file rules of old
    if only and problems:
        raise ValueError(problems[0])
    warnings.extend(f"audio: {p}" for p in problems)
    column = _sync_column(manifest)
    if files and column is not None and not 0 <= column < files[0].channels:
        warnings.append(f"sync column {column} is not among the {files[0].channels} channels of {AUDIO_FILE}")
        column = None
    ltc_column, ltc_rate = _ltc_column(manifest), _ltc_rate(manifest)
    if files and ltc_column is not None and not 0 <= ltc_column < files[0].channels:
        warnings.append(f"LTC column {ltc_column} is not among the {files[0].channels} channels of {AUDIO_FILE}")
        ltc_column = None
    parts_first, parts_frames, parts_host, parts_overflow, parts_delay = [], [], [], [], []
    n_blocks = n_overflows = block_frames = 0
    for k, directory in enumerate(with_blocks):
        rel = directory.relative_to(take_dir).as_posix()
        blocks = read_block_log(directory / BLOCK_LOG)
        if len(blocks) == 0:
            if only:
                raise ValueError("the audio block log is empty")
            warnings.append(f"{rel}/{BLOCK_LOG} is empty")
            continue
        file = by_dir.get(directory)
        if file is None and not only:
            # Positions index the files: blocks whose samples are in no file have none.
            warnings.append(f"{rel}/{AUDIO_FILE} is missing or left out: its {len(blocks)} blocks are not mapped")
            continue
        overflow = (blocks["status"] & INPUT_OVERFLOW) != 0
        n_blocks += len(blocks)
        n_overflows += int(np.count_nonzero(overflow))
        block_frames += int(blocks["frames"].sum())
        if file is not None and file.frames != int(blocks["frames"].sum()):
            name = AUDIO_FILE if directory == audio else f"{rel}/{AUDIO_FILE}"
            warnings.append(f"{name} holds {file.frames} frames, the block log {int(blocks['frames'].sum())}")
        # The file's frame i is stream sample first_recorded_sample + i; each process's stream counts from its own origin.
        origin = int(blocks["first_sample"][0])
        damage = _block_log_damage(directory / BLOCK_LOG)
        if any(not r.at_end for r in damage):  # a torn tail alone is recover's (and verify's) to report
            lost_head = any(r.valid_before == 0 for r in damage)
            lost_tail = any(r.at_end for r in damage)
            note = f"{rel}/{BLOCK_LOG}: {len(damage)} damaged region(s) skipped (their blocks' timing is lost, not their samples)"
            if lost_head and file is not None and not lost_tail:
                # The first record is gone: counting from the next one would shift every position by the lost
                # blocks' frames. The file ends where the last block ends, so count back from there.
                origin = int(blocks["first_sample"][-1]) + int(blocks["frames"][-1]) - file.frames
                note += "; the first block's record is among them: positions counted back from the last block"
            elif lost_head:
                note += "; the first block's record is among them and the file's end cannot place it: positions may be off"
            warnings.append(f"audio: {note}")
        first = blocks["first_sample"].astype(np.int64) - origin
        if file is not None:
            first += file.first_position
        if parts_first:
            # A new recorder process: samples were lost here, how many the pulse train says (like an overflow).
            overflow = overflow.copy()
            overflow[0] = True
        parts_first.append(first)
        parts_frames.append(blocks["frames"].astype(np.int64))
        parts_host.append(blocks["recv_ns"].astype(np.int64))
        parts_delay.append(_callback_delay_ns(blocks, int(file.sample_rate if file is not None else sample_rate_hint(manifest))))
        parts_overflow.append(overflow)
    if not parts_first:
        raise ValueError("the audio block log is empty")
    summary: dict = {"blocks": n_blocks, "overflows": n_overflows, "block_frames": block_frames}
    sample_rate = (manifest.get("rates") or {}).get("sample_rate")
    edges = None
    if files:
        sample_rate = files[0].sample_rate
        total = files[-1].stop_position
        summary.update(sample_rate=sample_rate, channels=files[0].channels, frames=total, seconds=total / sample_rate)
        if column is not None:
            if edges_job is not None and edges_job[0] == _edges_key(files, column):
                edges = edges_job[1].result()
            else:
                edges = _all_sync_edges(files, column)
            summary["sync_edges"] = int(len(edges))
    else:
        warnings.append(f"audio/{AUDIO_FILE} is missing: sync edges unavailable")
    if column is None:
        summary["sync_edges"] = None
    ltc = None
    if files and ltc_column is not None:
        try:
            if ltc_job is not None and ltc_job[0] == (_edges_key(files, ltc_column), ltc_rate):
                ltc = ltc_job[1].result()
            else:
                ltc = _all_ltc_frames(files, ltc_column, ltc_rate)
        except Exception as exc:  # libltc missing, or LTC at two rates: the take keeps its other evidence
            warnings.append(f"LTC on column {ltc_column}: {type(exc).__name__}: {exc}")
        else:
            if not len(ltc):
                warnings.append(f"LTC column {ltc_column} holds no LTC frames")
            elif ltc.jumps:
                warnings.append(f"LTC: {ltc.jumps} of {len(ltc)} frames do not follow their predecessor")
    summary["ltc_frames"] = None if ltc is None else int(len(ltc))
    summary["files"] = [{"path": f.relative_path, "first_position": f.first_position, "frames": f.frames} for f in files]
    if not sample_rate:
        raise ValueError("the audio sample rate is unknown (no input.rf64, no rates.sample_rate)")
    a = AudioLog(int(sample_rate), np.concatenate(parts_first), np.concatenate(parts_frames), np.concatenate(parts_host),
                 np.concatenate(parts_overflow), edges, ltc=ltc, block_delay_ns=np.concatenate(parts_delay))  # fmt: skip
    return a, summary


def _block_log_damage(path: Path) -> list:
    """The regions of an audio block log that do not read back (:func:`rig.store.records.scan_damage`)."""
    try:
        return list(scan_damage(path).regions)
    except (RecordFileError, OSError):
        return []  # read_block_log says what is wrong with it


def sample_rate_hint(manifest: dict) -> int:
    return int((manifest.get("rates") or {}).get("sample_rate") or 48_000)


def _callback_delay_ns(blocks: np.ndarray, sample_rate: int) -> np.ndarray:
    """Per block, ns from its last sample's capture to its callback, from PortAudio's times; 0 where they make no sense.

    ``currentTime − inputBufferAdcTime`` is how long before the callback the block's first
    sample was captured (both on the stream's clock); less the block's own length, the
    delay after its last. Host APIs that leave the times at 0, or report them on clocks
    that do not agree, give nothing usable: those blocks keep their callback time.
    """
    delay = (blocks["current_time"].astype(np.float64) - blocks["adc_time"].astype(np.float64)) - blocks["frames"] / sample_rate
    usable = np.isfinite(delay) & (blocks["adc_time"] != 0) & (delay > -1e-3) & (delay < 1.0)
    if usable.mean() < 0.9:  # not a clock this host API keeps: the callback times alone
        return np.zeros(len(blocks))
    return np.where(usable, np.maximum(delay, 0.0) * 1e9, 0.0)


def sync_summary(sm) -> dict:
    """The manifest's ``sync`` entry: method, verdict and its bound, frames mapped, gaps, warnings."""
    audio_gaps = [g for g in sm.gaps if g.get("stream") == "audio"]
    sized = [g["missing_samples"] for g in audio_gaps if g.get("missing_samples") is not None]
    return {
        "method": sm.method, "verdict": sm.verdict, "bound_s": sm.bound_s, "frames": int(len(sm.frame_number)),
        "mapped_frames": int(np.count_nonzero(np.isfinite(sm.audio_sample))),
        "audio_gaps": len(audio_gaps), "samples_lost": float(sum(sized)) if len(sized) == len(audio_gaps) else None,
        "mocap_gaps": sum(1 for g in sm.gaps if g.get("stream") == "mocap"),
        "frames_lost": int(sum(g.get("missing_frames", 0) for g in sm.gaps if g.get("stream") == "mocap")),
        "unmapped": dict(sm.stats.get("unmapped") or {}), "audio_delay_s": sm.stats.get("audio_delay_s"),
        "box_delay_s": sm.stats.get("box_delay_s"),
        "warnings": list(sm.warnings),
    }  # fmt: skip


def _rel(segment: Path) -> str:
    """``mocap`` or ``mocap/segment-1``: a segment directory as the manifest names it."""
    return f"{segment.parent.name}/{segment.name}" if segment.name.startswith(SEGMENT_PREFIX) else segment.name


def _pulse_log(segment_paths: list[Path], warnings: list[str]) -> PulseLog | None:
    """The pulse events of every pulse segment, concatenated (the box's index runs on across our reader's restarts)."""
    from rig.pulse.log import PulseLogError, read_pulse_log

    events = []
    for d in segment_paths:
        try:
            events.append(read_pulse_log(d / PULSE_EVENTS))
        except (RecordFileError, PulseLogError) as exc:
            if len(segment_paths) == 1:
                raise
            warnings.append(f"pulse: {_rel(d)}/{PULSE_EVENTS} is unreadable, its pulses are left out: {exc}")
    events = np.concatenate(events) if events else np.zeros(0)
    if len(events) == 0:
        return None
    return PulseLog(events["index"].astype(np.int64), events["box_us"].astype(np.int64), events["host_ns"].astype(np.int64))


def _segments_of(take_dir: Path, role: str, filename: str) -> list[Path]:
    """A role's segment directories that hold ``filename``, in take order."""
    return [d for d in segment_dirs(take_dir / role) if (d / filename).exists()]


def finalize(take_dir: str | os.PathLike[str]) -> dict:
    """Decode the motion, compute the sync map, checksum every file; state "ready" (or stays "recovered").

    A pure, re-runnable function of what is on disk. Every recorder segment of every role is
    read, in order (module docstring, "Recorder segments"). A part that fails (no audio, no
    mocap, a corrupt file, a restarted recorder) becomes a warning in the manifest and the
    journal; nothing is deleted. Returns the manifest as written.
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    warnings: list[str] = list(manifest.pop("recovery_warnings", None) or [])  # what recover --force found changed
    if manifest["state"] == "recording":
        warnings.append("finalized without a stop (state was 'recording')")
    mocap_dir = take_dir / "mocap"
    # Every recorder segment of every role (a crashed recorder continues in <role>/segment-N/).
    segments: dict[str, list[str]] = {}
    for role, main in (("mocap", PACKETS), (AUDIO_DIR, BLOCK_LOG), ("pulse", PULSE_EVENTS)):
        dirs = segment_dirs(take_dir / role)
        segments[role] = [d.relative_to(take_dir).as_posix() for d in dirs]
        if len(dirs) > 1:
            warnings.append(f"{role}: recorder restarted {len(dirs) - 1} time(s): {len(dirs)} segments")
            for d in dirs[1:]:
                if not (d / main).exists():
                    warnings.append(f"{role}: {d.relative_to(take_dir).as_posix()} has no {main}")
    found = {"mocap": _segments_of(take_dir, "mocap", PACKETS), "pulse": _segments_of(take_dir, "pulse", PULSE_EVENTS)}
    for segment in found["mocap"]:  # a lost stream.json: the motion decodes all the same, the take says from what
        note = read_stream_info(segment).note
        if note is not None:
            warnings.append(f"mocap: {_rel(segment)}/{note}")

    # The other core: checksums of the recorders' files and the sync channel's edges, while the
    # motion decodes here (hashlib and numpy release the GIL). Each result is used only if it
    # still describes the file on disk when it is needed, so the outcome is the serial one.
    pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="finalize")
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="finalize-motion")
    scan = None
    try:
        edges_job = _prefetch_sync_edges(pool, take_dir, manifest)
        ltc_job = _prefetch_ltc(pool, take_dir, manifest)
        written = {f"mocap/{MOTION}", "sync.npz", "sync.json", EVENTS}  # finalize rewrites these: hashed once written
        hashes = _prefetch_checksums(pool, take_dir, [r for r in _data_files(take_dir) if r not in written])
        if found["mocap"]:
            try:
                scan = scan_mocap(mocap_dir, found["mocap"])
            except Exception as exc:  # the per-part paths below report it as before
                log.debug("%s: one-pass mocap read failed (%s); reading part by part", take_dir, exc)
        return _finalize(take_dir, manifest, warnings, segments, found, scan, edges_job, hashes, pool, writer, ltc_job=ltc_job)
    finally:
        writer.shutdown(wait=True)
        if scan is not None:
            scan.close()
        pool.shutdown(wait=True, cancel_futures=True)


def _scanned_damage(take_dir: Path, rel: str, scan: MocapScan | None) -> DamageScan:
    """:func:`rig.store.records.scan_damage` of a take's record file; a packets.rec the mocap scan read is not read again."""
    path = take_dir / rel
    for seg in scan.segments if scan is not None else ():
        if seg.path / PACKETS == path and seg.scan is not None and seg.packets_stat == _stat_key(path):
            return seg.scan.damage()
    return scan_damage(path)


def _inputs(manifest: dict, mocap_log: MocapLog, audio_log: AudioLog, pulses: PulseLog | None) -> SyncInputs:
    rates = manifest.get("rates") or {}
    delay, box = rates.get("audio_delay_ms"), rates.get("box_delay_ms")
    return SyncInputs(mocap_log, audio_log, pulses, pulse_divider=int(rates.get("pulse_divider", 1)),
                      audio_delay_s=None if delay is None else float(delay) / 1e3,
                      box_delay_s=None if box is None else float(box) / 1e3)  # fmt: skip


def sync_inputs(take_dir: str | os.PathLike[str]) -> SyncInputs:
    """What the take's recorders logged, as :func:`rig.take.sync.compute_sync_map` takes it (re-computing a map).

    ::

        inputs = sync_inputs(take)
        inputs.pulses = None                      # e.g. the map without the pulse box
        sm = compute_sync_map(inputs)
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    warnings: list[str] = []
    mocap_log, _ = _mocap_log(_segments_of(take_dir, "mocap", PACKETS), manifest, warnings)
    audio_log, _ = _audio_log(take_dir, manifest, warnings)
    found = _segments_of(take_dir, "pulse", PULSE_EVENTS)
    pulses = _pulse_log(found, warnings) if found else None
    for w in warnings:
        log.info("%s: %s", take_dir, w)
    return _inputs(manifest, mocap_log, audio_log, pulses)


def _finalize(take_dir: Path, manifest: dict, warnings: list[str], segments: dict, found: dict, scan: MocapScan | None,
              edges_job, hashes: dict, pool: ThreadPoolExecutor, writer: ThreadPoolExecutor, ltc_job=None) -> dict:  # fmt: skip
    mocap_dir = take_dir / "mocap"
    motion = None
    motion_written = None  # (future path, index in warnings, summary) while motion.npz is being written
    if found["mocap"]:
        try:
            if scan is not None:  # the arrays here; the file written by another thread while the sync map is made
                future, summary = start_finalize_motion(mocap_dir, scan, writer)
                motion_written = future, len(warnings), summary
            else:
                with np.load(finalize_motion(mocap_dir, segments=found["mocap"])) as mz:
                    names = [str(n) for n in mz["performers"]]
                    motion = {"performers": names, "frames": {n: int(len(mz[f"{n}/frame_number"])) for n in names},
                              "malformed": int(mz["malformed"])}  # fmt: skip
        except Exception as exc:
            warnings.append(f"motion: {type(exc).__name__}: {exc}")
    else:
        warnings.append("mocap: no mocap/packets.rec")

    mocap_log = mocap_summary = None
    if found["mocap"]:
        try:
            mocap_log, mocap_summary = _mocap_log(found["mocap"], manifest, warnings, scan=scan)
        except Exception as exc:
            warnings.append(f"mocap log: {type(exc).__name__}: {exc}")

    audio_log = audio_summary = None
    if _segments_of(take_dir, AUDIO_DIR, BLOCK_LOG):
        try:
            audio_log, audio_summary = _audio_log(take_dir, manifest, warnings, edges_job=edges_job, ltc_job=ltc_job)
        except Exception as exc:
            warnings.append(f"audio: {type(exc).__name__}: {exc}")
    else:
        warnings.append("audio: no audio/blocks.rec")

    pulses = None
    if found["pulse"]:
        try:
            pulses = _pulse_log(found["pulse"], warnings)
        except Exception as exc:
            warnings.append(f"pulse: {type(exc).__name__}: {exc}")

    sync = None
    if mocap_log is not None and audio_log is not None:
        try:
            sm = compute_sync_map(_inputs(manifest, mocap_log, audio_log, pulses))
            sm.save(take_dir)
            sync = sync_summary(sm)
        except Exception as exc:
            warnings.append(f"sync map: {type(exc).__name__}: {exc}")
    else:
        warnings.append("sync map: not computed (needs both mocap and audio)")

    if motion_written is not None:
        future, at, summary = motion_written
        try:
            _, key, digest = future.result()
            hashes[f"mocap/{MOTION}"] = (key, digest)  # hashed as it was written
            motion = summary
        except Exception as exc:  # in the place the warning had when finalize_motion ran first
            warnings.insert(at, f"motion: {type(exc).__name__}: {exc}")

    warnings.extend(device_fault_warnings(read_events(take_dir, EVENTS)))
    for w in warnings:
        log.warning("%s: %s", take_dir, w)
    _append_event(take_dir, "finalize", warnings=warnings, verdict=sync["verdict"] if sync else None)
    rels = _data_files(take_dir)
    hashes.update(_prefetch_checksums(pool, take_dir, [r for r in rels if r not in hashes]))
    files = {}
    for rel in rels:
        path = take_dir / rel
        files[rel] = {"size": path.stat().st_size, "sha256": _checksum(path, hashes.get(rel))}
        if rel.endswith(".rec"):  # what verify localizes later damage with (each record has its own CRC)
            try:
                files[rel].update(_record_entry(_scanned_damage(take_dir, rel, scan), (manifest.get("files") or {}).get(rel)))
            except (RecordFileError, OSError) as exc:  # an unreadable header: verify says so, nothing to count
                log.warning("%s: %s: %s", take_dir, rel, exc)
    manifest.update(
        state="recovered" if manifest["state"] == "recovered" else "ready", finalized_utc=_utc(time.time_ns()),
        files=files, motion=motion, mocap=mocap_summary, audio_summary=audio_summary, sync=sync, warnings=warnings,
        segments=segments,
    )  # fmt: skip
    _write_json_atomic(take_dir / MANIFEST, manifest)
    return manifest


# ---------------------------------------------------------------------------- verify


@dataclass
class VerifyReport:
    """What :func:`verify` found: ``status`` is ``"ok"``, ``"damaged"`` or ``"failed"``.

    * ``ok``: every listed file is as finalize saw it and every record reads back;
    * ``usable`` (``status == "damaged"`` when not ``ok``): no problem but ``damaged``
      records: bad records in record files that cost those records only (each record has
      its own CRC; the rest of the file checks out and the count the manifest kept at
      finalize is accounted for). The take is used as it is, with a warning;
    * otherwise ``problems`` says what failed: a missing or resized file, a checksum the
      record CRCs cannot explain (audio samples, motion.npz, sync files, JSON), a torn tail,
      an unreadable file header, a malformed take.json.

    ``damaged``: ``{file: [{"offset", "bytes", "records", "first_record", "record_offsets", "since"}, ...]}``,
    one entry a damaged region: its byte offset and length, how many records it held
    (``None``: at least one, the headers no longer say), the 0-based number of the first
    (``None`` when an earlier region's count is not known), their byte offsets when known,
    and ``since``: ``"at finalize"`` (finalize already read around it) or ``"after finalize"``.
    """

    ok: bool
    problems: list[str] = field(default_factory=list)
    checked: int = 0  # files checked against the manifest
    damaged: dict[str, list[dict]] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return self.ok

    @property
    def usable(self) -> bool:
        """No problem: intact, or damaged in whole records only."""
        return not self.problems

    @property
    def status(self) -> str:
        return "ok" if self.ok else "damaged" if self.usable else "failed"

    @property
    def damaged_records(self) -> int:
        """Records lost to damage (a region whose count is unknown counts as one: at least that many)."""
        return sum(r["records"] or 1 for regions in self.damaged.values() for r in regions)

    def damage_lines(self) -> list[str]:
        """One line a damaged region: ``"mocap/packets.rec: record 93 at byte 991234 (10748 bytes) damaged after finalize"``."""
        out = []
        for rel, regions in self.damaged.items():
            for r in regions:
                n = r["records"]
                what = (f"record {r['first_record']}" if n == 1 and r["first_record"] is not None else
                        f"records {r['first_record']}-{r['first_record'] + n - 1}" if n and r["first_record"] is not None else
                        f"{n} records" if n else "at least 1 record")  # fmt: skip
                out.append(f"{rel}: {what} at byte {r['offset']} ({r['bytes']} bytes) damaged {r['since']}")
        return out

    def summary(self) -> str:
        """``"ok"``, ``"usable: 1 damaged record in 1 file (mocap/packets.rec)"`` or ``"failed: N problem(s)"``."""
        if self.ok:
            return f"ok: {self.checked} files as finalized"
        if self.usable:
            n = self.damaged_records
            return f"usable: {n} damaged record{'s' if n != 1 else ''} in {len(self.damaged)} file(s) ({', '.join(self.damaged)})"
        return f"failed: {len(self.problems)} problem(s)"

    def __str__(self) -> str:
        return "\n".join([self.summary()] + [f"  damaged: {line}" for line in self.damage_lines()]
                         + [f"  problem: {p}" for p in self.problems])  # fmt: skip


_SHA256_HEX = frozenset("0123456789abcdef")


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _entry_problem(take_dir: Path, rel: Any, entry: Any) -> str | None:
    """What is wrong with one ``files`` entry of a manifest (a crafted one must not reach outside the take), or None."""
    where = f"{MANIFEST}: files[{rel!r}]"
    bad = _path_problem(rel)
    if bad is not None:
        return f"{where}: {bad}"
    if rel == MANIFEST:
        return f"{where}: the manifest cannot list itself"
    if not isinstance(entry, dict):
        return f"{where}: not an object"
    if not _is_count(entry.get("size")):
        return f"{where}: size {entry.get('size')!r} is not a byte count"
    sha = entry.get("sha256")
    if not isinstance(sha, str) or len(sha) != 64 or not set(sha) <= _SHA256_HEX:
        return f"{where}: sha256 {sha!r} is not 64 lowercase hex digits"
    if "records" in entry and not _is_count(entry["records"]):
        return f"{where}: records {entry['records']!r} is not a count"
    regions = entry.get("bad_regions", [])
    if not isinstance(regions, list) or not all(isinstance(r, list) and len(r) in (2, 3) and _is_count(r[0]) and _is_count(r[1])
                                                and (len(r) == 2 or r[2] is None or _is_count(r[2])) for r in regions):  # fmt: skip
        return f"{where}: bad_regions {regions!r} is not a list of [offset, length, records or null]"
    try:  # a symlink (or a crafted path) that leads out of the take
        (take_dir / rel).resolve().relative_to(take_dir.resolve())
    except ValueError:
        return f"{where}: leads outside the take directory"
    except OSError as exc:
        return f"{where}: {exc}"
    return None


def _known_regions(entry: Any) -> dict[tuple[int, int], int | None]:
    """A manifest entry's ``bad_regions`` as ``{(offset, length): records}`` (0: a torn tail; None: not known)."""
    regions = entry.get("bad_regions") if isinstance(entry, dict) else None
    return {(r[0], r[1]): (r[2] if len(r) > 2 else None) for r in regions or [] if isinstance(r, list) and len(r) >= 2}


def _record_entry(scan: DamageScan, before: Any = None) -> dict:
    """The manifest's extra fields for a record file at finalize: what verify localizes damage with later.

    ``records``: the valid records; ``bad_regions``: ``[[offset, length, records], ...]`` of
    what did not read back (finalize read around it), ``records`` being how many records a
    region held (``null``: not known) and ``0`` for a torn tail (a region at the end, which at a
    first finalize is what a writer that died leaves). ``before``: the file's entry in the
    manifest a re-finalize replaces: at the same size its count tells that a region at the end
    held complete records (damage, not a torn tail), and how many a region with unreadable
    headers held, when it is the only such region new since then.
    """
    out: dict[str, Any] = {"records": scan.valid_records}
    if not scan.regions:
        return out
    old = before if isinstance(before, dict) and _is_count(before.get("records")) and before.get("size") == scan.size else None
    known = _known_regions(old)
    counts = {r.offset: known.get((r.offset, r.length), r.records) for r in scan.regions}
    new = [r for r in scan.regions if (r.offset, r.length) not in known]
    if old is None:
        for r in new:
            if r.at_end:
                counts[r.offset] = 0
    else:
        untold = [r for r in new if r.records is None]
        rest = old["records"] - scan.valid_records - sum(r.records for r in new if r.records is not None)
        if len(untold) == 1 and rest >= 1:
            counts[untold[0].offset] = rest
    out["bad_regions"] = [[r.offset, r.length, counts[r.offset]] for r in scan.regions]
    return out


def _regions_as_damage(regions: list, counts: dict[int, int | None], since: dict[int, str]) -> list[dict]:
    """Damage entries for ``regions`` (by offset: how many records each held, since when), numbered in order."""
    out: list[dict] = []
    lost_before: int | None = 0
    for r in regions:
        n = counts.get(r.offset, r.records)
        out.append({"offset": r.offset, "bytes": r.length, "records": n,
                    "first_record": None if lost_before is None else r.valid_before + lost_before,
                    "record_offsets": list(r.record_offsets) if n is not None and n == r.records else [],
                    "since": since[r.offset]})  # fmt: skip
        lost_before = None if lost_before is None or n is None else lost_before + n
    return out


def _check_records(take_dir: Path, rel: str, entry: dict, same_bytes: bool) -> tuple[list[dict], list[str]]:
    """A listed record file with a record count: (its damage, its problems).

    ``same_bytes``: its sha256 matches the manifest, so it is as finalize saw it (any bad region
    was there then). Otherwise, at an unchanged size, the damage is confined to whole records
    when every other record checks out and the regions that no longer read back account for
    exactly the records lost since finalize (count from the manifest); a region whose headers
    no longer say how many records it held takes up the difference, if it is the only one.
    A torn tail finalize saw stays a problem (recover is for it).
    """
    path = take_dir / rel
    try:
        scan = scan_damage(path)
    except (RecordFileError, OSError) as exc:
        return [], [f"{rel}: unreadable: {exc}"]
    known = _known_regions(entry)
    expected = entry["records"]
    problems: list[str] = []
    torn = [r for r in scan.regions if r.at_end and known.get((r.offset, r.length), -1) == 0]
    for r in torn:  # a writer that died before finalize: what recover is for
        problems.append(f"{rel}: torn tail at byte {r.offset} (run recover)")
    regions = [r for r in scan.regions if r not in torn]
    since = {r.offset: "at finalize" if (r.offset, r.length) in known else "after finalize" for r in regions}
    new = [r for r in regions if (r.offset, r.length) not in known]
    counts = {r.offset: known.get((r.offset, r.length), r.records) for r in regions}
    if same_bytes:
        if new or scan.valid_records != expected:
            problems.append(f"{rel}: {scan.valid_records} records read back, {MANIFEST} says {expected}")
    else:
        lost = expected - scan.valid_records
        told = sum(r.records for r in new if r.records is not None)
        untold = [r for r in new if r.records is None]
        confined = bool(new) and lost > 0 and (told == lost if not untold else lost - told >= len(untold))
        if not confined:
            why = f"{scan.valid_records} of {expected} records check out, {len(new)} new bad region(s)"
            return [], [*problems, f"{rel}: sha256 mismatch not confined to whole records ({why})"]
        if len(untold) == 1:
            counts[untold[0].offset] = lost - told
    return _regions_as_damage(regions, counts, since), problems


def verify(take_dir: str | os.PathLike[str]) -> VerifyReport:
    """Check a finalized take: take.json itself, every listed file with its size and sha256, record files readable.

    A record file whose checksum no longer matches at its finalized size is scanned record by
    record: damage confined to whole records is reported in ``damaged`` (the take stays
    usable), anything else is a problem; see :class:`VerifyReport`. Manifests written before
    finalize kept record counts are checked as before (any difference is a problem). Never
    raises for what is on disk: a missing or malformed take.json is a problem too.
    """
    take_dir = Path(take_dir)
    problems: list[str] = []
    try:
        manifest = read_manifest(take_dir)
    except TakeError as exc:
        return VerifyReport(False, [str(exc)])
    files = manifest.get("files")
    if files is None:
        return VerifyReport(False, [f"{MANIFEST}: no file list (state {manifest['state']!r}: not finalized)"])
    if not isinstance(files, dict):
        return VerifyReport(False, [f"{MANIFEST}: files is a JSON {type(files).__name__}, not an object"])
    damaged: dict[str, list[dict]] = {}
    counted: set[str] = set()  # record files checked with the counts finalize kept
    for rel, entry in files.items():
        bad = _entry_problem(take_dir, rel, entry)
        if bad is not None:
            problems.append(bad)
            continue
        path = take_dir / rel
        if not path.is_file():
            problems.append(f"{rel}: missing")
            continue
        size = path.stat().st_size
        if rel == EVENTS:  # an append-only journal: the listed prefix must be unchanged
            if size < entry["size"] or _sha256(path, entry["size"]) != entry["sha256"]:
                problems.append(f"{rel}: changed (its first {entry['size']} bytes differ from the manifest)")
            continue
        if size != entry["size"]:
            problems.append(f"{rel}: size {size}, manifest says {entry['size']}")
            continue
        same = _sha256(path) == entry["sha256"]
        if rel.endswith(".rec") and "records" in entry:
            counted.add(rel)
            regions, found = _check_records(take_dir, rel, entry, same)
            problems += found
            if regions:
                damaged[rel] = regions
        elif not same:
            problems.append(f"{rel}: sha256 mismatch")
    for rel in _data_files(take_dir):
        if rel not in files:
            problems.append(f"{rel}: not in the manifest")
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        if rel in counted:
            continue
        try:
            with RecordReader(path) as reader:
                for _ in reader:
                    pass
                if reader.truncated_at is not None:
                    problems.append(f"{rel}: torn tail at byte {reader.truncated_at} (run recover)")
        except (RecordFileError, OSError) as exc:
            problems.append(f"{rel}: unreadable: {exc}")
    for directory in segment_dirs(take_dir / AUDIO_DIR):
        rf64 = directory / AUDIO_FILE
        if rf64.exists():
            import soundfile as sf

            try:
                sf.info(rf64)
            except Exception as exc:
                problems.append(f"{rf64.relative_to(take_dir).as_posix()}: unreadable: {exc}")
    for rel, regions in damaged.items():
        for line in VerifyReport(False, damaged={rel: regions}).damage_lines():
            log.warning("%s: %s", take_dir, line)
    return VerifyReport(not problems and not damaged, problems, len(files), damaged)


# ---------------------------------------------------------------------------- recover


#: States of a take that did not finish: recover is for these.
UNFINISHED = ("recording", "stopped", "failed")


def recover(take_dir: str | os.PathLike[str], *, force: bool = False) -> dict:
    """After ``kill -9`` or power loss: cut torn tails (keeping every complete record), check the audio, finalize.

    The take is marked "recovered" with what was dropped (manifest ``recovery`` and the journal).
    A record file corrupt in the middle is left as it is (finalize reads around the damage), and
    so is one of a finished take that finalize counted whole at its present size: a bad region
    at its end is then damage to complete records, not a torn tail.

    Only a take that did not finish (:data:`UNFINISHED`) is recovered: a finished one has its
    files' hashes in the manifest, and finalizing it again would make whatever changed since
    look intact. :class:`TakeError` says so; ``force=True`` re-finalizes it anyway and keeps
    every mismatch against the old hashes (``recovery.mismatches`` and the take's warnings).
    """
    take_dir = Path(take_dir)
    manifest = read_manifest(take_dir)
    mismatches: list[str] = []
    if manifest["state"] not in UNFINISHED:
        if not force:
            raise TakeError(f"{take_dir}: the take finished ({manifest['state']}): recover is for takes that did not finish; "
                            "`rig take verify` checks this one (recover --force re-finalizes it and reports every file that "
                            "changed since)")  # fmt: skip
        report = verify(take_dir)
        mismatches = report.problems + [f"damaged: {line}" for line in report.damage_lines()]
    records: dict[str, dict] = {}
    problems: list[str] = []
    finished = manifest["state"] not in UNFINISHED
    listed = manifest.get("files") if finished and isinstance(manifest.get("files"), dict) else {}
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        entry = listed.get(rel)
        try:
            if _finalized_whole(path, entry):
                # Finalize saw this file whole at this size: a bad region at its end is damage to complete records
                # (kept, like any other bad record), not a torn tail to cut.
                scanned = scan_damage(path)
                records[rel] = {"records_kept": scanned.valid_records, "bytes_dropped": 0, "original_size": scanned.size}
                continue
            report = recover_records(path)
            records[rel] = {"records_kept": report.complete_records, "bytes_dropped": report.bytes_dropped,
                            "original_size": report.original_size}  # fmt: skip
        except (RecordFileError, OSError) as exc:
            records[rel] = {"error": str(exc)}
            problems.append(f"{rel}: {exc}")
    audio_files: dict[str, dict] = {}
    for directory in segment_dirs(take_dir / AUDIO_DIR):
        rf64 = directory / AUDIO_FILE
        if not rf64.exists():
            continue
        import soundfile as sf

        rel = rf64.relative_to(take_dir).as_posix()
        try:
            with sf.SoundFile(rf64) as f:
                f.seek(max(0, f.frames - 1))
                f.read(1)
                audio_files[rel] = {"frames": f.frames, "samplerate": f.samplerate, "channels": f.channels, "readable": True}
        except Exception as exc:
            audio_files[rel] = {"readable": False, "error": str(exc)}
            problems.append(f"{rel}: {exc}")
    audio = audio_files.get(f"{AUDIO_DIR}/{AUDIO_FILE}")  # segment 0, as before segments existed
    manifest["recovery"] = {"at_utc": _utc(time.time_ns()), "previous_state": manifest["state"], "records": records,
                            "audio": audio, "audio_files": audio_files, "problems": problems, "mismatches": mismatches}  # fmt: skip
    if mismatches:  # kept in the take's own warnings too: finalize re-hashes, this is what the old hashes said
        manifest["recovery_warnings"] = [f"re-finalized after it had finished; then: {m}" for m in mismatches]
    manifest["state"] = "recovered"
    _write_json_atomic(take_dir / MANIFEST, manifest)
    dropped = {rel: r["bytes_dropped"] for rel, r in records.items() if r.get("bytes_dropped")}
    _append_event(take_dir, "recovered", bytes_dropped=dropped, problems=problems)
    return finalize(take_dir)


def _finalized_whole(path: Path, entry: Any) -> bool:
    """Whether a manifest entry says finalize counted this record file's records at its present size, with no torn tail."""
    if not isinstance(entry, dict) or not _is_count(entry.get("records")) or entry.get("size") != path.stat().st_size:
        return False
    return not any(count == 0 for count in _known_regions(entry).values())


# ---------------------------------------------------------------------------- info


def info(take_dir: str | os.PathLike[str]) -> dict:
    """A summary: ids, state, duration, frames, audio seconds, sync verdict, warnings."""
    take_dir = Path(take_dir)
    m = read_manifest(take_dir)
    duration = None
    if m.get("stopped_host_ns") and m.get("started_host_ns"):
        duration = (m["stopped_host_ns"] - m["started_host_ns"]) / 1e9
    audio = m.get("audio_summary") or {}
    mocap = m.get("mocap") or {}
    sync = m.get("sync") or {}
    files = m.get("files") if isinstance(m.get("files"), dict) else {}
    return {
        "path": str(take_dir), "session": m.get("session"), "take": m.get("take"), "state": m["state"],
        "participants": m.get("participants", []), "protocol_step": m.get("protocol_step"),
        "started_utc": m.get("started_utc"), "stopped_utc": m.get("stopped_utc"), "duration_s": duration,
        "frames": mocap.get("frames"), "fps": mocap.get("fps"), "audio_seconds": audio.get("seconds"),
        "sync_method": sync.get("method"), "verdict": sync.get("verdict"), "bound_s": sync.get("bound_s"),
        "mapped_frames": sync.get("mapped_frames"), "audio_gaps": sync.get("audio_gaps"), "samples_lost": sync.get("samples_lost"),
        "files": len(files), "bytes": sum(f["size"] for f in files.values() if isinstance(f, dict) and _is_count(f.get("size"))),
        "damaged_records": _damaged_records(take_dir, files),
        "warnings": list(m.get("warnings") or []) + [f"sync: {w}" for w in sync.get("warnings") or []],
        "recovered": m.get("recovery") is not None,
        "recorder_restarts": {role: len(dirs) - 1 for role, dirs in (m.get("segments") or {}).items() if dirs},
    }  # fmt: skip


def _damaged_records(take_dir: Path, files: dict) -> dict[str, int]:
    """``{record file: records that do not read back}`` (a CRC pass over the record files, no sha256: that is verify).

    Counted against the manifest's record count where finalize kept one (a region whose
    headers are unreadable counts as the records it costs); otherwise the bad regions found.
    """
    out: dict[str, int] = {}
    for path in sorted(take_dir.rglob("*.rec")):
        rel = path.relative_to(take_dir).as_posix()
        entry = files.get(rel) if isinstance(files.get(rel), dict) else {}
        try:
            scan = scan_damage(path)
        except (RecordFileError, OSError):
            continue  # unreadable: verify says so
        expected = entry.get("records")
        mid = [r for r in scan.regions if not r.at_end]  # a region at the end without a count to hold it to: a torn tail
        if _is_count(expected):  # lost since finalize, and what finalize already read around (but a torn tail)
            known = _known_regions(entry)
            n = max(0, expected - scan.valid_records) + sum(known[k] or r.records or 1 for r in scan.regions
                                                            if known.get(k := (r.offset, r.length), 0) != 0)  # fmt: skip
        else:
            n = sum(r.records or 1 for r in mid)
        if n:
            out[rel] = n
    return out
