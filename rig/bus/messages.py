"""The bus schema: control requests and replies, status and hand-off messages.

Control is request/reply with JSON objects: a request names its command in ``"cmd"``
and carries its arguments as the other keys; a reply says ``"ok"`` and, when not ok,
why in ``"error"``::

    >>> from rig.bus.messages import encode_request, parse_request, encode_reply, parse_reply
    >>> parse_request(encode_request("start_take", name="s01_t003"))
    ('start_take', {'name': 's01_t003'})
    >>> parse_reply(encode_reply(False, error="no take is recording"))
    {'ok': False, 'error': 'no take is recording'}
    >>> parse_request(b"[1, 2]")
    Traceback (most recent call last):
    ...
    rig.bus.errors.BusMessageError: body: a request must be a JSON object, not a list

Status and hand-off are PUB multipart messages ``[topic, json-object]`` with topics
``status.mocap``, ``status.audio``, ``status.pulse``, ``status.coordinator`` and
``take.ready`` (see :func:`encode_topic_message` and :func:`parse_topic_message`).

Every parser raises :class:`~rig.bus.errors.BusMessageError` naming the field at
fault; servers turn that into an ``ok=false`` reply and keep serving.
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection, Mapping, Sequence
from typing import Any

import numpy as np

from .errors import BusMessageError

__all__ = [
    "CONTROL_COMMANDS",
    "STATUS_MOCAP",
    "STATUS_AUDIO",
    "STATUS_PULSE",
    "STATUS_COORDINATOR",
    "STATUS_TOPICS",
    "TAKE_READY",
    "MAX_MESSAGE_BYTES",
    "is_command_name",
    "encode_request",
    "parse_request",
    "encode_reply",
    "error_reply",
    "parse_reply",
    "validate_topic",
    "encode_topic_message",
    "parse_topic_message",
]

#: The coordinator's commands; a :class:`~rig.bus.control.ControlServer` serves whichever it has handlers for.
CONTROL_COMMANDS = ("start_take", "stop_take", "mark", "status", "shutdown")

STATUS_MOCAP = "status.mocap"
STATUS_AUDIO = "status.audio"
STATUS_PULSE = "status.pulse"
STATUS_COORDINATOR = "status.coordinator"
STATUS_TOPICS = (STATUS_MOCAP, STATUS_AUDIO, STATUS_PULSE, STATUS_COORDINATOR)
TAKE_READY = "take.ready"

#: Servers drop peers that send more than this in one message (a status or command is a few kB).
MAX_MESSAGE_BYTES = 1 << 20

_CMD_RE = re.compile(r"[a-z][a-z0-9_]{0,63}")
_TOPIC_RE = re.compile(r"(status|take)\.[a-z0-9_]+(\.[a-z0-9_]+)*")


def is_command_name(name: Any) -> bool:
    """Whether ``name`` can be a control command (lowercase letters, digits and ``_``, starting with a letter)."""
    return isinstance(name, str) and _CMD_RE.fullmatch(name) is not None


def _dumps(obj: Mapping[str, Any], field: str) -> bytes:
    try:
        # allow_nan=False: NaN/Infinity are not JSON and other languages' parsers reject them.
        return json.dumps(obj, allow_nan=False, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise BusMessageError(field, f"not JSON-serializable ({exc}); use None for a missing number") from None


#: Messages nest a few levels (a status holds objects of lists): deeper is refused before parsing, since
#: the JSON parser recurses once per level and a 400 KB message of brackets would exhaust the stack.
MAX_DEPTH = 32
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def json_depth(data: bytes) -> int:
    """How deep ``data`` (JSON text) nests arrays and objects, brackets inside strings aside."""
    code = np.frombuffer(_STRING.sub(b'""', data), np.uint8)
    steps = (code == ord("[")).astype(np.int32) + (code == ord("{")) - (code == ord("]")) - (code == ord("}"))
    return int(np.cumsum(steps).max()) if steps.size else 0


def _loads_object(data: bytes | str, what: str) -> dict[str, Any]:
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise BusMessageError("body", f"{what} of {len(raw)} bytes is over the {MAX_MESSAGE_BYTES}-byte limit")
    depth = json_depth(raw)
    if depth > MAX_DEPTH:
        raise BusMessageError("body", f"{what} nests {depth} levels deep (at most {MAX_DEPTH})")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise BusMessageError("body", f"{what} is not UTF-8 text") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise BusMessageError("body", f"{what} is not JSON ({exc.msg} at character {exc.pos})") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts (sys.get_int_max_str_digits)
        raise BusMessageError("body", f"{what} is not JSON the rig reads ({exc})") from None
    except RecursionError:  # cannot happen below MAX_DEPTH; a parser error is never the server's end
        raise BusMessageError("body", f"{what} nests too deep") from None
    if not isinstance(obj, dict):
        raise BusMessageError("body", f"{what} must be a JSON object, not {_json_type(obj)}")
    return obj


def _reject_constant(name: str) -> Any:
    raise BusMessageError("body", f"{name} is not JSON")


def _json_type(value: Any) -> str:
    return {
        dict: "an object",
        list: "a list",
        str: "a string",
        bool: "a boolean",
        int: "a number",
        float: "a number",
    }.get(type(value), "null" if value is None else type(value).__name__)


def _check_cmd(cmd: Any, known: Collection[str] | None) -> str:
    if not isinstance(cmd, str):
        raise BusMessageError("cmd", f"must be a string, not {_json_type(cmd)}")
    if not _CMD_RE.fullmatch(cmd):
        raise BusMessageError("cmd", f"{cmd[:80]!r} is not a command name (lowercase letters, digits, _)")
    if known is not None and cmd not in known:
        raise BusMessageError("cmd", f"unknown command {cmd!r}; known: {', '.join(sorted(known)) or '(none)'}")
    return cmd


def encode_request(cmd: str, /, **args: Any) -> bytes:
    """The JSON body of a control request ``{"cmd": cmd, **args}``."""
    _check_cmd(cmd, None)
    if "cmd" in args:
        raise BusMessageError("cmd", "given twice (as the command and as an argument)")
    return _dumps({"cmd": cmd, **args}, "args")


def parse_request(data: bytes | str, known: Collection[str] | None = None) -> tuple[str, dict[str, Any]]:
    """``(cmd, args)`` of a control request; ``known`` restricts the commands accepted."""
    obj = _loads_object(data, "a request")
    if "cmd" not in obj:
        raise BusMessageError("cmd", 'missing: a request is {"cmd": <name>, ...}')
    cmd = _check_cmd(obj.pop("cmd"), known)
    return cmd, obj


def encode_reply(ok: bool, /, **fields: Any) -> bytes:
    """The JSON body of a control reply ``{"ok": ok, **fields}``; ``error`` is required when not ok."""
    if not isinstance(ok, bool):
        raise BusMessageError("ok", f"must be a boolean, not {_json_type(ok)}")
    if "ok" in fields:
        raise BusMessageError("ok", "given twice")
    if not ok and not isinstance(fields.get("error"), str):
        raise BusMessageError("error", "a reply with ok=false needs an error text")
    return _dumps({"ok": ok, **fields}, "reply")


def error_reply(error: str, **fields: Any) -> bytes:
    """An ``ok=false`` reply; never raises (fields that do not serialize are dropped)."""
    try:
        return encode_reply(False, error=str(error), **fields)
    except BusMessageError:
        return encode_reply(False, error=str(error))


def parse_reply(data: bytes | str) -> dict[str, Any]:
    """The reply object, checked: ``ok`` is a boolean and ``error`` a string when not ok."""
    obj = _loads_object(data, "a reply")
    if "ok" not in obj:
        raise BusMessageError("ok", 'missing: a reply is {"ok": <bool>, ...}')
    if not isinstance(obj["ok"], bool):
        raise BusMessageError("ok", f"must be a boolean, not {_json_type(obj['ok'])}")
    if not obj["ok"] and not isinstance(obj.get("error"), str):
        raise BusMessageError("error", "missing or not a string in a reply with ok=false")
    return obj


def validate_topic(topic: Any, prefix: str | None = None) -> str:
    """``topic`` if it is a bus topic (``status.<name>`` or ``take.<name>``, lowercase), optionally under ``prefix``."""
    if not isinstance(topic, str):
        raise BusMessageError("topic", f"must be a string, not {type(topic).__name__}")
    if not _TOPIC_RE.fullmatch(topic) or len(topic) > 128:
        raise BusMessageError("topic", f"{topic[:80]!r} is not a bus topic like 'status.mocap' or 'take.ready'")
    if prefix is not None and not topic.startswith(prefix):
        raise BusMessageError("topic", f"{topic!r} is not under {prefix!r}")
    return topic


def encode_topic_message(topic: str, payload: Mapping[str, Any]) -> list[bytes]:
    """The frames ``[topic, json]`` of a PUB message."""
    validate_topic(topic)
    if not isinstance(payload, Mapping):
        raise BusMessageError("payload", f"must be a mapping, not {type(payload).__name__}")
    return [topic.encode("ascii"), _dumps(dict(payload), "payload")]


def parse_topic_message(frames: Sequence[bytes]) -> tuple[str, dict[str, Any]]:
    """``(topic, payload)`` of a PUB message's frames."""
    if len(frames) != 2:
        raise BusMessageError("body", f"a topic message has 2 frames (topic, JSON), not {len(frames)}")
    try:
        topic = frames[0].decode("ascii")
    except UnicodeDecodeError:
        raise BusMessageError("topic", "is not ASCII") from None
    validate_topic(topic)
    return topic, _loads_object(frames[1], "a payload")
