"""Shared fixtures: one data root per test session, never the user's ~/.laeo.

Every named dataset a test needs is built once per session, into one shared folder
(:func:`build_small`), whichever test asks first; the tests that read it share that file.

``pytest -m "not slow"`` is the fast lane: it leaves out every test marked ``slow``, which
includes every test that asks for a built named dataset (marked here, see
:func:`pytest_collection_modifyitems`), end-to-end training runs and the experiments run.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: Fixtures that build named datasets: a test that requests one is slow (builds take seconds
#: to minutes), so the fast lane skips it.
BUILDING_FIXTURES = frozenset({"build_small", "built_root"})

#: Slow tests in files whose decorators their owners keep (node id suffixes); each costs
#: tens of seconds on 2 cores (``pytest --durations``).
SLOW_ELSEWHERE: tuple[str, ...] = ()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark as ``slow`` every test that builds named datasets or is listed in SLOW_ELSEWHERE."""
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if fixtures & BUILDING_FIXTURES or item.nodeid.endswith(SLOW_ELSEWHERE):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def built_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the session builds named datasets (small variants), shared by all tests.

    ``LAEO_TEST_DATA_DIR`` keeps builds between runs (handy locally); otherwise a fresh folder.
    """
    root = os.environ.get("LAEO_TEST_DATA_DIR")
    return Path(root) if root else tmp_path_factory.mktemp("laeo-datasets")


@pytest.fixture(scope="session")
def build_small(built_root: Path):
    """``build(name)``: the path of the named dataset (``"name"``, latest recipe version, or
    ``"name-vN"``), built into the session root on first use and shared by every later test."""
    from laeo_data import recipes

    def build(name: str) -> Path:
        return recipes.build(name, root=built_root, progress=False)

    return build
