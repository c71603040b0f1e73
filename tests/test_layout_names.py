"""A take's file names are spelled in one place, rig/store/layout.py: everything else names them through it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from rig.store import layout

ROOT = Path(__file__).resolve().parents[1]
PRODUCTION = ("rig", "calibration", "sessions", "features")
#: Every file name of a take (layout's constants that name a file, not a folder).
TAKE_FILES = sorted({
    value for name, value in vars(layout).items()
    if name.isupper() and isinstance(value, str) and "." in value
})  # fmt: skip
#: Files that are not a take's although they share a name: the simulator's ground-truth folder
#: has an ``events.jsonl`` of its own (rig.sim.truth writes and reads it).
NOT_A_TAKE = {("rig/sim/truth.py", "events.jsonl")}
_NAME = re.compile(r"(?<![\w.{-])(" + "|".join(re.escape(n) for n in TAKE_FILES) + r")(?![\w.])")


def _docstrings(tree: ast.AST) -> set[int]:
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                found.add(id(first.value))
    return found


def spelled_names(source: str) -> list[tuple[int, str]]:
    """``(line, file name)`` for every string literal (docstrings aside) that spells a take's file name."""
    tree = ast.parse(source)
    skip = _docstrings(tree)
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            hits += [(node.lineno, m.group(1)) for m in _NAME.finditer(node.value)]
    return sorted(hits)


def _modules():
    for top in PRODUCTION:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel != "rig/store/layout.py":
                yield pytest.param(path, id=rel)


def test_the_layout_names_every_file():
    assert {"take.json", "events.jsonl", "packets.rec", "modeldef.rec", "stream.json", "motion.npz", "input.rf64",
            "blocks.rec", "events.rec", "sync.npz", "sync.json", "box_events.jsonl"} <= set(TAKE_FILES)  # fmt: skip


@pytest.mark.parametrize("path", list(_modules()))
def test_no_take_file_name_is_spelled_outside_the_layout(path):
    rel = path.relative_to(ROOT).as_posix()
    hits = [(line, name) for line, name in spelled_names(path.read_text()) if (rel, name) not in NOT_A_TAKE]
    assert not hits, "\n".join(f"{rel}:{line}: {name!r}: name it through rig.store.layout" for line, name in hits)


def test_the_check_sees_literals_and_f_strings_but_not_docstrings_or_other_names():
    source = '''
"""The module reads take.json (a docstring may say so)."""
def f(take):
    """Reads mocap/packets.rec."""
    a = take / "take.json"
    b = f"{take}/audio/input.rf64"
    c = "events.jsonl.bak is not a take file, nor is my_stream.json"
    d = take / MANIFEST
'''
    assert spelled_names(source) == [(5, "take.json"), (6, "input.rf64")]
