"""TD3+BC (Fujimoto & Gu 2021): the offline RL core of the reward-learning baselines.

One update step on uniformly drawn transitions (s, a, s'):

* TD target ``y = r + gamma * min_h Q'_h(s', clip(pi'(s') + eps, -1, 1))`` with target networks
  ``Q'``, ``pi'`` and smoothing noise ``eps = clip(N(0, policy_noise^2), -noise_clip,
  noise_clip)``. There is no terminal cut: these datasets never terminate (success does not end
  an episode) and time-limit ends are bootstrapped through, as TD3+BC does for timeouts.
* Critic loss ``sum_h mean_B (Q_h(s, a) - y)^2`` (twin LayerNorm-MLP critics).
* Every ``policy_delay`` steps: actor loss ``-(alpha / mean|Q_1|) mean Q_1(s, pi(s)) +
  mean (pi(s) - a)^2`` at the just-updated critic, then Polyak updates of both targets.

The reward ``r`` is a hook: :class:`TD3BCOracleAgent` uses the dataset's oracle success flag of
``s'`` (an upper bound that example-based methods cannot use); ORIL/PURL
(:mod:`laeo_algo.agents.reward`) use a learned classifier trained in the same step.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import AgentBase, DataSpec, TrainState
from laeo_algo.agents.common import adam_step, dummy_action, dummy_obs, soft_update
from laeo_algo.config import TD3BCConfig
from laeo_algo.networks import DeterministicActor, QCritic
from laeo_algo.sampler import DeviceData, Transitions, sample_transitions


class TD3BCAgent(AgentBase):
    """TD3+BC with an abstract reward (subclasses implement :meth:`reward`)."""

    name: ClassVar[str] = "td3bc"
    config: TD3BCConfig

    def __init__(self, config: TD3BCConfig, spec: DataSpec) -> None:
        super().__init__(config, spec)
        conv = config.conv_layers if spec.is_image else None
        self.critic = QCritic(
            hidden=config.critic_hidden,
            num_critics=config.num_critics,
            layer_norm=config.layer_norm,
            conv_layers=conv,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.actor = DeterministicActor(
            hidden=config.actor_hidden,
            action_dim=spec.action_dim,
            conv_layers=conv,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.critic_opt = optax.adam(config.critic_lr, eps=config.adam_eps)
        self.actor_opt = optax.adam(config.actor_lr, eps=config.adam_eps)
        self.batch_size = config.batch_for(spec.is_image)

    # ----------------------------------------------------------------------------- reward hooks
    def init_reward(self, key: jax.Array) -> tuple[dict[str, Any], dict[str, Any]]:
        """Extra ``(params, opt_state)`` entries of the reward model (none by default)."""
        return {}, {}

    def reward(self, params: dict[str, Any], batch: Transitions) -> jax.Array:
        """``(B,)`` reward of each transition used in the TD target."""
        raise NotImplementedError

    def reward_update(
        self,
        params: dict[str, Any],
        opt_state: dict[str, Any],
        batch: Transitions,
        data: DeviceData,
        key: jax.Array,
    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, jax.Array]]:
        """One step of the reward model: updated ``(params, opt_state)`` entries and metrics."""
        return {}, {}, {}

    # ----------------------------------------------------------------------------- init
    def init(self, key: jax.Array) -> TrainState:
        k_c, k_a, k_r, k_rng = jax.random.split(key, 4)
        obs, act = dummy_obs(self.spec), dummy_action(self.spec)
        critic = self.critic.init(k_c, obs, act)
        actor = self.actor.init(k_a, obs)
        r_params, r_opt = self.init_reward(k_r)
        # Targets start equal to the online nets but as separate buffers (the state is donated).
        copy = jax.tree_util.tree_map(jnp.copy, (critic, actor))
        params = {
            "critic": critic,
            "actor": actor,
            "target_critic": copy[0],
            "target_actor": copy[1],
            **r_params,
        }
        opt_state = {
            "critic": self.critic_opt.init(critic),
            "actor": self.actor_opt.init(actor),
            **r_opt,
        }
        return TrainState(
            step=jnp.zeros((), jnp.int32), rng=k_rng, params=params, opt_state=opt_state
        )

    # ----------------------------------------------------------------------------- losses
    def td_target(
        self, params: dict[str, Any], batch: Transitions, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """``(y, r)``: the stop-gradient TD target and the reward it used, both ``(B,)``."""
        cfg = self.config
        r = jax.lax.stop_gradient(self.reward(params, batch))
        a_next = self.actor.apply(params["target_actor"], batch.next_obs)
        noise = jnp.clip(
            cfg.policy_noise * jax.random.normal(key, a_next.shape), -cfg.noise_clip, cfg.noise_clip
        )
        a_next = jnp.clip(a_next + noise, -1.0, 1.0)
        q_next = jnp.min(self.critic.apply(params["target_critic"], batch.next_obs, a_next), 0)
        return jax.lax.stop_gradient(r + cfg.discount * q_next), r

    def critic_loss(
        self, critic_params: Any, batch: Transitions, target: jax.Array
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Sum over heads of the mean squared TD error."""
        q = self.critic.apply(critic_params, batch.obs, batch.actions)  # (H, B)
        loss = jnp.sum(jnp.mean((q - target) ** 2, axis=-1))
        return loss, {"critic_loss": loss, "q": jnp.mean(q)}

    def actor_loss(
        self, actor_params: Any, critic_params: Any, batch: Transitions
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """TD3+BC actor loss; the critic enters through ``stop_gradient`` only."""
        pi = self.actor.apply(actor_params, batch.obs)
        q = self.critic.apply(jax.lax.stop_gradient(critic_params), batch.obs, pi)[0]
        # lambda = alpha / mean|Q| (TD3+BC's normalisation; floored so Q ~ 0 cannot blow it up).
        lmbda = jax.lax.stop_gradient(self.config.alpha / jnp.maximum(jnp.mean(jnp.abs(q)), 1e-6))
        bc = jnp.mean((pi - batch.actions) ** 2)
        loss = -lmbda * jnp.mean(q) + bc
        return loss, {"actor_loss": loss, "bc_mse": bc}

    # ----------------------------------------------------------------------------- update
    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        cfg = self.config
        key = jax.random.fold_in(state.rng, state.step)
        k_batch, k_noise, k_reward = jax.random.split(key, 3)
        batch = sample_transitions(k_batch, data, self.batch_size)
        p, o = state.params, state.opt_state

        # Reward and target from the pre-update parameters; the reward model trains in the
        # same step on its own loss.
        target, r = self.td_target(p, batch, k_noise)
        r_params, r_opt, r_metrics = self.reward_update(p, o, batch, data, k_reward)
        c_grads, c_metrics = jax.grad(self.critic_loss, has_aux=True)(p["critic"], batch, target)
        critic, c_opt = adam_step(self.critic_opt, c_grads, o["critic"], p["critic"])

        def delayed(args: tuple[Any, ...]) -> tuple[Any, ...]:
            actor, a_opt, t_critic, t_actor = args
            a_grads, a_metrics = jax.grad(self.actor_loss, has_aux=True)(actor, critic, batch)
            actor, a_opt = adam_step(self.actor_opt, a_grads, a_opt, actor)
            t_critic = soft_update(t_critic, critic, cfg.tau)
            t_actor = soft_update(t_actor, actor, cfg.tau)
            return actor, a_opt, t_critic, t_actor, a_metrics

        def skipped(args: tuple[Any, ...]) -> tuple[Any, ...]:
            # Forward pass only, so the logged actor loss is that of every step.
            _, a_metrics = self.actor_loss(args[0], critic, batch)
            return (*args, a_metrics)

        args = (p["actor"], o["actor"], p["target_critic"], p["target_actor"])
        actor, a_opt, t_critic, t_actor, a_metrics = jax.lax.cond(
            state.step % cfg.policy_delay == 0, delayed, skipped, args
        )
        params = {
            **p,
            **r_params,
            "critic": critic,
            "actor": actor,
            "target_critic": t_critic,
            "target_actor": t_actor,
        }
        opt_state = {**o, **r_opt, "critic": c_opt, "actor": a_opt}
        metrics = {**c_metrics, **a_metrics, **r_metrics, "reward": jnp.mean(r)}
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics

    # ----------------------------------------------------------------------------- inference
    def act(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        return self.actor.apply(params["actor"], obs)

    def score(
        self, params: dict[str, Any], obs: jax.Array, action: jax.Array, example: jax.Array
    ) -> jax.Array:
        """min over heads of Q(s, a). The Q-function is not goal-conditioned: ``example`` is
        ignored (so CEM over a TD3+BC critic maximises the reward it was trained on)."""
        del example
        return jnp.min(self.critic.apply(params["critic"], obs, action), axis=0)


class TD3BCOracleAgent(TD3BCAgent):
    """TD3+BC on the ORACLE reward r = success(s'): the dataset's success flag of the next state.

    An UPPER BOUND, not an example-based method: it reads ``Split.success``, information that
    LAEO, ORIL, PURL, GCRL and BC never see (it is the only agent with ``needs_success``). This is
    what the reference code's "ORIL/PURL" effectively trained (docs/algorithm.md, "Baselines").
    """

    name: ClassVar[str] = "td3bc_oracle"
    needs_success: ClassVar[bool] = True

    def reward(self, params: dict[str, Any], batch: Transitions) -> jax.Array:
        if batch.next_success is None:
            raise ValueError("td3bc_oracle needs device data built with with_success=True")
        return batch.next_success.astype(jnp.float32)
