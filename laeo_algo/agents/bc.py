"""Behaviour cloning: LAEO's tanh-Gaussian actor (same torso and head) trained on
``-log pi(a_data|s)`` alone, on uniformly drawn dataset transitions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optax

from laeo_algo.agents.base import (
    AgentBase,
    ConfigMixin,
    DataSpec,
    TrainState,
    adam_step,
    dummy_obs,
    make_presets,
)
from laeo_algo.dtype_choice import ComputeDtypeSetting
from laeo_algo.networks import NATURE_TORSO, Actor, ConvImpl, ConvLayers
from laeo_algo.sampling import DeviceData, Transitions, sample_transitions


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class BCConfig(ConfigMixin):
    """Behaviour cloning: LAEO's tanh-Gaussian actor trained on -log pi(a_data|s) alone."""

    actor_hidden: tuple[int, ...] = (1024, 1024)
    min_std: float = 0.1
    log_prob_clip: float = 0.999
    actor_lr: float = 3e-4
    adam_eps: float = 1e-7
    batch_size: int = 1024
    image_batch_size: int = 256
    conv_layers: ConvLayers = NATURE_TORSO
    conv_impl: ConvImpl = "auto"
    compute_dtype: ComputeDtypeSetting = "auto"  # as LAEOConfig.compute_dtype
    steps: int = 500_000
    steps_per_call: int = 10
    num_success_examples: int | None = None  # examples are not used; kept for a uniform fit()
    normalize_obs: bool = True  # as LAEOConfig.normalize_obs

    def __post_init__(self) -> None:
        self._normalise()


#: BC's named presets (see :func:`make_presets`).
PRESETS: dict[str, BCConfig] = make_presets(BCConfig, {"actor_hidden": (256, 256)})


# ----------------------------------------------------------------------------- agent


class BCAgent(AgentBase):
    """Maximum-likelihood BC; evaluation action ``tanh(mean)`` as LAEO's."""

    name: ClassVar[str] = "bc"
    config_class: ClassVar[type[BCConfig]] = BCConfig
    presets: ClassVar[dict[str, BCConfig]] = PRESETS
    config: BCConfig

    def __init__(self, config: BCConfig, spec: DataSpec) -> None:
        super().__init__(config, spec)
        config = self.config  # compute_dtype resolved
        self.actor = Actor(
            hidden=config.actor_hidden,
            action_dim=spec.action_dim,
            min_std=config.min_std,
            conv_layers=config.conv_layers if spec.is_image else None,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.actor_opt = optax.adam(config.actor_lr, eps=config.adam_eps)
        self.batch_size = config.batch_for(spec.is_image)

    def init(self, key: jax.Array) -> TrainState:
        k_a, k_rng = jax.random.split(key)
        actor = self.actor.init(k_a, dummy_obs(self.spec))
        return TrainState(
            step=jnp.zeros((), jnp.int32),
            rng=k_rng,
            params={"actor": actor},
            opt_state={"actor": self.actor_opt.init(actor)},
        )

    def loss(self, actor_params: Any, batch: Transitions) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Mean negative log-likelihood of the dataset actions."""
        dist = self.actor.apply(actor_params, batch.obs)
        nll = jnp.mean(-dist.log_prob(batch.actions, self.config.log_prob_clip))
        return nll, {"actor_loss": nll, "pi_std": jnp.mean(dist.std)}

    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        key = jax.random.fold_in(state.rng, state.step)
        batch = sample_transitions(key, data, self.batch_size)
        p, o = state.params["actor"], state.opt_state["actor"]
        grads, metrics = jax.grad(self.loss, has_aux=True)(p, batch)
        actor, opt = adam_step(self.actor_opt, grads, o, p)
        new = state.replace(step=state.step + 1, params={"actor": actor}, opt_state={"actor": opt})
        return new, metrics

    def act(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        return self.actor.apply(params["actor"], obs).mode()


class BCSuccessAgent(BCAgent):
    """BC on the succeeding episodes of the train split only ("filtered BC").

    A reference, not an example-based method: which episodes succeed is read from the
    dataset's ORACLE success flags (``needs_success``), which no example-based method sees.
    It shows what a policy extracted from the data's good episodes reaches.
    """

    name: ClassVar[str] = "bc_success"
    needs_success: ClassVar[bool] = True

    @classmethod
    def training_episodes(cls, split: Any) -> np.ndarray:
        if split.success is None:
            raise ValueError(
                "bc_success trains on the succeeding episodes: the split needs success flags"
            )
        return split.episode_success()
