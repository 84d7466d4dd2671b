"""What every agent is built on: the config base and presets, the agent interface and its
train state, the device-resident data and its samplers, and two optimiser helpers.

An agent file (``laeo_algo/agents/<method>.py``) holds its method whole: the ``Config``
dataclass and its named presets (:func:`make_presets`), the losses, the jitted ``update``, and
``act``. The registry (:mod:`laeo_algo.registry`) maps method names to agent classes.

The agent interface. An agent is a small object built from ``(config, spec)`` that is
hashable/static under ``jit`` and exposes pure functions over a :class:`TrainState` pytree:

* ``init(key) -> TrainState``: fresh parameters and optimiser states;
* ``update(state, data) -> (state, metrics)``: ONE gradient step; it draws its own minibatch
  from the device-resident :class:`DeviceData` with the key ``fold_in(state.rng, state.step)``
  (so results do not depend on how steps are grouped into jitted calls, which makes checkpoint
  resumption bit-for-bit);
* ``act(params, obs) -> actions``: deterministic evaluation actions for a batch;
* ``score(params, obs, action, example) -> scores`` (optional): the critic used for ranking;
* ``prepare(state, data) -> state`` (optional): store non-trained data in the state after init
  (e.g. GCRL's success examples for its test-time average);
* ``needs_success`` (class flag): whether the agent reads the ORACLE success flags (the
  ``td3bc_oracle`` upper bound and the ``bc_success`` reference set it; every other agent trains
  without them); ``training_episodes(split)`` (optional): the episodes it trains on.

:func:`run_steps` is the jitted program: ``update`` scanned over several steps per call. The
generic loop in :mod:`laeo_algo.train` calls it, shows progress, evaluates, checkpoints and
stops on non-finite losses; it knows nothing else about the agent.

Device data and the hindsight law. The whole split lives on the device as flat arrays (the
``laeo_data`` layout); a batch is drawn with ``jax.random`` inside the jitted update, so
training never round-trips to the host per step. A hindsight row picks an episode ``e``
(length ``T``) and a start step ``t`` uniform in ``{0..T-1}``; the future observation is
``t + k`` with ``k`` in ``{1..T-t}`` and ``P(k) = g^(k-1) (1-g) / (1 - g^M)``, ``M = T - t``
(the discounted state-occupancy truncated at the episode end and renormalised; ``k = M`` is the
final observation). ``k`` is drawn by inverting the CDF ``F(k) = (1 - g^k) / (1 - g^M)``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import mmap
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar, TypeVar

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from laeo_algo.networks import SMALL_TORSO

# ================================================================================ configs
C = TypeVar("C", bound="ConfigMixin")


class ConfigMixin:
    """Methods every config dataclass shares (batch choice, validated ``replace``).

    Configs are frozen dataclasses: they hash, compare and round-trip through JSON
    (checkpoints store them with :func:`config_to_dict`).
    """

    batch_size: int
    image_batch_size: int

    def batch_for(self, is_image: bool) -> int:
        """Batch size used for a dataset of this kind."""
        return self.image_batch_size if is_image else self.batch_size

    def replace(self: C, **changes: Any) -> C:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def _normalise(self) -> None:
        # JSON round trips give lists; keep tuples so configs stay hashable.
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if f.name == "conv_layers":
                object.__setattr__(self, f.name, tuple(tuple(x) for x in v))
            elif f.name.endswith("_hidden"):
                object.__setattr__(self, f.name, tuple(v))
        impl = getattr(self, "conv_impl", "auto")
        if impl not in ("auto", "xla", "im2col"):
            raise ValueError(f"conv_impl must be 'auto', 'xla' or 'im2col', got {impl!r}")
        dt = getattr(self, "compute_dtype", "float32")
        if dt not in ("float32", "bfloat16"):
            raise ValueError(f"compute_dtype must be 'float32' or 'bfloat16', got {dt!r}")
        if getattr(self, "steps_per_call", 1) < 1:
            raise ValueError("steps_per_call must be >= 1")
        d = getattr(self, "discount", 0.5)
        if not 0.0 < d < 1.0:
            raise ValueError(f"discount must be in (0, 1), got {d}")


#: What the ``small`` preset of every method shares (batching, torso, length, precision); each
#: agent file adds its own network sizes (:func:`make_presets`).
SMALL_COMMON: dict[str, Any] = {
    "batch_size": 256,
    "image_batch_size": 64,
    "conv_layers": SMALL_TORSO,
    "conv_impl": "im2col",
    "steps": 20_000,
    "steps_per_call": 50,
    # f32: bf16 measured faster here too (small state 1.97x, small image 1.11x, under load), but
    # the small preset's recorded results and calibrated tests were measured in f32; pass
    # compute_dtype="bfloat16" to use it (learning check in docs/algorithm.md).
    "compute_dtype": "float32",
    # The small datasets are small: use their whole example pool.
    "num_success_examples": None,
}


def make_presets(cls: type[C], small_networks: dict[str, Any]) -> dict[str, C]:
    """The named presets of a method's config class.

    ``paper``: the class defaults (the paper's hyper-parameters, docs/algorithm.md "Presets";
    they run unchanged on a GPU). ``small``: :data:`SMALL_COMMON` plus the method's
    ``small_networks`` sizes; it learns FetchReach-sized problems in minutes on 2 CPU cores
    (~10x cheaper per step). ``paper_im2col``: the paper's networks with the faster
    (mathematically identical) conv implementation.
    """
    return {
        "paper": cls(),
        "small": cls(**SMALL_COMMON, **small_networks),
        "paper_im2col": cls(conv_impl="im2col"),
    }


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-able dict of a config (``type(cfg)(**d)`` rebuilds it)."""
    return dataclasses.asdict(cfg)


# ================================================================================ agents
@dataclass(frozen=True)
class DataSpec:
    """What an agent must know about its inputs to build networks."""

    obs_shape: tuple[int, ...]
    action_dim: int
    is_image: bool
    num_examples: int

    @classmethod
    def from_data(cls, data: DeviceData) -> DataSpec:
        return cls(
            obs_shape=tuple(int(x) for x in data.obs.shape[1:]),
            action_dim=int(data.actions.shape[1]),
            is_image=data.obs.dtype == jax.numpy.uint8,
            num_examples=int(data.examples.shape[0]),
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DataSpec:
        return cls(
            tuple(d["obs_shape"]), int(d["action_dim"]), bool(d["is_image"]), int(d["num_examples"])
        )


class TrainState(flax.struct.PyTreeNode):
    """Everything that changes during training (checkpointed as a whole).

    ``params`` and ``opt_state`` are dicts keyed by network name (e.g. ``"critic"``,
    ``"actor"``; a TD3 agent can add ``"target_critic"`` without an optimiser entry).
    """

    step: jax.Array  # int32 scalar: gradient steps done
    rng: jax.Array  # base PRNG key (raw uint32[2]); per-step keys are fold_in(rng, step)
    params: dict[str, Any]
    opt_state: dict[str, Any]


class AgentBase:
    """Base class of agents: holds the config and data spec; subclasses add the networks.

    Each registered subclass sets ``name`` (the method name: the one place it is written),
    ``config_class`` and ``presets`` (defined next to it in its agent file).
    """

    name: ClassVar[str] = "base"
    config_class: ClassVar[type[Any]]
    presets: ClassVar[dict[str, Any]]
    needs_success: ClassVar[bool] = False

    def __init__(self, config: Any, spec: DataSpec) -> None:
        self.config = config
        self.spec = spec

    def init(self, key: jax.Array) -> TrainState:  # pragma: no cover - interface
        raise NotImplementedError

    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:  # pragma: no cover
        raise NotImplementedError

    def act(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:  # pragma: no cover
        raise NotImplementedError

    def score(
        self, params: dict[str, Any], obs: jax.Array, action: jax.Array, example: jax.Array
    ) -> jax.Array:
        raise NotImplementedError(f"agent {self.name!r} has no critic score")

    @classmethod
    def training_episodes(cls, split: Any) -> np.ndarray | None:
        """Which episodes of the train split the agent trains on (a boolean mask; ``None``:
        all). Only an agent that ``needs_success`` may read the split's oracle flags here."""
        return None

    def prepare(self, state: TrainState, data: DeviceData) -> TrainState:
        """Hook run once after ``init``/restore with the training data (default: no-op)."""
        return state

    # Agents are static arguments of jit: identity is (class, config, spec).
    def __hash__(self) -> int:
        return hash((type(self), self.config, self.spec))

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and (self.config, self.spec) == (other.config, other.spec)  # type: ignore[attr-defined]


def dummy_obs(spec: DataSpec, channels_factor: int = 1) -> jax.Array:
    """A ``(1, *obs_shape)`` zero observation for ``init`` (last axis scaled by ``channels_factor``,
    e.g. 2 for an (s, g) concatenation)."""
    dtype = jnp.uint8 if spec.is_image else jnp.float32
    shape = (*spec.obs_shape[:-1], spec.obs_shape[-1] * channels_factor)
    return jnp.zeros((1, *shape), dtype)


def dummy_action(spec: DataSpec) -> jax.Array:
    """A ``(1, action_dim)`` zero action for ``init``."""
    return jnp.zeros((1, spec.action_dim), jnp.float32)


def adam_step(
    opt: optax.GradientTransformation, grads: Any, opt_state: Any, params: Any
) -> tuple[Any, Any]:
    """Apply one optimiser update; returns ``(new_params, new_opt_state)``."""
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def soft_update(target: Any, online: Any, tau: float) -> Any:
    """Polyak averaging ``target <- (1 - tau) target + tau online``."""
    return jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


@partial(jax.jit, static_argnums=(0, 3), donate_argnums=(1,))
def run_steps(
    agent: AgentBase, state: TrainState, data: DeviceData, n: int
) -> tuple[TrainState, dict[str, jax.Array]]:
    """``n`` gradient steps in one jitted call (``lax.scan``); metrics stacked per step.

    ``data`` is an argument, not a closure constant, so the dataset is not baked into the
    program; ``state`` is donated so parameters are updated in place.
    """

    def body(s: TrainState, _: None) -> tuple[TrainState, dict[str, jax.Array]]:
        return agent.update(s, data)

    return jax.lax.scan(body, state, None, length=n)


# ================================================================================ device data
@flax.struct.dataclass
class DeviceData:
    """A split (plus success examples) as device arrays.

    ``obs`` is float32 states ``(N_obs, d)`` or uint8 images ``(N_obs, H, W, C)``; ``examples``
    has the same trailing shape.
    """

    obs: jax.Array
    actions: jax.Array  # (N_act, a) float32
    lengths: jax.Array  # (E,) int32, actions per episode
    obs_starts: jax.Array  # (E,) int32
    act_starts: jax.Array  # (E,) int32
    examples: jax.Array  # (N_ex, ...) success examples
    # (N_obs,) bool ORACLE success flags: only uploaded for td3bc_oracle (``with_success``); every
    # other method trains on data where this is None, so it cannot read them.
    success: jax.Array | None = None
    # Memory-mapped frames that stay on the host (see :func:`device_data`): ``obs`` is then a
    # ``(0, H, W, C)`` placeholder and each batch's frames are read from the map. A key of
    # ``_HOST_FRAMES``, static under jit (part of the tree structure).
    host_frames: int | None = flax.struct.field(pytree_node=False, default=None)

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])


#: Memory-mapped frame arrays of :class:`DeviceData` that stay on the host, by key.
_HOST_FRAMES: dict[int, np.ndarray] = {}


def _gather_host_frames(key: int, rows: np.ndarray) -> np.ndarray:
    frames = _HOST_FRAMES[key]
    out = np.asarray(frames[np.asarray(rows, dtype=np.int64)])
    # Drop this process's mapped pages again: a random batch touches pages all over the file,
    # and without this the mapped pages count in RSS until the whole cache (19.6 GB for a
    # 1x image set) is resident. They stay in the page cache, so the next read is cheap.
    handle = getattr(frames, "_mmap", None)
    if handle is not None and hasattr(mmap, "MADV_DONTNEED"):
        with contextlib.suppress(OSError, ValueError):
            handle.madvise(mmap.MADV_DONTNEED)
    return out


def take_obs(data: DeviceData, rows: jax.Array) -> jax.Array:
    """``data.obs[rows]``, read from the host map when the frames stay on the host."""
    if data.host_frames is None:
        return data.obs[rows]
    frames = _HOST_FRAMES[data.host_frames]
    shape = jax.ShapeDtypeStruct((*rows.shape, *frames.shape[1:]), frames.dtype)
    return jax.pure_callback(
        partial(_gather_host_frames, data.host_frames), shape, rows, vmap_method="sequential"
    )


def device_data(
    split: Any,
    examples: Any,
    *,
    use_images: bool,
    with_success: bool = False,
    normalizer: Callable[[np.ndarray], np.ndarray] | None = None,
) -> DeviceData:
    """Upload a ``laeo_data`` ``Split`` and ``SuccessExamples`` (images if ``use_images``).

    ``with_success`` also uploads the split's oracle ``success`` flags; only the oracle-reward
    baseline asks for them (``split.success`` is not touched otherwise). ``normalizer`` (state
    observations only) standardises the observations and the success examples once, on the
    host, so every batch state, hindsight future and example the networks see is standardised.
    """
    lengths = np.asarray(split.lengths)
    if lengths.min(initial=1) < 1:
        raise ValueError("every episode needs at least one action for hindsight sampling")
    host_frames = None
    if use_images:
        if split.images is None or examples.images is None:
            raise ValueError("image training needs images in the split and in the success examples")
        if isinstance(split.images, np.memmap) and split.images.dtype == np.uint8:
            # A memory-mapped split (``load(..., lazy="mmap")``, or "auto" when the frames
            # do not fit in memory) stays mapped: each batch's frames are read from the map.
            host_frames = id(split.images)
            _HOST_FRAMES[host_frames] = split.images
            obs = np.zeros((0, *split.images.shape[1:]), np.uint8)
        else:
            obs = np.asarray(split.images, dtype=np.uint8)
        ex = np.asarray(examples.images, dtype=np.uint8)
    else:
        obs = np.asarray(split.observations, dtype=np.float32)
        ex = np.asarray(examples.observations, dtype=np.float32)
        if normalizer is not None:
            obs, ex = normalizer(obs), normalizer(ex)
    if len(ex) == 0:
        raise ValueError("no success examples")
    if not np.all(np.isfinite(np.asarray(split.actions))):
        raise ValueError("dataset actions contain NaN/inf")
    success = None
    if with_success:
        if split.success is None:
            raise ValueError("the oracle-reward baseline needs the split's success flags")
        success = jnp.asarray(np.asarray(split.success, dtype=bool))
    return DeviceData(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(split.actions, dtype=jnp.float32),
        lengths=jnp.asarray(lengths, dtype=jnp.int32),
        obs_starts=jnp.asarray(split.obs_starts, dtype=jnp.int32),
        act_starts=jnp.asarray(split.act_starts, dtype=jnp.int32),
        examples=jnp.asarray(ex),
        success=success,
        host_frames=host_frames,
    )


def sample_episodes(key: jax.Array, lengths: jax.Array, batch: int, distinct: bool) -> jax.Array:
    """``batch`` episode indices drawn with probability proportional to length.

    With ``distinct`` (and enough episodes) they are drawn without replacement (Gumbel top-k),
    so in-batch negatives come from other episodes. Otherwise with replacement, which makes the
    start index exactly uniform over transitions.
    """
    logits = jnp.log(lengths.astype(jnp.float32))
    if distinct and lengths.shape[0] >= batch:
        g = jax.random.gumbel(key, lengths.shape)
        return jax.lax.top_k(logits + g, batch)[1]
    # Inverse CDF over the cumulative lengths: O(B log E). (jax.random.categorical would draw a
    # Gumbel per (row, episode), B x E numbers per step.)
    cum = jnp.cumsum(lengths)
    u = jax.random.randint(key, (batch,), 0, cum[-1])  # a uniform transition index
    return jnp.searchsorted(cum, u, side="right").astype(jnp.int32)


def sample_offsets(key: jax.Array, horizon: jax.Array, discount: float) -> jax.Array:
    """Future offsets ``k`` in ``{1..horizon}``, truncated geometric (see module doc)."""
    u = jax.random.uniform(key, horizon.shape, minval=0.0, maxval=1.0)
    tail = 1.0 - discount ** horizon.astype(jnp.float32)  # 1 - g^M
    # Smallest k with F(k) >= u: k = ceil(log(1 - u (1 - g^M)) / log g).
    k = jnp.ceil(jnp.log1p(-u * tail) / np.log(discount))
    return jnp.clip(k.astype(jnp.int32), 1, horizon)


class Batch(flax.struct.PyTreeNode):
    """One hindsight minibatch."""

    obs: jax.Array  # (B, ...) state at t
    actions: jax.Array  # (B, a) action at t
    future: jax.Array  # (B, ...) observation at t + k
    episode: jax.Array  # (B,) episode index (for tests/diagnostics)
    offset: jax.Array  # (B,) k
    # (B, ...) observation at t + 1 (the TD critic's one-step positive); None unless asked for.
    next_obs: jax.Array | None = None


def sample_batch(
    key: jax.Array,
    data: DeviceData,
    batch: int,
    discount: float,
    distinct: bool = True,
    with_next: bool = False,
) -> Batch:
    """Draw a hindsight batch (jittable; ``batch``, ``discount``, ``distinct``, ``with_next``
    static). ``with_next`` also gathers each row's next observation (``Batch.next_obs``)."""
    k_ep, k_t, k_f = jax.random.split(key, 3)
    ep = sample_episodes(k_ep, data.lengths, batch, distinct)
    length = data.lengths[ep]
    t = jax.random.randint(k_t, (batch,), 0, length)  # per-row upper bound
    k = sample_offsets(k_f, length - t, discount)
    obs_i = data.obs_starts[ep] + t
    return Batch(
        obs=take_obs(data, obs_i),
        actions=data.actions[data.act_starts[ep] + t],
        future=take_obs(data, obs_i + k),
        episode=ep,
        offset=k,
        next_obs=take_obs(data, obs_i + 1) if with_next else None,
    )


def truncated_geometric_pmf(horizon: int, discount: float) -> np.ndarray:
    """Reference pmf of ``k = 1..horizon`` (numpy; for tests and docs)."""
    k = np.arange(1, horizon + 1)
    w = discount ** (k - 1)
    return w / w.sum()


class Transitions(flax.struct.PyTreeNode):
    """One minibatch of one-step transitions (s, a, s') for TD learning and BC."""

    obs: jax.Array  # (B, ...) s_t
    actions: jax.Array  # (B, a) a_t
    next_obs: jax.Array  # (B, ...) s_{t+1} of the same episode
    next_success: jax.Array | None  # (B,) bool oracle flag of s_{t+1}; None unless uploaded


def sample_transitions(key: jax.Array, data: DeviceData, batch: int) -> Transitions:
    """``batch`` transitions drawn uniformly (with replacement) over all of the split's actions.

    ``s'`` is the next observation of the same episode, so the last step of an episode pairs with
    its final observation (episodes end only by time limit: no terminal cut is needed).
    """
    k_ep, k_t = jax.random.split(key)
    ep = sample_episodes(k_ep, data.lengths, batch, distinct=False)  # uniform over transitions
    t = jax.random.randint(k_t, (batch,), 0, data.lengths[ep])
    obs_i = data.obs_starts[ep] + t
    return Transitions(
        obs=take_obs(data, obs_i),
        actions=data.actions[data.act_starts[ep] + t],
        next_obs=take_obs(data, obs_i + 1),
        next_success=None if data.success is None else data.success[obs_i + 1],
    )
