"""Goal-conditioned contrastive RL (Eysenbach et al. 2022) as the paper's GCRL baseline.

Critic, sampler and optimiser are LAEO's (:class:`~laeo_algo.agents.laeo.LAEOAgent`): twin
f(s, a, g) = phi(s, a) . psi(g) trained by binary NCE on hindsight futures. The actor differs:
it is conditioned on (s, g), g = the hindsight future of the same batch row (concatenated on the
last axis: features for states, channels for images), with per-row loss

    lambda * (-log pi(a_data | s, g)) + (1 - lambda) * (-min_h f_h(s, a~pi(.|s, g), g)).

At test time the policy averages over the N success examples (the paper's
E_{s*}[pi(a | s, s*)]), see :attr:`GCRLConfig.goal_average`:
``"policy"`` = ``mean_k tanh(mu(s, s*_k))``; ``"pre_tanh"`` = ``tanh(mean_k mu(s, s*_k))``.
The examples are stored in ``params["goals"]`` (not trained; filled by :meth:`prepare`), so a
checkpoint is self-contained.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import jax
import jax.numpy as jnp

from laeo_algo.agents.base import TrainState, dummy_obs, make_presets
from laeo_algo.agents.laeo import (
    SMALL_NETWORKS,
    LAEOAgent,
    LAEOConfig,
    q_values,
    regularised_actor_loss,
)
from laeo_algo.sampling import Batch, DeviceData

GoalAverage = Literal["policy", "pre_tanh"]


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class GCRLConfig(LAEOConfig):
    """Goal-conditioned contrastive RL (Eysenbach et al. 2022) as the paper's baseline.

    The same critic, sampler, optimiser and BC regulariser as LAEO; the actor is conditioned on
    (s, g) with hindsight goals g (the sampled future state), so ``actor_variant`` is unused. At
    test time the action averages the goal-conditioned policy over the success examples:

    * ``"policy"`` (default): ``mean_k tanh(mu(s, s*_k))``, the mean of the deterministic
      actions of ``pi(.|s, s*_k)`` over all N examples (the paper's E_{s*}[pi(a|s, s*)] reduced
      to one action);
    * ``"pre_tanh"``: ``tanh(mean_k mu(s, s*_k))``, the mode of the tanh-Gaussian whose pre-tanh
      mean is the average of the per-example means.
    """

    goal_average: GoalAverage = "policy"
    # The reference's ``random_goals`` (contrastive_rl; docs/online.md): 0.0 (default) trains the actor
    # on each row's hindsight goal only; 0.5 computes the actor loss twice, once with the
    # hindsight goals and once with the batch's goals rolled by one row
    # (``jnp.roll(goal, 1, axis=0)``: another episode's future), the BC actions repeated; 1.0
    # uses the rolled goals only.
    random_goals: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.goal_average not in ("policy", "pre_tanh"):
            raise ValueError(
                f"goal_average must be 'policy' or 'pre_tanh', got {self.goal_average!r}"
            )
        if self.random_goals not in (0.0, 0.5, 1.0):
            raise ValueError(f"random_goals must be 0.0, 0.5 or 1.0, got {self.random_goals!r}")


#: GCRL's named presets: LAEO's network sizes (see :func:`make_presets`).
PRESETS: dict[str, GCRLConfig] = make_presets(GCRLConfig, SMALL_NETWORKS)


# ----------------------------------------------------------------------------- agent


class GCRLAgent(LAEOAgent):
    """Contrastive RL with an (s, g)-conditioned actor; acts by averaging over examples."""

    name: ClassVar[str] = "gcrl"
    config_class: ClassVar[type[GCRLConfig]] = GCRLConfig
    presets: ClassVar[dict[str, GCRLConfig]] = PRESETS
    config: GCRLConfig

    def init(self, key: jax.Array) -> TrainState:
        state = super().init(key)
        # Re-initialise the actor for the concatenated (s, g) input.
        actor = self.actor.init(jax.random.fold_in(key, 1), dummy_obs(self.spec, 2))
        goals = jnp.zeros(
            (self.spec.num_examples, *self.spec.obs_shape), dummy_obs(self.spec).dtype
        )
        return state.replace(
            params={**state.params, "actor": actor, "goals": goals},
            opt_state={**state.opt_state, "actor": self.actor_opt.init(actor)},
        )

    def prepare(self, state: TrainState, data: DeviceData) -> TrainState:
        """Store the success examples the test-time average runs over."""
        # A copy: the training state is donated, the data must stay valid.
        return state.replace(params={**state.params, "goals": jnp.copy(data.examples)})

    def actor_loss(
        self,
        actor_params: Any,
        critic_params: Any,
        batch: Batch,
        examples: jax.Array,
        key: jax.Array,
        h_obs: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """lambda * NLL(a_data | s, g) + (1 - lambda) * (-q(s, a~pi(.|s, g), g)), g = future.

        ``examples`` is unused: training goals are hindsight futures. The critic enters only
        through ``stop_gradient``.
        """
        del examples
        cfg = self.config
        critic_params = jax.lax.stop_gradient(critic_params)
        if h_obs is None:
            h_obs = self.encode(critic_params, batch.obs)
        h_obs = jax.lax.stop_gradient(h_obs)
        if cfg.random_goals:
            return self._random_goal_actor_loss(actor_params, critic_params, batch, key, h_obs)
        dist = self.actor.apply(actor_params, jnp.concatenate([batch.obs, batch.future], -1))
        nll = -dist.log_prob(batch.actions, cfg.log_prob_clip)
        a_pi = dist.sample(key)
        h_goal = jax.lax.stop_gradient(self.encode(critic_params, batch.future))
        b = batch.actions.shape[0]
        q = q_values(self.critic, critic_params, h_obs, a_pi, h_goal, "jensen", jnp.arange(b))
        return regularised_actor_loss(cfg.bc_coef, nll, q, dist.std)

    def actor_rows(
        self, batch: Batch, h_obs: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """``(obs, goal, actions, h_obs)`` rows of the actor loss under ``random_goals``: the
        batch with its hindsight goals (0.0), with the goals rolled by one row (1.0), or both
        stacked with the states and BC actions repeated (0.5)."""
        obs, goal, actions = batch.obs, batch.future, batch.actions
        if not self.config.random_goals:
            return obs, goal, actions, h_obs
        rolled = jnp.roll(goal, 1, axis=0)
        if self.config.random_goals == 1.0:
            return obs, rolled, actions, h_obs
        return (
            jnp.concatenate([obs, obs]),
            jnp.concatenate([goal, rolled]),
            jnp.concatenate([actions, actions]),
            jnp.concatenate([h_obs, h_obs]),
        )

    def _random_goal_actor_loss(
        self,
        actor_params: Any,
        critic_params: Any,
        batch: Batch,
        key: jax.Array,
        h_obs: jax.Array,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """The actor loss with the reference's ``random_goals`` 0.5 (hindsight goals and the
        goals rolled by one row, rows stacked, BC actions repeated) or 1.0 (rolled goals only).
        ``critic_params`` and ``h_obs`` arrive stopped."""
        cfg = self.config
        obs, goal, actions, h_obs = self.actor_rows(batch, h_obs)
        dist = self.actor.apply(actor_params, jnp.concatenate([obs, goal], -1))
        nll = -dist.log_prob(actions, cfg.log_prob_clip)
        a_pi = dist.sample(key)
        h_goal = jax.lax.stop_gradient(self.encode(critic_params, goal))
        rows = jnp.arange(actions.shape[0])
        q = q_values(self.critic, critic_params, h_obs, a_pi, h_goal, "jensen", rows)
        return regularised_actor_loss(cfg.bc_coef, nll, q, dist.std)

    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        # LAEO's step over the trainable networks; the stored goals ride along untouched.
        goals = state.params["goals"]
        trainable = {k: v for k, v in state.params.items() if k != "goals"}
        new, metrics = super().update(state.replace(params=trainable), data)
        return new.replace(params={**new.params, "goals": goals}), metrics

    def act_with_goals(self, params: dict[str, Any], obs: jax.Array, goals: jax.Array) -> jax.Array:
        """``(B, a)`` averaged deterministic action of ``obs (B, ...)`` over ``goals (N, ...)``."""
        b, n = obs.shape[0], goals.shape[0]
        o = jnp.broadcast_to(obs[:, None], (b, n, *obs.shape[1:]))
        g = jnp.broadcast_to(goals[None].astype(obs.dtype), (b, n, *goals.shape[1:]))
        mean = self.actor.apply(params["actor"], jnp.concatenate([o, g], -1)).mean  # (B, N, a)
        if self.config.goal_average == "pre_tanh":
            return jnp.tanh(jnp.mean(mean, axis=1))
        return jnp.mean(jnp.tanh(mean), axis=1)

    def act(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        return self.act_with_goals(params, obs, params["goals"])
