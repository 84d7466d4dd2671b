"""The packages' import graph, drawn from the source: no circles, no hidden imports, no
imports of a package's own ``__init__`` from inside it, no module above 600 lines.

Every ``import`` counts, at any depth (inside functions too: a lazy import is still a
dependency, and a circle of lazy imports is a circle of modules that need each other). Imports
under ``if TYPE_CHECKING:`` never run, but a module that *uses* what one names at run time
still depends on the module that defines it: a runtime use of the name itself, or a call of a
method or property of the imported class on a value annotated with it (``recipe.stream`` runs
``recipes`` code even though only an annotation names ``Recipe``) is an edge. Importing
``a.b.c`` also runs the ``__init__`` of ``a.b`` (unless the importer is inside ``a.b``), so that
is an edge too.
"""

from __future__ import annotations

import ast
import itertools
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("laeo_data", "laeo_algo")
MAX_LINES = 600


@dataclass
class Module:
    name: str
    path: Path
    is_package: bool
    tree: ast.Module
    lines: int


@dataclass
class Graph:
    modules: dict[str, Module]
    edges: dict[str, dict[str, int]] = field(default_factory=dict)  # importer -> {target: line}
    init_imports: list[str] = field(default_factory=list)  # "module:line imports ..."
    hidden_imports: list[str] = field(default_factory=list)


def find_modules(root: Path, packages: Iterable[str]) -> dict[str, Module]:
    """Every ``.py`` file of ``packages`` under ``root``, by dotted module name."""
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts = parts[:-1]
            text = path.read_text()
            name = ".".join(parts)
            out[name] = Module(
                name, path, is_package, ast.parse(text, str(path)), len(text.splitlines())
            )
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_nodes(tree: ast.AST) -> Iterator[ast.AST]:
    """Every node at any depth, less the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _type_checking_imports(tree: ast.Module) -> Iterator[ast.ImportFrom]:
    """The ``from X import Y`` statements inside ``if TYPE_CHECKING:`` blocks."""
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.body:
                if isinstance(child, ast.ImportFrom):
                    yield child


def _class_members(tree: ast.Module, name: str) -> set[str]:
    """The methods and properties of class ``name`` defined in ``tree`` (code that runs when
    called), not its plain (dataclass) fields."""
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == name:
            return {
                b.name for b in node.body if isinstance(b, ast.FunctionDef | ast.AsyncFunctionDef)
            }
    return set()


def _annotation_nodes(tree: ast.AST) -> set[int]:
    """ids of every node inside an annotation (with postponed annotations they never run)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        parts = []
        if isinstance(node, ast.arg) and node.annotation is not None:
            parts.append(node.annotation)
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.returns:
            parts.append(node.returns)
        elif isinstance(node, ast.AnnAssign):
            parts.append(node.annotation)
        for part in parts:
            out.update(id(n) for n in ast.walk(part))
    return out


def _runtime_uses_of_type_checking_names(module: Module, modules: dict[str, Module]):
    """``(target module, line)`` for every run-time use of a name imported under
    ``TYPE_CHECKING`` from ``target``: the name itself outside annotations, or a method or
    property of that class read from a parameter annotated with it."""
    in_annotation = _annotation_nodes(module.tree)
    for imp in _type_checking_imports(module.tree):
        target = imp.module or ""
        if target not in modules:
            continue
        for alias in imp.names:
            local = alias.asname or alias.name
            members = _class_members(modules[target].tree, alias.name)
            for node in _runtime_nodes(module.tree):
                if (
                    isinstance(node, ast.Name)
                    and node.id == local
                    and isinstance(node.ctx, ast.Load)
                    and id(node) not in in_annotation
                ):
                    yield target, node.lineno
                if not members or not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                typed = {
                    a.arg
                    for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs)
                    if a.annotation is not None
                    and re.search(rf"\b{re.escape(local)}\b", ast.unparse(a.annotation))
                }
                for sub in ast.walk(node):
                    if (
                        isinstance(sub, ast.Attribute)
                        and isinstance(sub.value, ast.Name)
                        and sub.value.id in typed
                        and sub.attr in members
                    ):
                        yield target, sub.lineno


def _package_of(module: Module) -> str:
    return module.name if module.is_package else module.name.rpartition(".")[0]


def _ancestors(name: str) -> set[str]:
    """``a.b.c`` -> {``a``, ``a.b``, ``a.b.c``}."""
    parts = name.split(".")
    return {".".join(parts[: i + 1]) for i in range(len(parts))}


def build_graph(modules: dict[str, Module]) -> Graph:
    graph = Graph(modules)
    for module in modules.values():
        edges = graph.edges.setdefault(module.name, {})
        mine = _ancestors(module.name)

        def add(target: str, line: int, module: Module = module, edges=edges, mine=mine) -> None:
            # The packages above ``target`` run their __init__ first (the importer's own
            # ancestors have already run, or are running: they are not new edges).
            for package in sorted(_ancestors(target) - {target}):
                if package in modules and package not in mine:
                    edges.setdefault(package, line)
            if target in modules and target != module.name:
                edges.setdefault(target, line)

        for node in _runtime_nodes(module.tree):
            where = f"{module.name} ({module.path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)})"
            if isinstance(node, ast.Import):
                for alias in node.names:
                    add(alias.name, node.lineno)
                    if alias.name in mine and alias.name != module.name:
                        graph.init_imports.append(f"{where}: import {alias.name}")
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = _package_of(module).split(".")
                    base_parts = base_parts[: len(base_parts) - node.level + 1]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                if base == "importlib" and any(a.name == "import_module" for a in node.names):
                    graph.hidden_imports.append(f"{where}: from importlib import import_module")
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in modules:
                        add(sub, node.lineno)
                        continue
                    add(base, node.lineno)  # a name defined in ``base`` (its __init__ if a package)
                    if base in mine and base != module.name and base in modules:
                        graph.init_imports.append(
                            f"{where}: from {base} import {alias.name} (the package __init__)"
                        )
            elif isinstance(node, ast.Call):
                func = node.func
                hidden = (isinstance(func, ast.Name) and func.id == "__import__") or (
                    isinstance(func, ast.Attribute) and func.attr in ("import_module", "__import__")
                )
                if hidden:
                    graph.hidden_imports.append(f"{where}: {ast.unparse(node)[:80]}")
        for target, line in _runtime_uses_of_type_checking_names(module, modules):
            add(target, line)
    return graph


def cycles(graph: Graph) -> list[list[str]]:
    """The shortest circle through each module that is on one (Tarjan groups, then BFS)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    groups: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # recursion depth is bounded by the number of modules
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph.edges):
        if v not in index:
            visit(v)
    out: list[list[str]] = []
    seen: set[tuple[str, ...]] = set()
    for group in groups:
        for start in group:  # the shortest circle through each member: every circle is seen
            circle = _shortest_circle(graph, start, set(group))
            turn = circle.index(min(circle[:-1]))
            key = tuple(circle[turn:-1] + circle[:turn])
            if key not in seen:
                seen.add(key)
                out.append(circle)
    return out


def _shortest_circle(graph: Graph, start: str, members: set[str]) -> list[str]:
    """``[start, ..., start]``: the shortest path back to ``start`` inside ``members`` (BFS)."""
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph.edges.get(v, {})):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if w in members and w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{start} is in a strongly connected group but on no circle")


def describe_cycle(graph: Graph, circle: list[str]) -> str:
    steps = [f"{a} -> {b} (line {graph.edges[a][b]})" for a, b in itertools.pairwise(circle)]
    return " ; ".join(steps)


GRAPH = build_graph(find_modules(ROOT, PACKAGES))


def test_no_import_circles():
    found = [describe_cycle(GRAPH, c) for c in cycles(GRAPH)]
    assert not found, "import circles between package modules:\n" + "\n".join(found)


def test_no_hidden_imports():
    assert not GRAPH.hidden_imports, (
        "importlib.import_module / __import__ in package code (hides a dependency from this "
        "test; import the module normally):\n" + "\n".join(GRAPH.hidden_imports)
    )


def test_no_module_imports_its_own_package_init():
    assert not GRAPH.init_imports, (
        "modules that import their own package's __init__ from inside it (import the submodule "
        "that defines the name instead):\n" + "\n".join(GRAPH.init_imports)
    )


def test_no_module_above_600_lines():
    long = sorted(
        f"{m.path.relative_to(ROOT)}: {m.lines} lines"
        for m in GRAPH.modules.values()
        if m.lines > MAX_LINES
    )
    assert not long, f"modules above {MAX_LINES} lines (split them):\n" + "\n".join(long)


# --------------------------------------------------------------------------------------------
# The checker itself, on a made-up package: it must see what it claims to see.


def _fake_tree(tmp_path: Path, files: dict[str, str]) -> Graph:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return build_graph(find_modules(tmp_path, ["pkg"]))


def test_the_checker_sees_lazy_circles_hidden_imports_and_init_imports(tmp_path, monkeypatch):
    monkeypatch.setattr(__import__("sys").modules[__name__], "ROOT", tmp_path)
    graph = _fake_tree(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.a import f\n",
            "pkg/a.py": "from pkg import b\n\ndef f():\n    return b\n",
            "pkg/b.py": "def g():\n    from pkg.a import f\n    return f\n",  # lazy: still a circle
            "pkg/c.py": "import importlib\nm = importlib.import_module('pkg.a')\n",
            "pkg/d.py": "from pkg import f\n",  # f is not a submodule: the package __init__
            "pkg/e.py": (
                "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.f2 import X\n"
            ),
            "pkg/f2.py": "from pkg.e import TYPE_CHECKING\n",
            "pkg/sub/__init__.py": "from pkg.sub.x import y\n",
            "pkg/sub/x.py": "y = 1\n",
            "pkg/g.py": "from pkg.sub.x import y\n",  # runs pkg.sub's __init__ too
            "pkg/h.py": "from .a import f\nfrom . import b\n",  # relative imports resolve
            # A TYPE_CHECKING name used at run time: i reads a property of j's class, and j
            # imports i, so the two need each other although i imports j only for typing.
            "pkg/i.py": (
                "from __future__ import annotations\nfrom typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from pkg.j import R\n\n"
                "def use(r: R | None) -> R:\n    return r.stream\n"
            ),
            "pkg/j.py": (
                "class R:\n    size = 1\n\n    @property\n    def stream(self):\n"
                "        return 1\n\ndef build():\n    from pkg import i\n    return i\n"
            ),
            # Only annotations and a plain field: no edge.
            "pkg/k.py": (
                "from __future__ import annotations\nfrom typing import TYPE_CHECKING\n"
                "if TYPE_CHECKING:\n    from pkg.j import R\n\n"
                "def use(r: R) -> int:\n    return r.size\n"
            ),
        },
    )
    found = cycles(graph)
    assert [c for c in found if set(c) == {"pkg.a", "pkg.b"}], found
    assert not [c for c in found if "pkg.e" in c]  # TYPE_CHECKING imports never run
    assert [c for c in found if set(c) == {"pkg.i", "pkg.j"}], found  # ...unless used
    assert "pkg.j" not in graph.edges["pkg.k"]
    assert any("pkg.c" in h and "import_module" in h for h in graph.hidden_imports)
    assert any(i.startswith("pkg.d ") for i in graph.init_imports), graph.init_imports
    assert not any(i.startswith("pkg.a ") for i in graph.init_imports)  # b is a submodule
    assert {"pkg.sub", "pkg.sub.x"} <= set(graph.edges["pkg.g"])
    assert {"pkg.a", "pkg.b"} <= set(graph.edges["pkg.h"])
    assert "from pkg.a import f" not in describe_cycle(graph, found[0])  # steps, not source
    assert "line" in describe_cycle(graph, found[0])


# --------------------------------------------------------------------------------------------
# The layers (docs/architecture.md): what a few load-bearing modules may import.

#: laeo_data modules the file format may import (it never reaches up to recipes or the catalog).
FORMAT_MAY_IMPORT = {
    "laeo_data.dataset",
    "laeo_data.paths",
    "laeo_data.fileio",
    "laeo_data.versions",
}
#: Collection (episodes, shards, splits) stands below the recipes and the catalog.
COLLECTION = (
    "laeo_data.rollout",
    "laeo_data.behaviour",
    "laeo_data.shards",
    "laeo_data.assemble",
    "laeo_data.ray_backend",
    "laeo_data.collect",
)
ABOVE_COLLECTION = {
    "laeo_data.recipes",
    "laeo_data.build",
    "laeo_data.catalog",
    "laeo_data.hub",
    "laeo_data.fingerprint",
    "laeo_data",
}


def _package_imports(name: str) -> set[str]:
    return {t for t in GRAPH.edges[name] if t.split(".")[0] in PACKAGES}


def test_the_format_imports_nothing_above_it():
    for name in GRAPH.modules:
        if name == "laeo_data.format" or name.startswith("laeo_data.format."):
            above = {
                t
                for t in _package_imports(name)
                if not t.startswith("laeo_data.format") and t not in FORMAT_MAY_IMPORT
            }
            assert not above, f"{name} imports {sorted(above)} (the format stands below them)"


def test_collection_imports_nothing_above_it():
    for name in COLLECTION:
        above = _package_imports(name) & ABOVE_COLLECTION
        assert not above, f"{name} imports {sorted(above)} (collection stands below them)"
    assert _package_imports("laeo_data.ray_backend") == {"laeo_data.shards"}
