"""Installed versions of the packages that determine the data (recorded in dataset metadata)."""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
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


def gl_versions() -> dict[str, str]:
    """The OpenGL driver that renders image sets (e.g. Mesa's version), for their metadata.

    Pixels depend on the driver, so image builds record it; fingerprints cover only states.
    """
    out = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "")}
    try:
        import mujoco
        from OpenGL import GL

        context = mujoco.GLContext(8, 8)
        context.make_current()
        try:
            for key in ("GL_VENDOR", "GL_RENDERER", "GL_VERSION"):
                value = GL.glGetString(getattr(GL, key))
                out[key] = value.decode() if value else ""
        finally:
            context.free()
    except Exception as err:  # recorded, never fatal: the images were rendered already
        out["error"] = f"{type(err).__name__}: {err}"
    return out
