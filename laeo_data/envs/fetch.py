"""Fetch tasks of the LAEO benchmark: ``LAEO/FetchReach*`` and ``LAEO/FetchPush*``.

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
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from laeo_data.envs.base import quiet_farama_notice

quiet_farama_notice()  # before gymnasium_robotics is imported

from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv  # noqa: E402
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv  # noqa: E402

from laeo_data.envs.base import LAEOEnv, check_action  # noqa: E402
from laeo_data.envs.rendering import CAMERAS, IMAGE_SIZE, OffscreenRenderer, camera_preset  # noqa: E402


@dataclass(frozen=True)
class FetchTask:
    """The constants of one Fetch task."""

    inner: type  # gymnasium-robotics v4 env class that provides model, data and action mapping
    goal: tuple[float, float, float]  # fixed goal (docs/environments.md)
    state_dim: int  # length of Fetch's ``observation`` vector
    camera: str  # default camera preset
    has_object: bool


#: The one table of Fetch constants.
TASKS: dict[str, FetchTask] = {
    "reach": FetchTask(MujocoFetchReachEnv, (1.3, 0.3, 0.9), 10, "reach", has_object=False),
    # z = the block's resting height on the table (gym's ``height_offset``).
    "push": FetchTask(MujocoFetchPushEnv, (1.4, 0.9, 0.42469975), 25, "push", has_object=True),
}
SUCCESS_RADIUS = 0.05  # m, 3-D distance (gripper for Reach, block for Push)
MAX_START_OFFSET = 0.1  # m, largest reset option start_offset
START_MOVE_STEPS = 2  # env steps that carry the gripper to a start offset
#: FetchReach's evaluation start offset (m): its reset is deterministic, so without it N
#: evaluation episodes would be one trajectory. It moves the gripper up to 1.9 cm per axis;
#: measured over 200 such starts, the nearest fetch_reach_medium_small state is at most 1.1 cm
#: away and the nearest fetch_reach_biased_small state at most 2.5 cm (docs/environments.md).
REACH_EVAL_START_OFFSET = 0.03
OBJECT_RANGE = 0.15  # m, block xy offset ~ U(-range, range)^2 around the initial gripper xy
OBJECT_MIN_DIST = 0.1  # m, the block never starts closer than this to the gripper (xy)
OBSERVATION_KINDS = ("state", "image")
#: Hidden in every image: the goal marker and the mocap body's green box and 1 m "laser" lines.
HIDDEN_SITES = ("target0",)
HIDDEN_GEOM_BODIES = ("robot0:mocap",)
GRIP_SITE = "robot0:grip"
OBJECT_SITE = "object0"
OBJECT_JOINT = "object0:joint"
FINGER_JOINTS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
ACTION_SCALE = 0.05  # m of mocap displacement per unit action (gym's "pos_ctrl *= 0.05")
#: gym adds this quaternion to the gripper's orientation every step (MuJoCo renormalises
#: mocap_quat), which holds the gripper pointing down.
GRIPPER_QUAT_DELTA = np.array([1.0, 0.0, 1.0, 0.0])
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
        by two ordinary steps of a constant action. Datasets are collected without it; evaluation of FetchReach uses it
        (:attr:`FetchReachEnv.evaluation_reset_options`).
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


# --- scripted experts ----------------------------------------------------------------------

#: Push-expert constants (metres unless noted). With them the expert succeeds in 300/300 seeded
#: episodes (seeds 0..299), always within 40 steps, and ends all 300 with the block on the goal.
EXPERT = {
    "gain": 20.0,  # action per metre of error: 1 / 0.05 is "close the error in one step"
    "behind": 0.06,  # pre-push point: this far behind the block centre, away from the goal
    "safe_height": 0.08,  # above the block's resting height while moving around it
    "push_depth": 0.0,  # gripper height during the push, relative to the block's resting height
    "contact": 0.045,  # gripper-to-block-centre distance while pushing (half block + finger)
    "max_lateral": 0.02,  # gripper this far off the block->goal line while pushing: re-approach
    "aligned_lateral": 0.01,  # lateral error accepted to start a push
    "min_behind": 0.02,  # gripper less than this behind the block centre (beside/past it): re-approach
    "start_behind": 0.03,  # a push starts only with the gripper at least this far behind the centre
    "low": 0.02,  # the gripper counts as down within this above the push height
    "safe_margin": 0.02,  # within this below the safe height the gripper may move sideways
    "descend_xy": 0.015,  # xy error at the pre-push point below which the gripper descends
    "done": 0.01,  # block within this of the goal: stop pushing
    "push_speed": 0.5,  # max action while pushing: fast pushes flick the block off the line
}


def _toward(delta: np.ndarray, gain: float, max_speed: float) -> np.ndarray:
    """P-control action toward ``delta`` (m), scaled (not clipped per axis) to keep direction."""
    action = np.zeros(4, dtype=np.float32)
    move = gain * delta
    peak = float(np.max(np.abs(move)))
    if peak > max_speed:
        move *= max_speed / peak
    action[:3] = move
    return action


class FetchReachExpert:
    """Proportional reacher: ``action = clip(gain * (goal - gripper), -1, 1)``."""

    def __init__(self, env: _FetchEnv, gain: float = EXPERT["gain"]) -> None:
        self.env = env
        self.gain = gain

    def reset(self) -> None:
        """Stateless; nothing to reset."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        """The next action (float32, 4-D) from the simulator's gripper position."""
        delta = self.env.goal - self.env.gripper_pos()
        action = np.zeros(4, dtype=np.float32)
        action[:3] = np.clip(self.gain * delta, -1.0, 1.0)
        return action


class FetchPushExpert:
    """Scripted pusher with two phases and re-approach.

    *Approach*: rise to a safe height, fly to a point ``behind`` m behind the block on the
    goal->block line, then descend. *Push*: move (at most ``push_speed``) toward
    ``goal - contact * direction`` at block height. The direction is recomputed every step from
    the block's position, so a block that turns or slides sideways is steered back. If the gripper
    gets more than ``max_lateral`` off the block->goal line, or beside or past the block, or lifts,
    go back to *approach*. Constants: :data:`EXPERT` (``FetchPushExpert(env, gain=10)`` overrides).
    """

    def __init__(self, env: FetchPushEnv, **overrides: float) -> None:
        unknown = set(overrides) - set(EXPERT)
        if unknown:
            raise ValueError(
                f"unknown expert parameter(s) {sorted(unknown)}; valid: {sorted(EXPERT)}"
            )
        self.env = env
        self.p = {**EXPERT, **overrides}
        self.pushing = False

    def reset(self) -> None:
        """Start each episode in the approach phase."""
        self.pushing = False

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        """The next action (float32, 4-D) from the simulator's block and gripper positions."""
        p = self.p
        grip = self.env.gripper_pos()
        block = self.env.object_pos()
        goal = self.env.goal
        z_rest = goal[2]
        to_goal = goal[:2] - block[:2]
        dist = float(np.linalg.norm(to_goal))
        target = grip.copy()
        if dist > p["done"]:
            u = to_goal / dist
            n = np.array([-u[1], u[0]])
            rel = grip[:2] - block[:2]
            along, lateral = float(rel @ u), float(rel @ n)
            low = grip[2] < z_rest + p["push_depth"] + p["low"]
            misaligned = abs(lateral) > p["max_lateral"] or along > -p["min_behind"]
            if self.pushing and (misaligned or not low):
                self.pushing = False
            if not self.pushing:
                behind = block[:2] - p["behind"] * u
                if (
                    abs(lateral) < p["aligned_lateral"]
                    and -p["behind"] - p["start_behind"] < along < -p["start_behind"]
                    and low
                ):
                    self.pushing = True
                elif np.linalg.norm(grip[:2] - behind) > p["descend_xy"]:
                    safe = z_rest + p["safe_height"]
                    # Rise before moving sideways: the gripper starts (and re-approaches) at
                    # block height, and a diagonal path sweeps blocks off the table.
                    xy = behind if grip[2] > safe - p["safe_margin"] else grip[:2]
                    target = np.array([*xy, safe])
                else:
                    target = np.array([*behind, z_rest + p["push_depth"]])
            if self.pushing:
                # Aim at where the gripper is when the block sits on the goal. The target lies on
                # the block->goal line, so heading to it also steers back onto the line.
                xy = goal[:2] - p["contact"] * u
                target = np.array([*xy, z_rest + p["push_depth"]])
                return _toward(target - grip, p["gain"], p["push_speed"])
        return _toward(target - grip, p["gain"], 1.0)


__all__ = [
    "EXPERT",
    "TASKS",
    "FetchPushEnv",
    "FetchPushExpert",
    "FetchReachEnv",
    "FetchReachExpert",
]
