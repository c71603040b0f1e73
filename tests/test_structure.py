"""The shape of the production code (rig/, calibration/, sessions/, features/).

Three rules, each checked by a plain function over a source tree:

* no module is longer than :data:`MAX_LINES` lines;
* no import cycle, lazy or not: every ``import`` and ``from … import`` anywhere in a module
  (inside functions too) is an edge of the import graph;
* no module imports a private name of another module of the project (``from x import _y``,
  or ``x._y`` where ``x`` is a module): a name two modules need is public in its one home.

Each rule has an allow-list of today's exceptions, which may only shrink: an allowed module
that grows, or an entry that no longer applies, fails too, so the lists tighten as modules
are split. Every checker is also run on a small synthetic tree (``tmp_path``), so a checker
that stopped finding anything would fail.
"""

from __future__ import annotations

import ast
from collections import deque
from collections.abc import Iterator, Mapping
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRODUCTION = ("rig", "calibration", "sessions", "features")
MAX_LINES = 700

#: Modules allowed to be longer than MAX_LINES, with their line count (none today): each may shrink, none grow.
OVERSIZED: dict[str, int] = {}

#: Import edges allowed to close a cycle (importer, imported), each with what removes it (none today).
CYCLE_EDGES: dict[tuple[str, str], str] = {}

#: Private names a module may still import from another: (importer, home, name) (none today).
PRIVATE_IMPORTS: set[tuple[str, str, str]] = set()
MAX_FUNCTION_LINES = 120


# --------------------------------------------------------------------------- the source tree


class Module:
    """One module of the tree: its dotted name, its file, and whether it is a package's ``__init__``."""

    def __init__(self, name: str, path: Path, is_package: bool):
        self.name = name
        self.path = path
        self.is_package = is_package
        self._tree: ast.Module | None = None

    @property
    def package(self) -> str:
        """The package relative imports start from."""
        return self.name if self.is_package else self.name.rpartition(".")[0]

    @property
    def tree(self) -> ast.Module:
        if self._tree is None:
            self._tree = ast.parse(self.path.read_text(encoding="utf-8"), filename=str(self.path))
        return self._tree

    def line_count(self) -> int:
        return len(self.path.read_text(encoding="utf-8").splitlines())


def modules_of(root: Path, tops: tuple[str, ...] = PRODUCTION) -> dict[str, Module]:
    """Every module under ``root/<top>`` for each top-level package, by dotted name."""
    found = {}
    for top in tops:
        for path in sorted((root / top).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            name = ".".join(parts[:-1] if is_package else parts)
            found[name] = Module(name, path, is_package)
    return found


def _absolute(node: ast.ImportFrom, module: Module) -> str:
    """The module a ``from … import`` names, relative imports resolved."""
    if not node.level:
        return node.module or ""
    parts = module.package.split(".")
    base = parts[: len(parts) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _innermost(name: str, modules: Mapping[str, Module]) -> str | None:
    """``name`` or the innermost package of it that is a module of the tree (``None``: outside it)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def imported_modules(module: Module, modules: Mapping[str, Module]) -> Iterator[tuple[int, str]]:
    """``(line, module)`` for every module of the tree that ``module`` imports, anywhere in its file.

    ``from pkg import name`` imports the submodule ``pkg.name`` when there is one, else ``pkg``
    itself (its ``__init__`` defines the name).
    """
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                target = _innermost(alias.name, modules)
                if target is not None:
                    yield node.lineno, target
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, module)
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                target = submodule if submodule in modules else _innermost(base, modules)
                if target is not None:
                    yield node.lineno, target


# --------------------------------------------------------------------------- module size


def oversized_problems(modules: Mapping[str, Module], limit: int, allowed: Mapping[str, int]) -> list[str]:
    """Modules over ``limit`` lines that are not allowed, allowed ones that grew, and stale allowances."""
    problems = []
    for name, module in sorted(modules.items()):
        lines = module.line_count()
        if name in allowed:
            if lines > allowed[name]:
                problems.append(f"{module.path}: {lines} lines, more than the {allowed[name]} it is allowed")
            elif lines <= limit:
                problems.append(f"{module.path}: {lines} lines, within {limit}: remove {name!r} from the allow-list")
        elif lines > limit:
            problems.append(f"{module.path}: {lines} lines, over {limit}: split it by concept")
    problems += [f"{name!r} is allowed but does not exist: remove it" for name in sorted(set(allowed) - set(modules))]
    return problems


# --------------------------------------------------------------------------- import cycles


def import_graph(modules: Mapping[str, Module]) -> dict[str, dict[str, int]]:
    """Module → {imported module: line of its first import}; imports of oneself are left out."""
    graph: dict[str, dict[str, int]] = {}
    for name, module in modules.items():
        edges = graph.setdefault(name, {})
        for line, target in imported_modules(module, modules):
            if target != name:
                edges.setdefault(target, line)
    return graph


def strongly_connected(graph: Mapping[str, Mapping[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            for succ in successors:
                if succ not in index:
                    index[succ] = low[succ] = len(index)
                    stack.append(succ)
                    on_stack.add(succ)
                    work.append((succ, iter(sorted(graph.get(succ, ())))))
                    break
                if succ in on_stack:
                    low[node] = min(low[node], index[succ])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))
    return components


def _shortest_cycle(graph: Mapping[str, Mapping[str, int]], start: str, within: set[str]) -> list[str]:
    """The shortest chain ``start → … → start`` inside one component (breadth first)."""
    previous: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for succ in sorted(graph[node]):
            if succ not in within:
                continue
            if succ == start:
                chain = [node]
                while chain[-1] != start:
                    chain.append(previous[chain[-1]])
                return [start] + chain[::-1][1:] + [start] if len(chain) > 1 else [start, start]
            if succ not in previous:
                previous[succ] = node
                queue.append(succ)
    raise AssertionError(f"{start} is on no cycle of its component")


def import_cycles(graph: Mapping[str, Mapping[str, int]]) -> list[list[str]]:
    """Each cycle as a chain ``[a, b, …, a]``: per component, the shortest through each of its modules."""
    cycles, seen = [], set()
    for component in strongly_connected(graph):
        for start in component:
            chain = _shortest_cycle(graph, start, set(component))
            key = frozenset(zip(chain, chain[1:]))
            if key not in seen:
                seen.add(key)
                cycles.append(chain)
    return cycles


def cycle_problems(modules: Mapping[str, Module], allowed_edges: Mapping[tuple[str, str], str]) -> list[str]:
    """Import cycles once the allowed edges are taken out, and allowed edges that are no longer there."""
    graph = import_graph(modules)
    problems = []
    for (importer, imported), _ in sorted(allowed_edges.items()):
        if imported not in graph.get(importer, {}):
            problems.append(f"{importer} no longer imports {imported}: remove the edge from the allow-list")
        else:
            del graph[importer][imported]
    for chain in import_cycles(graph):
        steps = [f"{a} (line {graph[a][b]})" for a, b in zip(chain, chain[1:])]
        problems.append("import cycle: " + " -> ".join(steps + [chain[-1]]))
    return problems


# --------------------------------------------------------------------------- private names


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _dotted(node: ast.expr) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def private_imports(module: Module, modules: Mapping[str, Module]) -> Iterator[tuple[str, str, int]]:
    """``(home, name, line)`` for every private name ``module`` takes from another module of the tree."""
    bound: dict[str, str] = {}  # local name → the module of the tree it is
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    if alias.name in modules:
                        bound[alias.asname] = alias.name
                else:
                    top = alias.name.split(".")[0]
                    if top in modules:
                        bound[top] = top
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, module)
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                if submodule in modules:
                    bound[alias.asname or alias.name] = submodule
                home = submodule if submodule in modules else _innermost(base, modules)
                if _is_private(alias.name) and home is not None and home != module.name:
                    yield home.rpartition(".")[0] if home == submodule else home, alias.name, node.lineno
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            dotted = _dotted(node.value)
            if dotted is None or dotted.split(".")[0] not in bound:
                continue
            root, _, rest = dotted.partition(".")
            home = bound[root] + ("." + rest if rest else "")
            if home in modules and home != module.name:
                yield home, node.attr, node.lineno


def private_problems(modules: Mapping[str, Module], allowed: set[tuple[str, str, str]]) -> list[str]:
    """Private names taken from another module that are not allowed, and allowances no longer used."""
    problems, used = [], set()
    for name, module in sorted(modules.items()):
        for home, private, line in private_imports(module, modules):
            if (name, home, private) in allowed:
                used.add((name, home, private))
            else:
                problems.append(f"{module.path}:{line}: uses {home}.{private}: make it public in its one home")
    for entry in sorted(allowed - used):
        problems.append(f"{entry[0]} no longer uses {entry[1]}.{entry[2]}: remove it from the allow-list")
    return problems


# --------------------------------------------------------------------------- the rules, on the project


def test_no_module_over_700_lines():
    problems = oversized_problems(modules_of(ROOT), MAX_LINES, OVERSIZED)
    assert not problems, "\n".join(problems)


def test_no_import_cycle_lazy_or_not():
    problems = cycle_problems(modules_of(ROOT), CYCLE_EDGES)
    assert not problems, "\n".join(problems)


def test_no_private_name_from_another_module():
    problems = private_problems(modules_of(ROOT), PRIVATE_IMPORTS)
    assert not problems, "\n".join(problems)


def long_functions(modules: Mapping[str, Module], limit: int) -> list[str]:
    """``module:line name: n lines`` for every function or method longer than ``limit`` lines."""
    found = []
    for module in modules.values():
        for node in ast.walk(ast.parse(module.path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > limit:
                    found.append(f"{module.name}:{node.lineno} {node.name}: {length} lines, over {limit}")
    return sorted(found)


def test_no_function_over_120_lines():
    problems = long_functions(modules_of(ROOT), MAX_FUNCTION_LINES)
    assert not problems, "\n".join(problems)


# --------------------------------------------------------------------------- the checkers, on synthetic trees


def test_the_function_checker_finds_a_long_method(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(130))
    modules = _tree(tmp_path, {"pkg/__init__.py": "", "pkg/m.py": f"class C:\n    def long(self):\n{body}\n"})
    assert long_functions(modules, 120) == ["pkg.m:2 long: 131 lines, over 120"]
    assert long_functions(modules, 200) == []


def _tree(root: Path, files: dict[str, str]) -> dict[str, Module]:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return modules_of(root, ("pkg",))


def test_the_size_checker_finds_long_modules_growth_and_stale_allowances(tmp_path):
    modules = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/long.py": "x = 1\n" * 12,
            "pkg/grown.py": "x = 1\n" * 9,
            "pkg/split.py": "x = 1\n" * 3,
            "pkg/kept.py": "x = 1\n" * 8,
        },
    )
    problems = oversized_problems(modules, 5, {"pkg.grown": 8, "pkg.split": 9, "pkg.kept": 8, "pkg.gone": 7})
    assert len(problems) == 4, problems
    assert "grown.py: 9 lines, more than the 8" in problems[0]
    assert "long.py: 12 lines, over 5" in problems[1]
    assert "remove 'pkg.split'" in problems[2]
    assert "'pkg.gone' is allowed but does not exist" in problems[3]
    assert oversized_problems(modules, 20, {}) == []


def test_the_cycle_checker_sees_lazy_imports_and_reports_chains(tmp_path):
    modules = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "from .a import A\n",
            "pkg/a.py": "from pkg.b import B\nA = 1\n",
            "pkg/b.py": "B = 2\n\ndef later():\n    from . import c\n    return c\n",
            "pkg/c.py": "import pkg.a\n",
            "pkg/d.py": "from pkg import a\nimport os\n",
        },
    )
    problems = cycle_problems(modules, {})
    assert problems == ["import cycle: pkg.a (line 1) -> pkg.b (line 4) -> pkg.c (line 1) -> pkg.a"], problems
    assert cycle_problems(modules, {("pkg.b", "pkg.c"): "lazy"}) == []
    assert cycle_problems(modules, {("pkg.b", "pkg.c"): "lazy", ("pkg.d", "pkg.c"): "gone"}) == [
        "pkg.d no longer imports pkg.c: remove the edge from the allow-list"
    ]


def test_the_cycle_checker_counts_a_package_face_that_imports_back(tmp_path):
    modules = _tree(
        tmp_path, {"pkg/__init__.py": "from .a import A\nX = 1\n", "pkg/a.py": "from pkg import X\nA = X\n"}
    )
    assert cycle_problems(modules, {}) == ["import cycle: pkg (line 1) -> pkg.a (line 1) -> pkg"]


def test_the_private_name_checker_finds_every_spelling(tmp_path):
    modules = _tree(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/home.py": "_hidden = 1\n__version__ = '1'\n\ndef _own():\n    return _hidden\n",
            "pkg/sub/__init__.py": "",
            "pkg/sub/user.py": (
                "import os\nimport pkg.home\nimport pkg.home as h\nfrom pkg import home\n"
                "from pkg.home import __version__\n"
                "from ..home import _hidden\n\n"
                "def f():\n    os._exit\n    return pkg.home._hidden, h._own, home._hidden, __version__\n"
            ),
        },
    )
    problems = private_problems(modules, set())
    assert [p.split(": ", 1)[1] for p in problems] == [
        "uses pkg.home._hidden: make it public in its one home",
        "uses pkg.home._hidden: make it public in its one home",
        "uses pkg.home._own: make it public in its one home",
        "uses pkg.home._hidden: make it public in its one home",
    ], problems
    assert [p.split(":")[1] for p in problems] == ["6", "10", "10", "10"]
    allowed = {("pkg.sub.user", "pkg.home", "_hidden"), ("pkg.sub.user", "pkg.home", "_own"), ("pkg.x", "pkg.y", "_z")}
    assert private_problems(modules, allowed) == ["pkg.x no longer uses pkg.y._z: remove it from the allow-list"]
