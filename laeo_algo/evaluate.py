"""Policy evaluation in any gymnasium env that reports ``info["is_success"]``.

Protocol (SPEC section 4): deterministic policy; an episode succeeds if any step succeeds; the
result reports the rate with the episodes and reset seeds it was measured on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np


@dataclass(frozen=True)
class EvalResult:
    """Any-step success rate over ``episodes`` episodes reset with ``seeds``."""

    success_rate: float
    successes: np.ndarray  # (episodes,) bool
    seeds: np.ndarray  # (episodes,) int64, reset seed of each episode
    episodes: int
    lengths: np.ndarray  # (episodes,) steps run
    first_success_step: np.ndarray  # (episodes,) 1-based step of the first success, -1 if none

    @property
    def stderr(self) -> float:
        """Binomial standard error of the success rate."""
        p = self.success_rate
        return float(np.sqrt(p * (1.0 - p) / max(self.episodes, 1)))

    def summary(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {
            "success_rate": self.success_rate,
            "stderr": self.stderr,
            "episodes": self.episodes,
            "seeds": [int(s) for s in self.seeds],
            "successes": [bool(s) for s in self.successes],
        }


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` that first registers the ``LAEO/...`` ids when needed."""
    if env_id.startswith("LAEO/") and env_id not in gym.registry:
        import laeo_data  # noqa: F401  registers the LAEO ids

    return gym.make(env_id, **kwargs)


def evaluate(
    agent_or_policy: Any,
    env: str | gym.Env,
    episodes: int = 10,
    seed: int = 0,
    *,
    max_steps: int | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes with reset seeds ``seed, seed+1, ...``.

    ``agent_or_policy`` is anything with ``.act(obs)`` (e.g. a trained agent or a
    :class:`laeo_algo.cem.CEMPolicy`; its ``reset()``, if any, is called at the start of every
    episode) or a callable ``obs -> action``. The env
    is an id (made, then closed) or an env instance (left open). Episodes end at termination,
    truncation (the env's time limit) or ``max_steps``; success is ``info["is_success"]`` after
    any action (the reset state does not count: the policy has to reach success).
    """
    policy: Callable[[Any], Any] = (
        agent_or_policy.act if hasattr(agent_or_policy, "act") else agent_or_policy
    )
    reset_policy = (
        getattr(agent_or_policy, "reset", None) if hasattr(agent_or_policy, "act") else None
    )
    own = isinstance(env, str)
    env_obj = make_env(env) if own else env
    seeds = np.arange(seed, seed + episodes, dtype=np.int64)
    successes = np.zeros(episodes, dtype=bool)
    lengths = np.zeros(episodes, dtype=np.int64)
    first = np.full(episodes, -1, dtype=np.int64)
    space = env_obj.action_space
    try:
        for ep in range(episodes):
            obs, _ = env_obj.reset(seed=int(seeds[ep]))
            if callable(reset_policy):
                reset_policy()
            t = 0
            while max_steps is None or t < max_steps:
                action = np.asarray(policy(obs), dtype=np.float32)
                if isinstance(space, gym.spaces.Box):
                    action = np.clip(action, space.low, space.high)
                obs, _, terminated, truncated, info = env_obj.step(action)
                t += 1
                if "is_success" not in info:
                    raise KeyError("evaluation needs info['is_success'] from env.step")
                if bool(info["is_success"]) and not successes[ep]:
                    successes[ep], first[ep] = True, t
                if terminated or truncated:
                    break
            lengths[ep] = t
    finally:
        if own:
            env_obj.close()
    return EvalResult(
        success_rate=float(successes.mean()) if episodes else float("nan"),
        successes=successes,
        seeds=seeds,
        episodes=episodes,
        lengths=lengths,
        first_success_step=first,
    )
