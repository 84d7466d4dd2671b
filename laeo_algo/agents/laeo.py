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
    ConfigMixin,
    DataSpec,
    TrainState,
    make_presets,
    soft_update,
)
from laeo_algo.dtype_choice import ComputeDtypeSetting
from laeo_algo.networks import (
    NATURE_TORSO,
    Actor,
    ContrastiveCritic,
    ConvImpl,
    ConvLayers,
)
from laeo_algo.sampling import Batch, DeviceData, sample_batch

ActorVariant = Literal["jensen", "logsumexp"]
CriticVariant = Literal["mc_nce", "td_infonce"]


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
    # "mc_nce": the paper's critic, binary NCE on Monte Carlo hindsight futures (Q of the
    # behaviour policy). "td_infonce": temporal-difference InfoNCE (Zheng, Salakhutdinov and
    # Eysenbach, ICLR 2024), the discounted occupancy of the current actor (beyond the paper;
    # docs/algorithm.md "Critic variants").
    critic_variant: CriticVariant = "mc_nce"
    # td_infonce only: Polyak rate of the target critic that gives the TD weights; the weight
    # of a penalty on each row's squared log-sum-exp (InfoNCE leaves a per-(s, a) constant of f
    # free, which the example readout would otherwise see); and how many success examples join
    # the future candidates of the TD term (0: the batch's hindsight futures only).
    target_tau: float = 0.005
    td_logsumexp_penalty: float = 0.01
    td_example_goals: int = 0
    # mc_nce only: weight of a second set of negatives that share the state and the future but
    # not the action, (s_i, a_{i-1}, f_i), labelled 0 (0: off, the paper's loss). In-batch
    # negatives come from other episodes, so the state alone tells them apart and the critic
    # need not learn how the action changes the future; these negatives do not allow that.
    action_negative_weight: float = 0.0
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
    # Matmul input precision: "bfloat16" (bf16 inputs, f32 accumulation; parameters, optimiser
    # state, losses, logits and log-probs stay f32: laeo_algo.networks), "float32", or "auto"
    # (every preset): bf16 where this machine's bf16 matmuls at the config's batch x hidden
    # shapes beat f32 by a margin, else f32, resolved when the run starts and recorded
    # concretely in the trained agent's config and checkpoints (laeo_algo.dtype_choice). bf16
    # gave 2.1-2.4x the paper preset's f32 steps/s on an AMX CPU (and is the fast path on a
    # GPU); other CPUs gain less or nothing. On the CPU the im2col conv torso stays f32 either way
    # (bf16 measured 1.4-3x slower there: 16-64 output channels).
    compute_dtype: ComputeDtypeSetting = "auto"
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
        if self.critic_variant not in ("mc_nce", "td_infonce"):
            raise ValueError(
                f"critic_variant must be 'mc_nce' or 'td_infonce', got {self.critic_variant!r}"
            )
        if not 0.0 < self.target_tau <= 1.0:
            raise ValueError(f"target_tau must be in (0, 1], got {self.target_tau}")
        if self.td_logsumexp_penalty < 0 or self.td_example_goals < 0:
            raise ValueError("td_logsumexp_penalty and td_example_goals must be >= 0")
        if self.action_negative_weight < 0:
            raise ValueError(
                f"action_negative_weight must be >= 0, got {self.action_negative_weight}"
            )
        if self.action_negative_weight and self.critic_variant != "mc_nce":
            raise ValueError("action_negative_weight is an option of critic_variant='mc_nce'")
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


def action_negative_loss(logits: jax.Array) -> jax.Array:
    """Sigmoid CE of swapped-action logits ``f_h(s_i, a_j, f_i)`` against 0, mean over rows and
    heads (the ``action_negative_weight`` term of the Monte Carlo critic)."""
    return jnp.mean(optax.sigmoid_binary_cross_entropy(logits, jnp.zeros_like(logits)))


def one_step_logits(logits: jax.Array, positive: jax.Array) -> jax.Array:
    """``logits`` ``(H, B, M)`` over candidate futures (``M >= B``) with entry ``[h, i, i]``
    replaced by ``positive[h, i]`` = f_h(s_i, a_i, s'_i): row ``i``'s candidates are its own
    next state and the other rows' candidates (TD InfoNCE's one-step term)."""
    b = logits.shape[1]
    eye = jnp.eye(b, logits.shape[2], dtype=bool)
    return jnp.where(eye, positive[:, :, None], logits)


def td_infonce_loss(
    logits: jax.Array,
    positive: jax.Array,
    target_next_logits: jax.Array,
    discount: float,
    logsumexp_penalty: float = 0.0,
) -> jax.Array:
    """Temporal-difference InfoNCE (Zheng, Salakhutdinov and Eysenbach 2024), mean over heads.

    ``logits[h, i, j] = f_h(s_i, a_i, g_j)`` over ``M`` candidate futures ``g`` drawn from one
    distribution q; ``positive[h, i] = f_h(s_i, a_i, s'_i)``. The one-step term (weight 1 - g)
    is the softmax cross-entropy of row ``i`` whose positive, its own next state, stands in
    column ``i`` (:func:`one_step_logits`). The bootstrapped term (weight g) is the softmax
    cross-entropy against ``w[i, j] = softmax_j target_next_logits[i, j]``, the target critic's
    ``min_h f'(s'_i, a'_i, g_j)`` with ``a' ~ pi(.|s')``, held constant. Its fixed point is
    ``exp f(s, a, g) = c(s, a) p^pi(g | s, a) / q(g)`` with the discounted occupancy
    ``p^pi(g | s, a) = (1 - g) sum_k g^(k-1) P(s_{t+k} = g)`` of the policy that picks ``a'``.
    ``logsumexp_penalty`` adds ``c * mean(logsumexp_j(logits)^2)``: InfoNCE leaves the per-row
    constant ``c(s, a)`` free, and the example readout, which compares actions, would see it.
    """
    w = jax.lax.stop_gradient(jax.nn.softmax(target_next_logits, axis=-1))  # (B, M)
    first = one_step_logits(logits, positive)
    labels = jnp.eye(logits.shape[1], logits.shape[2], dtype=logits.dtype)
    one_step = optax.softmax_cross_entropy(first, labels)  # (H, B)
    bootstrap = optax.softmax_cross_entropy(logits, jnp.broadcast_to(w, logits.shape))
    loss = jnp.mean((1.0 - discount) * one_step + discount * bootstrap)
    if logsumexp_penalty:
        lse = jnp.concatenate(
            [jax.nn.logsumexp(first, axis=-1), jax.nn.logsumexp(logits, axis=-1)], axis=-1
        )
        loss = loss + logsumexp_penalty * jnp.mean(lse**2)
    return loss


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


def _logit_metrics(loss: jax.Array, logits: jax.Array) -> dict[str, jax.Array]:
    """The critic's loss, mean positive/negative logits and in-batch accuracy (B x B logits
    whose positives are on the diagonal)."""
    diag = jnp.diagonal(logits, axis1=-2, axis2=-1)
    b = logits.shape[-1]
    return {
        "critic_loss": loss,
        "logits_pos": jnp.mean(diag),
        "logits_neg": (jnp.sum(logits) - jnp.sum(diag)) / (logits.shape[0] * b * (b - 1)),
        "critic_acc": jnp.mean(jnp.argmax(logits, axis=-1) == jnp.arange(b)),
    }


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
        config = self.config  # compute_dtype resolved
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
        if self.config.critic_variant == "td_infonce":
            # The TD weights come from a slow copy (no optimiser entry).
            params["target_critic"] = jax.tree_util.tree_map(jnp.copy, params["critic"])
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
        sa = self.critic.apply(critic_params, h_obs, batch.actions, method=ContrastiveCritic.phi)
        g = self.critic.apply(critic_params, h_fut, method=ContrastiveCritic.psi)
        logits = jnp.einsum("hir,hjr->hij", sa, g)
        loss = critic_loss_from_logits(logits)
        metrics = _logit_metrics(loss, logits)
        if self.config.action_negative_weight:
            swapped = jnp.roll(batch.actions, 1, axis=0)  # another episode's action
            sa_neg = self.critic.apply(critic_params, h_obs, swapped, method=ContrastiveCritic.phi)
            neg = jnp.sum(sa_neg * g, axis=-1)  # (H, B): f(s_i, a_{i-1}, f_i)
            extra = action_negative_loss(neg)
            loss = loss + self.config.action_negative_weight * extra
            metrics = {**metrics, "critic_loss": loss, "action_negative_loss": extra}
        return loss, metrics, h_obs

    def td_critic_loss(
        self,
        critic_params: Any,
        target_params: Any,
        actor_params: Any,
        batch: Batch,
        examples: jax.Array,
        key: jax.Array,
    ) -> tuple[jax.Array, dict[str, jax.Array], jax.Array]:
        """TD InfoNCE loss (:func:`td_infonce_loss`), metrics and the encoded observations.

        Candidates of the bootstrapped term: the batch's hindsight futures, plus
        ``td_example_goals`` success examples drawn per step. ``a' ~ pi(.|s')`` comes from the
        current actor, held constant.
        """
        cfg = self.config
        k_pi, k_ex = jax.random.split(key)
        goals = batch.future
        if cfg.td_example_goals:
            idx = jax.random.randint(k_ex, (cfg.td_example_goals,), 0, examples.shape[0])
            goals = jnp.concatenate([goals, examples[idx]], axis=0)
        h_obs = self.encode(critic_params, batch.obs)
        sa = self.critic.apply(critic_params, h_obs, batch.actions, method=ContrastiveCritic.phi)
        g_next = self.critic.apply(
            critic_params, self.encode(critic_params, batch.next_obs), method=ContrastiveCritic.psi
        )
        g = self.critic.apply(
            critic_params, self.encode(critic_params, goals), method=ContrastiveCritic.psi
        )
        logits = jnp.einsum("hir,hjr->hij", sa, g)  # (H, B, M)
        positive = jnp.sum(sa * g_next, axis=-1)  # (H, B)
        target_params = jax.lax.stop_gradient(target_params)
        next_actions = self.actor.apply(jax.lax.stop_gradient(actor_params), batch.next_obs).sample(
            k_pi
        )
        target_logits = nce_logits(
            self.critic,
            target_params,
            self.encode(target_params, batch.next_obs),
            next_actions,
            self.encode(target_params, goals),
        )
        loss = td_infonce_loss(
            logits, positive, jnp.min(target_logits, axis=0), cfg.discount, cfg.td_logsumexp_penalty
        )
        b = positive.shape[1]
        return loss, _logit_metrics(loss, one_step_logits(logits, positive)[:, :, :b]), h_obs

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
    def draw_batch(self, key: jax.Array, data: DeviceData) -> Batch:
        """One step's hindsight minibatch (a subclass may transform it, e.g. the online agent
        keeps only the goal dimensions of the futures)."""
        cfg = self.config
        td = cfg.critic_variant == "td_infonce"
        return sample_batch(
            key, data, self.batch_size, cfg.discount, cfg.distinct_episodes, with_next=td
        )

    def update(
        self, state: TrainState, data: DeviceData
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        cfg = self.config
        key = jax.random.fold_in(state.rng, state.step)
        k_batch, k_actor = jax.random.split(key)
        td = cfg.critic_variant == "td_infonce"
        batch = self.draw_batch(k_batch, data)

        def total_loss(params: dict[str, Any]) -> tuple[jax.Array, dict[str, jax.Array]]:
            # One backward pass for both networks: the actor term sees the critic only through
            # stop_gradient, so d/d(critic) is exactly the critic loss's gradient and d/d(actor)
            # the actor gradient, and the encoded batch is computed once.
            if td:
                c_loss, c_metrics, h_obs = self.td_critic_loss(
                    params["critic"],
                    params["target_critic"],
                    params["actor"],
                    batch,
                    data.examples,
                    jax.random.fold_in(k_actor, 1),
                )
            else:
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
        if td:
            params["target_critic"] = soft_update(
                state.params["target_critic"], params["critic"], cfg.target_tau
            )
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
