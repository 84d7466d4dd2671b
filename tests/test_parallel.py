"""The one-process-per-core runner: order, capping, worker environment, errors."""

from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing.context import SpawnProcess

import pytest

from laeo_algo.parallel import (
    WorkerError,
    available_cores,
    effective_jobs,
    run_parallel,
    worker_env,
)

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _square_and_env(x: int) -> tuple[int, str, int, list[int]]:
    # Reports what the worker saw: its XLA flags, its pid and the cores it may run on.
    return x * x, os.environ.get("XLA_FLAGS", ""), os.getpid(), sorted(os.sched_getaffinity(0))


def _fail_on(x: int, bad: int) -> int:
    if x == bad:
        raise ValueError(f"job value {x} is bad")
    return x


def _jax_threads_sum(n: int) -> float:
    import jax.numpy as jnp

    return float(jnp.arange(n, dtype=jnp.float32).sum())


def test_effective_jobs_never_exceeds_cores_or_tasks() -> None:
    cores = len(available_cores())
    assert effective_jobs(64, 100) == cores
    assert effective_jobs(64, 1) == 1
    assert effective_jobs(1, 100) == 1
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        effective_jobs(0, 3)


def test_worker_env_keeps_existing_flags() -> None:
    env = worker_env({"XLA_FLAGS": "--xla_dump_to=/tmp/x"})
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"]
    assert env["XLA_FLAGS"].endswith("--xla_dump_to=/tmp/x")  # the user's flag wins (last)
    assert env["OMP_NUM_THREADS"] == "1"


def test_one_job_runs_in_this_process() -> None:
    out = run_parallel(_square_and_env, [(3,)], jobs=4)
    assert out[0][0] == 9 and out[0][2] == os.getpid()


@pytest.mark.skipif(len(available_cores()) < 2, reason="needs 2 cores to spawn 2 workers")
def test_results_in_order_from_pinned_one_thread_workers() -> None:
    before = dict(os.environ)
    out = run_parallel(_square_and_env, [(i,) for i in range(5)], jobs=2)
    assert [o[0] for o in out] == [i * i for i in range(5)]
    pids = {o[2] for o in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert all("--xla_cpu_multi_thread_eigen=false" in o[1] for o in out)
    assert all(len(o[3]) == 1 for o in out)  # each worker pinned to one core
    assert dict(os.environ) == before  # the parent's environment is restored


@pytest.mark.skipif(len(available_cores()) < 2, reason="needs 2 cores to spawn 2 workers")
def test_worker_error_carries_the_message() -> None:
    with pytest.raises(WorkerError, match="job value 2 is bad") as info:
        run_parallel(_fail_on, [(i, 2) for i in range(4)], jobs=2)
    assert info.value.index == 2
    assert "ValueError" in str(info.value)


@pytest.mark.slow
@pytest.mark.skipif(len(available_cores()) < 2, reason="needs 2 cores to spawn 2 workers")
def test_workers_run_jax() -> None:
    assert run_parallel(_jax_threads_sum, [(4,), (5,)], jobs=2) == [6.0, 10.0]


def test_args_must_be_tuples() -> None:
    with pytest.raises(TypeError, match=r"write \(3,\) for one argument"):
        run_parallel(_square_and_env, [3], jobs=2)  # type: ignore[list-item]


@pytest.mark.skipif(len(available_cores()) < 2, reason="needs 2 cores to spawn 2 workers")
def test_finished_workers_exit_on_their_own(monkeypatch: pytest.MonkeyPatch) -> None:
    # Workers that finished their jobs exit on their sentinels instead of being terminated
    # (terminating one that holds a queue's lock leaks its semaphore).
    terminated: list[str] = []
    original = SpawnProcess.terminate

    def record(self: SpawnProcess) -> None:
        terminated.append(self.name)
        original(self)

    monkeypatch.setattr(SpawnProcess, "terminate", record)
    for _ in range(3):
        assert len(run_parallel(os.getpid, [()] * 4, jobs=2)) == 4
        assert not mp.active_children()
    assert terminated == []
    # A failing job still stops the other worker at once.
    with pytest.raises(WorkerError):
        run_parallel(_fail_on, [(0, 0), (1, 0)], jobs=2)
    assert not mp.active_children()
