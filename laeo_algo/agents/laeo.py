"""LAEO: contrastive example-based control (Hatch et al. 2023); see docs/algorithm.md.

Critic: twin contrastive critics f(s, a, s_f) = phi(s, a) . psi(s_f) trained by binary NCE with
in-batch negatives on hindsight positives (no target network). Actor: tanh-Gaussian trained on
lambda * (-log pi(a_data|s)) + (1 - lambda) * (-q), q = min over heads of the critic's score of
success examples (Jensen or log-sum-exp variant). Both update from the same batch each step,
with both losses evaluated at the pre-update parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import (
    AgentBase,
    Batch,
    ConfigMixin,
    DataSpec,
    DeviceData,
    TrainState,
    make_presets,
    sample_batch,
)
from laeo_algo.networks import (
    NATURE_TORSO,
    Actor,
    ComputeDtype,
    ContrastiveCritic,
    ConvImpl,
    ConvLayers,
)

ActorVariant = Literal["jensen", "logsumexp"]


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class LAEOConfig(ConfigMixin):
    """Hyper-parameters of LAEO (critic, actor, optimiser, sampler, batching).

    Defaults are the ``paper`` preset.
    """

    # Critic f(s, a, s_f) = phi(s, a) . psi(s_f); hidden layers of phi and psi, then repr_dim.
    critic_hidden: tuple[int, ...] = (1024, 1024)
    repr_dim: int = 256
    num_critics: int = 2  # twin (phi, psi) pairs; scores take the min over them
    # Actor: MLP -> tanh-Gaussian with softplus scale + min_std.
    actor_hidden: tuple[int, ...] = (1024, 1024)
    min_std: float = 0.1
    log_prob_clip: float = 0.999  # dataset actions are clipped to +-this before atanh
    actor_variant: ActorVariant = "jensen"
    bc_coef: float = 0.5  # lambda: weight of -log pi(a_data|s); (1 - lambda) weighs -q
    # Optimiser (Adam for both networks).
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    adam_eps: float = 1e-7
    # Hindsight relabelling.
    discount: float = 0.99
    distinct_episodes: bool = True  # rows of a batch from distinct episodes when possible
    # Batching: state datasets use batch_size, image datasets image_batch_size.
    batch_size: int = 1024
    image_batch_size: int = 256
    # Image torso (critic: one torso shared by state image, future image and both heads; actor:
    # its own torso).
    conv_layers: ConvLayers = NATURE_TORSO
    # "im2col": the same function computed as patch matmuls (25x faster than XLA:CPU's conv
    # gradients here); "auto": im2col on CPU, XLA convolutions on GPU/TPU.
    conv_impl: ConvImpl = "auto"
    # Matmul inputs in bf16 with f32 accumulation; parameters, optimiser state, losses, logits
    # and log-probs stay f32 (laeo_algo.networks). The paper preset uses bf16: 2.1-2.4x the f32
    # steps/s on this CPU's bf16 matrix units (and the fast path on a GPU). On the CPU the
    # im2col conv torso stays f32 either way (bf16 measured 1.4-3x slower there: 16-64 output
    # channels). The small preset keeps f32, see base.SMALL_COMMON.
    compute_dtype: ComputeDtype = "bfloat16"
    # Training length and how many gradient steps one jitted call runs (lax.scan).
    steps: int = 500_000
    steps_per_call: int = 10
    # The first N examples of the pool (nested prefixes); None: every example of the pool. The
    # paper uses 200.
    num_success_examples: int | None = 200
    # Standardise state observations with train-split mean/std (laeo_algo.normalization);
    # False is the paper's raw inputs. Images are unaffected (/255 in the torso).
    normalize_obs: bool = True

    def __post_init__(self) -> None:
        if self.actor_variant not in ("jensen", "logsumexp"):
            raise ValueError(
                f"actor_variant must be 'jensen' or 'logsumexp', got {self.actor_variant!r}"
            )
        if not 0.0 <= self.bc_coef <= 1.0:
            raise ValueError(f"bc_coef must be in [0, 1], got {self.bc_coef}")
        if self.num_critics < 1 or self.steps_per_call < 1:
            raise ValueError("num_critics and steps_per_call must be >= 1")
        self._normalise()


#: Network sizes of LAEO's ``small`` preset (GCRL's too).
SMALL_NETWORKS: dict[str, Any] = {
    "critic_hidden": (256, 256),
    "actor_hidden": (256, 256),
    "repr_dim": 64,
}
#: LAEO's named presets (``paper``, ``small``, ``paper_im2col``; see :func:`make_presets`).
PRESETS: dict[str, LAEOConfig] = make_presets(LAEOConfig, SMALL_NETWORKS)


# ----------------------------------------------------------------------------- losses


def nce_logits(
    critic: ContrastiveCritic,
    params: Any,
    h_obs: jax.Array,
    actions: jax.Array,
    h_future: jax.Array,
) -> jax.Array:
    """``(heads, B, B)`` logits[h, i, j] = f_h(s_i, a_i, s_f,j) from encoded inputs."""
    sa = critic.apply(params, h_obs, actions, method=ContrastiveCritic.phi)
    g = critic.apply(params, h_future, method=ContrastiveCritic.psi)
    return jnp.einsum("hir,hjr->hij", sa, g)


def critic_loss_from_logits(logits: jax.Array) -> jax.Array:
    """Sigmoid CE against the identity, mean over the B^2 entries, averaged over heads."""
    labels = jnp.eye(logits.shape[-1], dtype=logits.dtype)
    return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, labels))


def q_values(
    critic: ContrastiveCritic,
    params: Any,
    h_obs: jax.Array,
    actions: jax.Array,
    h_examples: jax.Array,
    variant: str,
    example_idx: jax.Array | None = None,
) -> jax.Array:
    """``(B,)`` actor objective q = min over heads.

    ``jensen``: f(s_i, a_i, s*_{idx_i}); ``logsumexp``: logsumexp_k f(s_i, a_i, s*_k) computed
    from the ``(heads, B, N)`` product of phi and psi (never a (B, B, N) tensor).
    """
    sa = critic.apply(params, h_obs, actions, method=ContrastiveCritic.phi)  # (H, B, R)
    g = critic.apply(params, h_examples, method=ContrastiveCritic.psi)  # (H, N, R)
    if variant == "jensen":
        q = jnp.sum(sa * g[:, example_idx], axis=-1)  # (H, B)
    else:
        q = jax.nn.logsumexp(jnp.einsum("hbr,hnr->hbn", sa, g), axis=-1)
    return jnp.min(q, axis=0)


def regularised_actor_loss(
    bc_coef: float, nll: jax.Array, q: jax.Array, std: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """``mean(lambda * NLL + (1 - lambda) * (-q))`` and the metrics every such actor reports."""
    loss = jnp.mean(bc_coef * nll + (1.0 - bc_coef) * (-q))
    metrics = {
        "actor_loss": loss,
        "bc_nll": jnp.mean(nll),
        "q": jnp.mean(q),
        "pi_std": jnp.mean(std),
    }
    return loss, metrics


class LAEOAgent(AgentBase):
    """LAEO agent (see module doc); built from a :class:`LAEOConfig` and a :class:`DataSpec`."""

    name: ClassVar[str] = "laeo"
    config_class: ClassVar[type[LAEOConfig]] = LAEOConfig
    presets: ClassVar[dict[str, LAEOConfig]] = PRESETS
    config: LAEOConfig

    def __init__(self, config: LAEOConfig, spec: DataSpec) -> None:
        super().__init__(config, spec)
        conv = config.conv_layers if spec.is_image else None
        self.critic = ContrastiveCritic(
            hidden=config.critic_hidden,
            repr_dim=config.repr_dim,
            num_critics=config.num_critics,
            conv_layers=conv,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.actor = Actor(
            hidden=config.actor_hidden,
            action_dim=spec.action_dim,
            min_std=config.min_std,
            conv_layers=conv,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.critic_opt = optax.adam(config.critic_lr, eps=config.adam_eps)
        self.actor_opt = optax.adam(config.actor_lr, eps=config.adam_eps)
        self.batch_size = config.batch_for(spec.is_image)

    # ----------------------------------------------------------------------------- init
    def init(self, key: jax.Array) -> TrainState:
        k_c, k_a, k_rng = jax.random.split(key, 3)
        dtype = jnp.uint8 if self.spec.is_image else jnp.float32
        obs = jnp.zeros((1, *self.spec.obs_shape), dtype)
        act = jnp.zeros((1, self.spec.action_dim), jnp.float32)
        params = {
            "critic": self.critic.init(k_c, obs, act, obs),
            "actor": self.actor.init(k_a, obs),
        }
        opt_state = {
            "critic": self.critic_opt.init(params["critic"]),
            "actor": self.actor_opt.init(params["actor"]),
        }
        return TrainState(
            step=jnp.zeros((), jnp.int32), rng=k_rng, params=params, opt_state=opt_state
        )

    # ----------------------------------------------------------------------------- losses
    def encode(self, critic_params: Any, obs: jax.Array) -> jax.Array:
        """Critic torso features (identity for state observations)."""
        return self.critic.apply(critic_params, obs, method=ContrastiveCritic.encode)

    def critic_loss(
        self, critic_params: Any, batch: Batch
    ) -> tuple[jax.Array, dict[str, jax.Array], jax.Array]:
        """NCE loss, metrics and the encoded batch observations (reused by the actor loss)."""
        h_obs = self.encode(critic_params, batch.obs)
        h_fut = self.encode(critic_params, batch.future)
        logits = nce_logits(self.critic, critic_params, h_obs, batch.actions, h_fut)
        loss = critic_loss_from_logits(logits)
        diag = jnp.diagonal(logits, axis1=-2, axis2=-1)
        b = logits.shape[-1]
        metrics = {
            "critic_loss": loss,
            "logits_pos": jnp.mean(diag),
            "logits_neg": (jnp.sum(logits) - jnp.sum(diag)) / (logits.shape[0] * b * (b - 1)),
            "critic_acc": jnp.mean(jnp.argmax(logits, axis=-1) == jnp.arange(b)),
        }
        return loss, metrics, h_obs

    def actor_loss(
        self,
        actor_params: Any,
        critic_params: Any,
        batch: Batch,
        examples: jax.Array,
        key: jax.Array,
        h_obs: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """lambda * NLL(a_data) + (1 - lambda) * (-q(s, a~pi)).

        The critic is wrapped in ``stop_gradient``: no gradient of this loss reaches critic
        parameters (the critic is trained only by its own NCE loss).
        """
        cfg = self.config
        critic_params = jax.lax.stop_gradient(critic_params)
        if h_obs is None:
            h_obs = self.encode(critic_params, batch.obs)
        h_obs = jax.lax.stop_gradient(h_obs)
        k_pi, k_ex = jax.random.split(key)
        dist = self.actor.apply(actor_params, batch.obs)
        nll = -dist.log_prob(batch.actions, cfg.log_prob_clip)
        a_pi = dist.sample(k_pi)
        b, n = batch.actions.shape[0], examples.shape[0]
        idx = None
        if cfg.actor_variant == "jensen":
            idx = jax.random.randint(k_ex, (b,), 0, n)  # one success example per row
            if n > b:  # encode only the drawn examples when the pool is larger than the batch
                examples, idx = examples[idx], jnp.arange(b)
        h_ex = self.encode(critic_params, examples)
        q = q_values(self.critic, critic_params, h_obs, a_pi, h_ex, cfg.actor_variant, idx)
        return regularised_actor_loss(cfg.bc_coef, nll, q, dist.std)

    # ----------------------------------------------------------------------------- update
    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        cfg = self.config
        key = jax.random.fold_in(state.rng, state.step)
        k_batch, k_actor = jax.random.split(key)
        batch = sample_batch(k_batch, data, self.batch_size, cfg.discount, cfg.distinct_episodes)

        def total_loss(params: dict[str, Any]) -> tuple[jax.Array, dict[str, jax.Array]]:
            # One backward pass for both networks: the actor term sees the critic only through
            # stop_gradient, so d/d(critic) is exactly the NCE gradient and d/d(actor) the
            # actor gradient, and the encoded batch is computed once.
            c_loss, c_metrics, h_obs = self.critic_loss(params["critic"], batch)
            a_loss, a_metrics = self.actor_loss(
                params["actor"], params["critic"], batch, data.examples, k_actor, h_obs
            )
            return c_loss + a_loss, {**c_metrics, **a_metrics}

        grads, metrics = jax.grad(total_loss, has_aux=True)(state.params)
        c_upd, c_opt = self.critic_opt.update(
            grads["critic"], state.opt_state["critic"], state.params["critic"]
        )
        a_upd, a_opt = self.actor_opt.update(
            grads["actor"], state.opt_state["actor"], state.params["actor"]
        )
        params = {
            "critic": optax.apply_updates(state.params["critic"], c_upd),
            "actor": optax.apply_updates(state.params["actor"], a_upd),
        }
        new_state = state.replace(
            step=state.step + 1, params=params, opt_state={"critic": c_opt, "actor": a_opt}
        )
        return new_state, metrics

    # ----------------------------------------------------------------------------- inference
    def act(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        return self.actor.apply(params["actor"], obs).mode()

    def score(
        self, params: dict[str, Any], obs: jax.Array, action: jax.Array, example: jax.Array
    ) -> jax.Array:
        """min over heads of f(s, a, s*), row-wise (broadcasting leading dims)."""
        return jnp.min(self.critic.apply(params["critic"], obs, action, example), axis=0)
