"""Reproducible data collection: noisy scripted experts, sharded over worker processes.

Every episode ``i`` of a recipe draws its reset seed, its policy parameters and its action noise
from ``SeedSequence([recipe_seed, i])``, so the data do not depend on how episodes are split over
workers, and an interrupted build resumes from the shards already on disk.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import sys
import tempfile
import threading
import types
import zipfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data.behaviour import BehaviourModel
from laeo_data.dataset import Split, SuccessExamples

#: Per-episode policy parameters recorded in every dataset (in this order).
POLICY_PARAM_NAMES: tuple[str, ...] = (
    "gaussian_std",
    "random_action_prob",
    "noise_correlation",
    "action_bias",
)


@dataclass(frozen=True)
class NoiseSchedule:
    """Ranges from which each episode draws its noise level, uniformly and independently.

    One dataset so holds behaviour of many skill levels, as the paper's rolled-out training
    checkpoints did: ``gaussian_std`` is the std of noise added to the expert action,
    ``random_action_prob`` the chance that a step's action is uniform random instead, and
    ``noise_correlation`` the AR(1) coefficient of the Gaussian noise (correlated noise makes the
    arm drift away for several steps, as an undertrained policy does), and ``action_bias`` the
    size of a constant offset along the recipe's ``bias_direction``. Zero-mean noise leaves the
    data's average action equal to the expert's, so behavioural cloning would recover the expert;
    a systematic bias is what makes a partially trained policy worse than its best episodes.
    """

    gaussian_std: tuple[float, float] = (0.0, 0.0)
    random_action_prob: tuple[float, float] = (0.0, 0.0)
    noise_correlation: tuple[float, float] = (0.0, 0.0)
    action_bias: tuple[float, float] = (0.0, 0.0)
    bias_direction: tuple[float, ...] = ()

    @classmethod
    def from_dict(cls, spec: dict[str, Sequence[float]]) -> NoiseSchedule:
        known = (*POLICY_PARAM_NAMES, "bias_direction")
        unknown = set(spec) - set(known)
        if unknown:
            raise ValueError(f"unknown noise parameters {sorted(unknown)}; known: {list(known)}")
        ranges: dict[str, Any] = {}
        direction = np.asarray(spec.get("bias_direction", ()), dtype=np.float64)
        if direction.size:
            if not np.isfinite(direction).all() or np.linalg.norm(direction) == 0:
                raise ValueError("noise bias_direction must be a finite, non-zero vector")
            ranges["bias_direction"] = tuple(direction / np.linalg.norm(direction))
        for key, value in spec.items():
            if key == "bias_direction":
                continue
            lo, hi = (float(v) for v in value)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"noise range {key}={value} must satisfy 0 <= low <= high")
            ranges[key] = (lo, hi)
        if ranges.get("noise_correlation", (0, 0))[1] >= 1.0:
            raise ValueError("noise_correlation must stay below 1")
        if ranges.get("action_bias", (0, 0))[1] > 0 and "bias_direction" not in ranges:
            raise ValueError("noise action_bias needs a bias_direction")
        return cls(**ranges)

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's parameters, ordered as :data:`POLICY_PARAM_NAMES`."""
        ranges = (
            self.gaussian_std,
            self.random_action_prob,
            self.noise_correlation,
            self.action_bias,
        )
        return np.array([rng.uniform(lo, hi) for lo, hi in ranges], dtype=np.float64)

    def bias_vector(self, magnitude: float, action_dim: int) -> np.ndarray:
        """The constant action offset of an episode with ``action_bias = magnitude``."""
        if not self.bias_direction:
            return np.zeros(action_dim)
        if len(self.bias_direction) != action_dim:
            raise ValueError(
                f"bias_direction has {len(self.bias_direction)} entries, the env's actions {action_dim}"
            )
        return magnitude * np.asarray(self.bias_direction)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the ``policy_params`` columns an episode records."""
        return POLICY_PARAM_NAMES

    def continuous_ranges(self) -> dict[int, tuple[float, float]]:
        """``policy_params`` column -> (low, high) of every per-episode range."""
        ranges = (self.gaussian_std, self.random_action_prob, self.noise_correlation)
        return {i: r for i, r in enumerate((*ranges, self.action_bias)) if r[1] > r[0]}

    def episode(
        self, rng: np.random.Generator, action_dim: int
    ) -> tuple[np.ndarray, np.ndarray, None]:
        """One episode's ``policy_params``, constant action offset and (no) action transform."""
        params = self.draw(rng)
        return params, self.bias_vector(params[3], action_dim), None


#: What decides an episode's actions: v1 noise around the expert, or v2 emulated checkpoints.
PolicyModel = NoiseSchedule | BehaviourModel


def policy_model(noise: dict[str, Any], behaviour: dict[str, Any] | None = None) -> PolicyModel:
    """The policy model a recipe declares (``behaviour`` if it has one, else ``noise``)."""
    if behaviour:
        if noise:
            raise ValueError("a recipe declares either 'noise' (v1) or 'behaviour' (v2), not both")
        return BehaviourModel.from_dict(behaviour)
    return NoiseSchedule.from_dict(noise)


def episode_streams(seed: int, episode: int) -> tuple[int, np.random.Generator]:
    """The reset seed and the policy RNG of one episode of a recipe seeded ``seed``."""
    seq = np.random.SeedSequence([seed, episode])
    reset_seed = int(seq.generate_state(1, dtype=np.uint32)[0])
    return reset_seed, np.random.default_rng(seq.spawn(1)[0])


def rollout(
    env: Any,
    reset_seed: int,
    params: np.ndarray,
    rng: np.random.Generator,
    *,
    bias: np.ndarray | None = None,
    transform: Any = None,
    stop_after_success: int | None = None,
) -> dict[str, np.ndarray]:
    """Run one episode of the env's scripted expert with the given noise parameters.

    Returns per-episode arrays: ``observations`` (state vectors, T+1), ``actions`` (T),
    ``success`` (T+1), ``qpos``/``qvel`` (T+1). ``stop_after_success=k`` ends the episode k steps
    after the first success (used for success-example rollouts only). ``transform(action, t)``
    (a v2 checkpoint's systematic errors) maps the expert's action before noise is added.
    """
    from laeo_data.envs import scripted_expert

    base = env.unwrapped
    gaussian_std, random_prob, rho = (float(p) for p in params[:3])
    bias = np.zeros(env.action_space.shape) if bias is None else bias
    expert = scripted_expert(env)
    obs, info = env.reset(seed=reset_seed)
    expert.reset()
    low, high = env.action_space.low, env.action_space.high
    # ``rng.uniform(low, high)`` with array bounds costs ~12 us a call (argument broadcasting);
    # it computes ``low + (high - low) * next_double`` in float64, which these reproduce bit for
    # bit from ``rng.random`` (the stream fingerprints check it), at ~1.5 us.
    uniform_low = np.asarray(low, dtype=np.float64)
    uniform_range = np.subtract(np.asarray(high, dtype=np.float64), uniform_low)
    uniform_shape = np.broadcast(uniform_low, uniform_range).shape
    # Grouped as the per-step expression ``rho * noise + sqrt(1 - rho**2) * std * gauss`` was.
    innovation = np.sqrt(1.0 - rho**2) * gaussian_std
    noise = np.zeros(env.action_space.shape)
    # The env's observation is its state vector: record it instead of computing it twice.
    obs_is_state = _observation_is_state(env)
    states, actions, success, qposes, qvels = [], [], [], [], []

    def record(obs: Any, info: dict[str, Any]) -> None:
        states.append(obs if obs_is_state else base.state())
        success.append(bool(info["is_success"]))
        qpos, qvel = base.sim_state()
        qposes.append(qpos)
        qvels.append(qvel)

    record(obs, info)
    first_success = 0 if success[-1] else None
    while True:
        action = np.asarray(expert(obs, info), dtype=np.float64)
        if transform is not None:
            action = transform(action, len(actions))
        # Draw every random number every step, whatever the parameters, so episodes with
        # different noise levels consume their streams identically.
        gauss = rng.standard_normal(action.shape)
        uniform_action = uniform_low + uniform_range * rng.random(uniform_shape)
        take_random = rng.random() < random_prob
        noise = rho * noise + innovation * gauss
        action = uniform_action if take_random else action + noise + bias
        action = np.clip(action, low, high).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        record(obs, info)
        if first_success is None and success[-1]:
            first_success = len(actions)
        done_early = (
            stop_after_success is not None
            and first_success is not None
            and len(actions) >= first_success + stop_after_success
        )
        if terminated or truncated or done_early:
            break
    return {
        "observations": np.asarray(states, dtype=np.float32),
        "actions": np.asarray(actions, dtype=np.float32),
        "success": np.asarray(success, dtype=bool),
        "qpos": np.asarray(qposes, dtype=np.float64),
        "qvel": np.asarray(qvels, dtype=np.float64),
        "reset_seed": np.int64(reset_seed),
        "policy_params": np.asarray(params, dtype=np.float64),
    }


#: Wrappers that ``gym.make`` adds and that hand the env's observation through unchanged.
_PASS_THROUGH_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def _observation_is_state(env: Any) -> bool:
    """Whether ``env``'s observations are exactly its ``state()`` vectors (the LAEO state envs
    declare it; any other wrapper in between may change them, so then they are not)."""
    while env is not env.unwrapped:
        if type(env).__name__ not in _PASS_THROUGH_WRAPPERS:
            return False
        env = env.env
    return bool(getattr(env, "_observation_is_state", False))


# --------------------------------------------------------------------------------------------
# Sharded work: a shard is a contiguous range of episode indices, stored as one .npz file.


@dataclass(frozen=True)
class ShardJob:
    """One unit of work for a worker process (picklable)."""

    kind: str  # "collect" | "render"
    env_id: str
    env_kwargs: dict[str, Any]
    seed: int
    span: tuple[int, int]  # [start, stop): episode indices ("collect") or frame rows ("render")
    noise: PolicyModel | None = None
    # For "render": stored simulator states of the shard's observations.
    qpos: np.ndarray | None = None
    qvel: np.ndarray | None = None
    # For "collect": end each episode this many steps after its first success (None: full length).
    stop_after_success: int | None = None

    @property
    def size(self) -> int:
        """Units of work: episodes to collect or frames to render."""
        return self.span[1] - self.span[0]


def _make_env(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    import gymnasium as gym

    import laeo_data  # noqa: F401  registers the ids in a fresh worker process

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
            env = _make_env(env_id, env_kwargs)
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
def _job_env(job: ShardJob) -> Iterator[Any]:
    """The env for ``job``: the process's cached one, else a fresh one closed afterwards."""
    if _STATE.envs is not None:
        yield _STATE.envs.get(job.env_id, job.env_kwargs)
        return
    env = _make_env(job.env_id, job.env_kwargs)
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


def run_collect_shard(job: ShardJob) -> dict[str, np.ndarray]:
    """Collect the episodes ``job.span`` and return them as flat arrays."""
    with _job_env(job) as env:
        episodes = collect_episodes(
            env, job.seed, range(*job.span), job.noise, stop_after_success=job.stop_after_success
        )
    return _flatten(episodes)


def collect_episodes(
    env: Any,
    seed: int,
    indices: Iterable[int],
    noise: PolicyModel,
    *,
    stop_after_success: int | None = None,
) -> list[dict[str, np.ndarray]]:
    """Episodes ``indices`` of the stream seeded ``seed``, each exactly as a build collects it.

    Any subset can be collected on its own (every episode has its own seed stream); the
    fingerprint check (:mod:`laeo_data.fingerprint`) uses this to rebuild a few episodes.
    """
    episodes = []
    for index in indices:
        reset_seed, rng = episode_streams(seed, index)
        params, bias, transform = noise.episode(rng, env.action_space.shape[0])
        episodes.append(
            rollout(
                env,
                reset_seed,
                params,
                rng,
                bias=bias,
                transform=transform,
                stop_after_success=stop_after_success,
            )
        )
    return episodes


def run_render_shard(job: ShardJob) -> dict[str, np.ndarray]:
    """Re-render stored simulator states with the job env's camera."""
    with _job_env(job) as env:
        images = render_states(env, job.qpos, job.qvel)
    return {"images": images}


def render_states(env: Any, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Images of stored states, as the image env would observe them."""
    base = env.unwrapped
    env.reset(seed=0)
    many = getattr(base, "_render_stored_states", None)
    if many is not None:  # one state save/restore for the whole shard, not one per frame
        return many(qpos, qvel)
    frames = [base.render_state(qp, qv) for qp, qv in zip(qpos, qvel, strict=True)]
    return np.asarray(frames, dtype=np.uint8)


def _flatten(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    out = {
        key: np.concatenate([ep[key] for ep in episodes])
        for key in ("observations", "actions", "success", "qpos", "qvel")
    }
    out["lengths"] = np.array([len(ep["actions"]) for ep in episodes], dtype=np.int64)
    out["reset_seeds"] = np.array([ep["reset_seed"] for ep in episodes], dtype=np.int64)
    out["policy_params"] = np.stack([ep["policy_params"] for ep in episodes])
    return out


def run_job(job: ShardJob) -> dict[str, np.ndarray]:
    """Run one shard job in this process."""
    return run_collect_shard(job) if job.kind == "collect" else run_render_shard(job)


def _save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            np.savez(handle, **arrays)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_shard(path: Path) -> dict[str, np.ndarray] | None:
    """A finished shard, or ``None`` if the file is missing or unreadable (then it is redone)."""
    try:
        with np.load(path) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def run_shards(
    jobs: Sequence[ShardJob],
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
    from tqdm.auto import tqdm

    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; choose 'local' or 'ray'")
    shard_dir.mkdir(parents=True, exist_ok=True)
    paths = [shard_dir / f"shard-{job.span[0]:08d}-{job.span[1]:08d}.npz" for job in jobs]
    results: list[dict[str, np.ndarray] | None] = [load_shard(p) for p in paths]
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
        for i, result in _execute(jobs, todo, backend, workers, ray_address):
            _save_npz_atomic(paths[i], result)
            results[i] = result
            bar.update(jobs[i].size)
    finally:
        bar.close()
    return [r for r in results if r is not None]


def _execute(
    jobs: Sequence[ShardJob], todo: list[int], backend: str, workers: int | None, address
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(job index, result)`` in completion order."""
    if not todo:
        return
    if backend == "ray":
        from laeo_data import ray_backend

        yield from ray_backend.execute([jobs[i] for i in todo], todo, address=address, cpus=workers)
        return
    workers = max(1, workers or os.cpu_count() or 1)
    items = [(i, jobs[i]) for i in todo]
    needed = min(workers, len(todo))  # never more processes than jobs (imports cost memory)
    session = _STATE.session
    if session is not None and workers > 1 and (needed > 1 or session.has_pool):
        # The session's warm workers, even for fewer jobs than workers: they hold the envs.
        yield from session.pool(needed).imap_unordered(_run_indexed, items)
        return
    workers = needed
    if workers == 1:
        with _env_cache():
            for i in todo:
                yield i, run_job(jobs[i])
        return
    with _new_pool(workers) as pool:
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


def _run_indexed(item: tuple[int, ShardJob]) -> tuple[int, dict[str, np.ndarray]]:
    return item[0], run_job(item[1])


def run_job_cached(job: ShardJob) -> dict[str, np.ndarray]:
    """:func:`run_job` in a long-lived worker process (a Ray worker): it keeps its envs."""
    if _STATE.envs is None:
        _STATE.envs = _EnvCache()
    return run_job(job)


def shard_ranges(total: int, size: int) -> list[tuple[int, int]]:
    """Split ``range(total)`` into contiguous ``[start, stop)`` ranges of at most ``size``."""
    return [(start, min(start + size, total)) for start in range(0, total, size)]


# --------------------------------------------------------------------------------------------
# Assembling splits and success examples.


def concat_shards(shards: Iterable[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate shard arrays in order."""
    shards = list(shards)
    return {key: np.concatenate([s[key] for s in shards]) for key in shards[0]}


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
    is_val = (np.arange(n) % val_every) == (val_every - 1) if val_every > 0 else np.zeros(n, bool)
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
