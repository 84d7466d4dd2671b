"""Shared fixtures: one data root per test session, never the user's ~/.laeo."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def built_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the session builds named datasets (small variants), shared by all tests.

    ``LAEO_TEST_DATA_DIR`` keeps builds between runs (handy locally); otherwise a fresh folder.
    """
    root = os.environ.get("LAEO_TEST_DATA_DIR")
    return Path(root) if root else tmp_path_factory.mktemp("laeo-datasets")


@pytest.fixture(scope="session")
def build_small(built_root: Path):
    """Build (once per session) a named dataset into the session root and return its path."""
    from laeo_data import recipes

    def build(name: str) -> Path:
        return recipes.build(name, root=built_root, progress=False)

    return build
