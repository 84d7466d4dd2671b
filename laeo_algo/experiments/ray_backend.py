"""Train a reproduction's runs as Ray tasks, on a local Ray instance or an existing cluster
(``laeo reproduce ... --backend ray [--address ADDR]``).

Each training run (a unit of :func:`~laeo_algo.experiments.runner.run_experiments`: one fit key
and its evaluation targets) is one Ray task,
:func:`~laeo_algo.experiments.runner.run_fit_checked`: the dataset check below, then the same
:func:`~laeo_algo.experiments.runner.run_fit` as the local backend, so its records are the
local backend's. :func:`imap_ray` yields ``(index, records)`` in completion order, like
:func:`laeo_algo.parallel.imap_parallel`; the driver writes each task's records to the results
files the moment it arrives, so a killed driver resumes with nothing lost. A task whose worker
process dies is retried by Ray (:data:`MAX_RETRIES`); an exception raised by the run itself is
not retried (it would raise again) and stops the run.

Datasets: the driver builds each one before submitting and passes its content sha256 to the
tasks. A task looks for the dataset under its data root; where that path is missing (a worker
node without the driver's shared file system) it builds it there (one build per node: the
build takes a file lock per dataset), then checks the content sha256 against the driver's
before it trains (:class:`DatasetMismatchError` if they differ).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from laeo_algo.errors import LaeoAlgoError, RunError
from laeo_data.ray_backend import _require_ray

#: Times Ray re-runs a task whose worker process died (a killed worker, a lost node).
MAX_RETRIES = 3


class DatasetMismatchError(RunError):
    """A worker's dataset is not the build the driver made (another content sha256)."""


def check_datasets(expected: Mapping[str, str], data_root: str | None) -> None:
    """Find (or build, where missing) each dataset ``expected`` names under ``data_root`` and
    check its content sha256; ``expected``: dataset ref (a recipe name, ``name-vN`` allowed)
    -> the driver's content sha256. Raises :class:`DatasetMismatchError` on a difference."""
    from laeo_data import build as builder
    from laeo_data.format import content_hash

    for ref, sha in expected.items():
        path = builder.build(ref, root=data_root, progress=False)
        found = content_hash(path)
        if found != sha:
            raise DatasetMismatchError(
                f"dataset {ref} at {path} on this worker has content sha256 {found}, but the "
                f"driver built {sha}: the nodes run different laeo versions or hold another "
                "build; install the driver's laeo version on every node (or delete that file "
                "so that it is rebuilt) and rerun"
            )


def imap_ray(
    fn: Callable[..., Any],
    work: Sequence[tuple[Any, ...]],
    *,
    num_cpus: float = 1.0,
    num_gpus: float = 0.0,
    address: str | None = None,
    max_in_flight: int | None = None,
) -> Iterator[tuple[int, list[dict[str, Any]]]]:
    """Yield ``(index, fn(*work[index]))`` as Ray tasks finish (completion order); ``fn``: a
    top-level importable function (the runner's
    :func:`~laeo_algo.experiments.runner.run_fit_checked`).

    Each task asks Ray for ``num_cpus`` CPUs and ``num_gpus`` GPUs (a scale's
    ``ray_num_cpus`` / ``ray_num_gpus``). ``address``: a Ray cluster (``"auto"``,
    ``"ray://head:10001"``); ``None`` connects to a Ray instance this process already runs or
    starts a local one (stopped again at the end). ``max_in_flight``: at most that many tasks
    submitted at once (``None``: all of them; Ray runs as many as the resources allow).
    """
    if max_in_flight is not None and max_in_flight < 1:
        raise ValueError(f"max_in_flight must be >= 1 or None, got {max_in_flight}")
    if not work:
        return
    ray = _require_ray()
    started_here = False
    pending: dict[Any, int] = {}
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address is not None:
            kwargs["address"] = address
        ray.init(**kwargs)
        started_here = True
    try:
        # A task no node can hold would wait forever without a word (e.g. the paper scale's
        # GPU on a CPU-only cluster): say so now.
        have = ray.cluster_resources()
        for what, need in (("CPU", num_cpus), ("GPU", num_gpus)):
            if need > have.get(what, 0.0):
                raise RunError(
                    f"each training run asks Ray for {need:g} {what}, and the Ray cluster has "
                    f"{have.get(what, 0.0):g} {what} in all; add a node with a {what} (on an "
                    "autoscaling cluster, start one first) or pick a scale for this cluster"
                )
        # retry_exceptions=False: a run that raises (a bad dataset, a bug) raises again.
        remote = ray.remote(
            num_cpus=num_cpus,
            num_gpus=num_gpus,
            max_retries=MAX_RETRIES,
            retry_exceptions=False,
        )(fn)
        queue = list(enumerate(work))[::-1]  # popped from the end: submitted in order
        cap = len(work) if max_in_flight is None else max_in_flight
        while queue or pending:
            while queue and len(pending) < cap:
                index, args = queue.pop()
                pending[remote.remote(*args)] = index
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    records = ray.get(ref)
                except ray.exceptions.RayTaskError as err:
                    # The run's own error (one line at the CLI), not Ray's wrapped traceback.
                    if isinstance(err.cause, LaeoAlgoError):
                        raise err.cause from None
                    raise
                yield index, records
    finally:
        # Stopped early (an error, Ctrl-C): the tasks not yet back would go on training on
        # the cluster for nobody; the rerun resubmits them.
        for ref in pending:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


__all__ = ["MAX_RETRIES", "DatasetMismatchError", "check_datasets", "imap_ray"]
