"""Scripted experts of the Fetch tasks: a proportional reacher and a two-phase pusher.

They read positions from the simulator through the env they were built from (image
observations carry none), via the small :class:`ReachView` / :class:`PushView` protocols, so
this module needs no import of the envs.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class ReachView(Protocol):
    """What the reacher reads from a Fetch env (any :mod:`~laeo_data.envs.fetch.env` env)."""

    @property
    def goal(self) -> np.ndarray: ...

    def gripper_pos(self) -> np.ndarray: ...


class PushView(ReachView, Protocol):
    """What the pusher reads in addition (:class:`~laeo_data.envs.fetch.env.FetchPushEnv`)."""

    def object_pos(self) -> np.ndarray: ...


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
    # gripper less than this behind the block centre (beside or past it): re-approach
    "min_behind": 0.02,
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

    def __init__(self, env: ReachView, gain: float = EXPERT["gain"]) -> None:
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

    def __init__(self, env: PushView, **overrides: float) -> None:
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


__all__ = ["EXPERT", "FetchPushExpert", "FetchReachExpert", "PushView", "ReachView"]
