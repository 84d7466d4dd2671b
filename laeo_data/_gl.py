"""Pick a headless OpenGL backend for MuJoCo before ``mujoco`` is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco.gl_context`` is first imported, so this module
must run before anything imports mujoco (``laeo_data/__init__.py`` imports it first).
"""

from __future__ import annotations

import os
import sys


def choose_gl_backend() -> str | None:
    """Set ``MUJOCO_GL=egl`` when no display is present and the user chose nothing.

    Returns the backend in force (``None`` means MuJoCo's own default, e.g. GLFW on a desktop).
    """
    global _MUJOCO_IMPORTED_FIRST
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    # Too late to choose for MuJoCo: it read the (unset) variable when it was imported.
    _MUJOCO_IMPORTED_FIRST = "mujoco" in sys.modules
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and not has_display:
        os.environ["MUJOCO_GL"] = "egl"
        # PyOpenGL must agree with MuJoCo, or its first call fails with a confusing error.
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
        return "egl"
    return None


_MUJOCO_IMPORTED_FIRST = False


class RenderingUnavailableError(RuntimeError):
    """No OpenGL backend could create a context for offscreen rendering."""


def gl_help(backend: str | None, cause: BaseException) -> RenderingUnavailableError:
    """Build the one error users see when no GL context can be made."""
    first = (
        "  * `mujoco` was imported before `laeo_data` with MUJOCO_GL unset, so MuJoCo kept its "
        "default backend: import laeo_data first, or export MUJOCO_GL=egl before starting "
        "Python;\n"
        if _MUJOCO_IMPORTED_FIRST
        else ""
    )
    return RenderingUnavailableError(
        f"MuJoCo could not create an OpenGL context for offscreen rendering "
        f"(MUJOCO_GL={backend or 'unset'}): {type(cause).__name__}: {cause}\n"
        "How to fix it:\n"
        + first
        + "  * headless Linux: install Mesa's EGL (Debian/Ubuntu: `apt-get install libegl1 "
        "libgl1 libgles2`) and run with MUJOCO_GL=egl (chosen automatically without a display);\n"
        "  * no EGL at all: `apt-get install libosmesa6` and set MUJOCO_GL=osmesa "
        "PYOPENGL_PLATFORM=osmesa;\n"
        "  * desktop: unset MUJOCO_GL to use GLFW with your display.\n"
        "State-only environments need no rendering and keep working."
    )
