"""Writing values as TOML text that :mod:`tomllib` reads back to the same values.

::

    >>> from rig.store.tomlwriter import toml_key, toml_value
    >>> toml_key("left mic"), toml_value({"url": "sim://", "kind": "audio"})
    ('"left mic"', '{ url = "sim://", kind = "audio" }')
    >>> toml_value(0.1), toml_value(float("inf")), toml_value([1, True])
    ('0.1', 'inf', '[1, true]')

Strings are basic strings with every control character escaped, floats the shortest text that
reads back to the same float (``nan`` and ``inf`` included), tables inline.
"""

from __future__ import annotations

import datetime
import math
import re
from typing import Any

__all__ = ["toml_key", "toml_string", "toml_value"]

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r", '"': '\\"', "\\": "\\\\"}


def toml_key(key: str) -> str:
    """``key`` bare when TOML allows it (letters, digits, ``_``, ``-``), else quoted."""
    return key if _BARE_KEY.fullmatch(key) else toml_string(key)


def toml_string(s: str) -> str:
    """``s`` as a TOML basic string."""
    # TOML basic strings forbid raw control characters (U+0000-001F, U+007F).
    chars = []
    for c in s:
        if c in _ESCAPES:
            chars.append(_ESCAPES[c])
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            chars.append(f"\\u{ord(c):04X}")
        else:
            chars.append(c)
    return '"' + "".join(chars) + '"'


def toml_value(value: Any) -> str:
    """A boolean, number, string, date or time, array or table as TOML; :class:`TypeError` for anything else."""
    if isinstance(value, bool):  # before int: bool is an int
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # shortest text that reads back to the same float
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (datetime.datetime, datetime.date, datetime.time)):
        return value.isoformat()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{toml_key(str(k))} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
