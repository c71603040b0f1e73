"""The rooms of ARCHITECTURE.md import only rooms on their own floor or below."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FLOOR = {
    "rig.natnet": 1, "rig.timebase": 1, "rig.store": 1, "rig.devices": 1,
    "rig.audio": 2, "rig.pulse": 2, "rig.take": 2, "rig.bus": 2, "rig.export": 2, "rig.lsl": 2,
    "rig.recorders": 3, "rig.handoff": 3,
    "rig.coordinator": 4,
    "calibration": 5, "sessions": 5, "features": 5,
    "rig.cli": 6,
}  # fmt: skip
SIM_MAY_USE = {"rig.natnet", "rig.devices", "rig.store", "rig.sim"}


def room_of(module: str) -> str | None:
    parts = module.split(".")
    for n in (2, 1):
        name = ".".join(parts[:n])
        if name in FLOOR or name == "rig.sim":
            return name
    return None


def imports_of(path: Path, package: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                found.append((node.lineno, ".".join(base + ([node.module] if node.module else []))))
            elif node.module:
                found.append((node.lineno, node.module))
    return found


def modules():
    for top in ("rig", "calibration", "sessions", "features"):
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            package = ".".join(parts[:-1]) if parts[-1] == "__init__" else ".".join(parts[:-1])
            module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            yield pytest.param(path, module, package, id=module)


@pytest.mark.parametrize("path, module, package", list(modules()))
def test_imports_respect_the_floors(path, module, package):
    mine = room_of(module)
    if mine is None:
        return  # rig/__init__.py and the like
    bad = []
    for line, imported in imports_of(path, package):
        theirs = room_of(imported)
        if theirs is None or theirs == mine:
            continue
        if mine == "rig.sim":
            if theirs not in SIM_MAY_USE:
                bad.append(f"{path.name}:{line} imports {imported} (rig.sim uses floor 1 only: rig.natnet, rig.devices, rig.store)")
        elif theirs == "rig.sim":
            if mine != "rig.cli":
                bad.append(f"{path.name}:{line} imports {imported} (only the CLI may start the sim)")
        elif FLOOR[theirs] > FLOOR[mine]:
            bad.append(f"{path.name}:{line} imports {imported} (floor {FLOOR[theirs]}) from floor {FLOOR[mine]}")
    assert not bad, "\n".join(bad)
