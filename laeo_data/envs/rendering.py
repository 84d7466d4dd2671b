"""Offscreen rendering shared by every LAEO environment.

One :class:`OffscreenRenderer` per env, built lazily on the first frame (state-only use never
needs OpenGL) and reused for every later frame and every camera: the camera is a MuJoCo *free*
camera (lookat, distance, azimuth, elevation), so switching presets costs nothing.

Design choices, each measured on the 2-core CPU build machine with Mesa EGL (see
docs/environments.md, "Fetch environments"):

* Multisampling is disabled (``model.vis.quality.offsamples = 0`` before the GL context exists):
  at 64x64 anti-aliasing only blurs edges, and it made each frame 1.7-2.2x slower. The Sawyer
  envs keep it (``multisample=True``): their 256x256 ``render()`` frames are for viewing only
  (the Sawyer data is state-only).
* Hidden markers (the goal site, the mocap body's green box and "laser" lines) are moved to a
  geom/site *group* that the renderer's :class:`mujoco.MjvOption` switches off. MuJoCo uses the
  group for visualisation (and for inertia inference at compile time only), never for runtime
  physics, so hiding changes no trajectory. Alpha-0 colours would work for RGB too but are a
  material property someone might read; a group is explicit and easy to switch back on
  (``renderer.option.geomgroup[HIDDEN_GROUP] = 1``) for debugging.
"""

from __future__ import annotations

import atexit
import os
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from laeo_data._gl import gl_help
from laeo_data.envs.base import release_import_tracebacks


@dataclass(frozen=True)
class CameraPreset:
    """A MuJoCo free camera: where it looks, from how far and from which direction (degrees)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float

    def apply(self, cam: mujoco.MjvCamera) -> None:
        """Write this preset into ``cam`` (making it a free camera)."""
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation


#: The Fetch camera presets (from the paper's reference code; docs/environments.md).
CAMERAS: dict[str, CameraPreset] = {
    "reach": CameraPreset(lookat=(1.2, 0.8, 0.5), distance=1.4, azimuth=120.0, elevation=-30.0),
    "push": CameraPreset(lookat=(1.25, 0.8, 0.4), distance=0.65, azimuth=90.0, elevation=-40.0),
    # Nearly top-down, from the table's far side (facing the robot): the arm and gripper hide
    # the block while the gripper is down next to it, pushing.
    "occluded": CameraPreset(lookat=(1.25, 0.8, 0.4), distance=0.7, azimuth=180.0, elevation=-80.0),
}

#: Geom/site group that holds hidden markers; switched off in every renderer's MjvOption.
#: (mujoco.mjNGROUP is 6, so groups are 0..5; 5 is unused by the bundled models.)
HIDDEN_GROUP = 5

#: Default image size (rendered at 64x64 directly, never downscaled).
IMAGE_SIZE = 64

#: Upper bound on scene geoms; the LAEO scenes have well under 200, MuJoCo's default is 10000.
MAX_SCENE_GEOMS = 1000


def camera_preset(camera: str | CameraPreset) -> CameraPreset:
    """Resolve a preset name (or pass a :class:`CameraPreset` through).

    Raises ``ValueError`` naming the valid presets when ``camera`` is unknown.
    """
    if isinstance(camera, CameraPreset):
        return camera
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; valid presets: {sorted(CAMERAS)}")
    return CAMERAS[camera]


def hide_in_renders(
    model: mujoco.MjModel, geoms: Sequence[int] = (), sites: Sequence[int] = ()
) -> None:
    """Move ``geoms`` and ``sites`` (ids) into :data:`HIDDEN_GROUP` so no renderer draws them.

    Only the visual group changes; contacts (contype/conaffinity), masses and every other
    physical property stay as they were.
    """
    for g in geoms:
        model.geom_group[int(g)] = HIDDEN_GROUP
    for s in sites:
        model.site_group[int(s)] = HIDDEN_GROUP


class OffscreenRenderer:
    """Render a MuJoCo model offscreen to ``uint8`` HWC arrays with free-camera presets.

    The GL context is created on the first :meth:`render` call. Any failure to create it raises
    :class:`laeo_data._gl.RenderingUnavailableError` naming the fix.

    Args:
        model: the model to draw; ``offsamples`` and ``offwidth``/``offheight`` are adjusted on it
            before the context is made.
        width, height: image size in pixels (64 for LAEO observations).
        camera: default preset (name or :class:`CameraPreset`) for calls that pass none.
        hide_geoms, hide_sites: ids moved to :data:`HIDDEN_GROUP` (see :func:`hide_in_renders`).
        multisample: keep MuJoCo's anti-aliasing (off by default; see the module docstring).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = IMAGE_SIZE,
        height: int = IMAGE_SIZE,
        camera: str | CameraPreset = "push",
        hide_geoms: Sequence[int] = (),
        hide_sites: Sequence[int] = (),
        multisample: bool = False,
    ) -> None:
        self.model = model
        self.width = int(width)
        self.height = int(height)
        self.camera = camera_preset(camera)
        self.multisample = multisample
        hide_in_renders(model, hide_geoms, hide_sites)
        #: Visualisation options used for every frame; the hidden group is off.
        self.option = mujoco.MjvOption()
        self.option.geomgroup[HIDDEN_GROUP] = 0
        self.option.sitegroup[HIDDEN_GROUP] = 0
        self._cam = mujoco.MjvCamera()
        self._renderer: mujoco.Renderer | None = None
        _LIVE.add(self)

    def _ensure(self) -> mujoco.Renderer:
        if self._renderer is None:
            vis = self.model.vis
            if not self.multisample:
                # Read by mjr_makeContext, so it must be set before the context exists.
                vis.quality.offsamples = 0
            vis.global_.offwidth = max(int(vis.global_.offwidth), self.width)
            vis.global_.offheight = max(int(vis.global_.offheight), self.height)
            try:
                self._renderer = mujoco.Renderer(
                    self.model, height=self.height, width=self.width, max_geom=MAX_SCENE_GEOMS
                )
            except Exception as exc:  # any backend failure: EGL/OSMesa missing, no device, ...
                raise gl_help(os.environ.get("MUJOCO_GL"), exc) from exc
            release_import_tracebacks()  # PyOpenGL keeps the ImportError of its accelerator
            _register_exit_hook()
        return self._renderer

    def _update(self, data: mujoco.MjData, camera: str | CameraPreset | None) -> mujoco.Renderer:
        renderer = self._ensure()
        preset = self.camera if camera is None else camera_preset(camera)
        preset.apply(self._cam)
        renderer.update_scene(data, camera=self._cam, scene_option=self.option)
        return renderer

    def render(self, data: mujoco.MjData, camera: str | CameraPreset | None = None) -> np.ndarray:
        """The RGB image of ``data`` (kinematics must be current: ``mj_forward`` or a step).

        Returns a fresh ``uint8`` array of shape ``(height, width, 3)``.
        """
        return self._update(data, camera).render()

    def segmentation(
        self, data: mujoco.MjData, camera: str | CameraPreset | None = None
    ) -> np.ndarray:
        """Per-pixel object ids: ``int32 (height, width, 2)`` of ``[objid, objtype]``.

        ``objtype`` is a :class:`mujoco.mjtObj` value (geom or site); background is ``-1``.
        Same camera and hidden groups as :meth:`render`, so tests can check what an image shows.
        """
        renderer = self._update(data, camera)
        renderer.enable_segmentation_rendering()
        try:
            return renderer.render()
        finally:
            renderer.disable_segmentation_rendering()

    def close(self) -> None:
        """Free the GL context (idempotent); a later :meth:`render` makes a new one."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


#: Renderers that may hold a context. They are closed at exit while EGL still works: a context
#: freed later, by the garbage collector during interpreter teardown, prints an EGLError traceback.
_LIVE: weakref.WeakSet[OffscreenRenderer] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_all() -> None:
    for renderer in list(_LIVE):
        renderer.close()


def _register_exit_hook() -> None:
    # Registered after MuJoCo's EGL module registered eglTerminate (on the first context), so
    # that atexit, which runs hooks last-in first-out, closes our contexts before terminating.
    global _EXIT_HOOK
    if not _EXIT_HOOK:
        atexit.register(_close_all)
        _EXIT_HOOK = True


__all__ = [
    "CAMERAS",
    "HIDDEN_GROUP",
    "IMAGE_SIZE",
    "CameraPreset",
    "OffscreenRenderer",
    "camera_preset",
    "hide_in_renders",
]
