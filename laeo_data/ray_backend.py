"""Run dataset-build shards as Ray tasks, on a local Ray instance or an existing cluster.

The driver (the process that calls ``laeo_data.builder.build(..., backend="ray")``) submits one
task per shard, saves each result as a shard file the moment it arrives, and merges the shards
exactly as the local backend does, so the dataset is identical (same content sha256). A task
whose worker dies is retried by Ray; shards already saved are never recomputed on a rerun.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from laeo_data.shards import Job, Result, run_job_cached

#: Times Ray re-runs a task whose worker process died or which raised.
MAX_RETRIES = 3


def _require_ray() -> Any:
    try:
        import ray
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the Ray backend needs Ray: `pip install 'laeo[ray]'` (or `pip install ray`)"
        ) from err
    return ray


def execute(
    jobs: Sequence[Job],
    indices: Sequence[int],
    *,
    address: str | None = None,
    cpus: int | None = None,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(index, result)`` for each job, in completion order.

    ``address``: a Ray cluster address (``"ray://host:10001"`` or ``"auto"``); ``None`` connects
    to a running local instance or starts one with ``cpus`` CPUs.
    """
    ray = _require_ray()
    started_here = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"address": address, "include_dashboard": False}
        if address is None:
            kwargs["num_cpus"] = cpus
        ray.init(**{k: v for k, v in kwargs.items() if v is not None}, log_to_driver=False)
        started_here = True
    try:
        # Ray reuses its worker processes: each keeps its envs for the next shard it runs.
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=True)(
            run_job_cached
        )
        pending = {remote.remote(job): index for job, index in zip(jobs, indices, strict=True)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        if started_here:
            ray.shutdown()


@dataclass(frozen=True)
class RayExecutor:
    """:func:`laeo_data.shards.run_shards`'s executor for Ray: one task per shard.

    ``address``: a Ray cluster (``"ray://host:10001"``, ``"auto"``); ``None``: a running local
    instance, or one started with ``cpus`` CPUs.
    """

    address: str | None = None
    cpus: int | None = None

    def execute(self, jobs: Sequence[Job], todo: list[int]) -> Iterator[tuple[int, Result]]:
        yield from execute([jobs[i] for i in todo], todo, address=self.address, cpus=self.cpus)
