"""Tiny data and a tiny env for the laeo_algo tests (no simulator needed)."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest

from laeo_data.dataset import Dataset, SuccessExamples, concat_episodes

#: The benchmark scripts' folder (they import their siblings by plain module name).
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def import_benchmark(name: str) -> ModuleType:
    """The script ``benchmarks/NAME.py`` imported as it sees its siblings (``benchmarks/`` on
    ``sys.path`` while it imports)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(BENCHMARKS))
        return importlib.import_module(name)


#: Tiny networks and batches for fast tests; each method takes the fields its config has.
TINY_OVERRIDES: dict[str, Any] = {
    "critic_hidden": (32, 32),
    "actor_hidden": (32, 32),
    "reward_hidden": (32, 32),
    "repr_dim": 16,
    "batch_size": 32,
    "image_batch_size": 16,
    "steps_per_call": 10,
    "conv_layers": ((4, 4, 2),),
}


def tiny(method: str, **overrides: Any) -> Any:
    """The ``small`` preset of ``method`` shrunk by :data:`TINY_OVERRIDES`, then ``overrides``."""
    import dataclasses

    from laeo_algo.registry import CONFIG_CLASSES, get_config

    names = {f.name for f in dataclasses.fields(CONFIG_CLASSES[method])}
    tiny_fields = {k: v for k, v in TINY_OVERRIDES.items() if k in names}
    return get_config("small", method=method, **{**tiny_fields, **overrides})


GOAL = np.array([0.6, 0.6], dtype=np.float32)
RADIUS = 0.15
STEP = 0.1


class PointEnv(gym.Env):
    """2-D point in [-1, 1]^2; action in [-1, 1]^2 moves it by STEP * action; success within
    RADIUS of GOAL. Start uniform in the box. Time limit ``horizon``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, horizon: int = 30) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.horizon = horizon
        self.x = np.zeros(2, np.float32)
        self.t = 0

    def _success(self) -> bool:
        return bool(np.linalg.norm(self.x - GOAL) < RADIUS)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        self.t = 0
        return self.x.copy(), {"is_success": self._success()}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        self.x = np.clip(self.x + STEP * a, -1.0, 1.0).astype(np.float32)
        self.t += 1
        s = self._success()
        return self.x.copy(), float(s), False, self.t >= self.horizon, {"is_success": s}


def random_episodes(
    rng: np.random.Generator, n: int, horizon: int = 30, images: bool = False
) -> list[dict]:
    """Uniform-random-action episodes of PointEnv (optionally with tiny fake images)."""
    eps = []
    for _ in range(n):
        x = rng.uniform(-1, 1, 2).astype(np.float32)
        obs, acts = [x.copy()], []
        for _ in range(horizon):
            a = rng.uniform(-1, 1, 2).astype(np.float32)
            x = np.clip(x + STEP * a, -1, 1).astype(np.float32)
            acts.append(a)
            obs.append(x.copy())
        o = np.stack(obs)
        ep = {
            "observations": o,
            "actions": np.stack(acts),
            "success": np.linalg.norm(o - GOAL, axis=1) < RADIUS,
        }
        if images:
            ep["images"] = render(o)
        eps.append(ep)
    return eps


def render(obs: np.ndarray, size: int = 16) -> np.ndarray:
    """A (T, size, size, 1) uint8 picture of the point (for image-path tests)."""
    img = np.zeros((len(obs), size, size, 1), np.uint8)
    ij = np.clip(((obs + 1) / 2 * (size - 1)).round().astype(int), 0, size - 1)
    img[np.arange(len(obs)), ij[:, 0], ij[:, 1], 0] = 255
    return img


def point_dataset(
    seed: int = 0,
    episodes: int = 200,
    horizon: int = 30,
    images: bool = False,
    n_examples: int = 50,
) -> Dataset:
    """Random-behaviour PointEnv dataset with success examples sampled inside the goal disc."""
    rng = np.random.default_rng(seed)
    train = concat_episodes(random_episodes(rng, episodes, horizon, images))
    val = concat_episodes(random_episodes(rng, 4, horizon, images))
    ang = rng.uniform(0, 2 * np.pi, n_examples)
    r = RADIUS * 0.8 * np.sqrt(rng.uniform(0, 1, n_examples))
    ex = (GOAL + np.stack([r * np.cos(ang), r * np.sin(ang)], 1)).astype(np.float32)
    examples = SuccessExamples(observations=ex, images=render(ex) if images else None)
    return Dataset(
        train=train, val=val, success_examples=examples, metadata={"dataset_name": "point"}
    )
