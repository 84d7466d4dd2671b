"""Cross-entropy method (CEM) over a trained critic: act without a policy network.

Per env step (paper appendix "Multitask Critic Experiments"; docs/algorithm.md): ``iterations``
(10) rounds; each draws ``population`` (10,000) actions from N(mean, cov) (start: mean 0,
cov ``init_var`` * I = 2 I), clips them to [-1, 1], scores them with ``min_h f_h(s, a, g)`` for
ONE success example g, refits mean and full covariance to the ``elites`` (2,000) best, and the
best-scored action seen in any round is returned.

Differences from the reference, on purpose: a fresh PRNG key every round (the reference reused
one key, so every round drew the same normal noise); the covariance is symmetrised and its
eigenvalues floored at ``min_var`` before sampling (a collapsed or corner-clipped elite set gives
a singular covariance, on which a Cholesky factor would be NaN); non-finite scores rank last and
non-finite covariances fall back to the initial one, so the result is always a finite action in
[-1, 1].

Scoring (``CEMConfig.scoring``). ``"folded"`` (default, contrastive critics): the state and the
example are encoded once per env step and the parts of phi that do not depend on the action are
computed once: the first layer splits into ``h W_s`` (once) + ``a W_a`` (per action), and the
last layer folds into the inner product with psi(g), ``(z W + b) . g = z (W g) + b . g``, a
matrix-vector product instead of a (P, hidden) x (hidden, repr) GEMM. The hidden GEMMs, which
are what is left, run with bf16 inputs and f32 accumulation (``CEMConfig.compute_dtype``); the
scores, the elite selection and the covariance stay f32. ``"apply"`` is the generic path (the
critic's own ``phi``/``psi`` applied to the tiled population; the only path for other critics).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from laeo_algo.agents.base import AgentBase
from laeo_algo.cem_config import CEMConfig
from laeo_algo.dtype_choice import resolve_compute_dtype
from laeo_algo.networks import ComputeDtype, ContrastiveCritic, matmul

#: The paper's CEM (the default of every function here).
PAPER_CEM = CEMConfig()


def _sqrt_cov(cov: jax.Array, init_var: float, min_var: float) -> jax.Array:
    """A square root L (cov = L L^T) that is always finite: symmetrise, floor eigenvalues."""
    d = cov.shape[-1]
    cov = jnp.where(jnp.all(jnp.isfinite(cov)), cov, init_var * jnp.eye(d, dtype=cov.dtype))
    w, v = jnp.linalg.eigh(0.5 * (cov + cov.T))
    w = jnp.maximum(jnp.where(jnp.isfinite(w), w, min_var), min_var)
    return v * jnp.sqrt(w)[None, :]


def cem_maximize(
    score_fn: Callable[[jax.Array], jax.Array],
    key: jax.Array,
    action_dim: int,
    config: CEMConfig = PAPER_CEM,
) -> tuple[jax.Array, jax.Array]:
    """Maximise ``score_fn`` over ``[-1, 1]^action_dim`` by CEM (jittable; see module doc).

    ``score_fn`` maps ``(population, action_dim)`` actions to ``(population,)`` scores. Returns
    ``(best_action, best_score)``; if no score was finite the action is the zero vector and the
    score ``-inf``.
    """
    cfg = config
    mean0 = jnp.zeros((action_dim,), jnp.float32)
    cov0 = cfg.init_var * jnp.eye(action_dim, dtype=jnp.float32)

    def body(carry: tuple[jax.Array, ...], k: jax.Array) -> tuple[tuple[jax.Array, ...], None]:
        mean, cov, best_a, best_s = carry
        z = jax.random.normal(k, (cfg.population, action_dim))
        samples = jnp.clip(mean + z @ _sqrt_cov(cov, cfg.init_var, cfg.min_var).T, -1.0, 1.0)
        s = score_fn(samples)
        s = jnp.where(jnp.isfinite(s), s, -jnp.inf)
        i = jnp.argmax(s)
        better = s[i] > best_s
        best_a = jnp.where(better, samples[i], best_a)
        best_s = jnp.where(better, s[i], best_s)
        elite = samples[jax.lax.top_k(s, cfg.elites)[1]]
        mean = jnp.mean(elite, axis=0)
        centred = elite - mean
        cov = centred.T @ centred / cfg.elites
        return (mean, cov, best_a, best_s), None

    keys = jax.random.split(key, cfg.iterations)  # a fresh key every round
    init = (mean0, cov0, mean0, jnp.asarray(-jnp.inf, jnp.float32))
    # Unrolled: XLA:CPU runs a while-loop body about 1.5x slower than straight-line code.
    (_, _, best_a, best_s), _ = jax.lax.scan(body, init, keys, unroll=True)
    return best_a, best_s


def folded_scorer(
    critic: ContrastiveCritic,
    critic_params: Any,
    obs: jax.Array,
    example: jax.Array,
    compute_dtype: ComputeDtype = "bfloat16",
) -> Callable[[jax.Array], jax.Array]:
    """``actions (P, A) -> (P,)`` min over heads of f(s, a, g), with everything that does not
    depend on the action computed once (module doc, "folded")."""
    h = critic.apply(critic_params, obs[None], method=ContrastiveCritic.encode)[0]  # (d,)
    h_ex = critic.apply(critic_params, example[None], method=ContrastiveCritic.encode)
    g = critic.apply(critic_params, h_ex, method=ContrastiveCritic.psi)[:, 0]  # (H, R)
    layers = critic_params["params"]["phi_net"]
    names = [f"Dense_{i}" for i in range(len(layers))]
    w0, b0 = layers[names[0]]["kernel"], layers[names[0]]["bias"]  # (H, d + A, n1), (H, n1)
    d = h.shape[-1]
    c0 = jnp.einsum("d,hdn->hn", h, w0[:, :d]) + b0  # the state's share of layer 0, once
    w_a = w0[:, d:]  # (H, A, n1)
    w_last, b_last = layers[names[-1]]["kernel"], layers[names[-1]]["bias"]
    v = jnp.einsum("hkr,hr->hk", w_last, g)  # last layer folded into the product with psi(g)
    c_last = jnp.sum(b_last * g, axis=-1)  # (H,)
    hidden = [(layers[n]["kernel"], layers[n]["bias"]) for n in names[1:-1]]

    def score(actions: jax.Array) -> jax.Array:
        # One head at a time: plain 2-D GEMMs (a batched bf16 dot can fall off XLA:CPU's bf16
        # GEMM), and one head's (P, hidden) activations at a time in cache.
        q = []
        for k in range(w_a.shape[0]):
            # Layer 0 has K = action_dim: a memory-bound product, kept f32.
            z = jax.nn.relu(actions @ w_a[k] + c0[k])
            for w, b in hidden:
                z = jax.nn.relu(matmul(z, w[k], compute_dtype) + b[k])
            q.append(z @ v[k] + c_last[k])
        return jnp.min(jnp.stack(q), axis=0)

    return score


def population_score(
    impl: AgentBase, params: dict[str, Any], obs: jax.Array, actions: jax.Array, example: jax.Array
) -> jax.Array:
    """``(P,)`` = min over heads of f(s, a_p, g) for ONE obs and example and P actions (the
    ``"apply"`` scoring).

    For contrastive critics (LAEO, GCRL) the state and example are encoded once and psi(g) is
    computed once; other agents fall back to broadcasting through ``impl.score``.
    """
    critic = getattr(impl, "critic", None)
    p = actions.shape[0]
    if isinstance(critic, ContrastiveCritic):
        cp = params["critic"]
        h = critic.apply(cp, obs[None], method=ContrastiveCritic.encode)
        sa = critic.apply(
            cp, jnp.broadcast_to(h, (p, h.shape[-1])), actions, method=ContrastiveCritic.phi
        )
        h_ex = critic.apply(cp, example[None], method=ContrastiveCritic.encode)
        g = critic.apply(cp, h_ex, method=ContrastiveCritic.psi)
        return jnp.min(jnp.sum(sa * g, axis=-1), axis=0)  # (H, P, R) . (H, 1, R)
    o = jnp.broadcast_to(obs, (p, *obs.shape))
    e = jnp.broadcast_to(example, (p, *example.shape))
    return impl.score(params, o, actions, e)


@partial(jax.jit, static_argnums=(0, 5))
def cem_action(
    impl: AgentBase,
    params: dict[str, Any],
    obs: jax.Array,
    example: jax.Array,
    key: jax.Array,
    config: CEMConfig = PAPER_CEM,
) -> tuple[jax.Array, jax.Array]:
    """Jitted CEM action ``(action_dim,)`` and its score for one observation and example.

    ``config.compute_dtype`` must be concrete here (:class:`CEMPolicy` resolves ``"auto"``;
    :func:`resolved_cem_config` does it for a direct call)."""
    critic = getattr(impl, "critic", None)
    if config.scoring == "folded" and isinstance(critic, ContrastiveCritic):
        score_fn = folded_scorer(critic, params["critic"], obs, example, config.compute_dtype)
    else:
        score = partial(population_score, impl, params, obs, example=example)
        score_fn = lambda a: score(actions=a)  # noqa: E731
    return cem_maximize(score_fn, key, impl.spec.action_dim, config)


def resolved_cem_config(config: CEMConfig, agent: Any) -> CEMConfig:
    """``config`` with ``compute_dtype="auto"`` resolved for this machine at the folded
    scorer's shapes: (population, widest critic hidden layer) (laeo_algo.dtype_choice)."""
    if config.compute_dtype != "auto":
        return config
    hidden = getattr(agent.config, "critic_hidden", None) or (256,)
    dtype = resolve_compute_dtype("auto", rows=config.population, width=max(hidden))
    return dataclasses.replace(config, compute_dtype=dtype)  # type: ignore[arg-type]


class CEMPolicy:
    """A policy that runs CEM over an agent's critic each step, conditioned on one example.

    Usable by :func:`laeo_algo.evaluate` (``act(obs)``; ``reset()`` at each episode start). The
    key of step t of episode e is ``fold_in(fold_in(key, e), t)``: fresh randomness per step,
    reproducible per (key, episode, step).
    """

    def __init__(
        self, agent: Any, example: Any, config: CEMConfig | None = None, key: Any = 0
    ) -> None:
        """``agent``: a trained :class:`laeo_algo.Agent` with a critic score; ``example``: one
        success observation (state vector or image); ``key``: a PRNG key or an int seed."""
        self.agent = agent
        self.config = resolved_cem_config(config or CEMConfig(), agent)
        # The example and every observation enter the critic as the agent saw them in training
        # (standardised states, raw uint8 images).
        self.example = agent.normalize(example)
        if self.example.shape != tuple(agent.spec.obs_shape):
            raise ValueError(
                f"example shape {self.example.shape} != observation shape {agent.spec.obs_shape}"
            )
        self.key = jax.random.PRNGKey(key) if isinstance(key, int) else key
        self._episode, self._t = 0, 0
        self.last_score = float("nan")

    @classmethod
    def from_agent(
        cls, agent: Any, example_obs: Any, config: CEMConfig | None = None, seed: int = 0
    ) -> CEMPolicy:
        """``CEMPolicy(agent, example_obs, config, PRNGKey(seed))``."""
        return cls(agent, example_obs, config, jax.random.PRNGKey(seed))

    def reset(self) -> None:
        """Start a new episode (new key stream)."""
        self._episode += 1
        self._t = 0

    def act(self, obs: Any) -> np.ndarray:
        """CEM action for one observation."""
        key = jax.random.fold_in(jax.random.fold_in(self.key, self._episode), self._t)
        self._t += 1
        a, s = cem_action(
            self.agent.impl,
            self.agent.params,
            self.agent.normalize(obs),
            self.example,
            key,
            self.config,
        )
        self.last_score = float(s)
        return np.asarray(a)
