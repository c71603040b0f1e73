"""The session protocol: who takes part, how they are calibrated, and the subsessions in order.

A capture session (paper §3.2) is about an hour of 4–6 subsessions: free *conversations*
on 2–3 topics drawn from a casual-conversation list (the pair may drift freely; the talk
goes on until it ends naturally, 7–20 minutes), and *video retellings*: one participant
watches a ~5-minute video while the other waits outside, then tells the story (the listener
may interrupt to ask), then the listener retells it (the teller may correct).

::

    >>> from sessions.protocol import load_protocol, DEMO_PROTOCOL
    >>> p = load_protocol()                                   # the shipped default.toml
    >>> [s.name for s in p.subsessions]
    ['conversation1', 'conversation2', 'conversation3', 'retelling1', 'retelling2']
    >>> p = load_protocol(session="S07", participants={"A": "P13", "B": "P14"}, seed=3)
    >>> sub, phase = p.steps()[0]
    >>> p.take_name(sub, phase)
    'conversation1-talk-pair'
    >>> [p.take_name(*step) for step in p.steps() if step[0].kind == "retelling"][:3]
    ['retelling1-watch', 'retelling1-tell-P13', 'retelling1-retell-P14']
    >>> p.participant("B").channel, p.participant("P13").asset
    (2, 'Performer1')
    >>> load_protocol(DEMO_PROTOCOL).calibration.steps, load_protocol(DEMO_PROTOCOL).calibration.rom
    (('rom', 'audio', 'claps'), 'quick')

The file (TOML)::

    [session]
    name = "S01"              # [A-Za-z0-9_-]{1,64}; optional when load_protocol(session=...) gives it
    seed = 7                  # optional: the topic draw's seed (default: zlib.crc32 of the session name)
    topics = "topics.txt"     # optional, a file under this file's folder; default: the shipped list

    [[participants]]          # exactly two, roles A and B
    id = "P01"                # [A-Za-z0-9_-]{1,64}
    role = "A"
    asset = "Performer1"      # optional: the Motive skeleton asset, a name (default Performer1 / Performer2)
    channel = 1               # optional: 1-based headset input, 1-256 (default 1 for A, 2 for B)

    [[participants]]
    id = "P02"
    role = "B"

    [calibration]             # optional; default: all steps, reuse_profiles = true
    steps = ["rom", "audio", "claps"]   # a subset, in this order; [] = no calibration
    reuse_profiles = true     # a participant with a stored profile is not calibrated again
    rom = "full"              # the range-of-motion video: "full" (59 s) or "quick" (the same, 3x the pace)

    [[subsessions]]           # 1 to 8 of them, run in file order
    name = "conversation1"
    kind = "conversation"
    topics = 3                # how many to draw, 2 or 3; or a list of 1-3 explicit topic strings
    target_min = 10           # default 10 min; target_s = 600 says the same
    max_min = 20              # optional hard stop (max_s likewise); default: none

    [[subsessions]]
    name = "retelling1"
    kind = "retelling"
    watcher = "A"             # a role, or a participant id as written in this file
    video = "story-1"         # the cue sent to the playback machine: a name, not a path
    watch_s = 300             # default 300
    tell_target_s = 240       # default 240
    retell_target_s = 240     # default 240
    # optional hard stops: watch_max_s, tell_max_s, retell_max_s (none by default)

Every duration key ``X_s`` may be given as ``X_min`` instead (not both); a duration is finite, positive
and at most :data:`MAX_DURATION_S` (4 hours), and a hard stop is not before its target. A conversation has
one recorded phase, ``talk``; a retelling has ``watch`` (not recorded: no take), ``tell`` and
``retell``, always in that order. Explicit topics need not come from the list; drawn topics
never repeat an explicit one or each other. The shipped default has the paper's five
subsessions; a shortened protocol (a test, the simulated rig's 3-minute demo) may have as
few as one, and the limit of 8 catches a file that repeats blocks by mistake.

Overrides (:func:`load_protocol` / :func:`parse_protocol` keywords) reuse one file for many
sessions: ``session`` replaces ``session.name``, ``participants={"A": "P07", "B": "P08"}``
replaces the ids by role (``watcher`` keeps referring to the same role), ``seed`` replaces
the draw's seed. :class:`Participant` channels are 1-based (input 1 is the interface's first
channel); :mod:`calibration` indexes signal columns from 0, so pass ``channel - 1`` there.

Names (session, participant ids, subsessions, assets, video cues) follow :func:`rig.store.names.validate_name`.
The topic list ``session.topics`` must resolve, after symlinks, under the protocol file's own folder
(``base_dir`` for :func:`parse_protocol`), and is read as a regular file of at most
:data:`sessions.topics.TOPICS_LIMIT` bytes when the protocol loads. Seeds are 0 to 2**63 - 1.

Every mistake raises :class:`ProtocolError` naming the file, line and key, like
``S01.toml:31: subsessions[3].watcher: 'P09' is neither a role (A, B) nor a participant id
(P01, P02)``. Array entries are indexed from 0 as in the loaded data (``subsessions[3]`` is
the fourth ``[[subsessions]]``). Unknown sections and keys are errors listing the accepted ones.
"""

from __future__ import annotations

import logging
import math
import os
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.coordinator.config import (
    _HEADER,
    _KEY_LINE,
    _TOML_POSITION,
    MAX_AUDIO_CHANNEL,
    MAX_SEED,
    ConfigError,
    _dotted,  # fmt: skip
    _toml_type,
)
from rig.store import InvalidNameError, validate_name
from rig.store.textfile import read_text_file

__all__ = [
    "ProtocolError",
    "Participant",
    "Phase",
    "Subsession",
    "CalibrationPlan",
    "Protocol",
    "parse_protocol",
    "load_protocol",
    "DEFAULT_PROTOCOL",
    "DEMO_PROTOCOL",
    "ROLES",
    "KINDS",
    "CALIBRATION_STEPS",
]

log = logging.getLogger(__name__)

_DATA = Path(__file__).resolve().parent / "data"
#: The paper's session: three conversations and two retellings.
DEFAULT_PROTOCOL = _DATA / "default.toml"
#: The shortened session of the simulated rig's 3-minute demo.
DEMO_PROTOCOL = _DATA / "demo.toml"

ROLES = ("A", "B")
KINDS = ("conversation", "retelling")
CALIBRATION_STEPS = ("rom", "audio", "claps")
ROM_VIDEOS = ("full", "quick")  # calibration.routine.ROM_VIDEOS
PHASES = {"conversation": ("talk",), "retelling": ("watch", "tell", "retell")}
MAX_SUBSESSIONS = 8
_DEFAULT_ASSET = {"A": "Performer1", "B": "Performer2"}
_DEFAULT_CHANNEL = {"A": 1, "B": 2}
_SECTIONS = ("session", "participants", "calibration", "subsessions")
# Durations (seconds) when the file gives none.
_CONVERSATION_TARGET_S = 600.0
_WATCH_S = 300.0
_TELL_TARGET_S = 240.0
_RETELL_TARGET_S = 240.0
#: The longest phase a protocol may give: the whole session is about an hour, so hours mean a typo.
MAX_DURATION_S = 4 * 3600.0

Key = tuple[str | int, ...]


class ProtocolError(ConfigError):
    """A protocol that cannot be run; ``path``, ``line`` (1-based) and ``key`` say where, ``None`` when unknown.

    ``str()`` reads ``default.toml:12: subsessions[1].kind: <message>``; unknown parts are left out.
    The same shape as a ``rig.toml`` error (:class:`rig.coordinator.config.ConfigError`).
    """


# ---------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class Participant:
    """One of the pair: ``id`` (a name), ``role`` ``A``/``B``, Motive ``asset``, 1-based audio ``channel``."""

    id: str
    role: str
    asset: str
    channel: int


@dataclass(frozen=True)
class Phase:
    """One step of a subsession; ``record`` phases are one take each (see :meth:`Protocol.take_name`).

    ``target_s`` is what the operator's elapsed time is shown against; ``max_s`` (or ``None``)
    a hard stop. ``speaker``/``listener`` (tell, retell) and ``outside`` (watch) are participant
    ids. ``instructions`` is the text the operator reads aloud.
    """

    name: str
    record: bool
    target_s: float
    max_s: float | None
    speaker: str | None
    listener: str | None
    outside: str | None
    instructions: str
    video: str | None
    take_role: str


@dataclass(frozen=True)
class Subsession:
    """A conversation (``phases == (talk,)``, 1-3 ``topics``) or a retelling (watch, tell, retell; a ``watcher``)."""

    name: str
    kind: str
    topics: tuple[str, ...]
    phases: tuple[Phase, ...]
    watcher: str | None

    def __post_init__(self) -> None:
        if self.kind not in PHASES:
            raise ProtocolError(f"unknown kind {self.kind!r} (accepted: {', '.join(KINDS)})", key=self.name)
        names = tuple(p.name for p in self.phases)
        if names != PHASES[self.kind]:
            raise ProtocolError(f"a {self.kind} has the phases {', '.join(PHASES[self.kind])} in this order, "
                                f"not {', '.join(names) or 'none'}", key=self.name)  # fmt: skip


@dataclass(frozen=True)
class CalibrationPlan:
    """The calibration steps (an ordered subset of :data:`CALIBRATION_STEPS`) and whether stored profiles count."""

    steps: tuple[str, ...] = CALIBRATION_STEPS
    reuse_profiles: bool = True
    rom: str = "full"  # the range-of-motion video: "full" (59 s) or "quick" (the same at three times the pace)


@dataclass(frozen=True)
class Protocol:
    """A validated session protocol; build it with :func:`load_protocol` or :func:`parse_protocol`."""

    session: str
    participants: tuple[Participant, ...]
    calibration: CalibrationPlan
    subsessions: tuple[Subsession, ...]
    source: str
    seed: int

    def participant(self, key: str) -> Participant:
        """The participant with id ``key``, else with role ``key``; :class:`KeyError` if neither."""
        for p in self.participants:
            if p.id == key:
                return p
        for p in self.participants:
            if p.role == key:
                return p
        ids = ", ".join(p.id for p in self.participants)
        raise KeyError(f"no participant {key!r} in session {self.session} (ids: {ids}; roles: {', '.join(ROLES)})")

    def take_name(self, subsession: Subsession, phase: Phase) -> str:
        """``<subsession>-<phase>[-<take_role>]``, e.g. ``retelling1-tell-P01``; a valid take name."""
        try:
            return validate_name("take", _take_name(subsession.name, phase))
        except InvalidNameError as exc:
            raise ProtocolError(str(exc), self.source, key=subsession.name) from None

    def steps(self) -> list[tuple[Subsession, Phase]]:
        """Every phase of every subsession, in the order they run."""
        return [(sub, phase) for sub in self.subsessions for phase in sub.phases]


def _take_name(subsession: str, phase: Phase) -> str:
    return f"{subsession}-{phase.name}" + (f"-{phase.take_role}" if phase.take_role else "")


# ---------------------------------------------------------------------------- instructions


def _duration(seconds: float) -> tuple[str, str]:
    if seconds >= 60 and seconds % 60 == 0:
        return f"{seconds / 60:g}", "min"
    return f"{seconds:g}", "s"


def _limits(target_s: float, max_s: float | None) -> str:
    target, unit = _duration(target_s)
    if max_s is None:
        return f"target {target} {unit}"
    most, most_unit = _duration(max_s)
    return f"target {target} {unit}, at most {most}" + ("" if most_unit == unit else f" {most_unit}")


def _talk_text(pair: tuple[str, str], topics: tuple[str, ...], target_s: float, max_s: float | None) -> str:
    listed = "; ".join(t.rstrip(".") for t in topics)
    end = "" if listed[-1:] in "?!" else "."
    return (f"{pair[0]} and {pair[1]}: talk about: {listed}{end} Drift freely; the conversation ends when it ends "
            f"naturally ({_limits(target_s, max_s)}).")  # fmt: skip


def _retelling_phases(watcher: str, other: str, video: str, times: dict[str, tuple[float, float | None]]) -> tuple[Phase, ...]:
    watch, tell, retell = times["watch"], times["tell"], times["retell"]
    watch_len = " ".join(_duration(watch[0]))
    return (
        Phase("watch", False, watch[0], watch[1], None, None, other,
              f"{other} waits outside the room. {watcher} watches the video '{video}' ({watch_len}).", video, ""),
        Phase("tell", True, tell[0], tell[1], watcher, other, None,
              f"{other} comes back in. {watcher} tells {other} the story; {other} may interrupt to ask "
              f"({_limits(*tell)}).", None, watcher),
        Phase("retell", True, retell[0], retell[1], other, watcher, None,
              f"{other} retells the story to {watcher}; {watcher} may correct ({_limits(*retell)}).", None, other),
    )  # fmt: skip


# ---------------------------------------------------------------------------- line finder


def _key_text(key: Key) -> str:
    out = ""
    for part in key:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _table_path(parts: tuple[str, ...], arrays: dict[Key, int]) -> Key:
    # A header below an array of tables ([a.b] after [[a]]) belongs to the array's last entry.
    out: Key = ()
    for part in parts:
        out = (*out, part)
        if out in arrays:
            out = (*out, arrays[out])
    return out


def _index_lines(text: str) -> dict[Key, int]:
    """First line of every table, array-of-tables entry and key, as paths like ``("subsessions", 2, "kind")``.

    :func:`rig.coordinator.config._index_lines` with array-of-tables entries counted; best effort.
    """
    found: dict[Key, int] = {}
    arrays: dict[Key, int] = {}
    table: Key = ()
    in_multiline: str | None = None
    for n, line in enumerate(text.splitlines(), start=1):
        if in_multiline is not None:
            if line.count(in_multiline) % 2 == 1:
                in_multiline = None
            continue
        header = _HEADER.match(line)
        if header:
            parts = _dotted(header.group(1))
            if line.lstrip().startswith("[["):
                base = (*_table_path(parts[:-1], arrays), parts[-1])
                found.setdefault(base, n)
                arrays[base] = arrays.get(base, -1) + 1
                table = (*base, arrays[base])
            else:
                table = _table_path(parts, arrays)
            found.setdefault(table, n)
            continue
        key = _KEY_LINE.match(line)
        if key:
            found.setdefault((*table, *_dotted(key.group(1))), n)
        for quote in ('"""', "'''"):
            if line.count(quote) % 2 == 1:  # a multi-line string opens here: skip its body
                in_multiline = quote
                break
    return found


# ---------------------------------------------------------------------------- the loader


class _Loader:
    def __init__(self, text: str, source: str, base_dir: Path) -> None:
        self.text = text
        self.source = source
        self.base_dir = base_dir
        self._lines: dict[Key, int] | None = None

    def error(self, key: Key, message: str) -> ProtocolError:
        return ProtocolError(message, self.source, self.line_of(key), _key_text(key) or None)

    def line_of(self, key: Key) -> int | None:
        if self._lines is None:
            self._lines = _index_lines(self.text)
        while key:  # the key itself, else the nearest enclosing entry or table
            if key in self._lines:
                return self._lines[key]
            key = key[:-1]
        return None

    # -- typed getters

    def typed(self, key: Key, value: Any, want: type, what: str) -> Any:
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if not ok:
            raise self.error(key, f"expected {what}, got {_toml_type(value)} {value!r}")
        return float(value) if want is float else value

    def table(self, key: Key, value: Any, accepted: tuple[str, ...], what: str = "key") -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {_toml_type(value)} {value!r}")
        for name in value:
            if name not in accepted:
                raise self.error((*key, name), f"unknown {what} (accepted: {', '.join(accepted)})")
        return value

    def entries(self, key: Key, value: Any) -> list[Any]:
        if not isinstance(value, list):
            raise self.error(key, f"expected an array of tables ([[{_key_text(key)}]]), got {_toml_type(value)}")
        return value

    def name(self, key: Key, kind: str, value: Any) -> str:
        try:
            return validate_name(kind, self.typed(key, value, str, "a string"))
        except InvalidNameError as exc:
            raise self.error(key, str(exc)) from None

    def duration(self, key: Key, t: dict[str, Any], stem: str, default: float | None) -> tuple[float | None, str]:
        """``stem_s`` or ``stem_min`` of ``t`` in seconds (or ``default``) and the key it came from."""
        given = [k for k in (f"{stem}_s", f"{stem}_min") if k in t]
        if len(given) == 2:
            later = max(given, key=lambda k: self.line_of((*key, k)) or 0)  # point at the second of the two
            raise self.error((*key, later), f"give {given[0]} or {given[1]}, not both")
        if not given:
            return default, f"{stem}_s"
        value = self.typed((*key, given[0]), t[given[0]], float, "a number")
        if value <= 0:
            raise self.error((*key, given[0]), f"expected a duration > 0, got {t[given[0]]!r}")
        seconds = value * (60 if given[0].endswith("_min") else 1)
        if seconds > MAX_DURATION_S:
            raise self.error((*key, given[0]), f"{t[given[0]]!r} is {seconds / 3600:.3g} hours: a phase lasts at most "
                                               f"{MAX_DURATION_S / 3600:g} hours ({MAX_DURATION_S:g} s)")  # fmt: skip
        return seconds, given[0]

    def limits(self, key: Key, t: dict[str, Any], target: str, most: str, default: float) -> tuple[float, float | None]:
        target_s, _ = self.duration(key, t, target, default)
        max_s, max_key = self.duration(key, t, most, None)
        assert target_s is not None
        if max_s is not None and target_s > max_s:
            raise self.error((*key, max_key), f"the hard stop ({max_s:g} s) is before the target ({target_s:g} s)")
        return target_s, max_s

    # -- sections

    def session(self, value: Any, override: str | None) -> str:
        if override is not None:
            try:
                return validate_name("session", override)
            except InvalidNameError as exc:
                raise ProtocolError(f"override: {exc}", key="session") from None
        if "name" not in value:
            raise self.error(("session",), "missing name (or pass session= when loading)")
        return self.name(("session", "name"), "session", value["name"])

    def seed(self, value: Any, session: str, override: int | None) -> int:
        if override is not None:
            if isinstance(override, bool) or not isinstance(override, int) or not 0 <= override <= MAX_SEED:
                raise ProtocolError(f"override: expected an integer >= 0 and <= {MAX_SEED}, got {override!r}", key="session.seed")
            return override
        if "seed" not in value:
            return zlib.crc32(session.encode("utf-8"))
        seed = self.typed(("session", "seed"), value["seed"], int, "an integer")
        if not 0 <= seed <= MAX_SEED:
            raise self.error(("session", "seed"), f"expected an integer >= 0 and <= {MAX_SEED}, got {seed}")
        return seed

    def topics_path(self, value: Any) -> Path | None:
        if "topics" not in value:
            return None
        key: Key = ("session", "topics")
        text = self.typed(key, value["topics"], str, "a path")
        if not text:
            raise self.error(key, "expected a path, got an empty string")
        if "\0" in text:
            raise self.error(key, f"{text!r} has a NUL character: no file system takes it in a path")
        # A protocol names files of its own folder: after symlinks, nothing outside it (/etc/shadow, ../..).
        path = Path(text).expanduser()
        try:
            real = (path if path.is_absolute() else self.base_dir / path).resolve()
        except (OSError, RuntimeError) as exc:  # a symlink loop
            raise self.error(key, f"{text!r}: cannot resolve: {exc}") from None
        if not real.is_relative_to(self.base_dir):
            resolved = "" if str(real) == text else f" (that is {real})"
            raise self.error(key, f"{text!r}{resolved}: a topic list must lie under {self.base_dir}, the protocol's folder")
        return real

    def participant(self, i: int, value: Any) -> Participant:
        key: Key = ("participants", i)
        t = self.table(key, value, ("id", "role", "asset", "channel"))
        for required in ("id", "role"):
            if required not in t:
                raise self.error(key, f"missing {required}")
        pid = self.name((*key, "id"), "participant", t["id"])
        role = self.typed((*key, "role"), t["role"], str, "a string")
        if role not in ROLES:
            raise self.error((*key, "role"), f"unknown role {role!r} (accepted: {', '.join(ROLES)})")
        # The asset names a skeleton in Motive's stream and becomes part of exported file names: a name.
        asset = self.name((*key, "asset"), "Motive skeleton asset", t.get("asset", _DEFAULT_ASSET[role]))
        channel = self.typed((*key, "channel"), t.get("channel", _DEFAULT_CHANNEL[role]), int, "an integer")
        if not 1 <= channel <= MAX_AUDIO_CHANNEL:
            raise self.error((*key, "channel"), f"expected a 1-based input channel from 1 to {MAX_AUDIO_CHANNEL}, got {channel}")
        return Participant(pid, role, asset, channel)

    def participants(self, value: Any, overrides: Mapping[str, str] | None) -> tuple[tuple[Participant, ...], dict[str, str]]:
        """The pair (overrides applied, in role order) and the watcher lookup: file id or role -> final id."""
        if value is None:
            raise self.error((), "missing [[participants]] (exactly two: roles A and B)")
        found = [self.participant(i, v) for i, v in enumerate(self.entries(("participants",), value))]
        if len(found) != 2:
            raise self.error(("participants",), f"expected exactly two participants (roles A and B), got {len(found)}")
        if found[0].role == found[1].role:
            raise self.error(("participants", 1, "role"), f"role {found[1].role} is taken: one participant is A, the other B")
        final = self.override_ids(found, overrides)
        self.check_pair(final, found)
        lookup = {**{p.id: q.id for p, q in zip(found, final)}, **{q.role: q.id for q in final}}
        return tuple(sorted(final, key=lambda p: p.role)), lookup

    def override_ids(self, found: list[Participant], overrides: Mapping[str, str] | None) -> list[Participant]:
        overrides = dict(overrides or {})
        for role, pid in overrides.items():
            if role not in ROLES:
                raise ProtocolError(f"override: unknown role {role!r} (accepted: {', '.join(ROLES)})", key="participants")
            try:
                validate_name("participant", pid)
            except InvalidNameError as exc:
                raise ProtocolError(f"override for role {role}: {exc}", key="participants") from None
        return [Participant(overrides.get(p.role, p.id), p.role, p.asset, p.channel) for p in found]

    def check_pair(self, final: list[Participant], found: list[Participant]) -> None:
        first, second = final
        replaced = " (after the override)" if final != found else ""
        if first.id == second.id:
            raise self.error(("participants", 1, "id"), f"{second.id!r} is also the other participant's id{replaced}")
        for i, (p, other) in enumerate(((first, second), (second, first))):
            if p.id == other.role:  # Protocol.participant(key) takes an id or a role
                raise self.error(("participants", i, "id"), f"id {p.id!r} is the other participant's role{replaced}")
        if first.asset == second.asset:
            raise self.error(("participants", 1, "asset"), f"asset {second.asset!r} is also the other participant's "
                                                           "skeleton: each needs its own")  # fmt: skip
        if first.channel == second.channel:
            raise self.error(("participants", 1, "channel"), f"channel {second.channel} is also the other participant's "
                                                             "headset: each needs its own input")  # fmt: skip

    def calibration(self, value: Any) -> CalibrationPlan:
        key: Key = ("calibration",)
        t = self.table(key, value, ("steps", "reuse_profiles", "rom"))
        raw = t.get("steps", list(CALIBRATION_STEPS))
        if not isinstance(raw, list) or not all(isinstance(s, str) for s in raw):
            raise self.error((*key, "steps"), f"expected an array of step names, got {_toml_type(raw)} {raw!r}")
        for step in raw:
            if step not in CALIBRATION_STEPS:
                raise self.error((*key, "steps"), f"unknown step {step!r} (accepted: {', '.join(CALIBRATION_STEPS)})")
        if raw != [s for s in CALIBRATION_STEPS if s in raw]:
            raise self.error((*key, "steps"), f"expected each step at most once, in the order {', '.join(CALIBRATION_STEPS)}; "
                                              f"got {', '.join(raw)}")  # fmt: skip
        reuse = self.typed((*key, "reuse_profiles"), t.get("reuse_profiles", True), bool, "a boolean (true or false)")
        rom = self.typed((*key, "rom"), t.get("rom", "full"), str, "a string")
        if rom not in ROM_VIDEOS:
            raise self.error((*key, "rom"), f"unknown ROM video {rom!r} (accepted: {', '.join(ROM_VIDEOS)})")
        return CalibrationPlan(tuple(raw), reuse, rom)

    def subsession_kind(self, i: int, value: Any) -> str:
        key: Key = ("subsessions", i)
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {_toml_type(value)} {value!r}")
        if "kind" not in value:
            raise self.error(key, f"missing kind ({', '.join(KINDS)})")
        kind = self.typed((*key, "kind"), value["kind"], str, "a string")
        if kind not in KINDS:
            raise self.error((*key, "kind"), f"unknown kind {kind!r} (accepted: {', '.join(KINDS)})")
        if "name" not in value:
            raise self.error(key, "missing name")
        return kind

    def conversation_topics(self, i: int, t: dict[str, Any]) -> int | tuple[str, ...]:
        key: Key = ("subsessions", i, "topics")
        raw = t.get("topics", 2)
        if isinstance(raw, int) and not isinstance(raw, bool):
            if raw not in (2, 3):
                raise self.error(key, f"draw 2 or 3 topics, not {raw} (or give a list of explicit topics)")
            return raw
        if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
            raise self.error(key, f"expected 2 or 3 (topics to draw) or an array of topic strings, got {_toml_type(raw)} {raw!r}")
        topics = tuple(" ".join(x.split()) for x in raw)
        if not 1 <= len(topics) <= 3 or not all(topics):
            raise self.error(key, f"expected 1 to 3 non-empty topics, got {list(raw)!r}")
        from .topics import MAX_TOPIC_CHARS  # sessions.topics imports this module

        for n, topic in enumerate(topics):
            if len(topic) > MAX_TOPIC_CHARS:
                raise self.error(key, f"topic {n + 1} has {len(topic)} characters: at most {MAX_TOPIC_CHARS} "
                                      f"(what the operator reads out)")  # fmt: skip
        return topics


_CONVERSATION_KEYS = ("name", "kind", "topics", "target_s", "target_min", "max_s", "max_min")
_RETELLING_KEYS = ("name", "kind", "watcher", "video") + tuple(
    f"{stem}_{unit}" for stem in ("watch", "watch_max", "tell_target", "tell_max", "retell_target", "retell_max")
    for unit in ("s", "min"))  # fmt: skip


@dataclass
class _Draft:
    """A subsession read from the file, before the topic draw."""

    index: int
    name: str
    kind: str
    topics: int | tuple[str, ...] = ()
    limits: tuple[float, float | None] = (_CONVERSATION_TARGET_S, None)
    watcher: str | None = None
    video: str | None = None
    times: dict[str, tuple[float, float | None]] | None = None


def _read_subsession(ld: _Loader, i: int, value: Any, lookup: dict[str, str]) -> _Draft:
    kind = ld.subsession_kind(i, value)
    key: Key = ("subsessions", i)
    t = ld.table(key, value, _CONVERSATION_KEYS if kind == "conversation" else _RETELLING_KEYS, f"key for a {kind}")
    name = ld.name((*key, "name"), "subsession", t["name"])
    if kind == "conversation":
        return _Draft(i, name, kind, ld.conversation_topics(i, t), ld.limits(key, t, "target", "max", _CONVERSATION_TARGET_S))
    for required in ("watcher", "video"):
        if required not in t:
            raise ld.error(key, f"missing {required}")
    watcher = ld.typed((*key, "watcher"), t["watcher"], str, "a string")
    if watcher not in lookup:
        ids = ", ".join(k for k in lookup if k not in ROLES)
        raise ld.error((*key, "watcher"), f"{watcher!r} is neither a role ({', '.join(ROLES)}) nor a participant id ({ids})")
    # A cue name the playback machine maps to its clip, never a path here: a name, like the take's.
    video = ld.name((*key, "video"), "video cue", t["video"])
    times = {"watch": ld.limits(key, t, "watch", "watch_max", _WATCH_S),
             "tell": ld.limits(key, t, "tell_target", "tell_max", _TELL_TARGET_S),
             "retell": ld.limits(key, t, "retell_target", "retell_max", _RETELL_TARGET_S)}  # fmt: skip
    return _Draft(i, name, kind, watcher=lookup[watcher], video=video, times=times)


def _read_subsessions(ld: _Loader, value: Any, lookup: dict[str, str]) -> list[_Draft]:
    if value is None:
        raise ld.error((), "missing [[subsessions]] (1 to 8)")
    drafts = [_read_subsession(ld, i, v, lookup) for i, v in enumerate(ld.entries(("subsessions",), value))]
    if not 1 <= len(drafts) <= MAX_SUBSESSIONS:
        raise ld.error(("subsessions",), f"expected 1 to {MAX_SUBSESSIONS} subsessions, got {len(drafts)}")
    seen: dict[str, int] = {}
    for d in drafts:
        if d.name in seen:
            raise ld.error(("subsessions", d.index, "name"), f"{d.name!r} is also subsessions[{seen[d.name]}]")
        seen[d.name] = d.index
    return drafts


def _draw(ld: _Loader, drafts: list[_Draft], topics_path: Path | None, seed: int) -> dict[int, tuple[str, ...]]:
    """Every conversation's topics by subsession index: the explicit ones, and the rest drawn."""
    from .topics import draw_topics, load_topics, topic_key  # topics imports this module's ProtocolError

    chosen: dict[int, tuple[str, ...]] = {}
    first: dict[str, int] = {}
    for d in drafts:
        if isinstance(d.topics, tuple) and d.kind == "conversation":
            for topic in d.topics:
                if topic_key(topic) in first:
                    other = first[topic_key(topic)]
                    where_else = "twice" if other == d.index else f"also in subsessions[{other}]"
                    raise ld.error(("subsessions", d.index, "topics"), f"topic {topic!r} is listed {where_else}")
                first[topic_key(topic)] = d.index
            chosen[d.index] = d.topics
    to_draw = [d for d in drafts if isinstance(d.topics, int)]
    if not to_draw and topics_path is None:
        return chosen
    where: Key = ("session", "topics") if topics_path is not None else ("subsessions",)
    try:  # a list the file names is read (a regular file, size-limited) even when nothing is drawn from it
        pool = [t for t in load_topics(topics_path) if topic_key(t) not in first]
        drawn = draw_topics(pool, [int(d.topics) for d in to_draw], seed)
    except ProtocolError as exc:
        if exc.line is not None:  # a bad line in the list: the list's own file and line say where
            raise
        raise ld.error(where, str(exc)) from None
    chosen.update({d.index: topics for d, topics in zip(to_draw, drawn)})
    return chosen


def _build(ld: _Loader, d: _Draft, topics: tuple[str, ...], pair: tuple[Participant, ...]) -> Subsession:
    if d.kind == "conversation":
        target_s, max_s = d.limits
        talk = Phase("talk", True, target_s, max_s, None, None, None,
                     _talk_text((pair[0].id, pair[1].id), topics, target_s, max_s), None, "pair")  # fmt: skip
        sub = Subsession(d.name, d.kind, topics, (talk,), None)
    else:
        assert d.watcher is not None and d.video is not None and d.times is not None
        other = next(p.id for p in pair if p.id != d.watcher)
        sub = Subsession(d.name, d.kind, (), _retelling_phases(d.watcher, other, d.video, d.times), d.watcher)
    for phase in sub.phases:
        try:
            validate_name("take", _take_name(sub.name, phase))
        except InvalidNameError as exc:
            raise ld.error(("subsessions", d.index, "name"), f"the {phase.name} take's name: {exc}") from None
    return sub


def _syntax_error(exc: tomllib.TOMLDecodeError, text: str, source: str) -> ProtocolError:
    message = str(exc)
    m = _TOML_POSITION.search(message)
    line: int | None = None
    if m:
        line, message = int(m.group(1)), message[: m.start()].rstrip()
    elif "end of document" in message:
        line = max(1, len(text.splitlines()))
    return ProtocolError(f"TOML syntax: {message}", source, line)


def parse_protocol(text: str, *, source: str = "<string>", base_dir: str | os.PathLike[str] | None = None,
                   session: str | None = None, participants: Mapping[str, str] | None = None,
                   seed: int | None = None) -> Protocol:  # fmt: skip
    """Validate TOML ``text`` as a protocol and draw its topics; raises :class:`ProtocolError`.

    ``source`` names the text in errors; ``session.topics`` resolves against ``base_dir``
    (default: the current directory). ``session``, ``participants`` (role -> id) and ``seed``
    override the file (see the module docstring).
    """
    try:
        data = tomllib.loads(text)
    except RecursionError:  # tomllib recurses once per nesting level
        raise ProtocolError("TOML nested too deep (arrays or tables within each other)", source) from None
    except tomllib.TOMLDecodeError as exc:
        raise _syntax_error(exc, text, source) from None
    ld = _Loader(text, source, Path(base_dir if base_dir is not None else Path.cwd()).expanduser().resolve())
    ld.table((), data, _SECTIONS, "section")
    head = ld.table(("session",), data.get("session", {}), ("name", "seed", "topics"))
    name = ld.session(head, session)
    draw_seed = ld.seed(head, name, seed)
    topics_path = ld.topics_path(head)
    pair, lookup = ld.participants(data.get("participants"), participants)
    calibration = ld.calibration(data.get("calibration", {}))
    drafts = _read_subsessions(ld, data.get("subsessions"), lookup)
    topics = _draw(ld, drafts, topics_path, draw_seed)
    subs = tuple(_build(ld, d, topics.get(d.index, ()), pair) for d in drafts)
    log.debug("protocol %s from %s: %d subsessions, seed %d", name, source, len(subs), draw_seed)
    return Protocol(name, pair, calibration, subs, source, draw_seed)


def load_protocol(path: str | os.PathLike[str] | None = None, **overrides: Any) -> Protocol:
    """Read and validate ``path`` (default :data:`DEFAULT_PROTOCOL`); ``overrides`` as :func:`parse_protocol`'s.

    An unreadable file is a :class:`ProtocolError` too, so callers have one exception to report.
    """
    source = os.fspath(path if path is not None else DEFAULT_PROTOCOL)
    file = Path(source).expanduser()
    try:
        text = read_text_file(file)
    except OSError as exc:
        raise ProtocolError(f"cannot read: {exc.strerror or exc}", source) from None
    except ValueError as exc:
        raise ProtocolError(f"cannot read: {exc}", source) from None
    return parse_protocol(text, source=source, base_dir=file.resolve().parent, **overrides)
