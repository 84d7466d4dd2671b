"""Reproducible data collection: noisy scripted experts, sharded over worker processes.

Every episode ``i`` of a recipe draws its reset seed, its policy parameters and its action noise
from ``SeedSequence([recipe_seed, i])``, so the data do not depend on how episodes are split over
workers, and an interrupted build resumes from the shards already on disk.

The work lives in three modules; this one gathers their names and picks the executor:

* :mod:`laeo_data.rollout`: the policy models and one episode of the scripted expert;
* :mod:`laeo_data.shards`: typed jobs (:class:`CollectJob`, :class:`RenderJob`), shard files,
  the local executor and worker sessions (:mod:`laeo_data.ray_backend`: the Ray executor);
* :mod:`laeo_data.assemble`: shards into train/val splits and success-example pools.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from laeo_data.assemble import concat_shards, split_train_val, success_pool_from_split
from laeo_data.rollout import (
    POLICY_PARAM_NAMES,
    NoiseSchedule,
    PolicyModel,
    collect_episodes,
    episode_streams,
    flatten,
    observation_is_state,
    policy_model,
    render_states,
    rollout,
)
from laeo_data.shards import (
    CollectJob,
    Executor,
    Job,
    LocalExecutor,
    RenderJob,
    ShardJob,
    load_shard,
    make_env,
    run_job,
    run_job_cached,
    save_shard,
    session,
    shard_ranges,
)
from laeo_data.shards import run_shards as _run_shards

BACKENDS = ("local", "ray")


def executor_for(
    backend: str = "local", *, workers: int | None = None, ray_address: str | None = None
) -> Executor:
    """The executor a ``backend`` name means (``"local"``: processes here; ``"ray"``: Ray tasks)."""
    if backend == "local":
        return LocalExecutor(workers)
    if backend == "ray":
        from laeo_data.ray_backend import RayExecutor

        return RayExecutor(ray_address, workers)
    raise ValueError(f"unknown backend {backend!r}; choose 'local' or 'ray'")


def run_shards(
    jobs: Sequence[Job],
    shard_dir: Path,
    *,
    workers: int | None = None,
    desc: str = "collecting",
    unit: str = "episode",
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
) -> list[dict[str, np.ndarray]]:
    """Run jobs over worker processes; shards already in ``shard_dir`` are not recomputed.

    ``backend="local"`` uses a process pool on this machine (``workers`` processes, default all
    cores); ``backend="ray"`` runs each shard as a Ray task (see :mod:`laeo_data.ray_backend`).
    Each finished shard is saved atomically by the driver as soon as it arrives.
    """
    executor = executor_for(backend, workers=workers, ray_address=ray_address)
    return _run_shards(jobs, shard_dir, executor=executor, desc=desc, unit=unit, progress=progress)


__all__ = [
    "BACKENDS",
    "POLICY_PARAM_NAMES",
    "CollectJob",
    "Executor",
    "Job",
    "LocalExecutor",
    "NoiseSchedule",
    "PolicyModel",
    "RenderJob",
    "ShardJob",
    "collect_episodes",
    "concat_shards",
    "episode_streams",
    "executor_for",
    "flatten",
    "load_shard",
    "make_env",
    "observation_is_state",
    "policy_model",
    "render_states",
    "rollout",
    "run_job",
    "run_job_cached",
    "run_shards",
    "save_shard",
    "session",
    "shard_ranges",
    "split_train_val",
    "success_pool_from_split",
]
