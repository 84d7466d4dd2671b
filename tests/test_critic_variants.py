"""LAEO's critic variants: the TD InfoNCE loss against hand computations and against the
closed-form occupancy of a tabular MDP, the agent's TD update, and the diagnostics' AUC."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import (
    LAEOAgent,
    action_negative_loss,
    critic_loss_from_logits,
    one_step_logits,
    td_infonce_loss,
)
from laeo_algo.diagnostics import roc_auc
from laeo_algo.registry import get_config
from laeo_algo.sampling import Batch

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _np_softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - x.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _np_td_infonce(logits, positive, target, discount, penalty):
    """The loss written out in numpy, row by row."""
    h, b, _ = logits.shape
    w = _np_softmax(target)
    total, lse2 = 0.0, []
    for k in range(h):
        for i in range(b):
            first = logits[k, i].copy()
            first[i] = positive[k, i]
            lse1 = np.log(np.exp(first).sum())
            lse_f = np.log(np.exp(logits[k, i]).sum())
            one_step = lse1 - first[i]
            bootstrap = -(w[i] * (logits[k, i] - lse_f)).sum()
            total += (1 - discount) * one_step + discount * bootstrap
            lse2 += [lse1**2, lse_f**2]
    return total / (h * b) + penalty * np.mean(lse2)


def _fixed(seed: int = 0, h: int = 2, b: int = 4, m: int = 6):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(h, b, m)),
        rng.normal(size=(h, b)),
        rng.normal(size=(b, m)),
    )


@pytest.mark.parametrize("penalty", [0.0, 0.1])
def test_td_infonce_loss_value_matches_numpy(penalty: float) -> None:
    logits, positive, target = _fixed()
    got = td_infonce_loss(
        jnp.asarray(logits), jnp.asarray(positive), jnp.asarray(target), 0.9, penalty
    )
    want = _np_td_infonce(logits, positive, target, 0.9, penalty)
    np.testing.assert_allclose(float(got), want, rtol=1e-5)


def test_td_infonce_loss_gradient_is_softmax_minus_labels() -> None:
    logits, positive, target = _fixed(1)
    h, b, m = logits.shape
    g_logits, g_pos, g_target = jax.grad(td_infonce_loss, argnums=(0, 1, 2))(
        jnp.asarray(logits), jnp.asarray(positive), jnp.asarray(target), 0.8, 0.0
    )
    # d/d(logits) of a softmax cross-entropy is softmax - labels, weighted and averaged.
    w = _np_softmax(target)
    first = logits.copy()
    idx = np.arange(b)
    first[:, idx, idx] = positive
    p1, p2 = _np_softmax(first), _np_softmax(logits)
    eye = np.eye(b, m)
    want_first = 0.2 * (p1 - eye)  # gradient of the one-step term w.r.t. its own logits
    want_logits = 0.8 * (p2 - w) + np.where(eye.astype(bool), 0.0, want_first)
    want_pos = want_first[:, idx, idx]
    np.testing.assert_allclose(np.asarray(g_logits), want_logits / (h * b), atol=1e-6)
    np.testing.assert_allclose(np.asarray(g_pos), want_pos / (h * b), atol=1e-6)
    # The TD weights are held constant: no gradient reaches the target logits.
    assert np.all(np.asarray(g_target) == 0.0)


def test_one_step_logits_put_the_positive_on_the_diagonal() -> None:
    logits, positive, _ = _fixed(2)
    out = np.asarray(one_step_logits(jnp.asarray(logits), jnp.asarray(positive)))
    b = logits.shape[1]
    np.testing.assert_allclose(out[:, np.arange(b), np.arange(b)], positive, rtol=1e-6)
    off = ~np.eye(b, logits.shape[2], dtype=bool)
    np.testing.assert_allclose(out[:, off], logits[:, off], rtol=1e-6)


def _tabular_mdp(n_states: int = 4, n_actions: int = 2, seed: int = 0):
    rng = np.random.default_rng(seed)
    p = rng.dirichlet(np.full(n_states, 0.5), size=(n_states, n_actions))  # P(s'|s, a)
    pi = rng.dirichlet(np.ones(n_actions), size=n_states)  # pi(a|s)
    return p, pi


def _occupancy(p: np.ndarray, pi: np.ndarray, discount: float) -> np.ndarray:
    """p^pi(g|s, a) = (1 - g) sum_k g^(k-1) P(s_{t+k} = g | s, a): the closed form
    M = (1 - g) (I - g P Pi)^-1 P over (s, a) rows."""
    n, a = pi.shape
    p_sa = p.reshape(n * a, n)  # (s, a) -> s'
    big_pi = np.zeros((n, n * a))  # s' -> (s', a')
    for s in range(n):
        big_pi[s, s * a : (s + 1) * a] = pi[s]
    occ = (1 - discount) * np.linalg.solve(np.eye(n * a) - discount * p_sa @ big_pi, p_sa)
    return occ.reshape(n, a, n)


def test_td_infonce_recovers_the_tabular_occupancy() -> None:
    """A table f(s, a, g) trained by the loss on sampled transitions, next actions of a fixed
    policy and uniform candidate futures converges to softmax_g f = p^pi(g|s, a)."""
    n, a, discount, batch, cands = 4, 2, 0.6, 256, 256
    p, pi = _tabular_mdp(n, a)
    want = _occupancy(p, pi, discount)
    cum_p, cum_pi = jnp.asarray(np.cumsum(p, -1)), jnp.asarray(np.cumsum(pi, -1))
    opt = optax.adam(0.03)

    def loss_fn(table, target, key):
        k_s, k_a, k_n, k_na, k_g = jax.random.split(key, 5)
        s = jax.random.randint(k_s, (batch,), 0, n)
        act = jax.random.randint(k_a, (batch,), 0, a)
        nxt = jnp.sum(jax.random.uniform(k_n, (batch, 1)) > cum_p[s, act], -1).clip(0, n - 1)
        nxt_a = jnp.sum(jax.random.uniform(k_na, (batch, 1)) > cum_pi[nxt], -1).clip(0, a - 1)
        goals = jax.random.randint(k_g, (cands,), 0, n)  # q(g) uniform
        logits = table[s, act][:, goals][None]
        positive = table[s, act, nxt][None]
        target_logits = target[nxt, nxt_a][:, goals]
        return td_infonce_loss(logits, positive, target_logits, discount)

    @jax.jit
    def step(carry, key):
        table, target, opt_state = carry
        grads = jax.grad(loss_fn)(table, target, key)
        upd, opt_state = opt.update(grads, opt_state)
        table = optax.apply_updates(table, upd)
        target = 0.9 * target + 0.1 * table
        return (table, target, opt_state), None

    table = jnp.zeros((n, a, n))
    carry = (table, table, opt.init(table))
    keys = jax.random.split(jax.random.PRNGKey(0), 3000)
    carry, _ = jax.lax.scan(step, carry, keys)
    # Average the last iterates' softmax to take out the SGD noise.
    tail = []
    for key in jax.random.split(jax.random.PRNGKey(1), 20):
        carry, _ = jax.lax.scan(step, carry, jax.random.split(key, 25))
        tail.append(np.asarray(jax.nn.softmax(carry[0], axis=-1)))
    got = np.mean(tail, axis=0)
    np.testing.assert_allclose(got, want, atol=0.03)
    # And it is not the one-step distribution nor the Monte Carlo occupancy of another policy.
    assert np.abs(want - p).max() > 0.1
    other = _occupancy(p, 1.0 - pi, discount)
    assert np.abs(got - other).max() > 0.05


@functools.lru_cache
def _td_agent() -> LAEOAgent:
    cfg = get_config(
        "small",
        critic_hidden=(16,),
        repr_dim=8,
        actor_hidden=(16,),
        batch_size=6,
        critic_variant="td_infonce",
        td_example_goals=2,
        target_tau=0.25,
    )
    return LAEOAgent(cfg, DataSpec((3,), 2, False, 5))


def _batch(seed: int = 0, b: int = 6) -> Batch:
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.standard_normal(s), jnp.float32)  # noqa: E731
    return Batch(
        obs=f(b, 3),
        actions=jnp.asarray(rng.uniform(-1, 1, (b, 2)), jnp.float32),
        future=f(b, 3),
        episode=jnp.arange(b),
        offset=jnp.ones(b, jnp.int32),
        next_obs=f(b, 3),
    )


def test_td_critic_loss_trains_only_the_online_critic() -> None:
    agent = _td_agent()
    state = agent.init(jax.random.PRNGKey(0))
    batch, examples = _batch(), jnp.asarray(np.random.default_rng(3).standard_normal((5, 3)))
    p = state.params

    def loss(critic, target, actor):
        return agent.td_critic_loss(critic, target, actor, batch, examples, jax.random.PRNGKey(1))[
            0
        ]

    g_c, g_t, g_a = jax.grad(loss, argnums=(0, 1, 2))(p["critic"], p["target_critic"], p["actor"])
    norm = lambda g: sum(float(jnp.sum(x**2)) for x in jax.tree_util.tree_leaves(g))  # noqa: E731
    assert norm(g_c) > 0
    assert norm(g_t) == 0.0 and norm(g_a) == 0.0
    # The example goals join the candidates: the loss depends on the examples.
    other = examples + 1.0
    l1 = agent.td_critic_loss(
        p["critic"], p["target_critic"], p["actor"], batch, examples, jax.random.PRNGKey(1)
    )[0]
    l2 = agent.td_critic_loss(
        p["critic"], p["target_critic"], p["actor"], batch, other, jax.random.PRNGKey(1)
    )[0]
    assert float(l1) != float(l2)


def test_td_update_moves_the_target_by_tau() -> None:
    from laeo_algo.sampling import DeviceData

    agent = _td_agent()
    rng = np.random.default_rng(0)
    e, t = 8, 5
    data = DeviceData(
        obs=jnp.asarray(rng.standard_normal((e * (t + 1), 3)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-1, 1, (e * t, 2)), jnp.float32),
        lengths=jnp.full((e,), t, jnp.int32),
        obs_starts=jnp.arange(e, dtype=jnp.int32) * (t + 1),
        act_starts=jnp.arange(e, dtype=jnp.int32) * t,
        examples=jnp.asarray(rng.standard_normal((5, 3)), jnp.float32),
    )
    state = agent.init(jax.random.PRNGKey(0))
    new, metrics = jax.jit(agent.update)(state, data)
    assert np.isfinite(float(metrics["critic_loss"]))
    old_t, new_c, new_t = (
        jax.tree_util.tree_leaves(x)
        for x in (state.params["target_critic"], new.params["critic"], new.params["target_critic"])
    )
    for o, c, n in zip(old_t, new_c, new_t, strict=True):
        np.testing.assert_allclose(
            np.asarray(n), 0.75 * np.asarray(o) + 0.25 * np.asarray(c), atol=1e-6
        )


def test_td_variant_validates_its_fields() -> None:
    with pytest.raises(ValueError, match="critic_variant"):
        get_config("small", critic_variant="td")
    with pytest.raises(ValueError, match="target_tau"):
        get_config("small", critic_variant="td_infonce", target_tau=0.0)


def test_roc_auc_equals_pair_counting() -> None:
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 5, 60).astype(float)  # ties on purpose
    labels = rng.random(60) < 0.3
    pos, neg = scores[labels], scores[~labels]
    want = np.mean([(p > q) + 0.5 * (p == q) for p in pos for q in neg])
    assert roc_auc(scores, labels) == pytest.approx(want)
    assert roc_auc(scores, np.zeros(60, bool)) is None
    assert roc_auc(np.arange(4.0), [False, False, True, True]) == 1.0


def test_action_negatives_add_swapped_action_logits_labelled_zero() -> None:
    cfg = dict(critic_hidden=(16,), repr_dim=8, actor_hidden=(16,), batch_size=6)
    plain = LAEOAgent(get_config("small", **cfg), DataSpec((3,), 2, False, 5))
    with_neg = LAEOAgent(
        get_config("small", action_negative_weight=0.5, **cfg), DataSpec((3,), 2, False, 5)
    )
    state = plain.init(jax.random.PRNGKey(0))
    batch = _batch(4)
    p = state.params["critic"]
    base, _, _ = plain.critic_loss(p, batch)
    total, metrics, _ = with_neg.critic_loss(p, batch)
    # By hand: f(s_i, a_{i-1}, f_i) from the critic's row-wise score, sigmoid CE against 0.
    swapped = jnp.roll(batch.actions, 1, axis=0)
    neg = np.asarray(plain.critic.apply(p, batch.obs, swapped, batch.future), np.float64)
    want_extra = np.mean(np.log1p(np.exp(neg)))
    np.testing.assert_allclose(float(metrics["action_negative_loss"]), want_extra, rtol=1e-5)
    np.testing.assert_allclose(float(total), float(base) + 0.5 * want_extra, rtol=1e-5)
    # The paper's loss itself is unchanged by the option's code path.
    logits = jnp.einsum(
        "hir,hjr->hij",
        plain.critic.apply(p, batch.obs, batch.actions, method=plain.critic.phi),
        plain.critic.apply(p, batch.future, method=plain.critic.psi),
    )
    np.testing.assert_allclose(float(base), float(critic_loss_from_logits(logits)), rtol=1e-6)
    # Its gradient pushes swapped-action logits down: d/dlogit = sigmoid(logit) / n > 0.
    g = jax.grad(action_negative_loss)(jnp.asarray(neg))
    np.testing.assert_allclose(np.asarray(g), 1 / (1 + np.exp(-neg)) / neg.size, rtol=1e-5)
    with pytest.raises(ValueError, match="mc_nce"):
        get_config("small", action_negative_weight=1.0, critic_variant="td_infonce")
    with pytest.raises(ValueError, match=">= 0"):
        get_config("small", action_negative_weight=-1.0)


@pytest.mark.slow
def test_a_checkpoint_from_before_the_variant_fields_still_resumes(tmp_path) -> None:
    """Config fields added later (critic_variant, action_negative_weight, ...) take their
    defaults when an older checkpoint is resumed, so the run continues bit for bit."""
    from algo_helpers import point_dataset, tiny

    import laeo_algo

    ds = point_dataset(seed=1, episodes=30, horizon=10, n_examples=5)
    cfg = tiny("laeo")

    def run(steps, **kw):
        return laeo_algo.fit(ds, cfg, steps=steps, seed=1, eval_every=0, progress=False, **kw)

    full = run(40)
    run(20, checkpoint_dir=tmp_path, checkpoint_every=20)
    old = laeo_algo.load_agent(tmp_path)
    new_fields = (
        "critic_variant",
        "target_tau",
        "td_logsumexp_penalty",
        "td_example_goals",
        "action_negative_weight",
    )
    for f in new_fields:
        old.meta["config"].pop(f)
    old.save(tmp_path / "checkpoint.msgpack")
    resumed = run(40, checkpoint_dir=tmp_path, checkpoint_every=20)
    assert resumed.step == 40
    for a, b in zip(
        jax.tree_util.tree_leaves(jax.device_get(full.state.params)),
        jax.tree_util.tree_leaves(jax.device_get(resumed.state.params)),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    # A config that really differs is still refused.
    with pytest.raises(laeo_algo.RunError, match="config differs"):
        laeo_algo.fit(
            ds,
            cfg.replace(critic_lr=1e-5),
            steps=60,
            seed=1,
            eval_every=0,
            progress=False,
            checkpoint_dir=tmp_path,
        )
