"""The loader of a session protocol: every table of the file read and checked, the topics drawn.

:func:`sessions.protocol.parse_protocol` parses the text (:func:`rig.store.tomlfile.parse_toml`)
and calls :func:`build_protocol`; :class:`ProtocolLoader` reads the sections and raises
:class:`~sessions.protocol_model.ProtocolError` naming the file, line and key, like
``S01.toml:31: subsessions[3].watcher: ...``.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.coordinator.config import MAX_SEED
from rig.devices.limits import MAX_AUDIO_CHANNEL
from rig.store import InvalidNameError, validate_name
from rig.store.tomlfile import Key, TomlDocument, key_text, toml_type

from .instructions import retelling_phases, talk_text
from .protocol_model import (
    CALIBRATION_STEPS,
    KINDS,
    MAX_DURATION_S,
    MAX_SUBSESSIONS,
    ROLES,
    ROM_VIDEOS,
    CalibrationPlan,
    Participant,
    Phase,
    Protocol,
    ProtocolError,
    Subsession,
    phase_take_name,
)
from .topics import MAX_TOPIC_CHARS, draw_topics, load_topics, topic_key

__all__ = ["ProtocolLoader", "build_protocol", "SECTIONS"]

#: The sections of a protocol file.
SECTIONS = ("session", "participants", "calibration", "subsessions")
_DEFAULT_ASSET = {"A": "Performer1", "B": "Performer2"}
_DEFAULT_CHANNEL = {"A": 1, "B": 2}
# Durations (seconds) when the file gives none.
_CONVERSATION_TARGET_S = 600.0
_WATCH_S = 300.0
_TELL_TARGET_S = 240.0
_RETELL_TARGET_S = 240.0


class ProtocolLoader:
    """Reads one parsed protocol file; ``base_dir`` is the folder its topic list must lie under."""

    def __init__(self, doc: TomlDocument, base_dir: Path) -> None:
        self.doc = doc
        self.source = doc.source
        self.base_dir = base_dir

    def error(self, key: Key, message: str) -> ProtocolError:
        """A :class:`ProtocolError` about ``key``, at the line it (or its nearest table) was written."""
        return ProtocolError(message, self.source, self.line_of(key), key_text(key) or None)

    def line_of(self, key: Key) -> int | None:
        """The line of ``key``, else of the nearest enclosing entry or table."""
        return self.doc.line_of(key)

    # -- typed getters

    def typed(self, key: Key, value: Any, want: type, what: str) -> Any:
        ok = isinstance(value, want) and not (want is not bool and isinstance(value, bool))
        if want is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if not ok:
            raise self.error(key, f"expected {what}, got {toml_type(value)} {value!r}")
        return float(value) if want is float else value

    def table(self, key: Key, value: Any, accepted: tuple[str, ...], what: str = "key") -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {toml_type(value)} {value!r}")
        for name in value:
            if name not in accepted:
                raise self.error((*key, name), f"unknown {what} (accepted: {', '.join(accepted)})")
        return value

    def entries(self, key: Key, value: Any) -> list[Any]:
        if not isinstance(value, list):
            raise self.error(key, f"expected an array of tables ([[{key_text(key)}]]), got {toml_type(value)}")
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
            most = f"a phase lasts at most {MAX_DURATION_S / 3600:g} hours ({MAX_DURATION_S:g} s)"
            raise self.error((*key, given[0]), f"{t[given[0]]!r} is {seconds / 3600:.3g} hours: {most}")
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
                message = f"override: expected an integer >= 0 and <= {MAX_SEED}, got {override!r}"
                raise ProtocolError(message, key="session.seed")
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
            where = f"a topic list must lie under {self.base_dir}, the protocol's folder"
            raise self.error(key, f"{text!r}{resolved}: {where}")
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
            expected = f"expected a 1-based input channel from 1 to {MAX_AUDIO_CHANNEL}"
            raise self.error((*key, "channel"), f"{expected}, got {channel}")
        return Participant(pid, role, asset, channel)

    def participants(
        self, value: Any, overrides: Mapping[str, str] | None
    ) -> tuple[tuple[Participant, ...], dict[str, str]]:
        """The pair (overrides applied, in role order) and the watcher lookup: file id or role -> final id."""
        if value is None:
            raise self.error((), "missing [[participants]] (exactly two: roles A and B)")
        found = [self.participant(i, v) for i, v in enumerate(self.entries(("participants",), value))]
        if len(found) != 2:
            raise self.error(("participants",), f"expected exactly two participants (roles A and B), got {len(found)}")
        if found[0].role == found[1].role:
            taken = f"role {found[1].role} is taken: one participant is A, the other B"
            raise self.error(("participants", 1, "role"), taken)
        final = self.override_ids(found, overrides)
        self.check_pair(final, found)
        lookup = {**{p.id: q.id for p, q in zip(found, final)}, **{q.role: q.id for q in final}}
        return tuple(sorted(final, key=lambda p: p.role)), lookup

    def override_ids(self, found: list[Participant], overrides: Mapping[str, str] | None) -> list[Participant]:
        overrides = dict(overrides or {})
        for role, pid in overrides.items():
            if role not in ROLES:
                unknown = f"override: unknown role {role!r} (accepted: {', '.join(ROLES)})"
                raise ProtocolError(unknown, key="participants")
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
            also = f"asset {second.asset!r} is also the other participant's skeleton"
            raise self.error(("participants", 1, "asset"), f"{also}: each needs its own")
        if first.channel == second.channel:
            also = f"channel {second.channel} is also the other participant's headset"
            raise self.error(("participants", 1, "channel"), f"{also}: each needs its own input")

    def calibration(self, value: Any) -> CalibrationPlan:
        key: Key = ("calibration",)
        t = self.table(key, value, ("steps", "reuse_profiles", "rom"))
        raw = t.get("steps", list(CALIBRATION_STEPS))
        if not isinstance(raw, list) or not all(isinstance(s, str) for s in raw):
            raise self.error((*key, "steps"), f"expected an array of step names, got {toml_type(raw)} {raw!r}")
        for step in raw:
            if step not in CALIBRATION_STEPS:
                raise self.error((*key, "steps"), f"unknown step {step!r} (accepted: {', '.join(CALIBRATION_STEPS)})")
        if raw != [s for s in CALIBRATION_STEPS if s in raw]:
            expected = f"expected each step at most once, in the order {', '.join(CALIBRATION_STEPS)}"
            raise self.error((*key, "steps"), f"{expected}; got {', '.join(raw)}")
        reuse = self.typed((*key, "reuse_profiles"), t.get("reuse_profiles", True), bool, "a boolean (true or false)")
        rom = self.typed((*key, "rom"), t.get("rom", "full"), str, "a string")
        if rom not in ROM_VIDEOS:
            raise self.error((*key, "rom"), f"unknown ROM video {rom!r} (accepted: {', '.join(ROM_VIDEOS)})")
        return CalibrationPlan(tuple(raw), reuse, rom)

    def subsession_kind(self, i: int, value: Any) -> str:
        key: Key = ("subsessions", i)
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table, got {toml_type(value)} {value!r}")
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
            expected = "expected 2 or 3 (topics to draw) or an array of topic strings"
            raise self.error(key, f"{expected}, got {toml_type(raw)} {raw!r}")
        topics = tuple(" ".join(x.split()) for x in raw)
        if not 1 <= len(topics) <= 3 or not all(topics):
            raise self.error(key, f"expected 1 to 3 non-empty topics, got {list(raw)!r}")
        for n, topic in enumerate(topics):
            if len(topic) > MAX_TOPIC_CHARS:
                too_long = f"topic {n + 1} has {len(topic)} characters"
                raise self.error(key, f"{too_long}: at most {MAX_TOPIC_CHARS} (what the operator reads out)")
        return topics


_CONVERSATION_KEYS = ("name", "kind", "topics", "target_s", "target_min", "max_s", "max_min")
_RETELLING_STEMS = ("watch", "watch_max", "tell_target", "tell_max", "retell_target", "retell_max")
_RETELLING_KEYS = ("name", "kind", "watcher", "video") + tuple(
    f"{stem}_{unit}" for stem in _RETELLING_STEMS for unit in ("s", "min")
)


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


def _read_subsession(ld: ProtocolLoader, i: int, value: Any, lookup: dict[str, str]) -> _Draft:
    kind = ld.subsession_kind(i, value)
    key: Key = ("subsessions", i)
    t = ld.table(key, value, _CONVERSATION_KEYS if kind == "conversation" else _RETELLING_KEYS, f"key for a {kind}")
    name = ld.name((*key, "name"), "subsession", t["name"])
    if kind == "conversation":
        limits = ld.limits(key, t, "target", "max", _CONVERSATION_TARGET_S)
        return _Draft(i, name, kind, ld.conversation_topics(i, t), limits)
    for required in ("watcher", "video"):
        if required not in t:
            raise ld.error(key, f"missing {required}")
    watcher = ld.typed((*key, "watcher"), t["watcher"], str, "a string")
    if watcher not in lookup:
        ids = ", ".join(k for k in lookup if k not in ROLES)
        neither = f"{watcher!r} is neither a role ({', '.join(ROLES)}) nor a participant id ({ids})"
        raise ld.error((*key, "watcher"), neither)
    # A cue name the playback machine maps to its clip, never a path here: a name, like the take's.
    video = ld.name((*key, "video"), "video cue", t["video"])
    times = {
        "watch": ld.limits(key, t, "watch", "watch_max", _WATCH_S),
        "tell": ld.limits(key, t, "tell_target", "tell_max", _TELL_TARGET_S),
        "retell": ld.limits(key, t, "retell_target", "retell_max", _RETELL_TARGET_S),
    }
    return _Draft(i, name, kind, watcher=lookup[watcher], video=video, times=times)


def _read_subsessions(ld: ProtocolLoader, value: Any, lookup: dict[str, str]) -> list[_Draft]:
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


def _draw(ld: ProtocolLoader, drafts: list[_Draft], topics_path: Path | None, seed: int) -> dict[int, tuple[str, ...]]:
    """Every conversation's topics by subsession index: the explicit ones, and the rest drawn."""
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


def _build(ld: ProtocolLoader, d: _Draft, topics: tuple[str, ...], pair: tuple[Participant, ...]) -> Subsession:
    if d.kind == "conversation":
        target_s, max_s = d.limits
        text = talk_text((pair[0].id, pair[1].id), topics, target_s, max_s)
        talk = Phase("talk", True, target_s, max_s, None, None, None, text, None, "pair")
        sub = Subsession(d.name, d.kind, topics, (talk,), None)
    else:
        assert d.watcher is not None and d.video is not None and d.times is not None
        other = next(p.id for p in pair if p.id != d.watcher)
        sub = Subsession(d.name, d.kind, (), retelling_phases(d.watcher, other, d.video, d.times), d.watcher)
    for phase in sub.phases:
        try:
            validate_name("take", phase_take_name(sub.name, phase))
        except InvalidNameError as exc:
            raise ld.error(("subsessions", d.index, "name"), f"the {phase.name} take's name: {exc}") from None
    return sub


def build_protocol(
    doc: TomlDocument,
    base_dir: Path,
    *,
    session: str | None = None,
    participants: Mapping[str, str] | None = None,
    seed: int | None = None,
) -> Protocol:
    """The protocol of a parsed file, overrides applied and topics drawn; raises :class:`ProtocolError`."""
    ld = ProtocolLoader(doc, base_dir)
    data = doc.data
    ld.table((), data, SECTIONS, "section")
    head = ld.table(("session",), data.get("session", {}), ("name", "seed", "topics"))
    name = ld.session(head, session)
    draw_seed = ld.seed(head, name, seed)
    topics_path = ld.topics_path(head)
    pair, lookup = ld.participants(data.get("participants"), participants)
    calibration = ld.calibration(data.get("calibration", {}))
    drafts = _read_subsessions(ld, data.get("subsessions"), lookup)
    topics = _draw(ld, drafts, topics_path, draw_seed)
    subs = tuple(_build(ld, d, topics.get(d.index, ()), pair) for d in drafts)
    return Protocol(name, pair, calibration, subs, doc.source, draw_seed)
