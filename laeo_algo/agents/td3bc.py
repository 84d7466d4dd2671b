"""TD3+BC (Fujimoto & Gu 2021) with a reward part: the offline RL core of the reward-learning
baselines (docs/algorithm.md, "Baselines").

One update step on uniformly drawn transitions (s, a, s'):

* TD target ``y = r + gamma * min_h Q'_h(s', clip(pi'(s') + eps, -1, 1))`` with target networks
  ``Q'``, ``pi'`` and smoothing noise ``eps = clip(N(0, policy_noise^2), -noise_clip,
  noise_clip)``. There is no terminal cut: these datasets never terminate (success does not end
  an episode) and time-limit ends are bootstrapped through, as TD3+BC does for timeouts.
* Critic loss ``sum_h mean_B (Q_h(s, a) - y)^2`` (twin LayerNorm-MLP critics).
* Every ``policy_delay`` steps: actor loss ``-(alpha / mean|Q_1|) mean Q_1(s, pi(s)) +
  mean (pi(s) - a)^2`` at the just-updated critic, then Polyak updates of both targets.

The reward ``r`` comes from a :class:`RewardModel` part the agent is built with (composition):
:class:`OracleReward` (the dataset's oracle success flag of ``s'``; the ``td3bc_oracle`` upper
bound that example-based methods cannot use, defined here) or :class:`ClassifierReward` (a
success classifier trained in the same step; ORIL and PURL, :mod:`laeo_algo.agents.oril` and
:mod:`laeo_algo.agents.purl`, differ only in its loss).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import (
    AgentBase,
    ConfigMixin,
    DataSpec,
    TrainState,
    adam_step,
    dummy_action,
    dummy_obs,
    make_presets,
    soft_update,
)
from laeo_algo.dtype_choice import ComputeDtypeSetting
from laeo_algo.networks import (
    NATURE_TORSO,
    ConvImpl,
    ConvLayers,
    DeterministicActor,
    QCritic,
    RewardClassifier,
)
from laeo_algo.sampling import DeviceData, Transitions, sample_transitions


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class TD3BCConfig(ConfigMixin):
    """TD3+BC (Fujimoto & Gu 2021), the offline RL core of the reward-learning baselines.

    Used as is by ``td3bc_oracle`` (dataset success flag as reward: an upper bound); ORIL and
    PURL extend it with their reward classifier's fields. Critics are
    twin LayerNorm-MLPs Q(s, a); the actor is a deterministic tanh MLP. Actor loss
    ``-(alpha / mean|Q|) * mean Q(s, pi(s)) + mean (pi(s) - a)^2``; ``alpha`` 0.5 as the reference
    scripts (TD3+BC's own default is 2.5).
    """

    critic_hidden: tuple[int, ...] = (1024, 1024)
    actor_hidden: tuple[int, ...] = (1024, 1024)
    num_critics: int = 2
    layer_norm: bool = True  # LayerNorm after each hidden Dense of the critics
    discount: float = 0.99
    tau: float = 0.005  # Polyak rate of the target networks
    policy_noise: float = 0.2  # std of the target policy smoothing noise
    noise_clip: float = 0.5
    policy_delay: int = 2  # actor and targets update every policy_delay critic steps
    alpha: float = 0.5
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    adam_eps: float = 1e-7
    batch_size: int = 1024
    image_batch_size: int = 256
    conv_layers: ConvLayers = NATURE_TORSO
    conv_impl: ConvImpl = "auto"
    compute_dtype: ComputeDtypeSetting = "auto"  # as LAEOConfig.compute_dtype
    steps: int = 500_000
    steps_per_call: int = 10
    num_success_examples: int | None = 200  # as LAEOConfig (the oracle ignores them)
    normalize_obs: bool = True  # as LAEOConfig.normalize_obs

    def __post_init__(self) -> None:
        self._normalise()
        if self.num_critics < 1 or self.policy_delay < 1:
            raise ValueError("num_critics and policy_delay must be >= 1")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")


#: Network sizes of the ``small`` preset of TD3+BC (and of ORIL and PURL, which add theirs).
SMALL_NETWORKS: dict[str, Any] = {"critic_hidden": (256, 256), "actor_hidden": (256, 256)}
#: The oracle's named presets (see :func:`make_presets`).
PRESETS: dict[str, TD3BCConfig] = make_presets(TD3BCConfig, SMALL_NETWORKS)


# ----------------------------------------------------------------------------- reward parts
Params = dict[str, Any]
Metrics = dict[str, jax.Array]


class RewardModel:
    """The reward part of a :class:`TD3BCAgent`: its own parameters, the reward and a step.

    Its ``params``/``opt_state`` entries live in the agent's :class:`TrainState` dicts next to
    the critic's and actor's (so a checkpoint holds them); every method receives the full dicts.
    """

    #: Whether it reads the oracle success flags (the device data must then carry them).
    needs_success: ClassVar[bool] = False

    def init(self, key: jax.Array) -> tuple[Params, Params]:
        """Extra ``(params, opt_state)`` entries (none by default)."""
        return {}, {}

    def reward(self, params: Params, batch: Transitions) -> jax.Array:  # pragma: no cover
        """``(B,)`` reward of each transition used in the TD target."""
        raise NotImplementedError

    def update(
        self,
        params: Params,
        opt_state: Params,
        batch: Transitions,
        data: DeviceData,
        key: jax.Array,
    ) -> tuple[Params, Params, Metrics]:
        """One training step: updated ``(params, opt_state)`` entries and metrics (none by
        default: a fixed reward)."""
        return {}, {}, {}


class OracleReward(RewardModel):
    """r = success(s'): the dataset's ORACLE success flag of the next state (an upper bound)."""

    needs_success: ClassVar[bool] = True

    def reward(self, params: Params, batch: Transitions) -> jax.Array:
        if batch.next_success is None:
            raise ValueError("td3bc_oracle needs device data built with with_success=True")
        return batch.next_success.astype(jnp.float32)


#: ``(positive logits, negative logits) -> scalar`` loss of a success classifier.
ClassifierLoss = Callable[[jax.Array, jax.Array], jax.Array]


class ClassifierReward(RewardModel):
    """A success classifier D(s) = sigmoid(MLP(s)) trained jointly with TD3+BC.

    Positives are success examples (drawn uniformly with replacement, B per step), negatives the
    batch's next states s' (where the reward is evaluated). It trains in the same update step,
    with its own Adam (lr ``reward_lr``), on ``loss(pos_logits, neg_logits)``; the TD target
    uses its stop-gradient probability ``r = D(s')`` from the pre-update classifier. The oracle
    success flag is never read (the device data of these methods does not carry it).
    """

    def __init__(self, config: Any, spec: DataSpec, loss: ClassifierLoss) -> None:
        self.spec = spec
        self.loss = loss
        self.net = RewardClassifier(
            hidden=config.reward_hidden,
            conv_layers=config.conv_layers if spec.is_image else None,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.opt = optax.adam(config.reward_lr, eps=config.adam_eps)

    def logits(self, params: Params, obs: jax.Array) -> jax.Array:
        """Classifier logits of observations (leading dims kept)."""
        return self.net.apply(params["reward"], obs)

    def init(self, key: jax.Array) -> tuple[Params, Params]:
        p = self.net.init(key, dummy_obs(self.spec))
        return {"reward": p}, {"reward": self.opt.init(p)}

    def reward(self, params: Params, batch: Transitions) -> jax.Array:
        return jax.nn.sigmoid(self.logits(params, batch.next_obs))

    def update(
        self,
        params: Params,
        opt_state: Params,
        batch: Transitions,
        data: DeviceData,
        key: jax.Array,
    ) -> tuple[Params, Params, Metrics]:
        b = batch.next_obs.shape[0]
        positives = data.examples[jax.random.randint(key, (b,), 0, data.examples.shape[0])]

        def loss_fn(rp: Any) -> tuple[jax.Array, Metrics]:
            pos = self.net.apply(rp, positives)
            neg = self.net.apply(rp, batch.next_obs)
            loss = self.loss(pos, neg)
            return loss, {
                "reward_loss": loss,
                "reward_pos": jnp.mean(jax.nn.sigmoid(pos)),
                "reward_neg": jnp.mean(jax.nn.sigmoid(neg)),
            }

        grads, metrics = jax.grad(loss_fn, has_aux=True)(params["reward"])
        rp, ro = adam_step(self.opt, grads, opt_state["reward"], params["reward"])
        return {"reward": rp}, {"reward": ro}, metrics


# ----------------------------------------------------------------------------- agent
class TD3BCAgent(AgentBase):
    """TD3+BC on the reward of its :class:`RewardModel` part (see module doc).

    A method is a TD3BCAgent subclass that names itself and picks its config class and reward
    part (:class:`TD3BCOracleAgent` below, ORIL and PURL in their files).
    """

    config: TD3BCConfig

    def __init__(self, config: TD3BCConfig, spec: DataSpec, reward_model: RewardModel) -> None:
        super().__init__(config, spec)
        config = self.config  # compute_dtype resolved
        self.reward_model = reward_model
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

    # ----------------------------------------------------------------------------- init
    def init(self, key: jax.Array) -> TrainState:
        k_c, k_a, k_r, k_rng = jax.random.split(key, 4)
        obs, act = dummy_obs(self.spec), dummy_action(self.spec)
        critic = self.critic.init(k_c, obs, act)
        actor = self.actor.init(k_a, obs)
        r_params, r_opt = self.reward_model.init(k_r)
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
        r = jax.lax.stop_gradient(self.reward_model.reward(params, batch))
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
        r_params, r_opt, r_metrics = self.reward_model.update(p, o, batch, data, k_reward)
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
    config_class: ClassVar[type[TD3BCConfig]] = TD3BCConfig
    presets: ClassVar[dict[str, TD3BCConfig]] = PRESETS
    needs_success: ClassVar[bool] = OracleReward.needs_success

    def __init__(self, config: TD3BCConfig, spec: DataSpec) -> None:
        super().__init__(config, spec, OracleReward())
