"""Sawyer tasks of the LAEO benchmark, built on metaworld v3 (official ``mujoco`` bindings).

Each env composes one metaworld v3 env (``SawyerWindowOpenEnvV3`` or ``SawyerDrawerCloseEnvV3``)
for its model, its mocap control and its hand reset, and replaces everything task-specific:

* the object placement is frozen to the values of docs/environments.md (metaworld's own random object placement is
  disabled by freezing its ``rand_vec``), and the only randomness left (window slide, drawer
  opening, drawer X) is drawn from this env's ``np_random``, so ``reset(seed=)`` reproduces an
  episode exactly;
* the observation is the state only (no goal half): ``[tcp xyz, handle x]`` (window),
  ``[tcp xyz, drawer y]`` (drawer close) or ``[tcp xyz, drawer x, drawer y]`` (random-X and
  multitask), float32;
* success is the task's distance rule (docs/environments.md), ``reward = float(is_success)`` (an oracle: LAEO never trains on it),
  ``terminated`` is always False and the registered ``TimeLimit`` (150 steps) truncates.

Simulator state. ``sim_state()`` returns copies of ``qpos``/``qvel``. The mocap body that drives
the hand is not part of ``qpos``; ``set_sim_state`` therefore puts the mocap target on the
restored hand (where the weld holds it at rest), so a restored state neither jerks the arm nor
renders differently. The drawer's X position is a model parameter (a body position), not a
``qpos`` entry: ``set_sim_state(..., x_position=X)`` moves it too.
"""

from __future__ import annotations

import math
import numbers
import os
import warnings
import weakref
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import mujoco
import numpy as np
from gymnasium import spaces
from metaworld.envs.sawyer_drawer_close_v3 import SawyerDrawerCloseEnvV3
from metaworld.envs.sawyer_window_open_v3 import SawyerWindowOpenEnvV3
from metaworld.policies import SawyerDrawerCloseV3Policy, SawyerWindowOpenV3Policy
from metaworld.sawyer_xyz_env import SawyerXYZEnv

from laeo_data._gl import gl_help
from laeo_data.envs.base import LAEOEnv, ScriptedExpert, check_action

# --------------------------------------------------------------------------------------------
# Task constants (specified and measured values in docs/environments.md, "Sawyer environments").
# --------------------------------------------------------------------------------------------

#: Window: body position, handle site, goal x, success radius, slide range drawn at reset.
WINDOW_BODY_POS = (0.0, 0.8, 0.16)
WINDOW_HANDLE_SITE = "handleOpenStart"
WINDOW_TARGET_X = 0.2
WINDOW_SUCCESS_RADIUS = 0.05
WINDOW_SLIDE_RANGE = (0.0, 0.2)

#: Drawer: the metaworld rand_vec (drawer root body; case x moves separately), the offset from
#: the ``drawer_link`` body origin to the drawer position the tasks use (the handle's front),
#: the name of the moved case body and the X range the hand can reach (mocap x is clipped
#: to metaworld's hand_low/hand_high x = -0.5 / 0.5).
DRAWER_ROOT_POS = (0.0, 0.9, 0.0)
DRAWER_LINK_OFFSET = (0.0, -0.16, 0.0)
DRAWER_CASE_BODY = "drawercase_link"
DRAWER_JOINT = "goal_slidey"
DRAWER_X_LIMITS = (-0.5, 0.5)
#: metaworld's own drawer reset pulls the drawer out by its ``maxDist``; "default" tasks keep it.
DRAWER_DEFAULT_QPOS = -0.15

#: Named X-position splits of the random-X drawer (the union is ``"all"``).
X_SPLITS: dict[str, tuple[float, ...]] = {
    "train": (0.3, 0.2, 0.0, -0.1, -0.4),
    "interpolation": (0.1, -0.2, -0.3),
    "extrapolation": (0.5, 0.4, -0.5),
}
X_SPLITS_ALL: tuple[float, ...] = tuple(x for xs in X_SPLITS.values() for x in xs)
#: Where the multitask drawer sits unless ``x=`` says otherwise.
MULTITASK_DEFAULT_X = 0.3


@dataclass(frozen=True)
class DrawerTask:
    """One drawer task: how the drawer starts and what counts as success.

    ``kind="drawer"``: success is ``‖drawer − target‖ < threshold`` with target
    ``(X + target[0], target[1], target[2])`` (x follows the drawer). ``kind="tcp"``: success is
    ``‖tcp − target‖ < threshold`` with the absolute target.
    """

    name: str
    qpos_range: tuple[float, float]
    kind: Literal["drawer", "tcp"]
    target: tuple[float, float, float]
    threshold: float


#: DrawerClose (drawer qpos U(−0.15, 0), 3-D threshold 0.01) and RandomX (threshold 0.02).
DRAWER_CLOSE_TASK = DrawerTask("close", (-0.15, 0.0), "drawer", (0.0, 0.74, 0.09), 0.01)
RANDOM_X_TASK = DrawerTask("close", (-0.15, -0.1), "drawer", (0.0, 0.74, 0.09), 0.02)

#: The multitask table (docs/environments.md): drawer qpos range at reset and success per task.
MULTITASK_TASKS: dict[str, DrawerTask] = {
    t.name: t
    for t in (
        DrawerTask("close", (-0.15, -0.1), "drawer", (0.0, 0.74, 0.09), 0.02),
        DrawerTask("half_closed", (-0.15, -0.14), "drawer", (0.0, 0.63, 0.09), 0.02),
        DrawerTask("open", (-0.01, 0.0), "drawer", (0.0, 0.6, 0.09), 0.02),
        DrawerTask("reach_near", (DRAWER_DEFAULT_QPOS,) * 2, "tcp", (0.1, 0.7, 0.06), 0.05),
        DrawerTask("reach_medium", (DRAWER_DEFAULT_QPOS,) * 2, "tcp", (0.1, 0.5, 0.3), 0.05),
        DrawerTask("reach_far", (DRAWER_DEFAULT_QPOS,) * 2, "tcp", (-0.1, 0.5, 0.3), 0.05),
    )
}

#: Observation bounds. The mocap is clipped to x∈[−0.5, 0.5], y∈[0.4, 1], z∈[0.05, 0.5] and the
#: tcp hangs ~0.045 below it; the drawer slides y∈[0.57, 0.74] (a hard pull overshoots the soft
#: stop to ~0.53); the window handle x∈[−0.04, 0.16]. The boxes are wider than anything physical, and observations are clipped to them as
#: a last guard so the passive env checker can never see an out-of-space value.
TCP_LOW, TCP_HIGH = (-1.0, 0.0, -0.5), (1.0, 1.5, 1.0)
COORD_LOW, COORD_HIGH = -1.0, 1.5

#: Offscreen render size and free camera (lookat, distance, azimuth, elevation) for
#: ``render_mode="rgb_array"`` (plain ``mujoco.Renderer``: the Sawyer data is state-only; the
#: metaworld ``corner`` camera looks up from under the table in the v3 models).
RENDER_SIZE = (256, 256)
RENDER_CAMERA = ((0.0, 0.7, 0.1), 1.3, 135.0, -25.0)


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
        self._renderer: mujoco.Renderer | None = None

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
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, RENDER_SIZE[1], RENDER_SIZE[0])
            except Exception as exc:  # no usable GL backend: one error that names the fix
                raise gl_help(os.environ.get("MUJOCO_GL"), exc) from exc
            # Free the GL context before interpreter teardown unloads EGL (else a noisy
            # EGLError at exit when the user never calls close()).
            self._renderer_finalizer = weakref.finalize(self, self._renderer.close)
            lookat, distance, azimuth, elevation = RENDER_CAMERA
            self._camera = mujoco.MjvCamera()
            self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._camera.lookat[:] = lookat
            self._camera.distance = distance
            self._camera.azimuth = azimuth
            self._camera.elevation = elevation
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        """Free the renderer (if any) and the wrapped metaworld env."""
        if self._renderer is not None:
            self._renderer_finalizer()  # closes the renderer exactly once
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

    def _metaworld_obs(self) -> np.ndarray:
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
        return _MetaworldExpert(self, SawyerWindowOpenV3Policy())


# --------------------------------------------------------------------------------------------
# Drawers
# --------------------------------------------------------------------------------------------


def _check_x(value: Any, what: str) -> float:
    """One drawer X position: a finite real number the hand can reach."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    lo, hi = DRAWER_X_LIMITS
    if not lo <= float(value) <= hi:
        raise ValueError(
            f"{what}={value!r} is out of reach: the Sawyer hand reaches x in [{lo}, {hi}]"
        )
    return float(value)


_X_POSITIONS_HELP = (
    "x_positions must be one of "
    + ", ".join(repr(k) for k in (*X_SPLITS, "all"))
    + ", a non-empty list of numbers, or a uniform range {'low': a, 'high': b}"
)


def parse_x_positions(spec: Any) -> tuple[float, ...] | tuple[float, float, Literal["uniform"]]:
    """Validate the ``x_positions`` kwarg of :class:`SawyerDrawerRandomXEnv`.

    Returns a tuple of discrete X positions, or ``(low, high, "uniform")`` for a range.
    """
    if isinstance(spec, str):
        if spec == "all":
            return X_SPLITS_ALL
        if spec in X_SPLITS:
            return X_SPLITS[spec]
        raise ValueError(f"unknown x_positions {spec!r}; {_X_POSITIONS_HELP}")
    if isinstance(spec, dict):
        if set(spec) != {"low", "high"}:
            raise ValueError(f"x_positions range needs exactly 'low' and 'high', got {spec!r}")
        low = _check_x(spec["low"], "x_positions['low']")
        high = _check_x(spec["high"], "x_positions['high']")
        if low > high:
            raise ValueError(f"x_positions range has low > high: {spec!r}")
        return (low, high, "uniform")
    if isinstance(spec, list | tuple):
        if len(spec) == 0:
            raise ValueError(f"x_positions is empty; {_X_POSITIONS_HELP}")
        return tuple(_check_x(v, f"x_positions[{i}]") for i, v in enumerate(spec))
    raise ValueError(f"x_positions={spec!r} is not understood; {_X_POSITIONS_HELP}")


def x_split(x: float) -> str:
    """Which named split an X position belongs to ("train", ..., or "other")."""
    for name, xs in X_SPLITS.items():
        if any(abs(x - v) < 1e-9 for v in xs):
            return name
    return "other"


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
            self._set_x(_check_x(options["x"], "options['x']"))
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
            self._set_x(_check_x(x_position, "x_position"))
        super().set_sim_state(qpos, qvel)

    # -- positions, observation, success ----------------------------------------------------

    @property
    def drawer_position(self) -> np.ndarray:
        """``drawer_link`` body origin + (0, −0.16, 0): the front of the handle bar."""
        return self.data.body("drawer_link").xpos + np.array(DRAWER_LINK_OFFSET)

    @property
    def target_position(self) -> np.ndarray:
        """Where the drawer (``kind="drawer"``) or the tcp (``kind="tcp"``) must go."""
        t = np.array(self.task.target, dtype=np.float64)
        if self.task.kind == "drawer":
            t[0] += self._x
        return t

    def _obs(self) -> np.ndarray:
        d = self.drawer_position
        tail = [d[0], d[1]] if self._obs_has_x else [d[1]]
        return self._clip([*self.tcp_position, *tail])

    def _info(self) -> dict[str, Any]:
        pos = self.drawer_position if self.task.kind == "drawer" else self.tcp_position
        distance = float(np.linalg.norm(pos - self.target_position))
        return {
            "is_success": bool(distance < self.task.threshold),
            "distance": distance,
            "task": self.task.name,
            "x_position": self._x,
            "x_split": x_split(self._x),
        }

    def scripted_expert(self) -> ScriptedExpert:
        """A fresh expert for this env's task (see :func:`_drawer_expert`)."""
        return _drawer_expert(self)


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

    def __init__(
        self,
        x_positions: str | list[float] | dict[str, float] = "train",
        render_mode: str | None = None,
    ) -> None:
        self._x_choices = parse_x_positions(x_positions)
        super().__init__(RANDOM_X_TASK, render_mode)
        self.x_positions = x_positions

    def _sample_x(self) -> float:
        if self._x_choices[-1] == "uniform":
            low, high, _ = self._x_choices
            return float(self.np_random.uniform(low, high))
        return float(self._x_choices[int(self.np_random.integers(len(self._x_choices)))])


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
        self._default_x = _check_x(x, "x")
        super().__init__(MULTITASK_TASKS[task], render_mode)

    def _sample_x(self) -> float:
        return self._default_x


# --------------------------------------------------------------------------------------------
# Scripted experts
# --------------------------------------------------------------------------------------------


class _MetaworldExpert:
    """A metaworld v3 scripted policy fed the env's internal 39-D metaworld observation."""

    def __init__(self, env: _SawyerEnv, policy: Any) -> None:
        self._env = env
        self._policy = policy

    def reset(self) -> None:
        """metaworld policies are stateless."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        with warnings.catch_warnings():
            # metaworld warns whenever its P-gain saturates, i.e. on most steps; the env
            # clips to [-1, 1] exactly as metaworld's own step does.
            warnings.simplefilter("ignore", UserWarning)
            a = self._policy.get_action(self._env._metaworld_obs())
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def _p_move(frm: np.ndarray, to: np.ndarray, gain: float, limit: float = 1.0) -> np.ndarray:
    """Proportional step toward ``to``, each axis clipped to ``limit``."""
    return np.clip(gain * (np.asarray(to) - frm), -limit, limit)


class _ReachExpert:
    """Move the tcp straight to the task's target (reach tasks)."""

    def __init__(self, env: _DrawerEnv) -> None:
        self._env = env

    def reset(self) -> None:
        """Stateless."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        delta = _p_move(self._env.tcp_position, self._env.target_position, gain=10.0)
        return np.array([*delta, -1.0], dtype=np.float32)


class _DrawerExpert:
    """Hand-written push/pull controller for a drawer at any X (stateless, so noise-robust).

    It reads the tcp and the drawer (handle-bar front) positions from the env. Push (close,
    half_closed), gripper closed: rise above the open drawer if the tcp is behind the bar, move
    in front of the bar, drop to bar height, then push. Pull (open), gripper open: hover over
    the bar, drop so the open fingers straddle it (pads are ±0.047 m from the tcp along y),
    then pull. In both the final phase moves the hand along y in proportion to the drawer's
    own error, so the hand slows as the drawer nears its target; the gain is low enough that
    the hand decelerates more slowly than the drawer coasts (damping 2, mass 0.38 kg: 0.19 s),
    so the drawer stops on target instead of coasting past it.
    """

    def __init__(self, env: _DrawerEnv, mode: Literal["push", "pull"]) -> None:
        self._env = env
        self._mode = mode

    def reset(self) -> None:
        """Stateless: every action is decided from the current positions."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        env = self._env
        tcp, drawer = env.tcp_position, env.drawer_position
        x, dy, target_y = drawer[0], drawer[1], env.target_position[1]
        if self._mode == "push":
            return self._push(tcp, x, dy, target_y)
        return self._pull(tcp, x, dy, target_y)

    @staticmethod
    def _final(tcp: np.ndarray, x: float, z: float, dy_error: float, grip: float) -> np.ndarray:
        move = _p_move(tcp, np.array([x, tcp[1], z]), gain=_PUSH_POSE_GAIN)
        move[1] = np.clip(_DRAWER_GAIN * dy_error, -1.0, 1.0)
        return np.array([*move, grip], dtype=np.float32)

    def _push(self, tcp: np.ndarray, x: float, dy: float, target_y: float) -> np.ndarray:
        grip = 1.0  # closed fingers make one flat pusher
        in_front = tcp[1] < dy - _PUSH_FRONT_MARGIN
        if not in_front:  # over (or behind) the open drawer: rise, then come round the front
            if tcp[2] < _PUSH_SAFE_Z - 0.02:
                # x may change while rising (the walls only block y), which saves ~20 steps
                # when the drawer is far to the side.
                to = np.array([x, tcp[1], _PUSH_SAFE_Z])
            else:
                to = np.array([x, dy - _PUSH_STANDOFF, _PUSH_SAFE_Z])
        elif abs(tcp[0] - x) > 0.015 or abs(tcp[2] - _PUSH_Z) > 0.015:
            to = np.array([x, dy - _PUSH_STANDOFF, _PUSH_Z])
        else:
            return self._final(tcp, x, _PUSH_Z, target_y - dy, grip)
        return np.array([*_p_move(tcp, to, gain=10.0), grip], dtype=np.float32)

    def _pull(self, tcp: np.ndarray, x: float, dy: float, target_y: float) -> np.ndarray:
        grip = -1.0  # open fingers straddle the bar; the rear pad hooks behind it
        hook_y = dy + _PULL_HOOK_DY
        aligned_x = abs(tcp[0] - x) < 0.015
        if tcp[2] < _BAR_TOP_Z and aligned_x and -0.04 < tcp[1] - dy < 0.025:
            return self._final(tcp, x, _PULL_Z, target_y - dy, grip)
        if tcp[2] >= _BAR_TOP_Z and aligned_x and abs(tcp[1] - hook_y) < 0.012:
            to = np.array([x, hook_y, _PULL_Z])  # drop straight down over the bar
        elif tcp[2] < _PULL_HOVER_Z - 0.03:
            to = np.array([tcp[0], tcp[1], _PULL_HOVER_Z])  # clear the bar before moving
        else:
            to = np.array([x, hook_y, _PULL_HOVER_Z])
        return np.array([*_p_move(tcp, to, gain=10.0), grip], dtype=np.float32)


#: Drawer-expert geometry (tcp heights and offsets from the drawer position, metres) and gains.
_BAR_TOP_Z = 0.105  # handle bar: centre z 0.09, radius 0.009
_PUSH_Z = 0.07  # closed pads reach from the tcp up ~0.09: covers the bar
_PUSH_SAFE_Z = 0.22  # above the open drawer's walls (top z 0.15)
_PUSH_FRONT_MARGIN = 0.005  # closed rear pad face is 0.014 in front of the tcp
_PUSH_STANDOFF = 0.05
_PULL_Z = 0.06
_PULL_HOVER_Z = 0.16
_PULL_HOOK_DY = 0.01  # tcp over the bar's centre line
_PUSH_POSE_GAIN = 10.0
_DRAWER_GAIN = 5.0


def _drawer_expert(env: _DrawerEnv) -> ScriptedExpert:
    """The expert for a drawer env's task.

    DrawerClose (case at x = 0) uses metaworld's ``SawyerDrawerCloseV3Policy``, which reaches
    the tight 0.01 threshold; the others use :class:`_DrawerExpert` (metaworld's close policy
    takes up to ~149 of 150 steps at X = ±0.5, and its open policy pulls to the stop, past the
    `open` target) and reach tasks a P-controller.
    """
    if env.task.kind == "tcp":
        return _ReachExpert(env)
    if isinstance(env, SawyerDrawerCloseEnv):
        return _MetaworldExpert(env, SawyerDrawerCloseV3Policy())
    return _DrawerExpert(env, "pull" if env.task.name == "open" else "push")
