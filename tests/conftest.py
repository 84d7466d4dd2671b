"""Shared fixtures: one data root per test session, never the user's ~/.laeo; the test lanes.

Every named dataset a test needs is built once per session, into one shared folder
(:func:`build_small`), whichever test asks first; the tests that read it share that file.
The suite runs on every usable CPU (pytest-xdist, ``-n auto --dist loadfile`` in
pyproject.toml: a module's tests stay on one worker, so its module-scoped fixtures are made
once; on the 2-core machine this measured faster than ``--dist worksteal``). The workers
share that folder, and a build's file lock makes a second worker wait for the first's file
instead of building it again. ``-n 0`` runs serially.

Lanes are markers on the tests themselves. Every ``tests/test_*.py`` module declares one at
module level (``tests/test_lanes.py`` fails naming a module that does not):
``pytestmark = pytest.mark.fast`` (its tests are fast except the ones decorated
``@pytest.mark.slow``) or ``pytestmark = pytest.mark.slow`` (the whole module is slow).
``pytest -m "not slow"`` is the fast lane: it leaves out every test marked ``slow``, which
includes every test that asks for a built named dataset, the end-to-end training runs, the
experiments run and the tests over ~2 s in ``pytest -m "not slow" --durations=30`` on the
shared 2-core machine (compile-heavy JAX tests, fits, a strict rebuild). A test that requests
a dataset-building fixture (:data:`BUILDING_FIXTURES`, directly or through another fixture)
without a ``slow`` mark stops the collection with an error naming it
(:func:`pytest_collection_modifyitems`). ``--strict-markers`` (pyproject.toml) makes a
misspelt marker an error too.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The presets' compute_dtype="auto" picks bf16 or f32 by measuring this machine; the tests were
# calibrated in f32, so the suite forces f32 for itself and the processes it starts (set at
# import: before any test, inherited by xdist workers and subprocesses). The tests of "auto"
# itself (tests/test_dtype_choice.py) override it with monkeypatch.
os.environ["LAEO_COMPUTE_DTYPE"] = "float32"

#: Fixtures that build named datasets: a test that requests one must be marked slow (builds
#: take seconds to minutes), so the fast lane skips it.
BUILDING_FIXTURES = frozenset({"build_small", "built_root"})


def unmarked_builders(items: list[pytest.Item]) -> list[str]:
    """``"nodeid (fixtures)"`` for each test that requests a building fixture but is not slow."""
    found = []
    for item in items:
        building = BUILDING_FIXTURES & set(getattr(item, "fixturenames", ()))
        if building and item.get_closest_marker("slow") is None:
            found.append(f"{item.nodeid} ({', '.join(sorted(building))})")
    return found


@pytest.hookimpl(tryfirst=True)  # before -m deselects: a fast-lane run checks every test too
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Fail the collection when a test builds named datasets but is not marked ``slow``."""
    unmarked = unmarked_builders(items)
    if unmarked:
        raise pytest.UsageError(
            "these tests request a dataset-building fixture but are not marked slow; "
            "decorate each with @pytest.mark.slow (or mark its module slow):\n  "
            + "\n  ".join(unmarked)
        )


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` (pyproject.toml) runs one worker per CPU this process may use.

    xdist's own count is the physical cores, one on a 2-vCPU machine; the affinity mask
    (:func:`laeo_algo.parallel.available_cores`, as training's ``--jobs`` uses) also follows
    ``taskset``. ``LAEO_TEST_WORKERS`` overrides it.
    """
    override = os.environ.get("LAEO_TEST_WORKERS")
    if override:
        return int(override)
    from laeo_algo.parallel import available_cores

    return len(available_cores())


@pytest.fixture(scope="session")
def built_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the session builds named datasets (small variants), shared by all tests.

    ``LAEO_TEST_DATA_DIR`` keeps builds between runs (handy locally); otherwise a fresh folder.
    """
    root = os.environ.get("LAEO_TEST_DATA_DIR")
    if root:
        return Path(root)
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # Under pytest-xdist each worker has its own basetemp (pytest-N/popen-gwK); their
        # common parent is one per run, so the workers share builds. builder.build takes a
        # file lock per dataset: a second worker waits for the first and reuses its file.
        shared = tmp_path_factory.getbasetemp().parent / "laeo-datasets"
        shared.mkdir(exist_ok=True)
        return shared
    return tmp_path_factory.mktemp("laeo-datasets")


@pytest.fixture(scope="session")
def build_small(built_root: Path):
    """``build(name)``: the path of the named dataset (``"name"``, latest recipe version, or
    ``"name-vN"``), built into the session root on first use and shared by every later test."""
    from laeo_data import build as builder

    def build(name: str) -> Path:
        return builder.build(name, root=built_root, progress=False)

    return build
