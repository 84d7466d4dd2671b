"""Goals of goal-conditioned actors: one per task, or one per reset (the expert's final state).

An online actor (``laeo_algo.online``) acts on ``[state, goal]`` with ``goal`` a full state
with the task solved. On most tasks one goal serves every episode (goal mode ``fixed``). On a
task whose solved state depends on the reset (``LAEO/SawyerDrawerRandomX-v0``: the drawer case
sits at another X each episode) the goal must be the solved state *of this reset* (goal mode
``per_reset``). This module is the one definition both the trainer (its actors and its
evaluator, in ``laeo_algo``) and the ``policy`` behaviour (dataset rollouts, in ``laeo_data``)
use:

    the goal of the reset ``(seed, options)`` is the final state of the env's scripted expert
    run from ``env.reset(seed=seed, options=options)`` to the end of the episode (the time
    limit), in a private copy of the env (:func:`expert_final_state`, :class:`ExpertGoals`).

It depends only on the reset, not on the env's history (a reset with a seed restores the whole
simulation), so a resumed run, a rebuilt shard and the evaluator compute the same goal. If the
expert does not end that episode solved, its final state is the goal all the same (there is no
other reset to fall back on without changing the episode); :class:`ExpertGoals` counts such
resets (``unsolved``) and the trainer reports them.

An env declares that its goal varies per reset with a ``goal_per_reset = True`` attribute on the
unwrapped env (:func:`goal_varies_per_reset`), as it declares its evaluation reset options.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from laeo_data.policy_npz import NpzPolicy


def goal_varies_per_reset(env: gym.Env) -> bool:
    """Whether ``env`` declares that its solved state depends on the reset
    (``goal_per_reset`` on the unwrapped env; False when it declares nothing)."""
    return bool(getattr(env.unwrapped, "goal_per_reset", False))


def expert_final_state(
    env: gym.Env, seed: int, options: dict[str, Any] | None = None
) -> tuple[np.ndarray, bool]:
    """Run the env's scripted expert from ``reset(seed=seed, options=options)`` to the end of
    the episode; returns its final observation (float32) and whether it ended solved."""
    from laeo_data.envs import scripted_expert

    expert = scripted_expert(env)
    obs, info = env.reset(seed=int(seed), options=options or None)
    expert.reset()
    done, ok = False, False
    while not done:
        obs, _, term, trunc, info = env.step(expert(obs, info))
        ok, done = bool(info["is_success"]), term or trunc
    return np.asarray(obs, np.float32), ok


class ExpertGoals:
    """Per-reset goals (the module's rule) from a private copy of ``env``, made from its spec
    on first use, so the env that runs the episodes is never stepped by the expert.

    ``goals(seed, options)`` returns the goal of that reset, remembered for the last
    ``cache_size`` resets (an evaluator resets with the same seeds every time);
    :meth:`compute` never remembers (training resets do not repeat). ``unsolved`` counts the
    resets computed so far whose expert did not end solved.
    """

    def __init__(self, env: gym.Env, *, cache_size: int = 4096) -> None:
        if env.spec is None:
            raise ValueError("per-reset goals need an env made by gym.make (it has no spec)")
        self.spec = env.spec
        self.cache_size = int(cache_size)
        self.unsolved = 0
        self._env: gym.Env | None = None
        self._cache: OrderedDict[tuple[int, str], tuple[np.ndarray, bool]] = OrderedDict()

    def compute(self, seed: int, options: dict[str, Any] | None = None) -> tuple[np.ndarray, bool]:
        """The goal of the reset ``(seed, options)`` and whether the expert solved it."""
        if self._env is None:
            self._env = gym.make(self.spec)
        goal, ok = expert_final_state(self._env, seed, options)
        self.unsolved += not ok
        return goal, ok

    def lookup(self, seed: int, options: dict[str, Any] | None = None) -> tuple[np.ndarray, bool]:
        """:meth:`compute`, remembered for the last ``cache_size`` resets."""
        key = (int(seed), json.dumps(options or {}, sort_keys=True, default=str))
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        found = self.compute(seed, options)
        if self.cache_size > 0:
            self._cache[key] = found
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return found

    def __call__(self, seed: int, options: dict[str, Any] | None = None) -> np.ndarray:
        """The goal of the reset ``(seed, options)`` (see :meth:`lookup`)."""
        return self.lookup(seed, options)[0]

    def close(self) -> None:
        """Close the private env copy (a later call makes a new one)."""
        if self._env is not None:
            self._env.close()
            self._env = None


class ResetGoals(gym.Wrapper):
    """``env`` unchanged, plus :attr:`goal`: the goal of its last reset (from ``goals``,
    computed when first read, so resets an evaluator skips as pre-solved cost nothing).

    A reset without a seed has no defined goal: reading :attr:`goal` after one is an error.
    ``unsolved`` counts the resets whose goal was read and whose expert did not end solved.
    """

    def __init__(self, env: gym.Env, goals: ExpertGoals) -> None:
        super().__init__(env)
        self.goals = goals
        self.unsolved = 0
        self._reset: tuple[int | None, dict[str, Any] | None] | None = None
        self._goal: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        """Reset ``env``; the next :attr:`goal` is this reset's."""
        self._reset, self._goal = (seed, options), None
        return self.env.reset(seed=seed, options=options)

    @property
    def goal(self) -> np.ndarray:
        """The goal of the last reset."""
        if self._goal is None:
            if self._reset is None or self._reset[0] is None:
                raise ValueError("a per-reset goal needs a seeded reset: env.reset(seed=...)")
            self._goal, ok = self.goals.lookup(*self._reset)
            self.unsolved += not ok
        return self._goal


def goal_conditioned(
    policy: NpzPolicy, env: gym.Env, goals: ExpertGoals | None = None
) -> tuple[Callable[[np.ndarray], np.ndarray], gym.Env]:
    """``(act, env)`` to run an npz actor's mode policy in any evaluator: a fixed-goal actor
    gives ``(policy.act, env)``; a per-reset one ``obs -> policy.act(obs, goal)`` with the goal
    of ``env``'s last reset, and ``env`` wrapped in :class:`ResetGoals` (``goals``: default a
    new :class:`ExpertGoals` of ``env``)."""
    if not policy.per_reset:
        return policy.act, env
    tracked = ResetGoals(env, goals if goals is not None else ExpertGoals(env))
    return (lambda obs: policy.act(obs, tracked.goal)), tracked


__all__ = [
    "ExpertGoals",
    "ResetGoals",
    "expert_final_state",
    "goal_conditioned",
    "goal_varies_per_reset",
]
