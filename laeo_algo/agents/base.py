"""The agent interface every algorithm (LAEO and the baselines) implements.

An agent is a small object built from ``(config, spec)`` that is hashable/static under ``jit``
and exposes pure functions over a :class:`TrainState` pytree:

* ``init(key) -> TrainState``: fresh parameters and optimiser states;
* ``update(state, data) -> (state, metrics)``: ONE gradient step; it draws its own minibatch
  from the device-resident :class:`~laeo_algo.sampler.DeviceData` with the key
  ``fold_in(state.rng, state.step)`` (so results do not depend on how steps are grouped into
  jitted calls, which makes checkpoint resumption bit-for-bit);
* ``act(params, obs) -> actions``: deterministic evaluation actions for a batch;
* ``score(params, obs, action, example) -> scores`` (optional): the critic used for ranking;
* ``prepare(state, data) -> state`` (optional): store non-trained data in the state after init
  (e.g. GCRL's success examples for its test-time average);
* ``needs_success`` (class flag): whether the device data must carry the ORACLE success flags
  (only the ``td3bc_oracle`` upper bound sets it; every other agent trains without them).

The generic loop in :mod:`laeo_algo.train` scans ``update`` over several steps per jitted call,
shows progress, evaluates, checkpoints and stops on non-finite losses; it knows nothing else
about the agent. A baseline is a sibling module that subclasses :class:`AgentBase` and is listed
in :data:`laeo_algo.agents.AGENTS`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import flax.struct
import jax

from laeo_algo.sampler import DeviceData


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
    """Base class of agents: holds the config and data spec; subclasses add the networks."""

    name: ClassVar[str] = "base"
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

    def prepare(self, state: TrainState, data: DeviceData) -> TrainState:
        """Hook run once after ``init``/restore with the training data (default: no-op)."""
        return state

    # Agents are static arguments of jit: identity is (class, config, spec).
    def __hash__(self) -> int:
        return hash((type(self), self.config, self.spec))

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and (self.config, self.spec) == (other.config, other.spec)  # type: ignore[attr-defined]
