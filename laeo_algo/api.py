"""Public entry points: :func:`fit`, :class:`Agent`, :func:`load_agent`."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from laeo_algo.agents.base import AgentBase, DataSpec, TrainState, config_to_dict, run_steps
from laeo_algo.checkpoint import checkpoint_path, read_checkpoint, restore_state, save_checkpoint
from laeo_algo.errors import RunError
from laeo_algo.evaluate import EVAL_SEED, EvalResult, evaluate
from laeo_algo.metrics import METRICS_FILE, MetricsStream
from laeo_algo.normalization import ObsNormalizer
from laeo_algo.registry import agent_class, config_from_meta, get_config
from laeo_algo.sampling import DeviceData, device_data
from laeo_algo.train import TrainLog, train_loop


@partial(jax.jit, static_argnums=0)
def _act(impl: AgentBase, params: Any, obs: jax.Array) -> jax.Array:
    return impl.act(params, obs)


@partial(jax.jit, static_argnums=0)
def _score(
    impl: AgentBase, params: Any, obs: jax.Array, action: jax.Array, example: jax.Array
) -> jax.Array:
    return impl.score(params, obs, action, example)


class Agent:
    """A trained agent: deterministic ``act`` and the critic ``critic(obs, action, example)``.

    Inputs may be a single observation or a batch (leading dims); outputs are numpy.
    """

    def __init__(
        self,
        impl: AgentBase,
        state: TrainState,
        meta: dict[str, Any] | None = None,
        log: TrainLog | None = None,
    ) -> None:
        self.impl = impl
        self.state = state
        self.meta = dict(meta or {})
        self.log = log or TrainLog()
        norm = self.meta.get("obs_norm")
        #: The train-split standardisation the networks were trained under (None: raw inputs).
        self.normalizer: ObsNormalizer | None = ObsNormalizer.from_dict(norm) if norm else None

    @property
    def config(self) -> Any:
        return self.impl.config

    @property
    def method(self) -> str:
        """The method name (``"laeo"``, ``"oril"``, ...)."""
        return self.impl.name

    @property
    def spec(self) -> DataSpec:
        return self.impl.spec

    @property
    def params(self) -> dict[str, Any]:
        return self.state.params

    @property
    def step(self) -> int:
        return int(self.state.step)

    def normalize(self, obs: Any) -> jax.Array:
        """Raw observation(s) -> what the networks take: standardised states (when the agent
        was trained with ``normalize_obs``), uint8 images unchanged. CEM and :meth:`act` /
        :meth:`critic` call this; call it yourself before using ``impl`` functions directly."""
        x = np.asarray(obs)
        shape = tuple(self.spec.obs_shape)
        if x.shape[x.ndim - len(shape) :] != shape:
            raise ValueError(
                f"observation shape {x.shape} does not end in the agent's observation shape "
                f"{shape}; pass one observation {shape} or a batch (N, *{shape})"
            )
        if self.spec.is_image:
            return jnp.asarray(x, dtype=jnp.uint8)
        x = jnp.asarray(x, dtype=jnp.float32)
        return x if self.normalizer is None else self.normalizer(x)

    def _obs(self, obs: Any) -> tuple[jax.Array, bool]:
        x = self.normalize(obs)
        single = x.ndim == len(self.spec.obs_shape)
        return (x[None] if single else x), single

    def act(self, obs: Any) -> np.ndarray:
        """Deterministic action tanh(mean) for one observation ``(obs_shape)`` or a batch."""
        x, single = self._obs(obs)
        a = np.asarray(_act(self.impl, self.params, x))
        return a[0] if single else a

    def critic(self, obs: Any, action: Any, example: Any) -> np.ndarray:
        """min over heads of f(s, a, s*) = phi(s, a) . psi(s*), row-wise with broadcasting."""
        x, single = self._obs(obs)
        g, _ = self._obs(example)
        a = jnp.asarray(np.asarray(action), jnp.float32)
        if single:
            a = a[None] if a.ndim == 1 else a
        x, a, g = (
            jnp.broadcast_to(v, (max(x.shape[0], a.shape[0], g.shape[0]), *v.shape[1:]))
            for v in (x, a, g)
        )
        s = np.asarray(_score(self.impl, self.params, x, a, g))
        return s[0] if single and s.shape[0] == 1 else s

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write a checkpoint that :func:`load_agent` (and training resumption) reads."""
        return save_checkpoint(path, self.state, self.meta)

    def __repr__(self) -> str:
        return f"Agent({self.impl.name}, step={self.step}, obs={self.spec.obs_shape}, action_dim={self.spec.action_dim})"


def _build(meta: dict[str, Any]) -> AgentBase:
    method = meta["agent"]
    config = config_from_meta(method, meta["config"])
    return agent_class(method)(config, DataSpec.from_dict(meta["spec"]))


def load_agent(path: str | os.PathLike[str]) -> Agent:
    """Rebuild an :class:`Agent` (any method) from a checkpoint file or run directory."""
    meta, raw = read_checkpoint(path)
    impl = _build(meta)
    template = impl.init(jax.random.PRNGKey(0))
    return Agent(impl, restore_state(template, raw), meta)


def default_preset() -> tuple[str, str]:
    """``(preset, reason)`` that :func:`fit` uses when given no config: ``paper`` on an
    accelerator, ``small`` on a CPU (the paper preset runs ~4 steps/s on a 2-core CPU, so its
    500,000 steps would take more than a day)."""
    backend = jax.default_backend()
    if backend == "cpu":
        return "small", "JAX runs on the CPU"
    return "paper", f"JAX runs on {backend}"


def _estimate_seconds(
    impl: AgentBase, state: TrainState, data: DeviceData, steps_per_call: int, total: int
) -> float:
    """Wall seconds of ``total`` steps, timed on two throw-away chunks of a copy of ``state``.

    The first chunk compiles the program the training loop then reuses; the second is timed.
    The copy is discarded, so the run itself is unchanged.
    """
    probe = jax.tree_util.tree_map(jnp.copy, state)
    probe, _ = run_steps(impl, probe, data, steps_per_call)
    jax.block_until_ready(probe)
    t0 = time.perf_counter()
    probe, _ = run_steps(impl, probe, data, steps_per_call)
    jax.block_until_ready(probe)
    return (time.perf_counter() - t0) * total / steps_per_call


def _current_form(method: str, config: Any) -> Any:
    """A checkpoint's stored config as this version writes it: fields added since then take
    their defaults (which keep the old behaviour), so an older run still resumes. A config
    this version cannot read is returned as it was (and then differs)."""
    try:
        return json.loads(json.dumps(config_to_dict(config_from_meta(method, config))))
    except (TypeError, ValueError, KeyError):
        return config


def _format_duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def fit(
    dataset: Any,
    config: Any = None,
    *,
    method: str = "laeo",
    steps: int | None = None,
    seed: int = 0,
    num_success_examples: int | None = None,
    eval_every: int = 10_000,
    eval_episodes: int = 10,
    eval_seed: int = EVAL_SEED,
    eval_env: Any = None,
    on_eval: Callable[[Agent], dict[str, Any]] | None = None,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    checkpoint_every: int = 10_000,
    resume: bool = True,
    log_every: int = 100,
    progress: bool = True,
    metrics_path: str | os.PathLike[str] | None = None,
    tensorboard_dir: str | os.PathLike[str] | None = None,
    announce: str | None = None,
) -> Agent:
    """Train LAEO or a baseline on a ``laeo_data`` :class:`Dataset`.

    Args:
        dataset: a ``laeo_data.Dataset`` (state or image; images are used when present).
        config: preset name (``"paper"``, ``"small"``, ...) of ``method`` or a config of that
            method's class (``laeo_algo.registry.CONFIG_CLASSES``). ``None`` picks the preset by
            backend (:func:`default_preset`: ``paper`` on a GPU/TPU, ``small`` on a CPU) and
            prints one line with the choice, the reason and the expected wall time, measured on
            a short warm-up. ``config="paper"`` forces the paper preset anywhere. The presets'
            ``compute_dtype="auto"`` is resolved here (:mod:`laeo_algo.dtype_choice`: bf16
            where this machine's bf16 matmuls are faster, else f32; a resumed run keeps its
            checkpoint's); the returned agent's config and the checkpoints record the result.
        method: ``"laeo"`` (default), ``"gcrl"``, ``"bc"``, ``"oril"``, ``"purl"`` or
            ``"td3bc_oracle"`` (the oracle-reward upper bound: the only method that reads the
            dataset's ``success`` flags); see ``laeo_algo.registry.AGENTS``.
        steps: total gradient steps (default ``config.steps``).
        seed: seeds parameter init and every minibatch/actor draw.
        num_success_examples: use the first N of the dataset's example pool (default: config's;
            the ``paper`` preset uses 200, ``small`` the whole pool).
        eval_every: evaluate every this many steps (and at the end) in ``eval_env`` or, if that is
            ``None``, the dataset's env when it records one; 0 disables.
        eval_episodes, eval_seed: episodes per evaluation and the first reset seed (see
            :func:`laeo_algo.evaluate` for the protocol).
        on_eval: called with the agent at every evaluation; the JSON-able dict it returns is
            kept with that evaluation in ``agent.log.evals`` (e.g.
            :func:`laeo_algo.diagnostics.critic_diagnostics` along a learning curve).
        checkpoint_dir: where ``checkpoint.msgpack`` is written (every ``checkpoint_every`` steps
            and at the end); with ``resume`` an existing checkpoint there is continued
            bit-for-bit.
        log_every: average the metrics over this many steps per logged record.
        progress: show a tqdm bar with steps/s and losses.
        metrics_path: append one JSON line per logged record there
            (:class:`laeo_algo.metrics.MetricsStream`: step, wall time, every loss and metric,
            evaluation results); default ``checkpoint_dir/metrics.jsonl`` when there is a
            ``checkpoint_dir``, else none. A resumed run keeps the lines up to its checkpoint.
        tensorboard_dir: also write TensorBoard events there (needs ``tensorboardX``).
        announce: print this, then the steps left and the expected wall time (measured on a
            short warm-up), before training; the CLI says so why it chose its preset.

    State observations are standardised with the train split's mean and std unless the config
    says ``normalize_obs=False``; the statistics are stored in the agent and its checkpoints.

    Raises:
        laeo_algo.errors.RunError: ``steps`` < 1, or a checkpoint that cannot be resumed.
        laeo_algo.train.NonFiniteLossError: a loss became NaN/inf (the last good checkpoint stays).
    """
    agent_cls = agent_class(method)
    auto = config is None
    if auto:
        config, reason = default_preset()
    cfg = get_config(config, method=method)
    total = int(steps if steps is not None else cfg.steps)
    if total < 1:
        raise RunError(f"steps must be >= 1, got {total}")
    n_ex = (
        num_success_examples
        if num_success_examples is not None
        else getattr(cfg, "num_success_examples", None)
    )
    examples = dataset.select_success_examples(n_ex)
    normalizer = None
    if cfg.normalize_obs and not dataset.is_image:
        normalizer = ObsNormalizer.from_observations(dataset.train.observations)
    # Only the oracle references (needs_success) upload or read the success flags.
    train = dataset.train
    keep = agent_cls.training_episodes(train)
    if keep is not None:
        if not np.any(keep):
            raise RunError(f"method {method!r} found no episode of the train split to train on")
        train = train.select_episodes(keep)
    data = device_data(
        train,
        examples,
        use_images=dataset.is_image,
        with_success=agent_cls.needs_success,
        normalizer=normalizer,
    )
    spec = DataSpec.from_data(data)
    ckpt = checkpoint_path(checkpoint_dir) if checkpoint_dir is not None else None
    stored = read_checkpoint(ckpt) if ckpt is not None and resume and ckpt.exists() else None
    if stored is not None and getattr(cfg, "compute_dtype", None) == "auto":
        # Resuming: "auto" keeps the dtype the run started in (another machine may choose
        # another), so the run continues with the same numerics.
        was = _current_form(method, stored[0].get("config"))
        if isinstance(was, dict) and was.get("compute_dtype") in ("float32", "bfloat16"):
            cfg = cfg.replace(compute_dtype=was["compute_dtype"])
    impl = agent_cls(cfg, spec)
    cfg = impl.config  # "auto" resolved: the concrete dtype is what the run records
    meta = {
        "agent": method,
        "config": config_to_dict(cfg),
        "spec": spec.to_dict(),
        "seed": seed,
        "num_success_examples": n_ex,
        "obs_norm": None if normalizer is None else normalizer.to_dict(),
        "dataset": getattr(dataset, "name", None),
        "env_id": getattr(dataset, "env_id", None),
        "env_kwargs": getattr(dataset, "env_kwargs", {}),
    }
    meta = json.loads(json.dumps(meta))  # the form it has once read back (tuples -> lists)

    state = impl.init(jax.random.PRNGKey(seed))
    if stored is not None:
        old_meta, raw = stored
        old_meta = {**old_meta, "config": _current_form(method, old_meta.get("config"))}
        for key in ("agent", "config", "spec", "seed", "num_success_examples", "obs_norm"):
            if old_meta.get(key) != meta[key]:
                raise RunError(
                    f"{ckpt}: cannot resume, {key} differs ({old_meta.get(key)!r} vs {meta[key]!r}); use another checkpoint_dir or resume=False"
                )
        state = restore_state(state, raw)
    state = impl.prepare(state, data)
    if auto or announce is not None:
        left = max(total - int(state.step), 0)
        eta = _estimate_seconds(impl, state, data, cfg.steps_per_call, left) if left else 0.0
        if announce is not None:
            print(
                f"{announce}; {left:,} steps, expected about {_format_duration(eta)} of training",
                flush=True,
            )
        else:
            print(
                f"laeo_algo.fit: no config given, using the {config!r} preset ({reason}); "
                f"{left:,} steps, expected about {_format_duration(eta)} of training"
                + (" (config='paper' forces the paper preset)" if config != "paper" else ""),
                flush=True,
            )
    if metrics_path is None and checkpoint_dir is not None:
        metrics_path = Path(checkpoint_dir) / METRICS_FILE
    stream = None
    if metrics_path is not None:
        stream = MetricsStream(metrics_path, int(state.step), tensorboard_dir)
    elif tensorboard_dir is not None:
        stream = MetricsStream(
            Path(tensorboard_dir) / METRICS_FILE, int(state.step), tensorboard_dir
        )

    eval_fn = None
    env = eval_env
    if eval_every > 0 and env is None and getattr(dataset, "env_id", None) is not None:
        env = dataset.recover_env()
    if eval_every > 0 and env is not None:

        def eval_fn(s: TrainState) -> dict[str, Any]:
            now = Agent(impl, s, meta)
            res: EvalResult = evaluate(now, env, eval_episodes, eval_seed)
            extra = on_eval(now) if on_eval is not None else {}
            return {"success_rate": res.success_rate, "stderr": res.stderr, **extra}

    try:
        state, log = train_loop(
            impl,
            state,
            data,
            steps=total,
            steps_per_call=cfg.steps_per_call,
            eval_fn=eval_fn,
            eval_every=eval_every,
            checkpoint_path=ckpt,
            checkpoint_every=checkpoint_every,
            checkpoint_meta=lambda s: meta,
            log_every=log_every,
            progress=progress,
            on_log=None if stream is None else stream.write,
        )
    finally:
        if stream is not None:
            stream.close()
        data.close()  # a memory-mapped split's frames are released at once
    if env is not None and eval_env is None:
        env.close()
    return Agent(impl, state, meta, log)
