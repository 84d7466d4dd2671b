"""Scripted experts of the Sawyer tasks.

The window and DrawerClose use metaworld's v3 policies on the env's internal 39-D metaworld
observation; the other drawer tasks use :class:`_DrawerExpert` (push or pull) and the reach
tasks a P-controller. Which one a drawer task gets is its :attr:`DrawerTask.expert` field. The
experts read the simulator through the small :class:`SawyerView` / :class:`DrawerView`
protocols, so this module needs no import of the envs.
"""

from __future__ import annotations

import warnings
from typing import Any, Protocol

import numpy as np
from metaworld.policies import SawyerDrawerCloseV3Policy, SawyerWindowOpenV3Policy

from laeo_data.envs.base import ScriptedExpert
from laeo_data.envs.sawyer.tasks import DrawerExpert, DrawerTask


class SawyerView(Protocol):
    """What every Sawyer expert reads from its env."""

    @property
    def tcp_position(self) -> np.ndarray: ...

    def metaworld_obs(self) -> np.ndarray: ...


class DrawerView(SawyerView, Protocol):
    """What the drawer experts read in addition."""

    task: DrawerTask

    @property
    def drawer_position(self) -> np.ndarray: ...

    @property
    def target_position(self) -> np.ndarray: ...


class _MetaworldExpert:
    """A metaworld v3 scripted policy fed the env's internal 39-D metaworld observation."""

    def __init__(self, env: SawyerView, policy: Any) -> None:
        self._env = env
        self._policy = policy

    def reset(self) -> None:
        """metaworld policies are stateless."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        with warnings.catch_warnings():
            # metaworld warns whenever its P-gain saturates, i.e. on most steps; the env
            # clips to [-1, 1] exactly as metaworld's own step does.
            warnings.simplefilter("ignore", UserWarning)
            a = self._policy.get_action(self._env.metaworld_obs())
        return np.clip(a, -1.0, 1.0).astype(np.float32)


def _p_move(frm: np.ndarray, to: np.ndarray, gain: float, limit: float = 1.0) -> np.ndarray:
    """Proportional step toward ``to``, each axis clipped to ``limit``."""
    return np.clip(gain * (np.asarray(to) - frm), -limit, limit)


class _ReachExpert:
    """Move the tcp straight to the task's target (reach tasks)."""

    def __init__(self, env: DrawerView) -> None:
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

    def __init__(self, env: DrawerView, mode: DrawerExpert) -> None:
        if mode not in (DrawerExpert.PUSH, DrawerExpert.PULL):
            raise ValueError(f"_DrawerExpert pushes or pulls, got {mode}")
        self._env = env
        self._mode = mode

    def reset(self) -> None:
        """Stateless: every action is decided from the current positions."""

    def __call__(self, obs: Any, info: dict[str, Any]) -> np.ndarray:
        env = self._env
        tcp, drawer = env.tcp_position, env.drawer_position
        x, dy, target_y = drawer[0], drawer[1], env.target_position[1]
        if self._mode is DrawerExpert.PUSH:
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


def window_open_expert(env: SawyerView) -> ScriptedExpert:
    """metaworld's ``SawyerWindowOpenV3Policy`` on the internal 39-D observation."""
    return _MetaworldExpert(env, SawyerWindowOpenV3Policy())


def drawer_expert(env: DrawerView) -> ScriptedExpert:
    """The expert for a drawer env's task (its :attr:`DrawerTask.expert`).

    DrawerClose (case at x = 0) uses metaworld's ``SawyerDrawerCloseV3Policy``, which reaches
    the tight 0.01 threshold; the others use :class:`_DrawerExpert` (metaworld's close policy
    takes up to ~149 of 150 steps at X = ±0.5, and its open policy pulls to the stop, past the
    `open` target) and reach tasks a P-controller.
    """
    kind = env.task.expert
    if kind is DrawerExpert.REACH:
        return _ReachExpert(env)
    if kind is DrawerExpert.METAWORLD_CLOSE:
        return _MetaworldExpert(env, SawyerDrawerCloseV3Policy())
    return _DrawerExpert(env, kind)


__all__ = ["DrawerView", "SawyerView", "drawer_expert", "window_open_expert"]
