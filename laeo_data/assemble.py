"""Assembling a build's data: shards into flat arrays, train/val splits, success pools."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from laeo_data.dataset import Split, SuccessExamples
from laeo_data.rollout import POLICY_PARAM_NAMES


def concat_shards(shards: Iterable[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate shard arrays in order."""
    shards = list(shards)
    return {key: np.concatenate([s[key] for s in shards]) for key in shards[0]}


def val_episodes(episodes: int, val_every: int) -> np.ndarray:
    """(E,) bool: which of a stream's episodes go to val (index ``val_every-1, 2*val_every-1,
    ...``; none when ``val_every`` is 0)."""
    index = np.arange(episodes)
    return (index % val_every) == (val_every - 1) if val_every > 0 else np.zeros(episodes, bool)


def split_train_val(
    flat: dict[str, np.ndarray],
    val_every: int,
    images: np.ndarray | None = None,
    param_names: Sequence[str] = POLICY_PARAM_NAMES,
) -> tuple[Split, Split]:
    """Every ``val_every``-th episode (index ``val_every-1, 2*val_every-1, ...``) goes to val.

    Interleaving keeps both splits spread over the whole noise schedule.
    """
    lengths = flat["lengths"]
    n = len(lengths)
    is_val = val_episodes(n, val_every)
    obs_lengths = lengths + 1
    obs_episode = np.repeat(np.arange(n), obs_lengths)
    act_episode = np.repeat(np.arange(n), lengths)

    def make(mask_episode: np.ndarray) -> Split:
        obs_rows = mask_episode[obs_episode]
        act_rows = mask_episode[act_episode]
        return Split(
            observations=flat["observations"][obs_rows],
            actions=flat["actions"][act_rows],
            success=flat["success"][obs_rows],
            lengths=lengths[mask_episode],
            images=None if images is None else images[obs_rows],
            qpos=flat["qpos"][obs_rows],
            qvel=flat["qvel"][obs_rows],
            reset_seeds=flat["reset_seeds"][mask_episode],
            policy_params=flat["policy_params"][mask_episode],
            policy_param_names=tuple(param_names),
        )

    return make(~is_val), make(is_val)


def success_pool_from_split(
    split: Split, pool_size: int, rng: np.random.Generator
) -> tuple[SuccessExamples, np.ndarray]:
    """Every successful observation of ``split``, shuffled, the first ``pool_size`` kept.

    Returns the examples and their row indices into the split's observation arrays.
    """
    rows = np.flatnonzero(split.success)
    rows = rows[rng.permutation(len(rows))][:pool_size]
    episode = np.searchsorted(split.obs_starts, rows, side="right") - 1
    step = rows - split.obs_starts[episode]
    examples = SuccessExamples(
        observations=split.observations[rows],
        images=None if split.images is None else split.images[rows],
        source_episode=episode.astype(np.int64),
        source_step=step.astype(np.int64),
        source_split=np.array(["train"] * len(rows)),
    )
    return examples, rows
