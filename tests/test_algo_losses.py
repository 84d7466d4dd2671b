"""Critic/actor losses against hand computations, gradient isolation, network equivalences."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent, critic_loss_from_logits, q_values
from laeo_algo.networks import ConvTorso, TanhGaussian
from laeo_algo.registry import get_config
from laeo_algo.sampling import Batch

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


@functools.lru_cache
def _agent(
    variant: str = "jensen", obs_dim: int = 3, act_dim: int = 2, n_ex: int = 5, heads: int = 2
) -> LAEOAgent:
    cfg = get_config(
        "small",
        critic_hidden=(16,),
        repr_dim=8,
        actor_hidden=(16,),
        num_critics=heads,
        actor_variant=variant,
        batch_size=6,
    )
    return LAEOAgent(cfg, DataSpec((obs_dim,), act_dim, False, n_ex))


@functools.lru_cache
def _init(agent: LAEOAgent):
    return jax.jit(agent.init)(jax.random.PRNGKey(0))


def _batch(seed: int = 0, b: int = 6, obs_dim: int = 3, act_dim: int = 2) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(
        obs=jnp.asarray(rng.standard_normal((b, obs_dim)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-1, 1, (b, act_dim)), jnp.float32),
        future=jnp.asarray(rng.standard_normal((b, obs_dim)), jnp.float32),
        episode=jnp.arange(b),
        offset=jnp.ones(b, jnp.int32),
    )


def _np_mlp(p: dict, x: np.ndarray) -> np.ndarray:
    """Numpy forward of one head of a stacked MLP param tree (layers Dense_0, Dense_1, ...)."""
    names = sorted(p, key=lambda s: int(s.split("_")[1]))
    for i, n in enumerate(names):
        x = x @ np.asarray(p[n]["kernel"]) + np.asarray(p[n]["bias"])
        if i + 1 < len(names):
            x = np.maximum(x, 0)
    return x


def _np_heads(params: dict, name: str, x: np.ndarray, heads: int) -> list[np.ndarray]:
    tree = (
        params["params"][name]["MLP_0"]
        if "MLP_0" in params["params"][name]
        else params["params"][name]
    )
    return [
        _np_mlp(jax.tree_util.tree_map(lambda a, h=h: np.asarray(a)[h], tree), x)
        for h in range(heads)
    ]


@pytest.mark.slow
def test_critic_loss_matches_numpy() -> None:
    agent = _agent()
    state = _init(agent)
    batch = _batch()
    loss, metrics, _ = jax.jit(agent.critic_loss)(state.params["critic"], batch)
    p = jax.device_get(state.params["critic"])
    obs, act, fut = (np.asarray(x, np.float64) for x in (batch.obs, batch.actions, batch.future))
    phis = _np_heads(p, "phi_net", np.concatenate([obs, act], 1), 2)
    psis = _np_heads(p, "psi_net", fut, 2)
    per_head = []
    for phi, psi in zip(phis, psis, strict=True):
        logits = phi @ psi.T  # logits[i, j] = f(s_i, a_i, s_f,j)
        labels = np.eye(len(obs))
        bce = -(
            labels * np.log(1 / (1 + np.exp(-logits)))
            + (1 - labels) * np.log(1 - 1 / (1 + np.exp(-logits)))
        )
        per_head.append(bce.mean())
    np.testing.assert_allclose(float(loss), np.mean(per_head), rtol=1e-5, atol=1e-6)
    assert float(metrics["critic_loss"]) == float(loss)


@pytest.mark.slow
def test_critic_loss_known_value() -> None:
    # logits 0 everywhere -> log 2; perfect separation -> ~0.
    assert float(critic_loss_from_logits(jnp.zeros((2, 4, 4)))) == pytest.approx(
        np.log(2), rel=1e-6
    )
    big = 50.0 * (2 * jnp.eye(4) - 1)
    assert float(critic_loss_from_logits(big[None])) < 1e-10


@pytest.mark.slow
def test_logsumexp_variant_equals_definition() -> None:
    agent = _agent("logsumexp", n_ex=7)
    state = _init(agent)
    cp = state.params["critic"]
    batch = _batch(1)
    ex = jax.random.normal(jax.random.PRNGKey(2), (7, 3))
    q = jax.jit(lambda cp, o, a, e: q_values(agent.critic, cp, o, a, e, "logsumexp"))(
        cp, batch.obs, batch.actions, ex
    )
    # Definition: min_h logsumexp_k f_h(s_i, a_i, s*_k), by explicit loops over rows and examples.
    f = jax.jit(agent.critic.apply)
    want = np.zeros(6)
    for i in range(6):
        per_head = np.stack(
            [np.asarray(f(cp, batch.obs[i], batch.actions[i], ex[k])) for k in range(7)], -1
        )  # (H, N)
        want[i] = np.min(np.log(np.sum(np.exp(per_head.astype(np.float64)), -1)))
    np.testing.assert_allclose(np.asarray(q), want, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
def test_jensen_variant_equals_definition() -> None:
    agent = _agent("jensen", n_ex=7)
    state = _init(agent)
    cp = state.params["critic"]
    batch = _batch(1)
    ex = jax.random.normal(jax.random.PRNGKey(2), (7, 3))
    idx = jnp.array([0, 3, 6, 6, 2, 1])
    q = q_values(agent.critic, cp, batch.obs, batch.actions, ex, "jensen", idx)
    want = np.min(np.asarray(agent.critic.apply(cp, batch.obs, batch.actions, ex[idx])), 0)
    np.testing.assert_allclose(np.asarray(q), want, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["jensen", "logsumexp"])
def test_actor_loss_gives_no_critic_gradient(variant: str) -> None:
    agent = _agent(variant)
    state = _init(agent)
    batch, ex = _batch(), jax.random.normal(jax.random.PRNGKey(3), (5, 3))

    def f(critic_params):
        return agent.actor_loss(
            state.params["actor"], critic_params, batch, ex, jax.random.PRNGKey(4)
        )[0]

    g = jax.jit(jax.grad(f))(state.params["critic"])
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(g))
    # ...while the actor does get a gradient through q (not only through the BC term).
    ga = jax.jit(
        jax.grad(
            lambda ap: agent.actor_loss(
                ap, state.params["critic"], batch, ex, jax.random.PRNGKey(4)
            )[0]
        )
    )(state.params["actor"])
    assert any(float(jnp.abs(x).max()) > 0 for x in jax.tree_util.tree_leaves(ga))


@pytest.mark.slow
def test_update_critic_grads_equal_pure_critic_loss_grads() -> None:
    # The joint backward pass must give the critic exactly its NCE gradient.
    agent = _agent()
    state = _init(agent)
    batch, ex = _batch(), jax.random.normal(jax.random.PRNGKey(3), (5, 3))

    def total(params):
        c, _, h = agent.critic_loss(params["critic"], batch)
        a, _ = agent.actor_loss(
            params["actor"], params["critic"], batch, ex, jax.random.PRNGKey(4), h
        )
        return c + a

    g_joint = jax.jit(jax.grad(total))(state.params)["critic"]
    g_critic = jax.jit(jax.grad(lambda cp: agent.critic_loss(cp, batch)[0]))(state.params["critic"])
    for a, b in zip(
        jax.tree_util.tree_leaves(g_joint), jax.tree_util.tree_leaves(g_critic), strict=True
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-8)


@pytest.mark.slow
def test_actor_loss_formula() -> None:
    agent = _agent("jensen")
    state = _init(agent)
    batch, ex = _batch(), jax.random.normal(jax.random.PRNGKey(3), (5, 3))
    loss, m = jax.jit(agent.actor_loss)(
        state.params["actor"], state.params["critic"], batch, ex, jax.random.PRNGKey(4)
    )
    assert float(loss) == pytest.approx(0.5 * float(m["bc_nll"]) - 0.5 * float(m["q"]), rel=1e-5)


def test_tanh_gaussian_log_prob_and_saturation() -> None:
    d = TanhGaussian(jnp.array([[0.3, -0.2]]), jnp.array([[0.5, 1.2]]))
    a = jnp.array([[0.4, -0.7]])
    u = np.arctanh(np.asarray(a, np.float64))
    mu, sd = np.array([0.3, -0.2]), np.array([0.5, 1.2])
    want = np.sum(
        -0.5 * ((u - mu) / sd) ** 2
        - np.log(sd)
        - 0.5 * np.log(2 * np.pi)
        - np.log(1 - np.tanh(u) ** 2)
    )
    assert float(d.log_prob(a)[0]) == pytest.approx(want, rel=1e-5)
    # Saturated dataset actions (exactly +-1) stay finite thanks to the 0.999 clip.
    assert np.isfinite(float(d.log_prob(jnp.array([[1.0, -1.0]]))[0]))
    s = d.sample(jax.random.PRNGKey(0))
    assert s.shape == (1, 2) and float(jnp.abs(s).max()) < 1


@pytest.mark.slow
def test_actor_min_std() -> None:
    agent = _agent()
    state = _init(agent)
    dist = agent.actor.apply(state.params["actor"], 100 * jnp.ones((4, 3)))
    assert float(dist.std.min()) >= 0.1


@pytest.mark.slow
@pytest.mark.parametrize("layers", [((32, 8, 4), (64, 4, 2), (64, 3, 1)), ((8, 3, 2), (4, 5, 1))])
def test_im2col_torso_equals_xla_conv(layers) -> None:
    x = jax.random.randint(jax.random.PRNGKey(0), (3, 64, 64, 3), 0, 256).astype(jnp.uint8)
    if layers[0][1] == 3:
        x = x[:, :15, :13]  # odd sizes exercise asymmetric SAME padding
    xla = ConvTorso(layers, "xla")
    params = jax.jit(xla.init)(jax.random.PRNGKey(1), x)
    y1 = jax.jit(xla.apply)(params, x)
    y2 = jax.jit(ConvTorso(layers, "im2col").apply)(params, x)
    if layers[0][1] == 8:
        assert y1.shape == (3, 4096)
    np.testing.assert_allclose(np.asarray(y1), np.asarray(y2), rtol=1e-4, atol=1e-4)


@pytest.mark.slow
def test_image_critic_shares_one_torso() -> None:
    cfg = get_config(
        "small", critic_hidden=(16,), repr_dim=8, actor_hidden=(16,), conv_layers=((4, 4, 2),)
    )
    agent = LAEOAgent(cfg, DataSpec((16, 16, 1), 2, True, 3))
    state = _init(agent)
    critic_convs = [
        k
        for k in jax.tree_util.tree_flatten_with_path(state.params["critic"])[0]
        if "conv" in jax.tree_util.keystr(k[0])
    ]
    assert (
        len(critic_convs) == 2
    )  # one kernel + one bias: a single torso for state, future and both heads
    assert "encoder" in state.params["critic"]["params"]
    assert any(
        "Encoder" in k or "encoder" in k for k in state.params["actor"]["params"]
    )  # actor's own torso
