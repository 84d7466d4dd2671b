"""Measuring the dataset cards' ``random`` and ``expert`` reference scores.

They are measured with the learners' own evaluation (:func:`laeo_algo.evaluate.evaluate`), so
this lives with the learners; the recorded scores are read by :mod:`laeo_data.reference`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from laeo_algo.evaluate import evaluate, make_env
from laeo_data.reference import EVAL_EPISODES, EVAL_SEED


class _ExpertPolicy:
    """The noise-free scripted expert as an ``act``/``reset`` policy (it also reads ``info``)."""

    def __init__(self, env: Any) -> None:
        from laeo_data.envs import scripted_expert

        self._env = env
        self._expert = scripted_expert(env)

    def reset(self) -> None:
        self._expert.reset()

    def act(self, obs: Any) -> np.ndarray:
        return self._expert(obs, self._env.last_info)


class _RandomPolicy:
    """Uniform random actions from an explicit Generator, reseeded per episode."""

    def __init__(self, space: Any, seed: int) -> None:
        self._space, self._seed, self._episode = space, seed, 0
        self._rng = np.random.default_rng(seed)

    def reset(self) -> None:
        self._rng = np.random.default_rng([self._seed, self._episode])
        self._episode += 1

    def act(self, obs: Any) -> np.ndarray:
        return self._rng.uniform(self._space.low, self._space.high)


def _info_tap(env: Any) -> Any:
    import gymnasium as gym

    class InfoTap(gym.Wrapper):
        """Keeps the latest ``info`` (the scripted expert needs it; the protocol passes obs)."""

        def __init__(self, inner: Any) -> None:
            super().__init__(inner)
            self.last_info: dict[str, Any] = {}
            self.reset_successes = 0  # resets whose initial state already satisfies the task
            self.returns: list[float] = []  # summed reward of every episode that took a step
            self._steps, self._return = 0, 0.0

        def reset(self, **kwargs):
            self.flush()
            obs, info = self.env.reset(**kwargs)
            self.last_info = info
            self.reset_successes += bool(info.get("is_success", False))
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.last_info = info
            self._steps += 1
            self._return += float(reward)
            return obs, reward, terminated, truncated, info

        def flush(self) -> None:
            if self._steps:  # a reset skipped by the evaluator took no step
                self.returns.append(self._return)
            self._steps, self._return = 0, 0.0

    return InfoTap(env)


def measure(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    *,
    episodes: int = EVAL_EPISODES,
    seed: int = EVAL_SEED,
) -> dict[str, Any]:
    """Measure random and expert success on the learners' protocol in one env configuration."""
    out: dict[str, Any] = {}
    skipped: dict[str, list[int] | None] = {}
    options: dict[str, Any] = {}
    for label in ("random", "expert"):
        env = _info_tap(make_env(env_id, **(env_kwargs or {})))
        try:
            policy = (
                _ExpertPolicy(env)
                if label == "expert"
                else _RandomPolicy(env.action_space, seed=seed)
            )
            result = evaluate(policy, env, episodes=episodes, seed=seed)
        finally:
            env.close()
        out[label] = result.success_rate
        out[f"{label}_se"] = result.stderr
        out["reset_successes"] = int(env.reset_successes)
        env.flush()
        # Mean episode return in the env's reward (the success flag per step, as exported to
        # Minari), for Minari's ref_min_score / ref_max_score.
        out[f"{label}_return"] = float(np.mean(env.returns)) if env.returns else 0.0
        # Newer protocol versions skip already-solved resets and may pass reset options.
        seen = getattr(result, "skipped_seeds", None)
        skipped[label] = None if seen is None else [int(x) for x in seen]
        options = dict(getattr(result, "reset_options", None) or {})
    out["episodes"] = episodes
    out["seed"] = seed
    if skipped["expert"] is None:
        resets = (
            f"reset seeds {seed}..{seed + episodes - 1}, every reset kept "
            f"({out['reset_successes']} of them already satisfy the task at reset)"
        )
    else:
        resets = (
            f"reset seeds from {seed} in order, resets already satisfying the task skipped "
            f"({len(skipped['random'])} for random, {len(skipped['expert'])} for the expert)"
        )
    out["protocol"] = (
        f"laeo_algo.evaluate.evaluate in {env_id}"
        + (f" {env_kwargs}" if env_kwargs else "")
        + f": {episodes} episodes, {resets}"
        + (f", reset options {options}" if options else "")
        + "; an episode succeeds if info['is_success'] holds after any action, up to the env's "
        "time limit; expert = noise-free scripted expert (deterministic), random = uniform "
        f"actions from numpy Generator([{seed}, episode])"
    )
    return out
