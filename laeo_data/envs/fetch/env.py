"""The Fetch envs of the LAEO benchmark: ``LAEO/FetchReach*`` and ``LAEO/FetchPush*``.

Each env *composes* a gymnasium-robotics v4 Fetch env (mujoco bindings) and uses its model,
data and action mapping, but owns reset, observation and success so that they follow the LAEO
contract (docs/environments.md):

* fixed goals, no goal noise; the goal is not part of the observation;
* the observation is Fetch's ``observation`` vector (10-D Reach, 25-D Push) as float32, or a
  64x64x3 uint8 image from a free camera with the goal marker and mocap geoms hidden;
* the Push block starts at the initial gripper xy + U(-0.15, 0.15)^2, at least 0.1 m away,
  drawn from this env's ``np_random`` so ``reset(seed=)`` is reproducible;
* ``info["is_success"]`` at reset and every step; ``reward = float(is_success)`` (an oracle
  flag for evaluation; LAEO never trains on it); ``terminated`` is always False and the 50-step
  ``TimeLimit`` comes from the registration.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from laeo_data.envs.base import LAEOEnv, check_action
from laeo_data.envs.fetch.experts import FetchPushExpert, FetchReachExpert
from laeo_data.envs.fetch.tasks import (
    ACTION_SCALE,
    FINGER_JOINTS,
    GRIP_SITE,
    GRIPPER_QUAT_DELTA,
    HIDDEN_GEOM_BODIES,
    HIDDEN_SITES,
    MAX_START_OFFSET,
    OBJECT_JOINT,
    OBJECT_MIN_DIST,
    OBJECT_RANGE,
    OBJECT_SITE,
    OBSERVATION_KINDS,
    REACH_EVAL_START_OFFSET,
    START_MOVE_STEPS,
    SUCCESS_RADIUS,
    TASKS,
    FetchTask,
)
from laeo_data.envs.rendering import CAMERAS, IMAGE_SIZE, OffscreenRenderer, camera_preset

_EPS4 = float(np.finfo(np.float64).eps) * 4.0  # gym's threshold in rotations.mat2euler


def _mat2euler(mat: np.ndarray) -> tuple[float, float, float]:
    # gymnasium_robotics.utils.rotations.mat2euler for one matrix, with scalar math: the
    # vectorised original costs ~15 us a call, a noticeable share of a step.
    (m00, m01, m02), (m10, m11, m12), (_, _, m22) = mat.reshape(3, 3).tolist()
    cy = math.sqrt(m22 * m22 + m12 * m12)
    if cy > _EPS4:
        return -math.atan2(m12, m22), -math.atan2(-m02, cy), -math.atan2(m01, m00)
    return 0.0, -math.atan2(-m02, cy), -math.atan2(-m10, m11)


def _mocap_weld(model: mujoco.MjModel) -> tuple[int, int]:
    # (mocap index, welded body id) of the weld that drives the gripper, as gym's
    # mujoco_utils.reset_mocap2body_xpos finds it.
    for eq in range(model.neq):
        if model.eq_type[eq] != mujoco.mjtEq.mjEQ_WELD:
            continue
        a, b = int(model.eq_obj1id[eq]), int(model.eq_obj2id[eq])
        if model.body_mocapid[a] != -1:
            return int(model.body_mocapid[a]), b
        return int(model.body_mocapid[b]), a
    raise RuntimeError("gymnasium-robotics Fetch model has no mocap weld")


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise RuntimeError(f"gymnasium-robotics Fetch model has no {obj.name} named {name!r}")
    return i


class _FetchEnv(LAEOEnv):
    """Shared implementation; use :class:`FetchReachEnv` or :class:`FetchPushEnv`."""

    task: ClassVar[FetchTask]

    def __init__(
        self,
        observation: str = "state",
        camera: str | None = None,
        render_mode: str | None = None,
    ) -> None:
        if observation not in OBSERVATION_KINDS:
            raise ValueError(
                f"unknown observation {observation!r}; valid choices: {list(OBSERVATION_KINDS)}"
            )
        camera = self.task.camera if camera is None else camera
        if not isinstance(camera, str) or camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; valid presets: {sorted(CAMERAS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}"
            )
        self.observation_kind = observation
        self.camera = camera
        self.render_mode = render_mode

        # The inner env only lends its model, data and action mapping; its own renderer stays
        # unused (it would make a 480x480 context).
        self._inner = self.task.inner(reward_type="sparse")
        self.model: mujoco.MjModel = self._inner.model
        self.data: mujoco.MjData = self._inner.data
        m = self.model
        self._grip_sid = _id(m, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
        fingers = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in FINGER_JOINTS]
        self._finger_qadr = m.jnt_qposadr[fingers].copy()
        self._finger_dadr = m.jnt_dofadr[fingers].copy()
        if self.task.has_object:
            self._obj_sid = _id(m, mujoco.mjtObj.mjOBJ_SITE, OBJECT_SITE)
            obj_joint = _id(m, mujoco.mjtObj.mjOBJ_JOINT, OBJECT_JOINT)
            self._obj_qadr = int(m.jnt_qposadr[obj_joint])
        self._mocap, self._welded_body = _mocap_weld(m)
        self._n_substeps = int(self._inner.n_substeps)
        self._dt = self._inner.n_substeps * m.opt.timestep
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._initial_qpos = self._inner.initial_qpos.copy()
        self._initial_qvel = self._inner.initial_qvel.copy()
        self._initial_time = float(self._inner.initial_time)
        #: Where the gripper starts every episode (after gym's 10 settling steps).
        self.initial_gripper_pos = self._inner.initial_gripper_xpos[:3].copy()

        self._goal = np.array(self.task.goal, dtype=np.float64)
        self._inner.goal = self._goal.copy()
        # Put the goal marker at the fixed goal once (gym would do it before every frame), so a
        # renderer that shows hidden groups draws it in the right place.
        target = _id(m, mujoco.mjtObj.mjOBJ_SITE, HIDDEN_SITES[0])
        mujoco.mj_forward(m, self.data)
        body_pos = self.data.xpos[m.site_bodyid[target]]
        m.site_pos[target] = self._goal - body_pos  # parent body (floor0) is not rotated
        self._hidden_sites = [_id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in HIDDEN_SITES]
        bodies = [_id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in HIDDEN_GEOM_BODIES]
        self._hidden_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies]
        self._renderer: OffscreenRenderer | None = None

        self.state_dim = self.task.state_dim
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        if observation == "image":
            self.observation_space = gym.spaces.Box(
                0, 255, shape=(IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8
            )
        else:
            self.observation_space = gym.spaces.Box(
                -np.inf, np.inf, shape=(self.state_dim,), dtype=np.float32
            )
        self._reset_sim()

    # --- simulator -------------------------------------------------------------------------

    @property
    def goal(self) -> np.ndarray:
        """The fixed goal (3-D, a copy)."""
        return self._goal.copy()

    @property
    def dt(self) -> float:
        """Seconds of simulated time per step (0.04: 20 substeps of 2 ms)."""
        return self._dt

    def gripper_pos(self) -> np.ndarray:
        """World position of the gripper site ``robot0:grip`` (a copy)."""
        return self.data.site_xpos[self._grip_sid].copy()

    def achieved(self) -> np.ndarray:
        """The point success is judged on: gripper (Reach) or block (Push)."""
        return self.gripper_pos()

    def is_success(self) -> bool:
        """``||achieved - goal|| < 0.05`` in 3-D."""
        return bool(np.linalg.norm(self.achieved() - self._goal) < SUCCESS_RADIUS)

    def state(self) -> np.ndarray:
        """Fetch's ``observation`` vector (float32), gymnasium-robotics' layout and units.

        Reach: grip_pos(3), finger qpos(2), grip_velp(3), finger qvel(2). Push: grip_pos(3),
        object_pos(3), object_rel_pos(3), finger qpos(2), object_rot(3, euler),
        object_velp(3, relative to the gripper), object_velr(3), grip_velp(3), finger qvel(2).
        Velocities are per step (m/s times dt), as in gym. Computed with cached ids: gym's
        ``_get_obs`` looks every name up again and costs ~0.25 ms, a third of a physics step.
        """
        m, d, dt = self.model, self.data, self._dt
        grip_pos = d.site_xpos[self._grip_sid]
        mujoco.mj_jacSite(m, d, self._jacp, None, self._grip_sid)
        grip_velp = self._jacp @ d.qvel * dt
        gripper_state = d.qpos[self._finger_qadr]
        gripper_vel = d.qvel[self._finger_dadr] * dt
        if not self.task.has_object:
            parts = (grip_pos, gripper_state, grip_velp, gripper_vel)
        else:
            obj_pos = d.site_xpos[self._obj_sid]
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._obj_sid)
            obj_velp = self._jacp @ d.qvel * dt - grip_velp
            obj_velr = self._jacr @ d.qvel * dt
            obj_rot = _mat2euler(d.site_xmat[self._obj_sid])
            parts = (
                grip_pos,
                obj_pos,
                obj_pos - grip_pos,
                gripper_state,
                obj_rot,
                obj_velp,
                obj_velr,
                grip_velp,
                gripper_vel,
            )
        return np.concatenate(parts).astype(np.float32)

    def _reset_sim(self) -> None:
        # gym v4's reset, minus its goal sampling; the block draw uses *our* np_random.
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.time = self._initial_time
        d.qpos[:] = self._initial_qpos
        d.qvel[:] = self._initial_qvel
        if self.task.has_object:
            start = self.initial_gripper_pos[:2]
            xy = start
            while np.linalg.norm(xy - start) < OBJECT_MIN_DIST:
                xy = start + self.np_random.uniform(-OBJECT_RANGE, OBJECT_RANGE, size=2)
            d.qpos[self._obj_qadr : self._obj_qadr + 2] = xy
        mujoco.mj_forward(m, d)

    # --- gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: the robot at gym's initial pose, the block (Push) drawn anew.

        ``options={"start_offset": r}`` (metres, default 0) then moves the gripper to its
        initial position plus about an offset drawn from ``U(-r, r)^3`` with this env's
        ``np_random`` (after the block, so the block's draw is the same as without the option),
        by two ordinary steps of a constant action. Datasets are collected without it;
        evaluation of FetchReach uses it (:attr:`FetchReachEnv.evaluation_reset_options`).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        offset = float(options.pop("start_offset", 0.0))
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['start_offset']")
        if not 0.0 <= offset <= MAX_START_OFFSET:
            raise ValueError(f"start_offset must be in [0, {MAX_START_OFFSET}] m, got {offset}")
        self._reset_sim()
        if offset > 0.0:
            self._move_gripper(self.np_random.uniform(-offset, offset, size=3))
        return self._observe()

    def _move_gripper(self, delta: np.ndarray) -> None:
        """Move the gripper by about ``delta`` m with ordinary actions (START_MOVE_STEPS steps
        of ``delta / (START_MOVE_STEPS * ACTION_SCALE)``): the start is then a state the
        dynamics reach from the reset, as the first steps of a noisy dataset episode are."""
        a = np.zeros(4, np.float32)
        a[:3] = np.clip(delta / (START_MOVE_STEPS * ACTION_SCALE), -1.0, 1.0)
        for _ in range(START_MOVE_STEPS):
            self._apply_action(a)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the gripper by ``0.05 * action[:3]`` m (mocap); ``action[3]`` is ignored."""
        self._apply_action(check_action(action, self.action_space))
        obs, info = self._observe()
        return obs, float(info["is_success"]), False, False, info

    def _apply_action(self, a: np.ndarray) -> None:
        m, d = self.model, self.data
        # gym's _set_action + mocap_set_action with cached ids (the original looks names up
        # every call): the mocap jumps to the gripper pose plus the displacement; the gripper
        # command is dropped (blocked gripper) and the model has no actuators.
        d.mocap_pos[self._mocap] = d.xpos[self._welded_body] + ACTION_SCALE * a[:3]
        d.mocap_quat[self._mocap] = d.xquat[self._welded_body] + GRIPPER_QUAT_DELTA
        mujoco.mj_step(m, d, nstep=self._n_substeps)
        # gym's _step_callback for a blocked gripper: pin the fingers shut, recompute.
        d.qpos[self._finger_qadr] = 0.0
        mujoco.mj_forward(m, d)

    def _observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        info: dict[str, Any] = {"is_success": self.is_success()}
        if self.observation_kind == "image":
            info["state"] = self.state()
            return self._render(self.camera), info
        return self.state(), info

    def render(self) -> np.ndarray | None:
        """The 64x64 RGB frame from this env's camera (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without render_mode; build with render_mode='rgb_array'"
            )
            return None
        return self._render(self.camera)

    def render_state(
        self, qpos: np.ndarray, qvel: np.ndarray, camera: str | None = None
    ) -> np.ndarray:
        """Render a stored simulator state with any camera preset, leaving this env untouched.

        Datasets use it to re-render trajectories from their ``qpos``/``qvel`` (e.g. the
        occluded view of FetchPush-image episodes). The full integration state is saved and
        restored around the frame, so a rollout in progress continues exactly as before.
        """
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        saved = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, saved, spec)
        try:
            self.set_sim_state(qpos, qvel)
            return self._render(self.camera if camera is None else camera)
        finally:
            mujoco.mj_setState(self.model, self.data, saved, spec)
            mujoco.mj_forward(self.model, self.data)

    def _render_stored_states(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """``render_state`` of each stored state in turn (uint8, frames x H x W x 3), saving and
        restoring the integration state once around all of them instead of around each frame:
        the same frames (each one sets the whole qpos/qvel and runs ``mj_forward``) ~5% faster.
        """
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        saved = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, saved, spec)
        frames = np.empty((len(qpos), IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
        try:
            for i, (qp, qv) in enumerate(zip(qpos, qvel, strict=True)):
                self.set_sim_state(qp, qv)
                frames[i] = self._render(self.camera)
        finally:
            mujoco.mj_setState(self.model, self.data, saved, spec)
            mujoco.mj_forward(self.model, self.data)
        return frames

    @property
    def _observation_is_state(self) -> bool:
        """Observations are ``state()`` itself (collection records them without a recompute)."""
        return self.observation_kind == "state"

    @property
    def renderer(self) -> OffscreenRenderer:
        """This env's offscreen renderer (created on first use; the GL context on first frame)."""
        if self._renderer is None:
            self._renderer = OffscreenRenderer(
                self.model,
                IMAGE_SIZE,
                IMAGE_SIZE,
                camera=self.camera,
                hide_geoms=self._hidden_geoms,
                hide_sites=self._hidden_sites,
            )
        return self._renderer

    def _render(self, camera: str) -> np.ndarray:
        return self.renderer.render(self.data, camera_preset(camera))

    def close(self) -> None:
        """Free the GL context, if one was made."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


class FetchReachEnv(_FetchEnv):
    """``LAEO/FetchReach-v0`` / ``LAEO/FetchReachImage-v0``: bring the gripper to [1.3, 0.3, 0.9].

    Args:
        observation: ``"state"`` (10-D float32) or ``"image"`` (64x64x3 uint8).
        camera: camera preset for images and ``render()`` (default ``"reach"``).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    task = TASKS["reach"]
    #: Reset options :func:`laeo_algo.evaluate` uses for this env by default.
    evaluation_reset_options: ClassVar[dict[str, Any]] = {"start_offset": REACH_EVAL_START_OFFSET}

    def scripted_expert(self) -> FetchReachExpert:
        """A proportional controller that flies the gripper to the goal."""
        return FetchReachExpert(self)


class FetchPushEnv(_FetchEnv):
    """``LAEO/FetchPush*-v0``: push the block to [1.4, 0.9, 0.42469975] (gripper blocked shut).

    Args:
        observation: ``"state"`` (25-D float32) or ``"image"`` (64x64x3 uint8).
        camera: camera preset for images and ``render()`` (default ``"push"``; the
            ``LAEO/FetchPushOccluded-v0`` id uses ``"occluded"``).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    task = TASKS["push"]

    def object_pos(self) -> np.ndarray:
        """World position of the block's centre (site ``object0``, a copy)."""
        return self.data.site_xpos[self._obj_sid].copy()

    def achieved(self) -> np.ndarray:
        """The block position (success is judged on the block)."""
        return self.object_pos()

    def scripted_expert(self) -> FetchPushExpert:
        """A pushing controller: get behind the block, descend, push toward the goal."""
        return FetchPushExpert(self)


__all__ = ["FetchPushEnv", "FetchReachEnv"]
