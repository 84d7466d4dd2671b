"""Policy evaluation in any gymnasium env that reports ``info["is_success"]``.

Protocol: deterministic policy; an episode succeeds if any step after a policy action succeeds;
resets whose initial state already satisfies the task are skipped (they would count a success
the policy did nothing for) and the next reset seed is taken in order; the result reports the
rate with the episodes, the reset seeds it was measured on and the seeds it skipped.

Reset seeds. Evaluation uses small consecutive seeds (the default first seed of training-time and
experiment evaluation is :data:`laeo_data.eval_protocol.EVAL_SEED`). Dataset episodes are reset
with 32-bit seeds drawn from ``SeedSequence([recipe_seed, episode])``; a test checks that no named dataset
uses a seed in ``[EVAL_SEED, EVAL_SEED + EVAL_SEED_SPAN)``.

An env may declare the reset options it is evaluated with in an ``evaluation_reset_options``
attribute (FetchReach: ``{"start_offset": ...}``, a perturbed start, because its reset is
otherwise deterministic and N episodes would be one trajectory).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

# The protocol's constants live in laeo_data.eval_protocol; re-exported here for callers.
from laeo_data.eval_protocol import EVAL_SEED, EVAL_SEED_SPAN, SKIP_SOLVED  # noqa: F401


@dataclass(frozen=True)
class EvalResult:
    """Any-step success rate over ``episodes`` episodes reset with ``seeds``."""

    success_rate: float
    successes: np.ndarray  # (episodes,) bool
    seeds: np.ndarray  # (episodes,) int64, reset seed of each episode
    episodes: int
    lengths: np.ndarray  # (episodes,) steps run
    first_success_step: np.ndarray  # (episodes,) 1-based step of the first success, -1 if none
    # Reset seeds passed over because the initial state already satisfied the task.
    skipped_seeds: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    reset_options: dict[str, Any] = field(default_factory=dict)

    @property
    def skipped(self) -> int:
        """How many resets were skipped as already solved."""
        return len(self.skipped_seeds)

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
            "skipped_seeds": [int(s) for s in self.skipped_seeds],
            "reset_options": dict(self.reset_options),
        }


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` that first registers the ``LAEO/...`` ids when needed."""
    if env_id.startswith("LAEO/") and env_id not in gym.registry:
        import laeo_data  # noqa: F401  registers the LAEO ids

    return gym.make(env_id, **kwargs)


def evaluation_reset_options(env: gym.Env) -> dict[str, Any]:
    """The reset options ``env`` declares for evaluation (``{}`` when it declares none)."""
    return dict(getattr(env.unwrapped, "evaluation_reset_options", None) or {})


def evaluate(
    agent_or_policy: Any,
    env: str | gym.Env,
    episodes: int = 10,
    seed: int = EVAL_SEED,
    *,
    max_steps: int | None = None,
    skip_solved: bool = SKIP_SOLVED,
    reset_options: dict[str, Any] | None = None,
) -> EvalResult:
    """Run ``episodes`` episodes, resetting with seeds ``seed, seed+1, ...``.

    ``agent_or_policy`` is anything with ``.act(obs)`` (e.g. a trained agent or a
    :class:`laeo_algo.cem.CEMPolicy`; its ``reset()``, if any, is called at the start of every
    episode) or a callable ``obs -> action``. The env is an id (made, then closed) or an env
    instance (left open). Episodes end at termination, truncation (the env's time limit) or
    ``max_steps``; success is ``info["is_success"]`` after any action.

    With ``skip_solved`` (default) a reset whose ``info["is_success"]`` is already true is not
    an episode: its seed goes to ``skipped_seeds`` and the next seed is tried. ``reset_options``
    default to the env's :func:`evaluation_reset_options`; pass ``{}`` for plain resets.
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    policy: Callable[[Any], Any] = (
        agent_or_policy.act if hasattr(agent_or_policy, "act") else agent_or_policy
    )
    reset_policy = (
        getattr(agent_or_policy, "reset", None) if hasattr(agent_or_policy, "act") else None
    )
    own = isinstance(env, str)
    env_obj = make_env(env) if own else env
    options = evaluation_reset_options(env_obj) if reset_options is None else dict(reset_options)
    seeds = np.zeros(episodes, dtype=np.int64)
    skipped: list[int] = []
    successes = np.zeros(episodes, dtype=bool)
    lengths = np.zeros(episodes, dtype=np.int64)
    first = np.full(episodes, -1, dtype=np.int64)
    space = env_obj.action_space
    next_seed = int(seed)
    # More skipped resets than this means the task is solved at (almost) every reset.
    max_skips = 10 * episodes + 100
    try:
        for ep in range(episodes):
            while True:
                obs, info = env_obj.reset(seed=next_seed, options=options or None)
                next_seed += 1
                if not (skip_solved and bool(info.get("is_success", False))):
                    break
                skipped.append(next_seed - 1)
                if len(skipped) > max_skips:
                    raise RuntimeError(
                        f"{len(skipped)} resets from seed {seed} already satisfy the task; "
                        "evaluation would measure nothing (check the env's success rule)"
                    )
            seeds[ep] = next_seed - 1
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
        success_rate=float(successes.mean()),
        successes=successes,
        seeds=seeds,
        episodes=episodes,
        lengths=lengths,
        first_success_step=first,
        skipped_seeds=np.asarray(skipped, dtype=np.int64),
        reset_options=options,
    )


def __getattr__(name: str) -> Any:
    # ``SeedSummary`` became :class:`laeo_algo.stats.SeedStats` (one type for every report);
    # the old name works for one release.
    if name == "SeedSummary":
        import warnings

        from laeo_algo.stats import SeedStats

        warnings.warn(
            "laeo_algo.evaluate.SeedSummary is now laeo_algo.stats.SeedStats "
            "(a single seed's stderr is nan, not 0); the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return SeedStats
    raise AttributeError(f"module 'laeo_algo.evaluate' has no attribute {name!r}")
