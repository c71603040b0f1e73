"""Reading a TOML file that a person wrote, knowing the line of every key, so that a mistake reads
``file:line: key: problem``.

::

    from rig.store.tomlfile import TomlFileError, read_toml

    doc = read_toml("rig.toml")                     # TomlFileError if unreadable or not TOML
    doc.data["devices"]                             # what tomllib.loads gives
    doc.line_of(("devices", "audio"))               # the key's line, else its nearest table's (or None)
    raise TomlFileError("unknown kind", doc.source, doc.line_of(key), key_text(key))

A key is a path of names and array indices, ``("subsessions", 3, "kind")`` for the ``kind`` of
the fourth ``[[subsessions]]`` (:func:`key_text` writes it ``subsessions[3].kind``). The line
index is found by scanning the text (tomllib reports no positions): it knows table headers,
array-of-tables entries, ``key =`` lines and skips multi-line strings. That is enough for
messages, not a second parser: a key it cannot place gets its nearest table's line.

Callers with their own error class (a subclass of :class:`TomlFileError`) pass it as ``error``,
so a syntax error or an unreadable file raises the class their callers catch.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from rig.store.textfile import TEXT_LIMIT, read_text_file

from rig.store.errors import StoreError

__all__ = ["Key", "TomlFileError", "TomlDocument", "parse_toml", "read_toml", "index_lines", "key_text", "toml_type"]

#: A key's path: table and key names, and the 0-based index of an array-of-tables entry.
Key = tuple[str | int, ...]

_HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]#]+?)\s*\]\]?\s*(?:#.*)?$")
_KEY_PART = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_KEY_LINE = re.compile(rf"^\s*({_KEY_PART}(?:\s*\.\s*{_KEY_PART})*)\s*=")
_KEY_SPLIT = re.compile(_KEY_PART)
_TOML_POSITION = re.compile(r"\(at line (\d+), column (\d+)\)")


class TomlFileError(StoreError, ValueError):
    """A file that cannot be used; ``path``, ``line`` (1-based) and ``key`` say where, ``None`` when unknown.

    ``str()`` reads ``rig.toml:12: devices.audio: <message>``; parts that are unknown are left out.
    """

    def __init__(self, message: str, path: str | None = None, line: int | None = None, key: str | None = None) -> None:
        self.message = message
        self.path = path
        self.line = line
        self.key = key
        where = "" if path is None else (f"{path}:{line}: " if line is not None else f"{path}: ")
        super().__init__(f"{where}{key + ': ' if key else ''}{message}")


@dataclass(frozen=True)
class TomlDocument:
    """A parsed TOML text: ``data`` as tomllib gives it, and where each key of it was written."""

    text: str
    data: dict[str, Any]
    source: str = "<string>"

    @cached_property  # only a mistake needs it: scanned on the first error, not for every file
    def lines(self) -> dict[Key, int]:
        """The first line of every table, array-of-tables entry and key (:func:`index_lines`)."""
        return index_lines(self.text)

    def line_of(self, key: Key) -> int | None:
        """The line of ``key``, else of the nearest table or entry that encloses it; ``None`` for ``()``."""
        lines = self.lines
        while key:
            if key in lines:
                return lines[key]
            key = key[:-1]
        return None


def parse_toml(text: str, *, source: str = "<string>", error: type[TomlFileError] = TomlFileError) -> TomlDocument:
    """Parse ``text``; a syntax error raises ``error`` naming ``source`` and the line tomllib reports."""
    try:
        data = tomllib.loads(text)
    except RecursionError:  # tomllib recurses once per nesting level
        raise error("TOML nested too deep (arrays or tables within each other)", source) from None
    except tomllib.TOMLDecodeError as exc:
        message, line = _syntax_position(str(exc), text)
        raise error(f"TOML syntax: {message}", source, line) from None
    return TomlDocument(text, data, source)


def read_toml(
    path: str | os.PathLike[str], *, error: type[TomlFileError] = TomlFileError, limit: int = TEXT_LIMIT
) -> TomlDocument:
    """Read the regular file ``path`` (at most ``limit`` bytes of UTF-8, :func:`rig.store.textfile.read_text_file`)
    and parse it; an unreadable file raises ``error`` too, so callers have one exception to report."""
    source = os.fspath(path)
    try:
        text = read_text_file(os.path.expanduser(source), limit=limit)
    except OSError as exc:
        raise error(f"cannot read: {exc.strerror or exc}", source) from None
    except ValueError as exc:
        raise error(f"cannot read: {exc}", source) from None
    return parse_toml(text, source=source, error=error)


def _syntax_position(message: str, text: str) -> tuple[str, int | None]:
    """tomllib's message without its ``(at line L, column C)``, and ``L``; the last line for a truncated text."""
    m = _TOML_POSITION.search(message)
    if m:
        return message[: m.start()].rstrip(), int(m.group(1))
    if "end of document" in message:
        return message, max(1, len(text.splitlines()))
    return message, None


def key_text(key: Key) -> str:
    """``key`` as a message writes it: ``subsessions[3].kind``; ``""`` for ``()``."""
    out = ""
    for part in key:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def toml_type(value: Any) -> str:
    """The TOML name of a parsed value's type: ``string``, ``integer``, ``float``, ``boolean``, ``table``, ``array``."""
    if isinstance(value, bool):
        return "boolean"
    for t, name in ((str, "string"), (int, "integer"), (float, "float"), (dict, "table"), (list, "array")):
        if isinstance(value, t):
            return name
    return type(value).__name__  # datetime, date, time


def _dotted(text: str) -> tuple[str, ...]:
    return tuple(p[1:-1] if p[:1] in "\"'" else p for p in _KEY_SPLIT.findall(text))


def _table_path(parts: tuple[str, ...], arrays: dict[Key, int]) -> Key:
    # A header below an array of tables ([a.b] after [[a]]) belongs to the array's last entry.
    out: Key = ()
    for part in parts:
        out = (*out, part)
        if out in arrays:
            out = (*out, arrays[out])
    return out


def index_lines(text: str) -> dict[Key, int]:
    """The first line of every table, array-of-tables entry and key, by path like ``("subsessions", 2, "kind")``.

    An array of tables is found under its own path too (the line of its first entry). Best effort.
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
