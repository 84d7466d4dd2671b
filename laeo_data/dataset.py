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


class DatasetError(ValueError):
    """A dataset file or in-memory dataset is unusable; the message names the file and the fix.

    A ``ValueError`` subclass, so code that caught ``ValueError`` before keeps working.
    """

    def __init__(self, problem: str, *, path: Any = None, fix: str | None = None) -> None:
        self.problem = problem
        self.path = None if path is None else str(path)
        self.fix = fix
        message = problem if self.path is None else f"{self.path}: {problem}"
        if fix:
            message += f". Fix: {fix}"
        super().__init__(message)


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
        return len(self.lengths)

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

    @property
    def num_observations(self) -> int:
        return int(self.num_transitions + self.num_episodes)

    def episode_index(self) -> np.ndarray:
        """(N_obs,) episode of every observation row."""
        return np.repeat(np.arange(self.num_episodes, dtype=np.int64), self.lengths + 1)

    def terminals(self) -> np.ndarray:
        """(N_act,) D4RL-style ``terminals``: always False (success never ends an episode)."""
        return np.zeros(self.num_transitions, dtype=bool)

    def timeouts(self) -> np.ndarray:
        """(N_act,) D4RL-style ``timeouts``: True at each episode's last action."""
        out = np.zeros(self.num_transitions, dtype=bool)
        last = (self.act_starts + self.lengths - 1)[self.lengths > 0]
        out[last] = True
        return out

    def episode(self, e: int) -> dict[str, Any]:
        """Episode ``e`` as a dict in the :func:`concat_episodes` input layout."""
        if not 0 <= e < self.num_episodes:
            raise IndexError(f"episode {e} out of range for {self.num_episodes} episodes")
        o = slice(int(self.obs_starts[e]), int(self.obs_starts[e] + self.lengths[e] + 1))
        a = slice(int(self.act_starts[e]), int(self.act_starts[e] + self.lengths[e]))
        ep: dict[str, Any] = {
            "observations": self.observations[o],
            "actions": self.actions[a],
            "success": self.success[o],
        }
        for key in ("images", "qpos", "qvel"):
            value = getattr(self, key)
            if value is not None:
                ep[key] = np.asarray(value[o])
        if self.reset_seeds is not None:
            ep["reset_seed"] = self.reset_seeds[e]
        if self.policy_params is not None:
            ep["policy_params"] = self.policy_params[e]
        return ep

    def select_episodes(self, episodes: Any) -> Split:
        """A new split holding the given episodes (indices or boolean mask), in that order."""
        idx = np.asarray(episodes)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64)
        lengths = self.lengths[idx]
        obs_rows = _ranges(self.obs_starts[idx], lengths + 1)
        act_rows = _ranges(self.act_starts[idx], lengths)

        def rows(a: Any, r: np.ndarray) -> Any:
            return None if a is None else np.asarray(a[r])

        return Split(
            observations=self.observations[obs_rows],
            actions=self.actions[act_rows],
            success=self.success[obs_rows],
            lengths=lengths,
            images=rows(self.images, obs_rows),
            qpos=rows(self.qpos, obs_rows),
            qvel=rows(self.qvel, obs_rows),
            reset_seeds=rows(self.reset_seeds, idx),
            policy_params=rows(self.policy_params, idx),
            policy_param_names=self.policy_param_names,
        )

    def __repr__(self) -> str:
        return f"Split({self.summary()})"

    def summary(self) -> str:
        """One line: episodes, transitions, episode success rate, array shapes."""
        rate = float(self.episode_success().mean()) if self.num_episodes else float("nan")
        parts = [
            f"{self.num_episodes} episodes",
            f"{self.num_transitions} transitions",
            f"episode success {rate:.1%}",
            f"obs {tuple(self.observations.shape[1:])}",
            f"act {tuple(self.actions.shape[1:])}",
        ]
        if self.images is not None:
            parts.append(f"images {tuple(self.images.shape[1:])} ({type(self.images).__name__})")
        return ", ".join(parts)


def _ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + n)`` for every (s, n), vectorised."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.cumsum(lengths) - lengths
    return np.repeat(np.asarray(starts, dtype=np.int64) - offsets, lengths) + np.arange(total)


@dataclass
class SuccessExamples:
    """Examples of successful states (the task specification of example-based control)."""

    observations: np.ndarray  # (N, state_dim) float32
    images: np.ndarray | None = None  # (N, H, W, C) uint8 for image tasks
    # Provenance per example: which split/episode/step it came from (-1 for scripted rollouts),
    # and a free-text description of how success was judged (in Dataset.metadata).
    source_episode: np.ndarray | None = None
    source_step: np.ndarray | None = None
    # Added with the HDF5 format: "train"/"val" for examples pooled from the data, "scripted" for
    # scripted-expert rollouts (then source_episode/step are -1), "unknown" if never recorded.
    source_split: np.ndarray | None = None
    # How success was judged (stored as attrs["judged_by"] of the file's success-example group).
    judged_by: str | None = None

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    def __repr__(self) -> str:
        extra = f", images {tuple(self.images.shape[1:])}" if self.images is not None else ""
        return f"SuccessExamples({len(self)} examples, obs {tuple(self.observations.shape[1:])}{extra})"

    def take(self, n: int | None) -> SuccessExamples:
        """The first ``n`` examples (the pool is stored shuffled, so prefixes are nested)."""
        if n is None:
            return self
        if not 1 <= n <= len(self):
            raise DatasetError(
                f"asked for {n} success examples, the pool holds {len(self)}",
                fix="ask for at most that many, or rebuild the dataset with a larger pool",
            )

        def head(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[:n]

        return SuccessExamples(
            head(self.observations),
            head(self.images),
            head(self.source_episode),
            head(self.source_step),
            head(self.source_split),
            self.judged_by,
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
        try:
            return self.success_examples.take(n)
        except DatasetError as err:
            # Re-raise naming the file, so the message says which dataset is too small.
            raise DatasetError(err.problem, path=self.path or self.name, fix=err.fix) from None

    def summary(self) -> str:
        """A few human-readable lines: name, env, file, splits and success examples."""
        lines = [
            f"dataset {self.name or '?'} v{self.metadata.get('dataset_version', '?')}"
            f"  env {self.env_id or '(none)'} {self.env_kwargs or ''}".rstrip(),
        ]
        if self.path:
            lines.append(f"  file   {self.path}")
        lines.append(f"  train  {self.train.summary()}")
        lines.append(f"  val    {self.val.summary()}")
        ex = self.success_examples
        extra = f", images {tuple(ex.images.shape[1:])}" if ex.images is not None else ""
        lines.append(f"  success examples  {len(ex)}{extra}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        """:meth:`summary` in angle brackets (the arrays are too big to print)."""
        return f"<Dataset {self.summary()}>"

    def recover_env(self, **overrides: Any):
        """Rebuild the exact environment the data came from (stored id + kwargs)."""
        import gymnasium as gym

        from laeo_data.envs import register_envs

        register_envs()  # the LAEO ids (idempotent)

        if self.env_id is None:
            raise DatasetError(
                f"dataset {self.name or self.path!r} records no env id; it was written from "
                "trajectories of an environment laeo_data does not know",
                fix="make that environment yourself (pass it as eval_env= / --env)",
            )
        return gym.make(self.env_id, **{**self.env_kwargs, **overrides})


#: Keys of an episode dict: required ones, then optional per-step and per-episode ones.
EPISODE_REQUIRED_KEYS = ("observations", "actions", "success")
EPISODE_STEP_KEYS = ("images", "qpos", "qvel")
EPISODE_SCALAR_KEYS = ("reset_seed", "policy_params")


def concat_episodes(
    episodes: Sequence[dict[str, Any]],
    *,
    policy_param_names: Sequence[str] | None = None,
    what: str = "episodes",
) -> Split:
    """Build a :class:`Split` from per-episode dicts.

    Each dict holds ``observations`` (T+1, d), ``actions`` (T, a), ``success`` (T+1,) and
    optionally ``images`` (T+1, H, W, C), ``qpos``/``qvel`` (T+1, ·), ``reset_seed`` (scalar) and
    ``policy_params`` (P,) (a scalar counts as P = 1). An optional key must be in every episode
    or in none. ``policy_param_names`` names the P policy parameters.

    Raises:
        DatasetError: a missing or unknown key, a key in only some episodes, or an episode
            without exactly T+1 observations for its T actions.
    """
    if len(episodes) == 0:
        raise DatasetError(f"{what}: no episodes given", fix="pass at least one episode dict")
    known = set(EPISODE_REQUIRED_KEYS + EPISODE_STEP_KEYS + EPISODE_SCALAR_KEYS)
    present: dict[str, list[int]] = {}
    for i, ep in enumerate(episodes):
        if not hasattr(ep, "keys"):
            raise DatasetError(f"{what}: episode {i} is a {type(ep).__name__}, not a dict")
        for key in EPISODE_REQUIRED_KEYS:
            if key not in ep or ep[key] is None:
                raise DatasetError(
                    f"{what}: episode {i} has no {key!r}",
                    fix="every episode dict needs 'observations' (T+1, d), 'actions' (T, a) "
                    "and 'success' (T+1,) (the oracle success flag of each observation)",
                )
        unknown = sorted(set(ep) - known)
        if unknown:
            raise DatasetError(
                f"{what}: episode {i} has unknown keys {unknown}",
                fix=f"use only {sorted(known)}",
            )
        for key in ep:
            if ep[key] is not None:
                present.setdefault(key, []).append(i)
        t = len(ep["actions"])
        for key in ("observations", "success", *EPISODE_STEP_KEYS):
            if key in ep and ep[key] is not None and len(ep[key]) != t + 1:
                raise DatasetError(
                    f"{what}: episode {i} has {len(ep[key])} {key} rows for {t} actions; "
                    "each episode needs T+1 observations (including the final one) and T actions",
                    fix="append the final observation (and its success flag, image, qpos, ...)",
                )
    n = len(episodes)
    for key, having in present.items():
        if len(having) != n:
            missing = sorted(set(range(n)) - set(having))
            raise DatasetError(
                f"{what}: {key!r} is in episodes {_few(having)} but missing from episodes "
                f"{_few(missing)}; an optional key must be in every episode or in none",
                fix=f"add {key!r} to every episode, or drop it from all of them",
            )

    def cat(key: str, dtype: Any) -> np.ndarray | None:
        if key not in present:
            return None
        return np.concatenate([np.asarray(ep[key], dtype=dtype) for ep in episodes])

    def stack(key: str, dtype: Any) -> np.ndarray | None:
        if key not in present:
            return None
        try:
            return np.asarray([ep[key] for ep in episodes], dtype=dtype)
        except ValueError:
            raise DatasetError(
                f"{what}: {key!r} has different sizes in different episodes",
                fix=f"give every episode the same number of {key}",
            ) from None

    policy_params = stack("policy_params", np.float64)
    if policy_params is not None and policy_params.ndim == 1:
        policy_params = policy_params[:, None]  # one scalar parameter per episode
    try:
        split = Split(
            observations=cat("observations", np.float32),
            actions=cat("actions", np.float32),
            success=cat("success", bool),
            lengths=np.array([len(ep["actions"]) for ep in episodes], dtype=np.int64),
            images=cat("images", np.uint8),
            qpos=cat("qpos", np.float64),
            qvel=cat("qvel", np.float64),
            reset_seeds=stack("reset_seed", np.int64),
            policy_params=policy_params,
            policy_param_names=tuple(policy_param_names or ()),
        )
    except ValueError as err:  # arrays of different widths across episodes
        raise DatasetError(
            f"{what}: episodes do not concatenate ({err})",
            fix="give every episode the same observation, action, image and qpos/qvel widths",
        ) from None
    return split


def _few(indices: Sequence[int]) -> str:
    items = list(indices)
    text = ", ".join(str(i) for i in items[:5])
    return text + (f", ... ({len(items)} in all)" if len(items) > 5 else "")


def merge_splits(splits: Sequence[Split]) -> Split:
    """Concatenate splits (e.g. collection shards) episode-wise into one split."""
    if not splits:
        raise ValueError("no splits given")

    def cat(key: str) -> np.ndarray | None:
        values = [getattr(s, key) for s in splits]
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"field {key!r} is present in some splits and missing in others")
        return np.concatenate([np.asarray(v) for v in values])

    names = {s.policy_param_names for s in splits}
    if len(names) > 1:
        raise ValueError(f"splits disagree on policy_param_names: {sorted(names)}")
    return Split(
        observations=cat("observations"),
        actions=cat("actions"),
        success=cat("success"),
        lengths=cat("lengths"),
        images=cat("images"),
        qpos=cat("qpos"),
        qvel=cat("qvel"),
        reset_seeds=cat("reset_seeds"),
        policy_params=cat("policy_params"),
        policy_param_names=splits[0].policy_param_names,
    )
