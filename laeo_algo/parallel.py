"""Run independent jobs in worker processes, one per CPU core, each with a one-thread XLA pool.

Small networks on a CPU gain more from one training run per core than from one run using every
core: XLA:CPU splits a small matmul over threads badly, and two processes share no Python or
dispatch overhead. :func:`run_parallel` is the one mechanism the package uses for multi-seed
and multi-cell work (``laeo reproduce --jobs N``, the quickstart's seeds)::

    from laeo_algo.parallel import run_parallel

    results = run_parallel(train_one_seed, [(0,), (1,), (2,)], jobs=2)  # in order of args

Each job is ``fn(*args)`` with ``fn`` a top-level importable function and ``args`` a tuple of
picklable values. Pinning is what limits a worker to one thread: XLA:CPU (jax 0.10.2) sizes its
thread pool from the affinity mask and ignores the thread flags (still set for other versions). Workers are *spawned* (never forked: a forked JAX runtime deadlocks) with the
XLA thread flags already in their environment, so they hold before JAX starts in the worker,
and each worker pins itself to one core (``os.sched_setaffinity``) before it runs anything.
Never more workers than the cores this process may use (``os.sched_getaffinity``) or than
jobs. ``jobs <= 1`` runs everything here, in this process, with all its threads.

An exception in a job stops the run: the other workers are terminated and
:class:`WorkerError` is raised with the job's index and the worker's traceback. Ctrl-C (or
SIGTERM) in the parent terminates the workers too (they ignore SIGINT themselves, so a terminal
Ctrl-C does not print one traceback per worker), then the ``KeyboardInterrupt`` propagates.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

#: XLA:CPU flags of a worker: one thread for XLA's own (Eigen) pool.
ONE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
#: Environment variables that size other thread pools a worker might start (BLAS, OpenMP).
ONE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


class WorkerError(RuntimeError):
    """A job raised in a worker process (the message carries the worker's traceback), or a
    worker died without reporting (killed, out of memory)."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(f"job {index} failed in a worker process:\n{message}")
        self.index = index


def available_cores() -> list[int]:
    """The CPU cores this process may run on (its affinity mask), sorted."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux, or the mask cannot be read
        return list(range(os.cpu_count() or 1))


def effective_jobs(jobs: int, num_tasks: int) -> int:
    """Workers actually used: at most ``jobs``, the available cores and the number of tasks."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    return max(1, min(jobs, len(available_cores()), num_tasks))


def worker_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a worker: ``base`` (default ``os.environ``) plus the one-thread flags
    (appended to any XLA_FLAGS already set, which keep precedence where they conflict)."""
    env = dict(os.environ if base is None else base)
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{ONE_THREAD_XLA_FLAGS} {flags}".strip()
    for k, v in ONE_THREAD_ENV.items():
        env.setdefault(k, v)
    return env


@contextmanager
def _spawn_environment() -> Iterator[None]:
    """Within: ``os.environ`` is the worker environment and SIGINT is ignored, so processes
    spawned here start with both (a spawned child inherits the environment and an ignored
    SIGINT disposition at exec time)."""
    saved = dict(os.environ)
    main = threading.current_thread() is threading.main_thread()
    old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        os.environ.clear()
        os.environ.update(worker_env(saved))
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)
        if main:
            signal.signal(signal.SIGINT, old_int)


def _worker(core: int | None, tasks: Any, results: Any) -> None:
    """Worker loop: pin, then run ``(index, fn, args)`` tasks until the ``None`` sentinel."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if core is not None:
        try:
            os.sched_setaffinity(0, {core})
        except (AttributeError, OSError):
            pass
    while True:
        task = tasks.get()
        if task is None:
            return
        index, fn, args = task
        try:
            out = (index, True, fn(*args))
            results.put(out)
        except BaseException:  # report everything, including pickling failures of the result
            results.put((index, False, traceback.format_exc()))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def imap_parallel(
    fn: Callable[..., Any],
    args: Sequence[tuple[Any, ...]],
    jobs: int,
    *,
    pin: bool = True,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(*args[index]))`` as jobs finish (completion order).

    See the module doc. ``pin``: pin worker k to core k of :func:`available_cores` (on by
    default; off, the kernel schedules the one-thread workers).
    """
    tasks_list = list(args)
    for i, a in enumerate(tasks_list):
        if not isinstance(a, tuple):
            raise TypeError(
                f"args[{i}] is a {type(a).__name__}; each job's arguments must be a tuple "
                f"(write ({a!r},) for one argument)"
            )
    if not tasks_list:
        return
    n = effective_jobs(jobs, len(tasks_list))
    if n == 1:
        for i, a in enumerate(tasks_list):
            yield i, fn(*a)
        return

    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    for i, a in enumerate(tasks_list):
        tasks.put((i, fn, a))
    for _ in range(n):
        tasks.put(None)
    cores = available_cores()
    procs = [
        ctx.Process(
            target=_worker,
            args=(cores[k % len(cores)] if pin else None, tasks, results),
            daemon=True,
            name=f"laeo-worker-{k}",
        )
        for k in range(n)
    ]
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if main else None
    finished = False
    try:
        with _spawn_environment():
            for p in procs:
                p.start()
        pending = len(tasks_list)
        while pending:
            try:
                index, ok, payload = results.get(timeout=0.5)
            except queue.Empty:
                dead = [p for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    p = dead[0]
                    raise WorkerError(
                        -1,
                        f"{p.name} exited with code {p.exitcode} before reporting (killed, out "
                        "of memory, or it failed to start: a script that runs jobs must call "
                        "them under `if __name__ == '__main__':`)",
                    ) from None
                if all(p.exitcode is not None for p in procs):
                    raise WorkerError(-1, "all workers exited with jobs left") from None
                continue
            if not ok:
                raise WorkerError(index, payload)
            pending -= 1
            yield index, payload
        finished = True
    finally:
        started = [p for p in procs if p.pid is not None]
        # Done: the workers exit on their sentinels, so let them (terminating one that holds
        # a queue's lock leaks its semaphore). Otherwise stop them now.
        for p in started if finished else []:
            p.join(timeout=10)
        for p in started:
            if p.is_alive():
                p.terminate()
        for p in started:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join()
        for q in (tasks, results):
            q.cancel_join_thread()
            q.close()
        if main:
            signal.signal(signal.SIGTERM, old_term)


def run_parallel(
    fn: Callable[..., Any],
    args: Sequence[tuple[Any, ...]],
    jobs: int,
    *,
    pin: bool = True,
) -> list[Any]:
    """``[fn(*a) for a in args]`` computed by up to ``jobs`` worker processes (see module doc).

    Results come back in the order of ``args``.
    """
    out: list[Any] = [None] * len(args)
    for i, r in imap_parallel(fn, args, jobs, pin=pin):
        out[i] = r
    return out


__all__ = [
    "ONE_THREAD_XLA_FLAGS",
    "WorkerError",
    "available_cores",
    "effective_jobs",
    "imap_parallel",
    "run_parallel",
    "worker_env",
]
