"""The online agent: GCRL (:mod:`laeo_algo.agents.gcrl`) plus the reference's adaptive entropy.

With ``target_entropy=None`` (the default) this is :class:`~laeo_algo.agents.gcrl.GCRLAgent`
unchanged. With a target (the reference data agent's 0.0, docs/online.md) the actor
loss per row becomes, as in contrastive_rl,

    lambda * (-log pi(a_data | s, g)) + (1 - lambda) * (alpha * log pi(a~ | s, g) - q),

with ``alpha = exp(log_alpha)`` held constant in it, and ``log_alpha`` is trained on
``mean(log_alpha * stop_gradient(-log pi(a~) - target_entropy))``: the temperature rises while
the policy's entropy is below the target. ``log_alpha`` lives in the actor's variables (an
extra collection ``"entropy"`` the network never reads), so the GCRL/LAEO update, its one
backward pass and the actor's Adam (an elementwise optimiser: the same as a separate Adam at
the actor's learning rate) train it with no change to that update. ``log pi(a~)`` of the
reparameterised sample is computed from its pre-tanh value (no clipping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from laeo_algo.agents.base import TrainState
from laeo_algo.agents.gcrl import GCRLAgent, GCRLConfig
from laeo_algo.agents.laeo import q_values
from laeo_algo.sampling import Batch, DeviceData


@dataclass(frozen=True)
class OnlineAgentConfig(GCRLConfig):
    """:class:`GCRLConfig` plus ``target_entropy`` (``None``: no entropy term) and
    ``goal_dims``.

    ``goal_dims`` (``None``: every dimension) are the state dimensions a goal specifies, as the
    reference's ``start_index:end_index`` did (FetchPush: the block's position, ``3,4,5``;
    FetchReach: the gripper's, ``0,1,2``): every hindsight future and the actors' goal keep
    those dimensions and have the others set to 0, so the critic learns to reach the goal
    dimensions only and the actor reads ``[s, masked goal]`` (the input width is unchanged,
    and so is the npz actor: its stored goal is the masked one).
    """

    target_entropy: float | None = None
    goal_dims: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            raise ValueError(f"target_entropy must be finite or None, got {self.target_entropy}")
        if self.goal_dims is not None:
            # A config read back from a checkpoint or JSON holds a list: keep one form, so a
            # resumed run compares equal to the run that saved it.
            if isinstance(self.goal_dims, list):
                object.__setattr__(self, "goal_dims", tuple(self.goal_dims))
            dims = self.goal_dims
            if not dims or any(
                isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in dims
            ):
                raise ValueError(
                    f"goal_dims must be a non-empty tuple of state indices >= 0, got {dims!r}"
                )
            if len(set(dims)) != len(dims):
                raise ValueError(f"goal_dims must not repeat an index, got {dims!r}")


def goal_mask(goal_dims: tuple[int, ...] | None, state_dim: int) -> np.ndarray | None:
    """The float32 0/1 mask of ``goal_dims`` over a ``state_dim`` state (``None``: no mask);
    ``ValueError`` naming the index when one is out of range."""
    if goal_dims is None:
        return None
    bad = [d for d in goal_dims if d >= state_dim]
    if bad:
        raise ValueError(
            f"goal_dims {bad} out of range for a {state_dim}-dimensional state "
            f"(indices 0..{state_dim - 1})"
        )
    mask = np.zeros(state_dim, np.float32)
    mask[list(goal_dims)] = 1.0
    return mask


def tanh_gaussian_sample(
    mean: jax.Array, std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A reparameterised sample ``tanh(u)``, ``u ~ N(mean, std)``, and its log-density
    (summed over the last axis), computed from ``u`` with the stable
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``."""
    eps = jax.random.normal(key, mean.shape)
    u = mean + std * eps
    gauss = -0.5 * eps**2 - jnp.log(std) - 0.5 * jnp.log(2.0 * jnp.pi)
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(gauss - log_det, axis=-1)


class OnlineGCRLAgent(GCRLAgent):
    """GCRL with the optional adaptive entropy term (see the module doc)."""

    name: ClassVar[str] = "gcrl_online"
    config_class: ClassVar[type[OnlineAgentConfig]] = OnlineAgentConfig
    presets: ClassVar[dict[str, OnlineAgentConfig]] = {}
    config: OnlineAgentConfig

    def draw_batch(self, key: jax.Array, data: DeviceData) -> Batch:
        """The hindsight batch with its futures (the goals) masked to ``goal_dims``."""
        batch = super().draw_batch(key, data)
        mask = goal_mask(self.config.goal_dims, batch.future.shape[-1])
        if mask is None:
            return batch
        return batch.replace(future=batch.future * jnp.asarray(mask, batch.future.dtype))

    def init(self, key: jax.Array) -> TrainState:
        state = super().init(key)
        if self.config.target_entropy is None:
            return state
        actor = {**state.params["actor"], "entropy": {"log_alpha": jnp.zeros((), jnp.float32)}}
        return state.replace(
            params={**state.params, "actor": actor},
            opt_state={**state.opt_state, "actor": self.actor_opt.init(actor)},
        )

    def actor_loss(
        self,
        actor_params: Any,
        critic_params: Any,
        batch: Batch,
        examples: jax.Array,
        key: jax.Array,
        h_obs: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        cfg = self.config
        if cfg.target_entropy is None:
            return super().actor_loss(actor_params, critic_params, batch, examples, key, h_obs)
        critic_params = jax.lax.stop_gradient(critic_params)
        if h_obs is None:
            h_obs = self.encode(critic_params, batch.obs)
        obs, goal, actions, h_obs = self.actor_rows(batch, jax.lax.stop_gradient(h_obs))
        dist = self.actor.apply(actor_params, jnp.concatenate([obs, goal], -1))
        nll = -dist.log_prob(actions, cfg.log_prob_clip)
        a_pi, log_pi = tanh_gaussian_sample(dist.mean, dist.std, key)
        h_goal = jax.lax.stop_gradient(self.encode(critic_params, goal))
        rows = jnp.arange(actions.shape[0])
        q = q_values(self.critic, critic_params, h_obs, a_pi, h_goal, "jensen", rows)
        log_alpha = actor_params["entropy"]["log_alpha"]
        alpha = jnp.exp(jax.lax.stop_gradient(log_alpha))
        actor = jnp.mean(cfg.bc_coef * nll + (1.0 - cfg.bc_coef) * (alpha * log_pi - q))
        alpha_loss = jnp.mean(log_alpha * jax.lax.stop_gradient(-log_pi - cfg.target_entropy))
        metrics = {
            "actor_loss": actor,
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "entropy": -jnp.mean(log_pi),
            "bc_nll": jnp.mean(nll),
            "q": jnp.mean(q),
            "pi_std": jnp.mean(dist.std),
        }
        return actor + alpha_loss, metrics
