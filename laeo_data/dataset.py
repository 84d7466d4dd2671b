"""In-memory view of a dataset: flat arrays per split plus episode boundaries.

Layout (one split): episode ``e`` has ``T_e = lengths[e]`` actions and ``T_e + 1`` observations.
Its observations are rows ``obs_starts[e] : obs_starts[e] + T_e + 1`` of every per-observation
array (``observations``, ``images``, ``success``, ``qpos``, ``qvel``) and its actions are rows
``act_starts[e] : act_starts[e] + T_e`` of ``actions``. So ``obs_starts[e] == act_starts[e] + e``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Split:
    """Trajectories of one split (``train`` or ``val``)."""

    observations: np.ndarray  # (N_obs, state_dim) float32
    actions: np.ndarray  # (N_act, action_dim) float32
    success: np.ndarray  # (N_obs,) bool, oracle flag: evaluation/statistics only, never training
    lengths: np.ndarray  # (E,) int64, actions per episode
    images: np.ndarray | None = None  # (N_obs, H, W, C) uint8 for image datasets
    qpos: np.ndarray | None = None  # (N_obs, nq) float64
    qvel: np.ndarray | None = None  # (N_obs, nv) float64
    reset_seeds: np.ndarray | None = None  # (E,) int64
    policy_params: np.ndarray | None = None  # (E, P) float64, collection-policy parameters
    policy_param_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.lengths = np.asarray(self.lengths, dtype=np.int64)
        ends = np.cumsum(self.lengths)
        self.act_starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
        self.obs_starts = self.act_starts + np.arange(len(self.lengths), dtype=np.int64)

    @property
    def num_episodes(self) -> int:
        return int(len(self.lengths))

    @property
    def num_transitions(self) -> int:
        return int(self.lengths.sum())

    def episode_success(self) -> np.ndarray:
        """(E,) bool: whether any observation of each episode is a success."""
        if self.num_episodes == 0:
            return np.zeros(0, dtype=bool)
        counts = np.add.reduceat(self.success.astype(np.int64), self.obs_starts)
        return counts > 0

    def transition_obs_index(self) -> np.ndarray:
        """(N_act,) index into the observation arrays of the state each action was taken in."""
        episode_of_action = np.repeat(np.arange(self.num_episodes), self.lengths)
        return np.arange(self.num_transitions, dtype=np.int64) + episode_of_action


@dataclass
class SuccessExamples:
    """Examples of successful states (the task specification of example-based control)."""

    observations: np.ndarray  # (N, state_dim) float32
    images: np.ndarray | None = None  # (N, H, W, C) uint8 for image tasks
    # Provenance per example: which split/episode/step it came from (-1 for scripted rollouts),
    # and a free-text description of how success was judged (in Dataset.metadata).
    source_episode: np.ndarray | None = None
    source_step: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def take(self, n: int | None) -> SuccessExamples:
        """The first ``n`` examples (the pool is stored shuffled, so prefixes are nested)."""
        if n is None:
            return self
        if not 1 <= n <= len(self):
            raise ValueError(f"asked for {n} success examples, the pool holds {len(self)}")

        def head(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[:n]

        return SuccessExamples(
            head(self.observations), head(self.images), head(self.source_episode),
            head(self.source_step),
        )


@dataclass
class Dataset:
    """A loaded dataset: ``train``/``val`` splits, success examples and metadata."""

    train: Split
    val: Split
    success_examples: SuccessExamples
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    @property
    def name(self) -> str | None:
        return self.metadata.get("dataset_name")

    @property
    def env_id(self) -> str | None:
        return self.metadata.get("env_id")

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return dict(self.metadata.get("env_kwargs") or {})

    @property
    def is_image(self) -> bool:
        return self.train.images is not None

    def select_success_examples(self, n: int | None = None) -> SuccessExamples:
        """Deterministically choose ``n`` success examples (``None``: all of the pool)."""
        return self.success_examples.take(n)

    def recover_env(self, **overrides: Any):
        """Rebuild the exact environment the data came from (stored id + kwargs)."""
        import gymnasium as gym

        import laeo_data  # noqa: F401  registers the LAEO ids

        if self.env_id is None:
            raise ValueError(
                f"dataset {self.name or self.path!r} records no env id; it was written from "
                "trajectories of an environment laeo_data does not know"
            )
        return gym.make(self.env_id, **{**self.env_kwargs, **overrides})


def concat_episodes(episodes: Sequence[dict[str, np.ndarray]]) -> Split:
    """Build a :class:`Split` from per-episode dicts.

    Each dict holds ``observations`` (T+1, d), ``actions`` (T, a), ``success`` (T+1,) and
    optionally ``images`` (T+1, H, W, C), ``qpos``/``qvel`` (T+1, ·), ``reset_seed`` (scalar) and
    ``policy_params`` (P,).
    """
    if not episodes:
        raise ValueError("no episodes given")
    for i, ep in enumerate(episodes):
        t = len(ep["actions"])
        if len(ep["observations"]) != t + 1:
            raise ValueError(
                f"episode {i}: {len(ep['observations'])} observations for {t} actions; "
                "each episode needs T+1 observations (including the final one) and T actions"
            )

    def cat(key: str, dtype: Any) -> np.ndarray | None:
        if key not in episodes[0]:
            return None
        return np.concatenate([np.asarray(ep[key], dtype=dtype) for ep in episodes])

    def stack(key: str, dtype: Any) -> np.ndarray | None:
        if key not in episodes[0]:
            return None
        return np.asarray([ep[key] for ep in episodes], dtype=dtype)

    return Split(
        observations=cat("observations", np.float32),
        actions=cat("actions", np.float32),
        success=cat("success", bool),
        lengths=np.array([len(ep["actions"]) for ep in episodes], dtype=np.int64),
        images=cat("images", np.uint8),
        qpos=cat("qpos", np.float64),
        qvel=cat("qvel", np.float64),
        reset_seeds=stack("reset_seed", np.int64),
        policy_params=stack("policy_params", np.float64),
    )
