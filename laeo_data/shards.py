"""Sharded work: typed jobs (:class:`CollectJob`, :class:`RenderJob`) and their executors.

A shard is a contiguous range of episode indices (or of frame rows, to render), stored as one
``.npz`` file as soon as it is done, so an interrupted build resumes from the shards on disk.
Each job has ``run()``; an executor runs a list of them: :class:`LocalExecutor` in this process
or a pool of spawned workers, :class:`laeo_data.ray_backend.RayExecutor` as Ray tasks. The data
do not depend on the executor or the number of workers (every episode has its own seed stream).
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import sys
import threading
import types
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from laeo_data import fileio
from laeo_data.rollout import PolicyModel, collect_episodes, flatten, render_states

Result = dict[str, np.ndarray]


@dataclass(frozen=True)
class CollectJob:
    """Collect the episodes ``span`` of the stream seeded ``seed`` (picklable)."""

    env_id: str
    env_kwargs: dict[str, Any]
    seed: int
    span: tuple[int, int]  # [start, stop): episode indices
    noise: PolicyModel
    # End each episode this many steps after its first success (None: full length).
    stop_after_success: int | None = None
    kind: ClassVar[str] = "collect"

    @property
    def size(self) -> int:
        """Units of work: episodes to collect."""
        return self.span[1] - self.span[0]

    def run(self) -> Result:
        """The shard's episodes as flat arrays (:func:`laeo_data.rollout.flatten`)."""
        with _job_env(self) as env:
            episodes = collect_episodes(
                env,
                self.seed,
                range(*self.span),
                self.noise,
                stop_after_success=self.stop_after_success,
            )
        return flatten(episodes)


@dataclass(frozen=True)
class RenderJob:
    """Re-render stored simulator states (frame rows ``span``) with the env's camera."""

    env_id: str
    env_kwargs: dict[str, Any]
    seed: int
    span: tuple[int, int]  # [start, stop): frame rows
    qpos: np.ndarray
    qvel: np.ndarray
    kind: ClassVar[str] = "render"

    @property
    def size(self) -> int:
        """Units of work: frames to render."""
        return self.span[1] - self.span[0]

    def run(self) -> Result:
        """``{"images": (frames, H, W, C) uint8}``."""
        with _job_env(self) as env:
            images = render_states(env, self.qpos, self.qvel)
        return {"images": images}


Job = CollectJob | RenderJob


#: Bytes of one rendered frame (64 x 64 RGB) and how many copies of all frames a render build
#: holds at its peak (the rendered shards, then the split arrays assembled from them).
FRAME_BYTES = 64 * 64 * 3
RENDER_COPIES = 2
#: Frames of one 50-step episode (also the render shards' sizing unit).
FRAMES_PER_EPISODE = 51


def check_render_memory(what: str, episodes: int) -> None:
    """Refuse up front a render build whose frames cannot fit in memory (rather than be killed
    by the kernel an hour in): a render build holds every frame in RAM while assembling."""
    frames = episodes * FRAMES_PER_EPISODE
    need = RENDER_COPIES * frames * FRAME_BYTES
    have = fileio.available_ram()
    if have and need > have:
        raise MemoryError(
            f"{what}: building it holds its {frames:,} frames in memory about {RENDER_COPIES} "
            f"times over ({need / 1e9:.0f} GB), and this machine has {have / 1e9:.0f} GB "
            "available. Build it on a machine with more memory, or use a smaller set of the "
            "same stream (e.g. the 0.1x variant)."
        )


def ShardJob(  # named like the class it replaced: ShardJob("collect", ...) keeps working
    kind: str,
    env_id: str,
    env_kwargs: dict[str, Any],
    seed: int,
    span: tuple[int, int],
    noise: PolicyModel | None = None,
    qpos: np.ndarray | None = None,
    qvel: np.ndarray | None = None,
    stop_after_success: int | None = None,
) -> Job:
    """A :class:`CollectJob` (``kind="collect"``) or :class:`RenderJob` (``"render"``)."""
    if kind == "collect":
        if noise is None:
            raise ValueError("a collect job needs its policy model (noise=...)")
        return CollectJob(env_id, env_kwargs, seed, span, noise, stop_after_success)
    if kind == "render":
        if qpos is None or qvel is None:
            raise ValueError("a render job needs the stored states (qpos=..., qvel=...)")
        return RenderJob(env_id, env_kwargs, seed, span, qpos, qvel)
    raise ValueError(f"unknown job kind {kind!r}; choose 'collect' or 'render'")


def run_job(job: Job) -> Result:
    """Run one shard job in this process."""
    return job.run()


def make_env(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    """``gym.make(env_id, **env_kwargs)`` with the ``LAEO/...`` ids registered first (also in a
    fresh worker process), as every collection and fingerprint rollout makes its env."""
    import gymnasium as gym

    from laeo_data.envs import register_envs

    register_envs()  # the LAEO ids, also in a fresh worker process (idempotent)
    return gym.make(env_id, **env_kwargs)


class _EnvCache:
    """Envs a process keeps for the shards it runs, the few most recently used.

    Making an env parses its model XML (~0.2 s) and an image env's first frame makes a GL
    context (~0.25 s): per shard of a build that was a third of a small build's time. Reuse
    changes no data: every episode starts with ``reset(seed=...)`` and every render shard with
    ``reset(seed=0)``, exactly as with a fresh env (the fingerprints rebuild episodes in one env).
    """

    def __init__(self, size: int = 2) -> None:
        self.size = size
        self._envs: dict[str, Any] = {}

    def get(self, env_id: str, env_kwargs: dict[str, Any]) -> Any:
        key = json.dumps([env_id, env_kwargs], sort_keys=True, default=repr)
        env = self._envs.pop(key, None)
        if env is None:
            env = make_env(env_id, env_kwargs)
        self._envs[key] = env  # most recently used last
        while len(self._envs) > self.size:
            self._envs.pop(next(iter(self._envs))).close()
        return env

    def close(self) -> None:
        while self._envs:
            self._envs.popitem()[1].close()


class _ThreadState(threading.local):
    """Per thread, so that builds running in two threads of one process never share an env.

    ``envs``: the env cache while one is open (always in pool and Ray workers, and in the
    driver during a :func:`session` or a single-process :func:`run_shards`); ``session``: the
    open :func:`session`'s worker pools.
    """

    envs: _EnvCache | None = None
    session: _Session | None = None


_STATE = _ThreadState()


@contextlib.contextmanager
def _job_env(job: Job) -> Iterator[Any]:
    """The env for ``job``: the process's cached one, else a fresh one closed afterwards."""
    if _STATE.envs is not None:
        yield _STATE.envs.get(job.env_id, job.env_kwargs)
        return
    env = make_env(job.env_id, job.env_kwargs)
    try:
        yield env
    finally:
        env.close()


@contextlib.contextmanager
def _env_cache() -> Iterator[None]:
    """Open this process's env cache for the duration (nested uses share the outer one)."""
    if _STATE.envs is not None:
        yield
        return
    _STATE.envs = cache = _EnvCache()
    try:
        yield
    finally:
        _STATE.envs = None
        cache.close()


def save_shard(path: Path, arrays: Result) -> None:
    """Write a finished shard atomically (a crash never leaves half of one)."""
    fileio.atomic_write(path, lambda handle: np.savez(handle, **arrays), mkdir=False)


def load_shard(path: Path) -> dict[str, np.ndarray] | None:
    """A finished shard, or ``None`` if the file is missing or unreadable (then it is redone)."""
    try:
        with np.load(path) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None


class Executor(Protocol):
    """Runs the jobs ``todo`` (indices into ``jobs``), yielding ``(index, result)`` as they end."""

    def execute(self, jobs: Sequence[Job], todo: list[int]) -> Iterator[tuple[int, Result]]: ...


def run_shards(
    jobs: Sequence[Job],
    shard_dir: Path,
    *,
    executor: Executor | None = None,
    desc: str = "collecting",
    unit: str = "episode",
    progress: bool = True,
) -> list[Result]:
    """Run jobs with ``executor`` (default: :class:`LocalExecutor` on every core); shards
    already in ``shard_dir`` are not recomputed.

    Each finished shard is saved atomically by the driver as soon as it arrives.
    """
    from tqdm.auto import tqdm

    executor = executor if executor is not None else LocalExecutor()
    shard_dir.mkdir(parents=True, exist_ok=True)
    paths = [shard_dir / f"shard-{job.span[0]:08d}-{job.span[1]:08d}.npz" for job in jobs]
    results: list[Result | None] = [load_shard(p) for p in paths]
    todo = [i for i, r in enumerate(results) if r is None]
    done_work = sum(job.size for job, r in zip(jobs, results, strict=True) if r is not None)
    bar = tqdm(
        total=sum(job.size for job in jobs),
        initial=done_work,
        desc=desc,
        unit=unit,
        disable=not progress,
        smoothing=0.1,
    )
    try:
        if todo:
            for i, result in executor.execute(jobs, todo):
                save_shard(paths[i], result)
                results[i] = result
                bar.update(jobs[i].size)
    finally:
        bar.close()
    return [r for r in results if r is not None]


@dataclass(frozen=True)
class LocalExecutor:
    """This machine: ``workers`` spawned processes (default all cores), or this process for one.

    Inside a :func:`session` the session's warm worker pool is used.
    """

    workers: int | None = None

    def execute(self, jobs: Sequence[Job], todo: list[int]) -> Iterator[tuple[int, Result]]:
        workers = max(1, self.workers or os.cpu_count() or 1)
        items = [(i, jobs[i]) for i in todo]
        needed = min(workers, len(todo))  # never more processes than jobs (imports cost memory)
        session = _STATE.session
        if session is not None and workers > 1 and (needed > 1 or session.has_pool):
            # The session's warm workers, even for fewer jobs than workers: they hold the envs.
            yield from session.pool(needed).imap_unordered(_run_indexed, items)
            return
        if needed == 1:
            with _env_cache():
                for i in todo:
                    yield i, run_job(jobs[i])
            return
        with _new_pool(needed) as pool:
            yield from pool.imap_unordered(_run_indexed, items)


def _new_pool(workers: int) -> Any:
    # spawn, not fork: the parent may hold JAX or GL state that must not be forked.
    with _main_module_hidden():
        return mp.get_context("spawn").Pool(workers, initializer=_init_worker)


def _init_worker() -> None:
    """A pool worker keeps its envs for every shard it runs."""
    _STATE.envs = _EnvCache()


class _Session:
    """The worker pool kept for the :func:`run_shards` calls of one :func:`session`."""

    def __init__(self) -> None:
        self._pool: Any = None
        self._size = 0

    @property
    def has_pool(self) -> bool:
        return self._pool is not None

    def pool(self, workers: int) -> Any:
        """A pool of at least ``workers`` processes (a smaller one is replaced)."""
        if self._pool is None or self._size < workers:
            self.close()
            self._pool, self._size = _new_pool(workers), workers
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool, self._size = None, 0


@contextlib.contextmanager
def session() -> Iterator[None]:
    """Share worker processes and envs among the :func:`run_shards` calls inside.

    A build runs up to four rounds of shards (episodes, success-example rollouts, train and
    val frames). Without a session each round starts its own worker processes, which import
    the simulators and make their envs again (seconds per round); inside one, the local
    backend's workers (and, with one worker, this process's envs) live until it ends. Nested
    sessions share the outer one. The data are the same either way.
    """
    if _STATE.session is not None:
        yield
        return
    _STATE.session = current = _Session()
    try:
        with _env_cache():
            yield
    finally:
        _STATE.session = None
        current.close()


@contextlib.contextmanager
def _main_module_hidden() -> Iterator[None]:
    """Start spawned workers without re-running the user's script in each of them.

    A spawned child normally re-imports ``__main__`` from its file; a script that calls
    ``laeo_data.load(...)`` at top level, without an ``if __name__ == "__main__"`` guard, would
    then start a build in every worker and hang. The workers need nothing from ``__main__``
    (jobs and the worker function live in this module), so the pool is created while a bare
    module stands in for it.
    """
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def _run_indexed(item: tuple[int, Job]) -> tuple[int, dict[str, np.ndarray]]:
    return item[0], run_job(item[1])


def run_job_cached(job: Job) -> dict[str, np.ndarray]:
    """:func:`run_job` in a long-lived worker process (a Ray worker): it keeps its envs."""
    if _STATE.envs is None:
        _STATE.envs = _EnvCache()
    return run_job(job)


def shard_ranges(total: int, size: int) -> list[tuple[int, int]]:
    """Split ``range(total)`` into contiguous ``[start, stop)`` ranges of at most ``size``."""
    return [(start, min(start + size, total)) for start in range(0, total, size)]
