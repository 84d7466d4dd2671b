"""Installed versions of the packages that determine the data (recorded in dataset metadata)."""

from __future__ import annotations

import contextlib
import importlib.metadata
from collections.abc import Iterable

#: The version of laeo_data (``laeo_data.__version__``); finished build shards record it.
__version__ = "0.1.0"

#: The distributions whose versions a dataset records (``package_versions`` in its metadata).
DATA_PACKAGES: tuple[str, ...] = (
    "laeo",
    "numpy",
    "mujoco",
    "gymnasium",
    "gymnasium-robotics",
    "metaworld",
    "h5py",
)


def package_versions(dists: Iterable[str] = DATA_PACKAGES) -> dict[str, str]:
    """``{distribution: version}`` for each of ``dists`` that is installed, in that order."""
    out = {}
    for dist in dists:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[dist] = importlib.metadata.version(dist)
    return out
