"""A take's manifest (``take.json``): a typed view over the JSON object, its rules, load and save.

``take.json`` is the JSON object described in :mod:`rig.take.lifecycle`; :class:`Manifest`
is that object (a ``dict``, so it serializes and compares as one) with typed accessors that
hold the defaults in one place instead of in every reader::

    m = Manifest.load(take_dir)          # TakeError (naming take.json, key path, problem) if invalid
    m.state, m.session, m.take           # "ready", "S01", "T001"
    m.rates.sample_rate                  # int, or None when the take never said
    m.rates.pulse_divider                # 1 unless the take said otherwise
    m.sync_column                        # 0-based column of the sync channel, or None
    m.save(take_dir)                     # atomically (rig.store.atomic), after check()

Every reader holds the file to the rules its values are made with (:func:`check_manifest`):
at most 16 MiB and 32 levels deep, finite numbers only, no unknown top-level key, names by
:func:`rig.store.validate_name`, the cast's assets names and channels 1 to 256, rates in
rig.toml's ranges, every path relative and inside the take.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The ranges rig.toml's loader holds ``[rates]`` and audio channels to.
from rig.devices.limits import (
    MAX_AUDIO_CHANNEL,
    MAX_FPS,
    MAX_PULSE_DIVIDER,
    MAX_SAMPLE_RATE,
    MIN_SAMPLE_RATE,
)
from rig.devices.url import LTC_RATES
from rig.store import InvalidNameError, validate_name
from rig.store.atomic import write_json_atomic
from rig.store.layout import AUDIO_FILE, MANIFEST
from rig.store.textfile import read_text_file

from .errors import TakeError

__all__ = [
    "FORMAT",
    "MANIFEST_KEYS",
    "Manifest",
    "Rates",
    "STATES",
    "check_manifest",
    "check_take_fields",
    "is_count",
    "path_problem",
    "read_manifest",
    "validate_cast",
]

#: The manifest format this code writes and reads.
FORMAT = 1
#: A take's states, in lifecycle order (``failed``: finalize could not complete).
STATES = ("recording", "stopped", "ready", "recovered", "failed")


def read_manifest(take_dir: str | os.PathLike[str]) -> Manifest:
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
    return Manifest(manifest)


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
#: ``devices``: a rig has a few recorders; a URL is a host, a path and a few options.
MAX_DEVICES = 64
MAX_DEVICE_URL = 8192
#: A path in the manifest (a segment directory, an audio file, a listed file), at most (characters).
MAX_PATH = 4096
#: The top-level keys of a manifest (module docstring); any other is refused.
MANIFEST_KEYS = frozenset(
    {
        "format",
        "session",
        "take",
        "participants",
        "protocol_step",
        "devices",
        "rates",
        "audio",
        "state",
        "started_utc",
        "started_utc_ns",
        "started_host_ns",
        "stopped_utc",
        "stopped_utc_ns",
        "stopped_host_ns",
        "software",
        "cast",
        "finalized_utc",
        "files",
        "motion",
        "mocap",
        "audio_summary",
        "sync",
        "segments",
        "warnings",
        "recovery",
        "recovery_warnings",
    }
)
_RATES = ("fps", "sample_rate", "pulse_divider", "audio_delay_ms", "box_delay_ms")
_AUDIO_KEYS = ("sync_column", "ltc_column", "ltc_rate")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_count(value: Any) -> bool:
    """Whether ``value`` is a whole non-negative number (not a boolean)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _short(value: Any) -> str:
    text = repr(value)
    return (
        text
        if len(text) <= 80
        else f"{text[:60]}... ({type(value).__name__} of {len(value) if hasattr(value, '__len__') else '?'})"
    )


def path_problem(rel: Any) -> str | None:
    """Why ``rel`` is not a normalised relative path inside a take (POSIX separators), or None."""
    if not isinstance(rel, str) or not rel or "\\" in rel or "\0" in rel:
        return "not a relative path"
    if len(rel) > MAX_PATH:
        return f"a path of {len(rel)} characters (at most {MAX_PATH})"
    if rel.startswith("/") or (len(rel) > 1 and rel[1] == ":") or any(p in ("", ".", "..") for p in rel.split("/")):
        return "not a path inside the take (absolute, or with '', '.' or '..' parts)"
    return None


def _check_path(key: str, rel: Any) -> None:
    bad = path_problem(rel)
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
            raise ValueError(
                f"devices.{role}: {_short(url)} is not a device URL (text of at most {MAX_DEVICE_URL} characters)"
            )


def _check_rates(rates: Any) -> None:
    rates = _check_object("rates", rates)
    for key in rates:
        if key not in _RATES:
            raise ValueError(f"rates: unknown key {_short(key)} (the rates are {', '.join(_RATES)})")
    checks = {
        "fps": (1.0, MAX_FPS, "frames per second", False),
        "sample_rate": (MIN_SAMPLE_RATE, MAX_SAMPLE_RATE, "a sample rate in Hz", True),
        "pulse_divider": (1, MAX_PULSE_DIVIDER, "frames per pulse", True),
        "audio_delay_ms": (0.0, 100.0, "an audio delay in ms", False),
        "box_delay_ms": (-100.0, 100.0, "a box delay in ms", False),
    }
    for key, (low, high, what, integer) in checks.items():
        if rates.get(key) is not None:
            _check_range(f"rates.{key}", rates[key], low, high, what, integer=integer)


def _check_audio(audio: Any, channels: int | None = None, warnings: Any = ()) -> None:
    """``audio``: the sync and LTC columns are columns of the audio (of its ``channels`` when known), the LTC
    rate a rate.

    A column the audio file turned out not to have is kept in a finalized manifest when finalize
    said so in its warnings (it then used none): that is a take the rig made.
    """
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
            raise ValueError(
                f"audio.{key}: {column} is not a column of the take's audio (0 to {channels - 1}: {channels} channels)"
            )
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
        _check_range(
            "audio_summary.sample_rate", rate, MIN_SAMPLE_RATE, MAX_SAMPLE_RATE, "a sample rate in Hz", integer=True
        )
    files = summary.get("files", [])
    if not isinstance(files, list):
        raise ValueError(f"audio_summary.files: a JSON {type(files).__name__}, not a list")
    for i, entry in enumerate(files):
        key = f"audio_summary.files[{i}]"
        entry = _check_object(key, entry, optional=False)
        _check_path(f"{key}.path", entry.get("path"))
        for count in ("first_position", "frames"):
            if count in entry and not is_count(entry[count]):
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
        raise ValueError(
            f"unknown key {_short(unknown[0])}"
            + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
            + " (not a key a take manifest has)"
        )
    participants = manifest.get("participants") or []
    if not isinstance(participants, list) or len(participants) > MAX_PARTICIPANTS:
        raise ValueError(f"participants: a list of at most {MAX_PARTICIPANTS} participant names")
    validate_cast(_check_object("cast", manifest.get("cast")), participants)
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
            bad = path_problem(rel)
            if bad is not None:
                raise ValueError(f"files[{_short(rel)}]: {bad}")


def check_take_fields(*, protocol_step: Any = None, devices: Any = None, rates: Any = None, audio: Any = None) -> None:
    """The rules :func:`check_manifest` holds these fields to, for a take about to be created (ValueError)."""
    _check_protocol_step(protocol_step)
    _check_devices(devices)
    _check_rates(rates)
    _check_audio(audio)


def validate_cast(cast: dict, participants: list[str]) -> dict[str, dict]:
    """The cast (``{participant: {"asset": name, "channel": 1..256}}``) or :class:`ValueError` naming the key path.

    The rules a protocol's participants are held to (``sessions.protocol``): the asset is a name
    (it becomes part of exported file names), the channel a 1-based input of an audio interface.
    """
    out = {}
    for who, role in cast.items():
        if who not in participants:
            raise ValueError(
                f"cast: {_short(who)} is not one of the take's participants "
                f"({', '.join(map(str, participants)) or 'none'})"
            )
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


@dataclass(frozen=True)
class Rates:
    """The take's ``rates``: what the rig was set to (None where the take does not say)."""

    fps: float | None = None
    sample_rate: int | None = None
    pulse_divider: int = 1
    audio_delay_ms: float | None = None
    box_delay_ms: float | None = None

    @classmethod
    def of(cls, rates: Any) -> "Rates":
        rates = rates if isinstance(rates, dict) else {}

        def number(key: str, cast):
            value = rates.get(key)
            return None if value is None else cast(value)

        return cls(
            fps=number("fps", float),
            sample_rate=number("sample_rate", int),
            pulse_divider=int(rates.get("pulse_divider") or 1),
            audio_delay_ms=number("audio_delay_ms", float),
            box_delay_ms=number("box_delay_ms", float),
        )


class Manifest(dict):
    """``take.json`` as read or about to be written: the JSON object, with typed accessors.

    Construct from a dict (``Manifest(obj)``); :meth:`load` reads and checks a take's file,
    :meth:`save` checks and writes it atomically. Mutate it as a dict (finalize fills it in).
    """

    @classmethod
    def load(cls, take_dir: str | os.PathLike[str]) -> "Manifest":
        """The manifest of a take, or :class:`TakeError` saying why the path is not a take (:func:`read_manifest`)."""
        return read_manifest(take_dir)

    def save(self, take_dir: str | os.PathLike[str]) -> Path:
        """Write ``<take_dir>/take.json`` atomically (no NaN: ValueError); returns its path."""
        path = Path(take_dir) / MANIFEST
        write_json_atomic(path, dict(self))
        return path

    @property
    def session(self) -> str | None:
        return self.get("session")

    @property
    def take(self) -> str | None:
        return self.get("take")

    @property
    def state(self) -> str:
        return self["state"]

    @property
    def participants(self) -> list[str]:
        return list(self.get("participants") or [])

    @property
    def cast(self) -> dict[str, dict]:
        return dict(self.get("cast") or {})

    @property
    def devices(self) -> dict[str, str]:
        return dict(self.get("devices") or {})

    @property
    def rates(self) -> Rates:
        return Rates.of(self.get("rates"))

    @property
    def files(self) -> dict[str, dict]:
        files = self.get("files")
        return files if isinstance(files, dict) else {}

    @property
    def warnings(self) -> list[str]:
        return list(self.get("warnings") or [])

    @property
    def audio_summary(self) -> dict:
        return self.get("audio_summary") or {}

    @property
    def sample_rate(self) -> int | None:
        """The audio's sample rate: what finalize found in the files, else the rate the rig was set to."""
        found = self.audio_summary.get("sample_rate")
        return int(found) if found else self.rates.sample_rate

    @property
    def sync_column(self) -> int | None:
        """0-based column of input.rf64 carrying the genlock pulse: ``audio.sync_column``, else the URL's ``sync=``."""
        return _audio_field(self, "sync_column", int)

    @property
    def ltc_column(self) -> int | None:
        """0-based column of input.rf64 carrying LTC: the manifest's ``audio.ltc_column``, else the URL's ``ltc=``."""
        return _audio_field(self, "ltc_column", int)

    @property
    def ltc_rate(self) -> str | None:
        """The LTC rate the manifest or the URL's ``ltc_rate=`` gives, or None (detect it)."""
        return _audio_field(self, "ltc_rate", str)
