"""Reference scores of named datasets (D4RL style) and normalised scores.

Every named dataset's recipe file records, under ``reference_scores``, the success rates of a
uniformly random policy and of the noise-free scripted expert, measured in the dataset's env
(an image set's image env) with the learners' evaluation protocol
(:func:`laeo_algo.evaluate.evaluate`: an episode succeeds if ``info["is_success"]`` holds after
any action; reset seeds ``10000, 10001, ...``). ``benchmarks/reference_scores.py`` measures and
records them; nothing here is typed in.

>>> scores = reference_scores("fetch_push_medium")  # doctest: +SKIP
>>> normalized_score("fetch_push_medium", 0.8)  # 100 * (0.8 - random) / (expert - random)  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from laeo_data import recipes

#: The learners' evaluation protocol: first reset seed and episodes (at least 50).
EVAL_SEED = 10_000
EVAL_EPISODES = 100


@dataclass(frozen=True)
class ReferenceScores:
    """A named dataset's reference success rates (fractions in [0, 1]).

    ``random`` and ``expert``: measured policies on the evaluation protocol; ``data``: the
    dataset's own episode success rate (its recipe's frozen rate; ``None`` where the full set
    was never built); ``bc_mean`` / ``bc_se``: behavioural cloning over training seeds (``None``
    until measured); ``protocol``: how the numbers were measured. ``random_return`` /
    ``expert_return``: the same episodes' mean return in the env's reward (the per-step success
    flag that Minari exports), the units of Minari's ``ref_min_score`` / ``ref_max_score``.
    """

    random: float
    expert: float
    data: float | None
    bc_mean: float | None
    bc_se: float | None
    protocol: str
    random_return: float | None = None
    expert_return: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The fields as a JSON-able dict."""
        return asdict(self)


def reference_scores(name: str | recipes.Recipe) -> ReferenceScores:
    """The reference scores recorded for the named dataset (``_small`` variants included)."""
    recipe = name if isinstance(name, recipes.Recipe) else recipes.get_recipe(name)
    name = recipe.name
    stored = recipe.reference_scores
    if not stored or stored.get("random") is None or stored.get("expert") is None:
        raise KeyError(
            f"{name}: no reference scores recorded in {recipes.recipe_file(name, recipe.version)}; "
            "measure them "
            f"with `python benchmarks/reference_scores.py --write {name}`"
        )
    return ReferenceScores(
        random=float(stored["random"]),
        expert=float(stored["expert"]),
        data=recipe.frozen_success_rate,
        bc_mean=stored.get("bc_mean"),
        bc_se=stored.get("bc_se"),
        protocol=str(stored.get("protocol", "")),
        random_return=stored.get("random_return"),
        expert_return=stored.get("expert_return"),
    )


def normalized_score(name: str | recipes.Recipe, success_rate: float) -> float:
    """``100 * (success_rate - random) / (expert - random)`` with the dataset's references."""
    scores = reference_scores(name)
    span = scores.expert - scores.random
    if span <= 0:
        raise ValueError(
            f"{getattr(name, 'name', name)}: the expert ({scores.expert:.3f}) does not beat random ({scores.random:.3f}); "
            "a normalised score is undefined"
        )
    return 100.0 * (float(success_rate) - scores.random) / span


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
    from laeo_algo.evaluate import evaluate, make_env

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
