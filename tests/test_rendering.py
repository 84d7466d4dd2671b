"""The shared renderer serves every env: the Sawyer envs draw through
:class:`laeo_data.envs.rendering.OffscreenRenderer`, and their frames are bit-identical to the
plain ``mujoco.Renderer`` they used to build for themselves (compared in one process, so on one
OpenGL driver: pixels are never pinned across drivers)."""

from __future__ import annotations

import copy

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import laeo_data  # noqa: F401  (first: picks the headless GL backend, registers the ids)
from laeo_data._gl import RenderingUnavailableError
from laeo_data.envs import rendering
from laeo_data.envs.rendering import OffscreenRenderer

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


SAWYER = [
    ("LAEO/SawyerWindowOpen-v0", {}),
    ("LAEO/SawyerDrawerClose-v0", {}),
    ("LAEO/SawyerDrawerRandomX-v0", {"x_positions": "all"}),
    ("LAEO/SawyerDrawerMultitask-v0", {"task": "open"}),
]


def _plain_renderer_frame(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """What the Sawyer envs rendered before the shared renderer: a 256x256 ``mujoco.Renderer``
    with default options (anti-aliasing on) and this free camera."""
    renderer = mujoco.Renderer(model, 256, 256)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.0, 0.7, 0.1)
    cam.distance, cam.azimuth, cam.elevation = 1.3, 135.0, -25.0
    try:
        renderer.update_scene(data, camera=cam)
        return renderer.render()
    finally:
        renderer.close()


@pytest.mark.parametrize(("env_id", "kwargs"), SAWYER, ids=[i for i, _ in SAWYER])
def test_sawyer_frames_come_from_the_shared_renderer_unchanged(env_id, kwargs):
    env = gym.make(env_id, render_mode="rgb_array", **kwargs)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    base = env.unwrapped
    # A copy taken before the first frame: whatever the shared renderer sets on the model (e.g.
    # its multisampling switch) must not leak into the reference.
    pristine = copy.deepcopy(base.model)
    for _ in range(2):
        frame = env.render()
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.std() > 10
        np.testing.assert_array_equal(frame, _plain_renderer_frame(pristine, base.data))
        for _ in range(10):
            env.step(rng.uniform(-1.0, 1.0, size=4).astype(np.float32))
    assert isinstance(base.renderer, OffscreenRenderer)
    renderer = base.renderer
    env.close()
    assert renderer._renderer is None  # close() freed the GL context


def test_sawyer_gl_failure_raises_the_shared_clear_error(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("eglInitialize failed")

    monkeypatch.setattr(rendering.mujoco, "Renderer", broken)
    env = gym.make("LAEO/SawyerDrawerClose-v0", render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(RenderingUnavailableError, match="eglInitialize failed"):
        env.render()
