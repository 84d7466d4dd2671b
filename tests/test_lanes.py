"""Every test module declares its lane, and a dataset-building test cannot be left in the fast one.

The lanes are described in ``tests/conftest.py``: ``pytestmark = pytest.mark.fast`` or
``pytestmark = pytest.mark.slow`` at module level, ``@pytest.mark.slow`` on a slow test of a
fast module; ``pytest -m "not slow"`` is the fast lane.
"""

from __future__ import annotations

import ast
import importlib.util
import tomllib
from pathlib import Path
from types import SimpleNamespace

import pytest

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow

TESTS = Path(__file__).resolve().parent
LANES = ("fast", "slow")


def module_lanes(tree: ast.Module) -> list[str]:
    """The lanes (``fast``/``slow``) a module's top-level ``pytestmark = ...`` names."""
    lanes = []
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets
        ):
            values = (
                node.value.elts if isinstance(node.value, ast.List | ast.Tuple) else [node.value]
            )
            lanes += [m for v in values for m in LANES if ast.unparse(v) == f"pytest.mark.{m}"]
    return lanes


def lane_modules() -> list[Path]:
    return sorted(TESTS.glob("test_*.py"))


def test_every_test_module_declares_exactly_one_lane() -> None:
    assert len(lane_modules()) > 30
    bad = {}
    for path in lane_modules():
        lanes = module_lanes(ast.parse(path.read_text(), filename=str(path)))
        if len(lanes) != 1:
            bad[path.name] = lanes
    assert not bad, (
        "each tests/test_*.py module needs one module-level lane, "
        "`pytestmark = pytest.mark.fast` or `pytestmark = pytest.mark.slow` "
        f"(tests/conftest.py); these have {bad}"
    )


def test_a_slow_module_does_not_mark_its_tests_again() -> None:
    repeated = []
    for path in lane_modules():
        tree = ast.parse(path.read_text(), filename=str(path))
        if module_lanes(tree) != ["slow"]:
            continue
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and any(
                ast.unparse(d) == "pytest.mark.slow" for d in node.decorator_list
            ):
                repeated.append(f"{path.name}::{node.name}")
    assert not repeated, f"already slow through their module's pytestmark: {repeated}"


def test_the_lane_markers_are_registered_and_strict() -> None:
    config = tomllib.loads((TESTS.parent / "pyproject.toml").read_text())["tool"]["pytest"]
    options = config["ini_options"]
    registered = {m.split(":")[0].strip() for m in options["markers"]}
    assert set(LANES) <= registered
    assert "--strict-markers" in options["addopts"].split()


def load_conftest():
    spec = importlib.util.spec_from_file_location("lanes_conftest", TESTS / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def fake_item(nodeid: str, fixtures: list[str], slow: bool) -> SimpleNamespace:
    marker = SimpleNamespace(name="slow") if slow else None
    return SimpleNamespace(
        nodeid=nodeid,
        fixturenames=fixtures,
        get_closest_marker=lambda name: marker if name == "slow" else None,
    )


def test_a_building_test_not_marked_slow_stops_the_collection() -> None:
    conftest = load_conftest()
    fine = [
        fake_item("tests/test_a.py::test_marked", ["build_small", "built_root"], slow=True),
        fake_item("tests/test_a.py::test_no_build", ["tmp_path"], slow=False),
    ]
    conftest.pytest_collection_modifyitems(None, fine)  # no error
    unmarked = fake_item("tests/test_a.py::test_unmarked[x]", ["tmp_path", "built_root"], False)
    with pytest.raises(pytest.UsageError, match=r"test_unmarked\[x\] \(built_root\)"):
        conftest.pytest_collection_modifyitems(None, [*fine, unmarked])
