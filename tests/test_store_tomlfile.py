"""rig.store.tomlfile (TOML with the line of every key) and rig.store.tomlwriter (values back to TOML text)."""

from __future__ import annotations

import datetime
import doctest
import math
import os
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import rig.store.tomlwriter as tomlwriter
from rig.store.tomlfile import TomlFileError, index_lines, key_text, parse_toml, read_toml, toml_type
from rig.store.tomlwriter import toml_key, toml_value

TEXT = """\
# a comment
title = "x"

[storage]
root = "takes"
"quoted key" = 1
a.b = 2

[devices.left_mic]
url = "sim://"

[[subsessions]]
name = "one"
notes = \"\"\"
fake = 1
[not_a_table]
\"\"\"
[subsessions.extra]
k = 3

[[subsessions]]
name = "two"
"""


def test_every_table_entry_and_key_has_its_line():
    lines = index_lines(TEXT)
    assert lines[("title",)] == 2
    assert lines[("storage",)] == 4 and lines[("storage", "root")] == 5
    assert lines[("storage", "quoted key")] == 6 and lines[("storage", "a", "b")] == 7
    assert lines[("devices", "left_mic")] == 9 and lines[("devices", "left_mic", "url")] == 10
    assert lines[("subsessions",)] == 12 and lines[("subsessions", 0)] == 12
    assert lines[("subsessions", 0, "name")] == 13 and lines[("subsessions", 0, "notes")] == 14
    assert lines[("subsessions", 0, "extra")] == 18 and lines[("subsessions", 0, "extra", "k")] == 19
    assert lines[("subsessions", 1)] == 21 and lines[("subsessions", 1, "name")] == 22


def test_a_multi_line_string_is_no_key_or_table():
    lines = index_lines(TEXT)
    assert ("subsessions", 0, "fake") not in lines and ("not_a_table",) not in lines


def test_line_of_falls_back_to_the_nearest_table():
    doc = parse_toml(TEXT, source="f.toml")
    assert doc.data["subsessions"][1]["name"] == "two"
    assert doc.line_of(("storage", "missing")) == 4
    assert doc.line_of(("subsessions", 1, "kind")) == 21
    assert doc.line_of(("nowhere", "at", "all")) is None
    assert doc.line_of(()) is None


def test_the_error_reads_file_line_key_problem():
    assert str(TomlFileError("bad", "rig.toml", 12, "devices.audio")) == "rig.toml:12: devices.audio: bad"
    assert str(TomlFileError("bad", "rig.toml", None, "devices.audio")) == "rig.toml: devices.audio: bad"
    assert str(TomlFileError("bad", None, None, "k")) == "k: bad"
    assert str(TomlFileError("bad")) == "bad"
    err = TomlFileError("bad", "f", 3, "k")
    assert (err.message, err.path, err.line, err.key) == ("bad", "f", 3, "k") and isinstance(err, ValueError)


class _MyError(TomlFileError):
    pass


def test_a_syntax_error_names_the_line_and_raises_the_callers_class():
    with pytest.raises(_MyError) as err:
        parse_toml('a = 1\nb = "open\n', source="f.toml", error=_MyError)
    assert err.value.line == 2 and str(err.value).startswith("f.toml:2: TOML syntax: ")
    assert "(at line" not in str(err.value)
    with pytest.raises(TomlFileError) as err:
        parse_toml("a = 1\nb = [1,\n", source="f.toml")
    assert err.value.line == 2 and "end of document" in str(err.value)


def test_nesting_too_deep_is_an_error_not_a_crash():
    with pytest.raises(TomlFileError) as err:
        parse_toml("a = " + "[" * 100_000 + "]" * 100_000 + "\n", source="f.toml")
    assert str(err.value) == "f.toml: TOML nested too deep (arrays or tables within each other)"


def test_read_toml_refuses_what_is_no_small_text_file(tmp_path):
    good = tmp_path / "ok.toml"
    good.write_text("a = 1\n")
    doc = read_toml(good)
    assert doc.data == {"a": 1} and doc.source == os.fspath(good)
    with pytest.raises(TomlFileError, match=r"missing\.toml: cannot read: No such file or directory"):
        read_toml(tmp_path / "missing.toml")
    with pytest.raises(TomlFileError, match="cannot read: (Is a directory|it is a directory)"):
        read_toml(tmp_path)
    (tmp_path / "latin1.toml").write_bytes(b"a = '\xe9'\n")
    with pytest.raises(TomlFileError, match=r"cannot read: not UTF-8 text \(byte 5\)"):
        read_toml(tmp_path / "latin1.toml")
    (tmp_path / "big.toml").write_text("a = 1\n" * 100)
    with pytest.raises(_MyError, match="larger than 64 bytes"):
        read_toml(tmp_path / "big.toml", error=_MyError, limit=64)


def test_key_text_and_toml_type():
    assert key_text(("subsessions", 3, "kind")) == "subsessions[3].kind"
    assert key_text(("storage",)) == "storage" and key_text(()) == ""
    names = [toml_type(v) for v in (True, 1, 1.5, "s", {}, [], datetime.date(2024, 1, 1))]
    assert names == ["boolean", "integer", "float", "string", "table", "array", "date"]


# ---------------------------------------------------------------------------- the writer


def test_the_writer_docstring_examples_hold():
    assert doctest.testmod(tomlwriter, raise_on_error=False).failed == 0


def test_keys_are_bare_only_when_toml_allows():
    assert toml_key("left_mic-2") == "left_mic-2"
    assert toml_key("a.b") == '"a.b"' and toml_key("") == '""' and toml_key("ü") == '"ü"'


def test_what_cannot_be_written_is_a_type_error():
    with pytest.raises(TypeError, match="cannot write set as TOML"):
        toml_value({1})


_SCALARS = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=False),
    st.text(),
    st.dates(),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.text(max_size=8), _VALUES, max_size=5))
def test_written_values_read_back_equal(table):
    text = "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in table.items())
    assert tomllib.loads(text) == table


def test_nan_and_infinities_read_back():
    back = tomllib.loads(f"a = {toml_value(math.nan)}\nb = {toml_value(-math.inf)}\nc = {toml_value(math.inf)}\n")
    assert math.isnan(back["a"]) and back["b"] == -math.inf and back["c"] == math.inf
