"""Measuring the dataset cards' reference scores: ``random`` and ``expert``
(:func:`measure`) and behavioural cloning's ``bc_mean`` / ``bc_se`` over training seeds
(:func:`measure_bc`); ``laeo reference scores|bc`` (:mod:`laeo_algo.reference_cli`) runs them.

They are measured with the learners' own evaluation (:func:`laeo_algo.evaluate.evaluate`), so
this lives with the learners; :mod:`laeo_data.reference_scores` records and reads them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from laeo_algo.evaluate import evaluate, make_env
from laeo_algo.stats import SeedStats
from laeo_data.fileio import atomic_write, file_lock
from laeo_data.reference_scores import EVAL_EPISODES, EVAL_SEED

#: The results files, in the results folder (``--out`` / ``--project-results``).
SCORES_FILE = "reference_scores.json"
BC_FILE = "reference_bc.json"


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


def measure_bc(
    name: str,
    *,
    preset: str = "small",
    steps: int | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    episodes: int = EVAL_EPISODES,
) -> dict[str, Any]:
    """BC's success rate on the named dataset per training seed, with mean and standard error.

    For each seed: train BC (``laeo_algo.fit(..., method="bc")``, the preset's defaults and
    ``steps`` gradient steps, default the preset's), evaluate the policy on the learners'
    protocol (``episodes`` episodes from reset seed ``EVAL_SEED``) in the dataset's env.
    The mean and standard error over seeds follow :class:`~laeo_algo.stats.SeedStats` (``bc_se``
    ``None`` for one seed).
    """
    import laeo_data
    from laeo_algo.api import fit
    from laeo_data import recipes

    recipe = recipes.get_recipe(name)
    dataset = laeo_data.load(name, quiet=True)
    rates = []
    started = time.time()
    for seed in seeds:
        agent = fit(
            dataset, preset, method="bc", steps=steps, seed=seed, eval_every=0, progress=False
        )
        env = make_env(recipe.env_id, **recipe.env_kwargs)
        try:
            rates.append(evaluate(agent, env, episodes=episodes, seed=EVAL_SEED).success_rate)
        finally:
            env.close()
    stats = SeedStats.of(rates, seeds)
    return {
        "name": name,
        "version": recipe.version,
        "dataset_sha256": dataset.metadata.get("content_sha256"),
        "bc_rates": rates,
        "bc_mean": stats.mean,
        "bc_se": stats.stderr_or_none(),
        "seconds": round(time.time() - started, 1),
        "bc_protocol": (
            f"laeo_algo.fit(method='bc', config={preset!r}, steps={steps or 'preset default'}), "
            f"training seeds {list(seeds)}; each policy evaluated with laeo_algo.evaluate over "
            f"{episodes} episodes from reset seed {EVAL_SEED}; mean and standard "
            "error over training seeds"
        ),
    }


def merge_rows(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """Merge ``rows`` into the JSON list at ``path`` by ``name`` (rows of other datasets are
    kept), sorted by name, written atomically under a lock; returns ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(path):
        try:
            old = json.loads(path.read_text()) if path.exists() else []
        except json.JSONDecodeError as err:
            raise ValueError(
                f"{path} is not valid JSON ({err}); move it away to start anew"
            ) from None
        if not isinstance(old, list):
            raise ValueError(f"{path} is not a list of result rows; move it away to start anew")
        names = {r["name"] for r in rows}
        merged = sorted([r for r in old if r.get("name") not in names] + list(rows), key=_name)
        atomic_write(path, json.dumps(merged, indent=2) + "\n")
    return path


def _name(row: dict[str, Any]) -> str:
    return str(row.get("name"))


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value:.1%}"


def scores_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of random/expert rows (as ``laeo reference scores`` prints it)."""
    lines = [
        "| dataset | env | random | expert | data | already-solved resets (skipped) | s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['name']}` | `{r['env_id']}` | {r['random']:.1%} ± {r['random_se']:.1%} | "
            f"{r['expert']:.1%} ± {r['expert_se']:.1%} | {_pct(r['data'])} | "
            f"{r['reset_successes']}/{r['episodes']} | {r['seconds']} |"
        )
    return "\n".join(lines)


def bc_table(rows: Sequence[dict[str, Any]], data: dict[str, float | None]) -> str:
    """Markdown table of BC rows (``data``: each dataset's own success rate)."""
    lines = ["| dataset | BC mean ± s.e. | per seed | data | s |", "|---|---|---|---|---|"]
    for r in rows:
        se = "—" if r["bc_se"] is None else f"{r['bc_se']:.1%}"
        lines.append(
            f"| `{r['name']}` | {r['bc_mean']:.1%} ± {se} | "
            f"{', '.join(f'{x:.0%}' for x in r['bc_rates'])} | "
            f"{_pct(data.get(r['name']))} | {r['seconds']} |"
        )
    return "\n".join(lines)
