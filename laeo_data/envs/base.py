"""What every LAEO environment shares: the simulator-state contract and the expert protocol."""

from __future__ import annotations

import sys
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np


class ScriptedExpert(Protocol):
    """A hand-written controller for one task.

    Call ``reset()`` after every ``env.reset`` and then ``expert(obs, info)`` each step. Experts
    may read the simulator through the env they were built from (image observations carry no
    positions), but never change it.
    """

    def reset(self) -> None: ...

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray: ...


class LAEOEnv(gym.Env):
    """Base class of every registered ``LAEO/...`` environment.

    Subclasses keep the Gymnasium contract (``reset(seed=, options=)``, ``info["is_success"]``
    at reset and every step, ``terminated`` always False: success never ends an episode) and add
    three things datasets need: the simulator state (``sim_state`` / ``set_sim_state``), the
    low-dimensional state vector (``state``), and a scripted expert (``scripted_expert``).
    The reward is the oracle success flag as a float; LAEO and the example-based baselines never
    train on it.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}

    #: Dimension of ``state()`` (the observation of the state variant of the task).
    state_dim: int

    #: Whether the task's solved state depends on the reset (a goal-conditioned actor then
    #: needs a goal per episode: ``laeo_data.goals``); True for the random-X drawer.
    goal_per_reset: ClassVar[bool] = False

    #: The MuJoCo model and data of the simulation (set by subclasses).
    model: Any
    data: Any

    def sim_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of MuJoCo ``qpos`` and ``qvel``: enough to re-render the scene later."""
        return self.data.qpos.copy(), self.data.qvel.copy()

    def set_sim_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Restore ``qpos``/``qvel`` and recompute derived quantities (``mj_forward``)."""
        import mujoco

        qpos = np.asarray(qpos, dtype=np.float64)
        qvel = np.asarray(qvel, dtype=np.float64)
        if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
            raise ValueError(
                f"set_sim_state expects qpos of shape ({self.model.nq},) and qvel of shape "
                f"({self.model.nv},), got {qpos.shape} and {qvel.shape}"
            )
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """The low-dimensional float32 state vector of the current step."""
        raise NotImplementedError

    def scripted_expert(self) -> ScriptedExpert:
        """A fresh scripted expert that solves this env's task."""
        raise NotImplementedError


def scripted_expert(env: gym.Env) -> ScriptedExpert:
    """Return the scripted expert for any ``LAEO/...`` env (wrapped or not).

    >>> env = gym.make("LAEO/FetchReach-v0")
    >>> expert = scripted_expert(env)
    >>> obs, info = env.reset(seed=0); expert.reset()
    >>> obs, reward, terminated, truncated, info = env.step(expert(obs, info))
    """
    base = env.unwrapped
    if not isinstance(base, LAEOEnv):
        raise TypeError(
            f"scripted_expert needs a LAEO environment, got {type(base).__name__}; "
            "build one with gym.make('LAEO/...') (see laeo_data.envs.ENV_IDS)."
        )
    return base.scripted_expert()


def check_action(action: Any, space: gym.spaces.Box) -> np.ndarray:
    """Validate an action once, with an error that says what was expected."""
    arr = np.asarray(action, dtype=np.float64)
    if arr.shape != space.shape:
        raise ValueError(
            f"action has shape {arr.shape}, expected {space.shape} "
            f"(values in [{space.low.min()}, {space.high.max()}])"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"action contains NaN or inf: {arr}")
    return np.clip(arr, space.low, space.high)


def quiet_farama_notice() -> None:
    """Drop gymnasium-robotics' import-time notice about Adroit hand rewards.

    It is printed to stderr on every import (so once per data-collection worker) and concerns
    environments this library does not use.
    """
    try:
        from farama_notifications import notifications
    except ImportError:
        return
    notifications.pop("gymnasium_robotics", None)


#: Modules :func:`release_import_tracebacks` has already scanned.
_SCANNED_MODULES: set[str] = set()


def release_import_tracebacks() -> None:
    """Drop the tracebacks of the import errors that modules keep as globals.

    gymnasium-robotics (``MUJOCO_PY_IMPORT_ERROR``) and PyOpenGL (``_IMPORT_ERROR``) store the
    ``ImportError`` of an optional dependency, traceback included. The traceback's frames link
    back (``f_back``) through every frame that was on the stack at the first import, locals and
    all: when that import runs inside ``laeo_algo.fit`` (its first ``gym.make``), the whole
    training set, gigabytes of frames, stays in memory for the rest of the process, and a
    worker's second image run holds two. The exceptions keep their messages. Each module is
    scanned once; call this right after code that may import such modules for the first time.
    """
    for name, module in list(sys.modules.items()):
        if name in _SCANNED_MODULES or module is None:
            continue
        _SCANNED_MODULES.add(name)
        for value in list(getattr(module, "__dict__", {}).values()):
            seen = set()
            while isinstance(value, BaseException) and id(value) not in seen:
                seen.add(id(value))
                value.__traceback__ = None
                value = value.__cause__ or value.__context__
