"""What every agent is built on: the config base and presets, the agent interface and its
train state, and two optimiser helpers.

An agent file (``laeo_algo/agents/<method>.py``) holds its method whole: the ``Config``
dataclass and its named presets (:func:`make_presets`), the losses, the jitted ``update``, and
``act``. The registry (:mod:`laeo_algo.registry`) maps method names to agent classes.

The agent interface. An agent is a small object built from ``(config, spec)`` that is
hashable/static under ``jit`` and exposes pure functions over a :class:`TrainState` pytree:

* ``init(key) -> TrainState``: fresh parameters and optimiser states;
* ``update(state, data) -> (state, metrics)``: ONE gradient step; it draws its own minibatch
  from the device-resident :class:`~laeo_algo.sampling.DeviceData` with the key
  ``fold_in(state.rng, state.step)`` (so results do not depend on how steps are grouped into
  jitted calls, which makes checkpoint resumption bit-for-bit);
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

The device data and the hindsight sampler (``DeviceData``, ``device_data``, ``sample_batch``,
``sample_transitions``, ... and the hindsight law) live in :mod:`laeo_algo.sampling`. Their old
names here still resolve, with a ``DeprecationWarning``, for one release.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from laeo_algo.dtype_choice import check_setting, resolve_config
from laeo_algo.networks import SMALL_TORSO

if TYPE_CHECKING:
    from laeo_algo.sampling import DeviceData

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
        check_setting(getattr(self, "compute_dtype", "auto"))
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
    # "auto": bf16 where this machine's bf16 matmuls beat f32 at the preset's shapes, else f32
    # (laeo_algo.dtype_choice; resolved when a run starts). bf16 measured 1.97x (small state)
    # and 1.11x (small image) on an AMX CPU, and slower than f32 on others. The small preset's
    # recorded results and calibrated tests were measured in f32 (the test suite forces f32
    # with LAEO_COMPUTE_DTYPE; learning check in docs/algorithm.md).
    "compute_dtype": "auto",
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
        # The networks compute in a concrete dtype: "auto" is resolved here, for this machine
        # and this agent's shapes (a subclass that reads ``config`` before calling this resolves
        # it first with :func:`resolved_config`).
        self.config = resolved_config(config, spec)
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


def resolved_config(config: C, spec: DataSpec) -> C:
    """``config`` with ``compute_dtype="auto"`` resolved for this machine and the batch and
    hidden widths it trains with (:func:`laeo_algo.dtype_choice.resolve_config`); a config
    with a concrete dtype comes back as it is."""
    return resolve_config(config, spec.is_image)  # type: ignore[no-any-return]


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


# ================================================================================ moved names
#: Names that moved to :mod:`laeo_algo.sampling`; importing them from here still works, with a
#: ``DeprecationWarning``, for one release.
_MOVED_TO_SAMPLING = frozenset(
    {
        "DeviceData",
        "device_data",
        "take_obs",
        "sample_episodes",
        "sample_offsets",
        "Batch",
        "sample_batch",
        "truncated_geometric_pmf",
        "Transitions",
        "sample_transitions",
    }
)


def __getattr__(name: str) -> Any:
    if name in _MOVED_TO_SAMPLING:
        warnings.warn(
            f"laeo_algo.agents.base.{name} moved to laeo_algo.sampling.{name}; import it from "
            "there (the old name goes in the next release)",
            DeprecationWarning,
            stacklevel=2,
        )
        import laeo_algo.sampling

        return getattr(laeo_algo.sampling, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
