"""A plain-JAX LAEO update: the independent peer that ``benchmarks/bench_peer.py`` times ours
against.

Written from the paper's equations (Hatch et al. 2023, Sec. 3; ``docs/algorithm.md``), not from
``laeo_algo``'s agent or network code (nothing here imports ``laeo_algo``), in the usual
flax.linen + optax style of JAX RL learners: a separate module per critic head, one
``jax.value_and_grad`` per network, ``optax.adam`` each.

One step, at the shapes of a ``LAEOConfig`` (batch, widths, ``repr_dim``, ``num_critics``):

* **Batch** (on device, inside the jitted step): ``B`` episodes drawn with probability
  proportional to their length, without replacement when there are at least ``B`` episodes
  (``jax.random.choice(..., replace=False, p=...)``, a Gumbel top-k), else with replacement;
  a start step ``t ~ U{0..T-1}``; a future offset ``k`` in ``{1..T-t}`` from the geometric law
  ``P(k) ∝ γ^(k-1)`` truncated at the episode end (inverse CDF). The same law and the same
  kind of work as ``laeo_algo.sampling.sample_batch``; it is part of the timed step, as ours
  is part of ``run_steps``.
* **Critic**: ``num_critics`` independent pairs ``phi_h(s, a)``, ``psi_h(s_f)`` (MLP, ReLU,
  linear ``repr_dim`` output); ``f_h = phi_h . psi_h``. Loss: binary NCE on the ``B x B``
  logits of every head, sigmoid cross-entropy against the identity (positives on the diagonal,
  the other rows' futures as negatives), mean over entries and heads. No target network (our
  default ``mc_nce`` critic has none).
* **Actor**: MLP -> tanh-Gaussian, std ``softplus(.) + min_std``. Loss
  ``λ (-log π(a|s)) + (1-λ) (-q)`` with ``q = min_h f_h(s, ã, s*_u)``, ``ã ~ π(.|s)``
  reparameterised and one success example ``u`` per row (the paper's Jensen form); the critic
  is held constant (``stop_gradient``). Both losses at the pre-update parameters.
* ``steps_per_call`` such steps in one jitted ``lax.scan`` (state donated).

Compute dtype: ``"float32"`` is ``flax.linen.Dense``; ``"bfloat16"`` is the same Dense with
``dtype=bfloat16`` and a ``dot_general`` that accumulates and returns float32
(``preferred_element_type``): flax rounds the input, kernel and bias to bf16, the product
comes back f32 and the rest of the step (activations, losses, Adam) is f32. The gradients are
whatever JAX's autodiff makes of that (no custom VJP): the backward products take the f32
cotangent against a bf16 operand, so XLA runs them in f32, and the parameter gradients pass
through bf16 (the transpose of flax's casts).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, Literal, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

ComputeDtype = Literal["float32", "bfloat16"]


@dataclass(frozen=True)
class PlainConfig:
    """Shapes and hyper-parameters of the plain update (defaults: the paper's)."""

    obs_dim: int
    action_dim: int
    batch_size: int = 1024
    critic_hidden: tuple[int, ...] = (1024, 1024)
    actor_hidden: tuple[int, ...] = (1024, 1024)
    repr_dim: int = 256
    num_critics: int = 2
    steps_per_call: int = 10
    discount: float = 0.99
    distinct_episodes: bool = True
    bc_coef: float = 0.5
    min_std: float = 0.1
    log_prob_clip: float = 0.999
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    adam_eps: float = 1e-7
    compute_dtype: ComputeDtype = "float32"

    def __post_init__(self) -> None:
        if self.compute_dtype not in ("float32", "bfloat16"):
            raise ValueError(
                f"compute_dtype must be 'float32' or 'bfloat16', got {self.compute_dtype!r}"
            )
        if min(self.obs_dim, self.action_dim, self.batch_size, self.repr_dim) < 1:
            raise ValueError("obs_dim, action_dim, batch_size and repr_dim must be >= 1")
        if self.num_critics < 1 or self.steps_per_call < 1:
            raise ValueError("num_critics and steps_per_call must be >= 1")
        if not 0.0 < self.discount < 1.0:
            raise ValueError(f"discount must be in (0, 1), got {self.discount}")


class PlainData(NamedTuple):
    """Episodes in flat arrays: episode ``e`` has ``lengths[e]`` actions from
    ``actions[act_starts[e]]`` and ``lengths[e] + 1`` observations from ``obs[obs_starts[e]]``."""

    obs: jax.Array  # (N_obs, obs_dim) float32
    actions: jax.Array  # (N_act, action_dim) float32
    lengths: jax.Array  # (E,) int32
    obs_starts: jax.Array  # (E,) int32
    act_starts: jax.Array  # (E,) int32
    examples: jax.Array  # (N_ex, obs_dim) success examples


class PlainState(NamedTuple):
    """Parameters, optimiser states and the RNG key carried from step to step."""

    params: dict[str, Any]
    opt_state: dict[str, Any]
    key: jax.Array


# ----------------------------------------------------------------------------- networks
def dense(features: int, compute_dtype: ComputeDtype) -> nn.Dense:
    """A ``flax.linen.Dense`` (Glorot-uniform kernel, zero bias); bf16: bf16 inputs, f32 out."""
    if compute_dtype == "float32":
        return nn.Dense(features, kernel_init=nn.initializers.glorot_uniform())
    f32_out = partial(jax.lax.dot_general, preferred_element_type=jnp.float32)
    return nn.Dense(
        features,
        dtype=jnp.bfloat16,
        param_dtype=jnp.float32,
        dot_general=f32_out,
        kernel_init=nn.initializers.glorot_uniform(),
    )


class PlainMLP(nn.Module):
    """Dense layers with ReLU between them (and after the last with ``activate_final``)."""

    widths: tuple[int, ...]
    activate_final: bool = False
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.widths):
            # f32 between layers (the bf16 Dense's product is f32 already).
            x = dense(width, self.compute_dtype)(x).astype(jnp.float32)
            if i + 1 < len(self.widths) or self.activate_final:
                x = nn.relu(x)
        return x


class PlainCritic(nn.Module):
    """``num_critics`` independent ``(phi, psi)`` pairs; methods return ``(heads, ..., R)``."""

    hidden: tuple[int, ...]
    repr_dim: int
    num_critics: int = 2
    compute_dtype: ComputeDtype = "float32"

    def setup(self) -> None:
        widths = (*self.hidden, self.repr_dim)
        self.phis = [PlainMLP(widths, compute_dtype=self.compute_dtype) for _ in self.heads]
        self.psis = [PlainMLP(widths, compute_dtype=self.compute_dtype) for _ in self.heads]

    @property
    def heads(self) -> range:
        return range(self.num_critics)

    def phi(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        sa = jnp.concatenate([obs, action], axis=-1)
        return jnp.stack([net(sa) for net in self.phis])

    def psi(self, future: jax.Array) -> jax.Array:
        return jnp.stack([net(future) for net in self.psis])

    def __call__(self, obs: jax.Array, action: jax.Array, future: jax.Array) -> jax.Array:
        """Row-wise scores ``(heads, ...)`` ``f_h(s, a, s_f) = phi_h(s, a) . psi_h(s_f)``."""
        return jnp.sum(self.phi(obs, action) * self.psi(future), axis=-1)


class PlainActor(nn.Module):
    """obs -> MLP -> ``(mean, std)`` of the pre-tanh Gaussian."""

    hidden: tuple[int, ...]
    action_dim: int
    min_std: float = 0.1
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        h = PlainMLP(self.hidden, activate_final=True, compute_dtype=self.compute_dtype)(obs)
        out = dense(2 * self.action_dim, self.compute_dtype)(h).astype(jnp.float32)
        mean, raw = jnp.split(out, 2, axis=-1)
        return mean, nn.softplus(raw) + self.min_std


def tanh_gaussian_log_prob(
    mean: jax.Array, std: jax.Array, action: jax.Array, clip: float
) -> jax.Array:
    """``log π(a|s)`` of ``a = tanh(u)``, ``u ~ N(mean, std²)``, summed over action dims; ``a``
    clipped to ``±clip`` so saturated dataset actions stay finite."""
    a = jnp.clip(action, -clip, clip)
    u = jnp.arctanh(a)
    log_normal = -0.5 * ((u - mean) / std) ** 2 - jnp.log(std) - 0.5 * np.log(2.0 * np.pi)
    return jnp.sum(log_normal - jnp.log1p(-(a**2)), axis=-1)  # - log |d tanh(u) / du|


def networks(cfg: PlainConfig) -> tuple[PlainCritic, PlainActor]:
    """The critic and actor modules of ``cfg``."""
    critic = PlainCritic(cfg.critic_hidden, cfg.repr_dim, cfg.num_critics, cfg.compute_dtype)
    actor = PlainActor(cfg.actor_hidden, cfg.action_dim, cfg.min_std, cfg.compute_dtype)
    return critic, actor


def init(cfg: PlainConfig, key: jax.Array) -> PlainState:
    """Fresh parameters (critic, actor), Adam states and the step key."""
    critic, actor = networks(cfg)
    k_c, k_a, k_run = jax.random.split(key, 3)
    obs = jnp.zeros((1, cfg.obs_dim), jnp.float32)
    act = jnp.zeros((1, cfg.action_dim), jnp.float32)
    params = {"critic": critic.init(k_c, obs, act, obs), "actor": actor.init(k_a, obs)}
    c_opt, a_opt = optimisers(cfg)
    opt_state = {"critic": c_opt.init(params["critic"]), "actor": a_opt.init(params["actor"])}
    return PlainState(params, opt_state, k_run)


def optimisers(cfg: PlainConfig) -> tuple[optax.GradientTransformation, ...]:
    """Adam for the critic and for the actor."""
    return (
        optax.adam(cfg.critic_lr, eps=cfg.adam_eps),
        optax.adam(cfg.actor_lr, eps=cfg.adam_eps),
    )


def param_count(params: Any) -> int:
    """Number of scalars in a parameter tree."""
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(params)))


# ----------------------------------------------------------------------------- sampler
def sample(
    key: jax.Array, data: PlainData, cfg: PlainConfig
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A hindsight batch ``(obs, actions, future)`` (see the module doc for the law)."""
    k_ep, k_t, k_k = jax.random.split(key, 3)
    num_ep = data.lengths.shape[0]
    p = data.lengths / jnp.sum(data.lengths)
    replace = not (cfg.distinct_episodes and num_ep >= cfg.batch_size)
    ep = jax.random.choice(k_ep, num_ep, (cfg.batch_size,), replace=replace, p=p)
    length = data.lengths[ep]
    t = jax.random.randint(k_t, (cfg.batch_size,), 0, length)
    horizon = length - t  # M: offsets 1..M stay inside the episode
    # Truncated geometric by inverse CDF: F(k) = (1 - γ^k) / (1 - γ^M), k = ceil(F^-1(u)).
    u = jax.random.uniform(k_k, (cfg.batch_size,))
    mass = 1.0 - jnp.power(cfg.discount, horizon.astype(jnp.float32))
    k = jnp.ceil(jnp.log1p(-u * mass) / np.log(cfg.discount)).astype(jnp.int32)
    k = jnp.clip(k, 1, horizon)
    row = data.obs_starts[ep] + t
    return data.obs[row], data.actions[data.act_starts[ep] + t], data.obs[row + k]


# ----------------------------------------------------------------------------- losses
def critic_loss(
    critic: PlainCritic, params: Any, obs: jax.Array, actions: jax.Array, future: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Binary NCE on the ``(heads, B, B)`` logits, and its accuracy metrics."""
    sa = critic.apply(params, obs, actions, method=PlainCritic.phi)
    g = critic.apply(params, future, method=PlainCritic.psi)
    logits = jnp.einsum("hir,hjr->hij", sa, g)
    b = logits.shape[-1]
    labels = jnp.broadcast_to(jnp.eye(b), logits.shape)
    loss = jnp.mean(optax.sigmoid_binary_cross_entropy(logits, labels))
    pos = jnp.diagonal(logits, axis1=-2, axis2=-1)
    metrics = {
        "critic_loss": loss,
        "critic_acc": jnp.mean(jnp.argmax(logits, axis=-1) == jnp.arange(b)),
        "logits_pos": jnp.mean(pos),
        "logits_neg": (jnp.sum(logits) - jnp.sum(pos)) / (logits.shape[0] * b * (b - 1)),
    }
    return loss, metrics


def actor_loss(
    cfg: PlainConfig,
    actor_params: Any,
    critic_params: Any,
    obs: jax.Array,
    actions: jax.Array,
    examples: jax.Array,
    key: jax.Array,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """``mean(λ NLL(a_data) - (1-λ) q)``, Jensen ``q``, the critic held constant."""
    critic, actor = networks(cfg)
    critic_params = jax.lax.stop_gradient(critic_params)
    k_pi, k_ex = jax.random.split(key)
    mean, std = actor.apply(actor_params, obs)
    nll = -tanh_gaussian_log_prob(mean, std, actions, cfg.log_prob_clip)
    a_pi = jnp.tanh(mean + std * jax.random.normal(k_pi, mean.shape))
    b, n = obs.shape[0], examples.shape[0]
    idx = jax.random.randint(k_ex, (b,), 0, n)
    sa = critic.apply(critic_params, obs, a_pi, method=PlainCritic.phi)  # (H, B, R)
    # Encode whichever is fewer, the drawn rows or the whole pool (the same rule as ours).
    if n > b:
        g = critic.apply(critic_params, examples[idx], method=PlainCritic.psi)
    else:
        g = critic.apply(critic_params, examples, method=PlainCritic.psi)[:, idx]
    q = jnp.min(jnp.sum(sa * g, axis=-1), axis=0)
    loss = jnp.mean(cfg.bc_coef * nll - (1.0 - cfg.bc_coef) * q)
    metrics = {"actor_loss": loss, "bc_nll": jnp.mean(nll), "q": jnp.mean(q), "pi_std": std.mean()}
    return loss, metrics


# ----------------------------------------------------------------------------- update
def update(
    cfg: PlainConfig, state: PlainState, data: PlainData
) -> tuple[PlainState, dict[str, jax.Array]]:
    """One gradient step of the critic and the actor from one hindsight batch."""
    critic, _ = networks(cfg)
    c_opt, a_opt = optimisers(cfg)
    key, k_batch, k_actor = jax.random.split(state.key, 3)
    obs, actions, future = sample(k_batch, data, cfg)
    cp, ap = state.params["critic"], state.params["actor"]
    (_, c_metrics), c_grads = jax.value_and_grad(
        lambda p: critic_loss(critic, p, obs, actions, future), has_aux=True
    )(cp)
    (_, a_metrics), a_grads = jax.value_and_grad(
        lambda p: actor_loss(cfg, p, cp, obs, actions, data.examples, k_actor), has_aux=True
    )(ap)
    c_upd, c_state = c_opt.update(c_grads, state.opt_state["critic"], cp)
    a_upd, a_state = a_opt.update(a_grads, state.opt_state["actor"], ap)
    params = {"critic": optax.apply_updates(cp, c_upd), "actor": optax.apply_updates(ap, a_upd)}
    new = PlainState(params, {"critic": c_state, "actor": a_state}, key)
    return new, {**c_metrics, **a_metrics}


def make_run_steps(cfg: PlainConfig) -> Any:
    """``run(state, data) -> (state, metrics)``: ``cfg.steps_per_call`` updates in one jitted
    ``lax.scan``, metrics stacked per step; ``state`` is donated."""

    @partial(jax.jit, donate_argnums=(0,))
    def run(state: PlainState, data: PlainData) -> tuple[PlainState, dict[str, jax.Array]]:
        return jax.lax.scan(lambda s, _: update(cfg, s, data), state, None, cfg.steps_per_call)

    return run
