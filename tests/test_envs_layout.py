"""The envs layer's structure: small modules, no import of the package ``__init__`` and no
import circles inside it (imports inside functions and under ``TYPE_CHECKING`` count too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


ENVS = Path(__file__).resolve().parents[1] / "laeo_data" / "envs"
MAX_LINES = 600


def _module_name(path: Path) -> str:
    parts = path.relative_to(ENVS.parents[1]).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every ``laeo_data`` module the file imports, anywhere in it."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("laeo_data"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("laeo_data"):
                found.add(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}: relative import; use absolute laeo_data.envs... imports")
    return found


MODULES = {_module_name(p): _imports(p) for p in sorted(ENVS.rglob("*.py"))}


def test_the_layout_is_the_documented_one():
    for package in ("fetch", "sawyer"):
        for part in ("tasks", "env", "experts"):
            assert f"laeo_data.envs.{package}.{part}" in MODULES


def test_no_module_is_above_600_lines():
    long = {p.name: n for p in ENVS.rglob("*.py") if (n := len(p.read_text().splitlines())) > 600}
    assert not long, f"modules above {MAX_LINES} lines: {long}"


def test_nothing_imports_the_package_init_or_a_higher_layer():
    for module, imports in MODULES.items():
        assert "laeo_data" not in imports, f"{module} imports the package __init__"
        higher = {m for m in imports if not m.startswith(("laeo_data.envs", "laeo_data._gl"))}
        assert not higher, f"{module} imports {sorted(higher)} from above the envs layer"


def test_no_import_circles():
    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for dep in MODULES.get(todo.pop(), ()):
                if dep in MODULES and dep not in seen:
                    seen.add(dep)
                    todo.append(dep)
        return seen

    circles = [m for m in MODULES if m in reach(m)]
    assert not circles, f"modules on an import circle: {circles}"
