"""The Sawyer envs of the LAEO benchmark, built on metaworld v3 (official ``mujoco`` bindings).

Each env composes one metaworld v3 env (``SawyerWindowOpenEnvV3`` or ``SawyerDrawerCloseEnvV3``)
for its model, its mocap control and its hand reset, and replaces everything task-specific:

* the object placement is frozen to the values of docs/environments.md (metaworld's own
  random object placement is disabled by freezing its ``rand_vec``), and the only randomness
  left (window slide, drawer opening, drawer X) is drawn from this env's ``np_random``, so
  ``reset(seed=)`` reproduces an episode exactly;
* the observation is the state only (no goal half): ``[tcp xyz, handle x]`` (window),
  ``[tcp xyz, drawer y]`` (drawer close) or ``[tcp xyz, drawer x, drawer y]`` (random-X and
  multitask), float32;
* success is the task's distance rule (docs/environments.md), ``reward = float(is_success)``
  (an oracle: LAEO never trains on it), ``terminated`` is always False and the registered
  ``TimeLimit`` (150 steps) truncates.

Simulator state. ``sim_state()`` returns copies of ``qpos``/``qvel``. The mocap body that drives
the hand is not part of ``qpos``; ``set_sim_state`` therefore puts the mocap target on the
restored hand (where the weld holds it at rest), so a restored state neither jerks the arm nor
renders differently. The drawer's X position is a model parameter (a body position), not a
``qpos`` entry: ``set_sim_state(..., x_position=X)`` moves it too.
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces
from metaworld.envs.sawyer_drawer_close_v3 import SawyerDrawerCloseEnvV3
from metaworld.envs.sawyer_window_open_v3 import SawyerWindowOpenEnvV3
from metaworld.sawyer_xyz_env import SawyerXYZEnv

from laeo_data.envs.base import (
    LAEOEnv,
    ScriptedExpert,
    check_action,
    release_import_tracebacks,
)
from laeo_data.envs.rendering import OffscreenRenderer
from laeo_data.envs.sawyer.experts import drawer_expert, window_open_expert
from laeo_data.envs.sawyer.tasks import (
    COORD_HIGH,
    COORD_LOW,
    DRAWER_CASE_BODY,
    DRAWER_CLOSE_TASK,
    DRAWER_JOINT,
    DRAWER_LINK_OFFSET,
    DRAWER_ROOT_POS,
    MULTITASK_DEFAULT_X,
    MULTITASK_TASKS,
    RANDOM_X_TASK,
    RENDER_CAMERA,
    RENDER_SIZE,
    TCP_HIGH,
    TCP_LOW,
    WINDOW_BODY_POS,
    WINDOW_HANDLE_SITE,
    WINDOW_SLIDE_RANGE,
    WINDOW_SUCCESS_RADIUS,
    WINDOW_TARGET_X,
    DrawerTask,
    SuccessOn,
    check_x,
    parse_x_positions,
    x_split,
)

release_import_tracebacks()  # what metaworld and its dependencies imported


def _make_metaworld(cls: type[SawyerXYZEnv], rand_vec: tuple[float, ...]) -> SawyerXYZEnv:
    """Build a metaworld env with its task frozen, without metaworld's benchmark machinery.

    ``set_task`` normally does this from a pickled task; setting the three fields it sets is
    equivalent and keeps object placement fixed (``_freeze_rand_vec``). ``seeded_rand_vec``
    makes any draw metaworld might still make come from the env's (seeded) ``np_random``
    instead of the global numpy RNG. ``max_path_length`` is lifted out of the way: the
    registered TimeLimit truncates, and metaworld's step raises once it is reached.
    """
    mw = cls()
    mw._set_task_called = True
    mw._freeze_rand_vec = True
    mw._last_rand_vec = np.array(rand_vec, dtype=np.float64)
    mw.seeded_rand_vec = True
    mw._partially_observable = True  # goal zeroed in the 39-D obs the metaworld experts read
    mw.max_path_length = 2**62
    return mw


def _box(low: list[float], high: list[float]) -> spaces.Box:
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


class _SawyerEnv(LAEOEnv):
    """Shared machinery: the wrapped metaworld env, reset, step, sim state, rendering."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 80,
    }  # dt = 0.0025 s x 5 = 1/80

    #: ``reset(options=)`` keys this env accepts (anything else is a ValueError).
    _reset_options: tuple[str, ...] = ()
    #: Observations are ``state()`` itself (collection records them without a recompute).
    _observation_is_state: ClassVar[bool] = True

    def __init__(self, mw: SawyerXYZEnv, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; choose one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.render_mode = render_mode
        self._mw = mw
        self.model: mujoco.MjModel = mw.model
        self.data: mujoco.MjData = mw.data
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._renderer: OffscreenRenderer | None = None

    # -- hooks for subclasses ----------------------------------------------------------------

    def _before_hand_reset(self, options: dict[str, Any]) -> None:
        """Change the model (body positions) before metaworld resets the hand."""

    def _after_hand_reset(self) -> None:
        """Set the task's object joints once the hand is at its start pose."""
        raise NotImplementedError

    def _info(self) -> dict[str, Any]:
        """Success and diagnostics of the current step (the same keys every step)."""
        raise NotImplementedError

    # -- Gymnasium API ----------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset to the task's start distribution; ``seed`` makes it reproducible."""
        options = dict(options or {})
        unknown = set(options) - set(self._reset_options)
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; "
                f"{type(self).__name__} accepts {list(self._reset_options) or 'none'}"
            )
        super().reset(seed=seed)
        # metaworld keeps its own generator; share ours so nothing it draws escapes the seed.
        self._mw.np_random = self.np_random
        self._before_hand_reset(options)
        mw = self._mw
        mw.curr_path_length = 0
        # metaworld's reset() runs reset_model twice (once itself, once via MujocoEnv.reset);
        # one pass is enough and halves the reset cost. reset_model drives the hand to its
        # fixed start pose with 50 mocap-controlled frames and places the frozen object.
        mujoco.mj_resetData(self.model, self.data)
        mw.reset_model()
        self._after_hand_reset()
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one mocap action (xyz displacement x 0.01 m, gripper effort)."""
        a = check_action(action, self.action_space)
        mw = self._mw
        # What SawyerXYZEnv.step does, minus its reward shaping and 39-D observation.
        mw.set_xyz_action(a[:3])
        mw.do_simulation([a[3], -a[3]], n_frames=mw.frame_skip)
        mujoco.mj_forward(self.model, self.data)
        info = self._info()
        return self._obs(), float(info["is_success"]), False, False, info

    def render(self) -> np.ndarray | None:
        """An RGB frame from the metaworld ``corner`` camera when ``render_mode='rgb_array'``."""
        if self.render_mode != "rgb_array":
            return None
        return self.renderer.render(self.data)

    @property
    def renderer(self) -> OffscreenRenderer:
        """This env's offscreen renderer (created on first use; the GL context on first frame).

        The shared :class:`~laeo_data.envs.rendering.OffscreenRenderer` at 256x256 with MuJoCo's
        anti-aliasing kept: these frames are for people to look at (the Sawyer data is
        state-only), and keeping it leaves them as they always were.
        """
        if self._renderer is None:
            width, height = RENDER_SIZE
            self._renderer = OffscreenRenderer(
                self.model, width, height, camera=RENDER_CAMERA, multisample=True
            )
        return self._renderer

    def close(self) -> None:
        """Free the renderer (if any) and the wrapped metaworld env."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._mw.close()
        super().close()

    # -- LAEO API ---------------------------------------------------------------------------

    @property
    def state_dim(self) -> int:  # type: ignore[override]
        """Dimension of the state vector (= the observation)."""
        return int(self.observation_space.shape[0])

    def state(self) -> np.ndarray:
        """The observation of the current step (these envs are state-only)."""
        return self._obs()

    def set_sim_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Restore ``qpos``/``qvel``, put the mocap on the restored hand, run ``mj_forward``."""
        super().set_sim_state(qpos, qvel)
        # The weld holds the hand on the mocap body; without this the mocap would stay where
        # the previous episode left it and yank the restored arm away on the next step.
        self.data.mocap_pos[0] = self.data.body("hand").xpos
        self.data.mocap_quat[0] = (1.0, 0.0, 1.0, 0.0)  # metaworld's fixed gripper orientation
        mujoco.mj_forward(self.model, self.data)

    # -- positions (also what the scripted experts read) ------------------------------------

    @property
    def tcp_position(self) -> np.ndarray:
        """Tool centre point: the midpoint of the two fingertips (metaworld's ``tcp_center``)."""
        return np.array(self._mw.tcp_center, dtype=np.float64)

    def _obs(self) -> np.ndarray:
        raise NotImplementedError

    def metaworld_obs(self) -> np.ndarray:
        """The 39-D metaworld observation the metaworld policies parse (goal zeroed).

        The policies only read the current frame (hand, gripper, object), so both frame-stack
        halves hold it; computing it here leaves metaworld's own frame-stack state untouched.
        """
        cur = self._mw._get_curr_obs_combined_no_goal()
        return np.hstack((cur, cur, np.zeros(3)))

    def _clip(self, obs: list[float] | np.ndarray) -> np.ndarray:
        space = self.observation_space
        return np.clip(np.asarray(obs, dtype=np.float32), space.low, space.high)


# --------------------------------------------------------------------------------------------
# Window open
# --------------------------------------------------------------------------------------------


class SawyerWindowOpenEnv(_SawyerEnv):
    """``LAEO/SawyerWindowOpen-v0``: slide the window handle to x = 0.2.

    Observation ``[tcp x, tcp y, tcp z, handle x]``; success ``|handle_x − 0.2| < 0.05``. The
    window body is fixed at (0, 0.8, 0.16) and its slide starts at U(0, 0.2).
    """

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(_make_metaworld(SawyerWindowOpenEnvV3, WINDOW_BODY_POS), render_mode)
        self.observation_space = _box([*TCP_LOW, COORD_LOW], [*TCP_HIGH, COORD_HIGH])
        self._slide_adr = int(self.model.joint("window_slide").qposadr[0])
        self._slide_dof = int(self.model.joint("window_slide").dofadr[0])

    def _after_hand_reset(self) -> None:
        self.data.qpos[self._slide_adr] = self.np_random.uniform(*WINDOW_SLIDE_RANGE)
        self.data.qvel[self._slide_dof] = 0.0

    @property
    def handle_x(self) -> float:
        """World x of the ``handleOpenStart`` site."""
        return float(self.data.site(WINDOW_HANDLE_SITE).xpos[0])

    def _obs(self) -> np.ndarray:
        return self._clip([*self.tcp_position, self.handle_x])

    def _info(self) -> dict[str, Any]:
        distance = abs(self.handle_x - WINDOW_TARGET_X)
        return {"is_success": bool(distance < WINDOW_SUCCESS_RADIUS), "distance": distance}

    def scripted_expert(self) -> ScriptedExpert:
        """metaworld's ``SawyerWindowOpenV3Policy`` on the internal 39-D observation."""
        return window_open_expert(self)


# --------------------------------------------------------------------------------------------
# Drawers
# --------------------------------------------------------------------------------------------


class _DrawerEnv(_SawyerEnv):
    """A drawer task with the case at some X (metaworld drawer-close-v3 model)."""

    #: Whether the observation carries the drawer's x (RandomX and multitask do).
    _obs_has_x = True
    _reset_options = ("x",)

    def __init__(self, task: DrawerTask, render_mode: str | None = None) -> None:
        super().__init__(_make_metaworld(SawyerDrawerCloseEnvV3, DRAWER_ROOT_POS), render_mode)
        self.task = task
        y_low, y_high = [0.4], [1.0]
        x_low, x_high = ([COORD_LOW], [COORD_HIGH]) if self._obs_has_x else ([], [])
        self.observation_space = _box([*TCP_LOW, *x_low, *y_low], [*TCP_HIGH, *x_high, *y_high])
        self._case_id = int(self.model.body(DRAWER_CASE_BODY).id)
        self._joint_adr = int(self.model.joint(DRAWER_JOINT).qposadr[0])
        self._joint_dof = int(self.model.joint(DRAWER_JOINT).dofadr[0])
        self._x = 0.0

    # -- X position -------------------------------------------------------------------------

    def _sample_x(self) -> float:
        return 0.0

    def _set_x(self, x: float) -> None:
        # Moving the case body moves the drawer, its handle and its collision geoms together.
        self.model.body_pos[self._case_id][0] = x
        self._x = float(x)

    @property
    def x_position(self) -> float:
        """Where the drawer case is along X this episode."""
        return self._x

    def _before_hand_reset(self, options: dict[str, Any]) -> None:
        if "x" in options:
            self._set_x(check_x(options["x"], "options['x']"))
        else:
            self._set_x(self._sample_x())

    def _after_hand_reset(self) -> None:
        self.data.qpos[self._joint_adr] = self.np_random.uniform(*self.task.qpos_range)
        self.data.qvel[self._joint_dof] = 0.0

    def set_sim_state(
        self, qpos: np.ndarray, qvel: np.ndarray, *, x_position: float | None = None
    ) -> None:
        """Restore ``qpos``/``qvel`` (see the base class); ``x_position`` also moves the case."""
        if x_position is not None:
            self._set_x(check_x(x_position, "x_position"))
        super().set_sim_state(qpos, qvel)

    # -- positions, observation, success ----------------------------------------------------

    @property
    def drawer_position(self) -> np.ndarray:
        """``drawer_link`` body origin + (0, −0.16, 0): the front of the handle bar."""
        return self.data.body("drawer_link").xpos + np.array(DRAWER_LINK_OFFSET)

    @property
    def target_position(self) -> np.ndarray:
        """Where the drawer (``SuccessOn.DRAWER``) or the tcp (``SuccessOn.TCP``) must go."""
        t = np.array(self.task.target, dtype=np.float64)
        if self.task.success_on is SuccessOn.DRAWER:
            t[0] += self._x
        return t

    def _obs(self) -> np.ndarray:
        d = self.drawer_position
        tail = [d[0], d[1]] if self._obs_has_x else [d[1]]
        return self._clip([*self.tcp_position, *tail])

    def _info(self) -> dict[str, Any]:
        on_drawer = self.task.success_on is SuccessOn.DRAWER
        pos = self.drawer_position if on_drawer else self.tcp_position
        distance = float(np.linalg.norm(pos - self.target_position))
        return {
            "is_success": bool(distance < self.task.threshold),
            "distance": distance,
            "task": self.task.name,
            "x_position": self._x,
            "x_split": x_split(self._x),
        }

    def scripted_expert(self) -> ScriptedExpert:
        """A fresh expert for this env's task (:attr:`DrawerTask.expert` picks which)."""
        return drawer_expert(self)


class SawyerDrawerCloseEnv(_DrawerEnv):
    """``LAEO/SawyerDrawerClose-v0``: close the drawer (case at x = 0).

    Observation ``[tcp x, tcp y, tcp z, drawer y]``; success ``‖drawer − (0, 0.74, 0.09)‖ <
    0.01``, which needs the drawer pressed slightly past its nominal closed stop.
    """

    _obs_has_x = False
    _reset_options = ()

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(DRAWER_CLOSE_TASK, render_mode)


class SawyerDrawerRandomXEnv(_DrawerEnv):
    """``LAEO/SawyerDrawerRandomX-v0``: close a drawer whose case moves along X each episode.

    Observation ``[tcp x, tcp y, tcp z, drawer x, drawer y]``; success ``‖drawer − (X, 0.74,
    0.09)‖ < 0.02``. ``x_positions``: ``"train"`` (default), ``"interpolation"``,
    ``"extrapolation"``, ``"all"``, a list of numbers (drawn uniformly), or a uniform range
    ``{"low": a, "high": b}`` (a JSON object, so it survives ``EnvSpec.to_json``).
    ``reset(options={"x": X})`` pins one episode. ``info["x_position"]`` and ``info["x_split"]``
    report the drawer's X and its named split ("train", "interpolation", "extrapolation" or
    "other").
    """

    #: The solved state moves with the case: a goal-conditioned actor needs one goal per reset.
    goal_per_reset: ClassVar[bool] = True

    def __init__(
        self,
        x_positions: str | list[float] | dict[str, float] = "train",
        render_mode: str | None = None,
    ) -> None:
        self._x_distribution = parse_x_positions(x_positions)
        super().__init__(RANDOM_X_TASK, render_mode)
        self.x_positions = x_positions

    def _sample_x(self) -> float:
        return self._x_distribution.sample(self.np_random)


class SawyerDrawerMultitaskEnv(_DrawerEnv):
    """``LAEO/SawyerDrawerMultitask-v0``: one drawer, six tasks (kwarg ``task``).

    The case sits at ``x`` (default 0.3; ``reset(options={"x": X})`` pins one episode).
    Tasks (drawer qpos at reset; success): ``close`` (U(−0.15, −0.1); drawer within 0.02 of
    (X, 0.74, 0.09)), ``half_closed`` (U(−0.15, −0.14); within 0.02 of (X, 0.63, 0.09)),
    ``open`` (U(−0.01, 0); within 0.02 of (X, 0.6, 0.09)), ``reach_near`` / ``reach_medium`` /
    ``reach_far`` (drawer at metaworld's default −0.15; tcp within 0.05 of [0.1, 0.7, 0.06] /
    [0.1, 0.5, 0.3] / [−0.1, 0.5, 0.3]).
    """

    def __init__(
        self, task: str = "close", x: float = MULTITASK_DEFAULT_X, render_mode: str | None = None
    ) -> None:
        if task not in MULTITASK_TASKS:
            raise ValueError(f"unknown task {task!r}; choose one of {list(MULTITASK_TASKS)}")
        self._default_x = check_x(x, "x")
        super().__init__(MULTITASK_TASKS[task], render_mode)

    def _sample_x(self) -> float:
        return self._default_x


__all__ = [
    "SawyerDrawerCloseEnv",
    "SawyerDrawerMultitaskEnv",
    "SawyerDrawerRandomXEnv",
    "SawyerWindowOpenEnv",
]
