"""Behaviour cloning: LAEO's tanh-Gaussian actor (same torso and head) trained on
``-log pi(a_data|s)`` alone, on uniformly drawn dataset transitions."""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import AgentBase, DataSpec, TrainState
from laeo_algo.agents.common import adam_step, dummy_obs
from laeo_algo.config import BCConfig
from laeo_algo.networks import Actor
from laeo_algo.sampler import DeviceData, Transitions, sample_transitions


class BCAgent(AgentBase):
    """Maximum-likelihood BC; evaluation action ``tanh(mean)`` as LAEO's."""

    name: ClassVar[str] = "bc"
    config: BCConfig

    def __init__(self, config: BCConfig, spec: DataSpec) -> None:
        super().__init__(config, spec)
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
