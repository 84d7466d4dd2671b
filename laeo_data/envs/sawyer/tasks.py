"""The Sawyer task tables and constants (values in docs/environments.md, "Sawyer environments").

Everything task-specific the envs (:mod:`laeo_data.envs.sawyer.env`) and experts
(:mod:`laeo_data.envs.sawyer.experts`) need: the window constants, the drawer tasks
(:class:`DrawerTask`, :data:`MULTITASK_TASKS`), the random-X splits and their parsing
(:func:`parse_x_positions`), observation bounds and the render camera.
"""

from __future__ import annotations

import enum
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from laeo_data.envs.rendering import CameraPreset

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


class SuccessOn(enum.Enum):
    """What a drawer task's success distance is measured on."""

    #: The drawer (handle-bar front); the target's x follows the drawer case.
    DRAWER = "drawer"
    #: The tool centre point; the target is absolute.
    TCP = "tcp"


class DrawerExpert(enum.Enum):
    """Which scripted controller solves a drawer task (:mod:`laeo_data.envs.sawyer.experts`)."""

    #: metaworld's ``SawyerDrawerCloseV3Policy``: reaches the tight 0.01 DrawerClose threshold.
    METAWORLD_CLOSE = "metaworld_close"
    #: The hand-written controller pushing the drawer in (gripper closed).
    PUSH = "push"
    #: The hand-written controller hooking the bar and pulling the drawer out (gripper open).
    PULL = "pull"
    #: A P-controller flying the tcp to the target (``SuccessOn.TCP`` tasks).
    REACH = "reach"


@dataclass(frozen=True)
class DrawerTask:
    """One drawer task: how the drawer starts, what counts as success and who solves it.

    ``success_on=SuccessOn.DRAWER``: success is ``‖drawer − target‖ < threshold`` with target
    ``(X + target[0], target[1], target[2])`` (x follows the drawer). ``SuccessOn.TCP``: success
    is ``‖tcp − target‖ < threshold`` with the absolute target (and the expert must be
    ``DrawerExpert.REACH``, the only one that moves the tcp to a point).
    """

    name: str
    qpos_range: tuple[float, float]
    success_on: SuccessOn
    target: tuple[float, float, float]
    threshold: float
    expert: DrawerExpert

    def __post_init__(self) -> None:
        if (self.success_on is SuccessOn.TCP) != (self.expert is DrawerExpert.REACH):
            raise ValueError(
                f"drawer task {self.name!r}: SuccessOn.TCP tasks need DrawerExpert.REACH and "
                f"drawer tasks a drawer expert, got {self.success_on} with {self.expert}"
            )


_DRAWER, _TCP = SuccessOn.DRAWER, SuccessOn.TCP
_PUSH, _PULL, _REACH = DrawerExpert.PUSH, DrawerExpert.PULL, DrawerExpert.REACH
_CLOSED_TARGET = (0.0, 0.74, 0.09)

#: DrawerClose (drawer qpos U(−0.15, 0), 3-D threshold 0.01) and RandomX (threshold 0.02).
DRAWER_CLOSE_TASK = DrawerTask(
    "close", (-0.15, 0.0), _DRAWER, _CLOSED_TARGET, 0.01, DrawerExpert.METAWORLD_CLOSE
)
RANDOM_X_TASK = DrawerTask("close", (-0.15, -0.1), _DRAWER, _CLOSED_TARGET, 0.02, _PUSH)

#: The multitask table (docs/environments.md): drawer qpos range at reset and success per task.
MULTITASK_TASKS: dict[str, DrawerTask] = {
    t.name: t
    for t in (
        DrawerTask("close", (-0.15, -0.1), _DRAWER, _CLOSED_TARGET, 0.02, _PUSH),
        DrawerTask("half_closed", (-0.15, -0.14), _DRAWER, (0.0, 0.63, 0.09), 0.02, _PUSH),
        DrawerTask("open", (-0.01, 0.0), _DRAWER, (0.0, 0.6, 0.09), 0.02, _PULL),
        DrawerTask("reach_near", (DRAWER_DEFAULT_QPOS,) * 2, _TCP, (0.1, 0.7, 0.06), 0.05, _REACH),
        DrawerTask("reach_medium", (DRAWER_DEFAULT_QPOS,) * 2, _TCP, (0.1, 0.5, 0.3), 0.05, _REACH),
        DrawerTask("reach_far", (DRAWER_DEFAULT_QPOS,) * 2, _TCP, (-0.1, 0.5, 0.3), 0.05, _REACH),
    )
}

#: Observation bounds. The mocap is clipped to x∈[−0.5, 0.5], y∈[0.4, 1], z∈[0.05, 0.5] and the
#: tcp hangs ~0.045 below it; the drawer slides y∈[0.57, 0.74] (a hard pull overshoots the soft
#: stop to ~0.53); the window handle x∈[−0.04, 0.16]. The boxes are wider than anything
#: physical, and observations are clipped to them as a last guard so the passive env checker
#: can never see an out-of-space value.
TCP_LOW, TCP_HIGH = (-1.0, 0.0, -0.5), (1.0, 1.5, 1.0)
COORD_LOW, COORD_HIGH = -1.0, 1.5

#: Offscreen render size (width, height) and free camera for ``render_mode="rgb_array"``. The
#: metaworld ``corner`` camera looks up from under the table in the v3 models.
RENDER_SIZE = (256, 256)
RENDER_CAMERA = CameraPreset(lookat=(0.0, 0.7, 0.1), distance=1.3, azimuth=135.0, elevation=-25.0)


# --------------------------------------------------------------------------------------------
# Random-X drawer positions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class XChoices:
    """Drawer X positions drawn uniformly from a finite set (a named split or a list)."""

    values: tuple[float, ...]

    def sample(self, rng: np.random.Generator) -> float:
        """One X position, drawn with ``rng``."""
        return float(self.values[int(rng.integers(len(self.values)))])


@dataclass(frozen=True)
class XRange:
    """Drawer X positions drawn from ``U(low, high)``."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        """One X position, drawn with ``rng``."""
        return float(rng.uniform(self.low, self.high))


#: Where a random-X drawer's case may sit: what :func:`parse_x_positions` returns.
XDistribution = XChoices | XRange


def check_x(value: Any, what: str) -> float:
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


def parse_x_positions(spec: Any) -> XDistribution:
    """Validate the ``x_positions`` kwarg of ``SawyerDrawerRandomXEnv``.

    Returns :class:`XChoices` for a named split or a list, :class:`XRange` for a range.
    """
    if isinstance(spec, str):
        if spec == "all":
            return XChoices(X_SPLITS_ALL)
        if spec in X_SPLITS:
            return XChoices(X_SPLITS[spec])
        raise ValueError(f"unknown x_positions {spec!r}; {_X_POSITIONS_HELP}")
    if isinstance(spec, dict):
        if set(spec) != {"low", "high"}:
            raise ValueError(f"x_positions range needs exactly 'low' and 'high', got {spec!r}")
        low = check_x(spec["low"], "x_positions['low']")
        high = check_x(spec["high"], "x_positions['high']")
        if low > high:
            raise ValueError(f"x_positions range has low > high: {spec!r}")
        return XRange(low, high)
    if isinstance(spec, list | tuple):
        if len(spec) == 0:
            raise ValueError(f"x_positions is empty; {_X_POSITIONS_HELP}")
        return XChoices(tuple(check_x(v, f"x_positions[{i}]") for i, v in enumerate(spec)))
    raise ValueError(f"x_positions={spec!r} is not understood; {_X_POSITIONS_HELP}")


def x_split(x: float) -> str:
    """Which named split an X position belongs to ("train", ..., or "other")."""
    for name, xs in X_SPLITS.items():
        if any(abs(x - v) < 1e-9 for v in xs):
            return name
    return "other"


__all__ = [
    "DRAWER_CLOSE_TASK",
    "MULTITASK_DEFAULT_X",
    "MULTITASK_TASKS",
    "RANDOM_X_TASK",
    "RENDER_CAMERA",
    "RENDER_SIZE",
    "X_SPLITS",
    "X_SPLITS_ALL",
    "DrawerExpert",
    "DrawerTask",
    "SuccessOn",
    "XChoices",
    "XDistribution",
    "XRange",
    "check_x",
    "parse_x_positions",
    "x_split",
]
