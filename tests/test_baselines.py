"""Baselines (ORIL, PURL, TD3+BC oracle, BC, GCRL): losses, reward, TD target, oracle isolation,
end-to-end training/evaluation/checkpoints for every method."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import PointEnv, point_dataset, tiny

import laeo_algo
from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.oril import bce_loss
from laeo_algo.agents.purl import pu_loss
from laeo_algo.registry import AGENTS, CONFIG_CLASSES, METHODS, get_config
from laeo_algo.sampling import device_data, sample_transitions

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _fit(ds, method: str, steps: int = 20, **kw):
    cfg = kw.pop("config", None) or tiny(method)
    return laeo_algo.fit(ds, cfg, method=method, steps=steps, eval_every=0, progress=False, **kw)


def _with_success(ds, success):
    return dataclasses.replace(ds, train=dataclasses.replace(ds.train, success=success))


def _leaves(agent):
    return jax.tree_util.tree_leaves(jax.device_get((agent.state.params, agent.state.opt_state)))


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b), strict=True))


@pytest.fixture(scope="module")
def ds():
    return point_dataset(seed=1, episodes=60, horizon=20, n_examples=10)


# --------------------------------------------------------------------------- losses and configs
def _softplus(x):
    return np.log1p(np.exp(-np.abs(x))) + np.maximum(x, 0)


def test_bce_and_pu_losses_match_numpy() -> None:
    pos = np.array([2.0, -0.5, 0.3], np.float32)
    neg = np.array([-1.0, 0.7, -3.0, 0.1], np.float32)
    sig = lambda z: 1 / (1 + np.exp(-z))  # noqa: E731
    bce = 0.5 * (np.mean(-np.log(sig(pos))) + np.mean(-np.log(1 - sig(neg))))
    np.testing.assert_allclose(bce_loss(jnp.asarray(pos), jnp.asarray(neg)), bce, rtol=1e-6)
    for eta in (0.5, 0.2):
        pu = eta * np.mean(-np.log(sig(pos))) + max(
            0.0, np.mean(-np.log(1 - sig(neg))) - eta * np.mean(-np.log(1 - sig(pos)))
        )
        np.testing.assert_allclose(pu_loss(jnp.asarray(pos), jnp.asarray(neg), eta), pu, rtol=1e-6)
    # The non-negative clamp: unlabeled already scored negative, positives confidently positive
    # but with a large E_P[-log(1-D)]: the negative-risk term is clamped to 0.
    pos2, neg2 = np.array([4.0, 5.0], np.float32), np.array([-6.0, -5.0], np.float32)
    assert np.mean(_softplus(neg2)) - 0.5 * np.mean(_softplus(pos2)) < 0
    np.testing.assert_allclose(
        pu_loss(jnp.asarray(pos2), jnp.asarray(neg2), 0.5),
        0.5 * np.mean(_softplus(-pos2)),
        rtol=1e-6,
    )


def test_registry_and_presets() -> None:
    assert set(METHODS) == {"laeo", "gcrl", "bc", "td3bc_oracle", "oril", "purl", "bc_success"}
    for m in METHODS:
        assert AGENTS[m].config_class is CONFIG_CLASSES[m] and AGENTS[m].name == m
        for preset in ("paper", "small"):
            assert type(get_config(preset, method=m)) is CONFIG_CLASSES[m]
        assert get_config("small", method=m).batch_size == 256
    p = get_config("paper", method="purl")
    assert (p.discount, p.policy_noise, p.noise_clip, p.policy_delay, p.tau, p.alpha) == (
        0.99,
        0.2,
        0.5,
        2,
        0.005,
        0.5,
    )
    assert (p.reward_hidden, p.reward_lr, p.pu_eta, p.actor_lr, p.critic_lr) == (
        (1024, 1024),
        1e-4,
        0.5,
        3e-4,
        3e-4,
    )
    assert (p.batch_size, p.image_batch_size, p.layer_norm, p.num_critics) == (1024, 256, True, 2)
    assert get_config("paper", method="gcrl").goal_average == "policy"
    assert get_config(get_config("small", method="oril")).reward_lr == 1e-4  # method inferred
    with pytest.raises(TypeError):
        get_config(get_config("small", method="oril"), method="purl")
    with pytest.raises(KeyError):
        get_config("small", method="nope")
    with pytest.raises(ValueError):
        get_config("paper", method="purl", pu_eta=1.5)


def test_presets_are_the_documented_values_for_every_method() -> None:
    # docs/algorithm.md "Presets": small = one shared set + each method's 256-unit networks.
    for m in METHODS:
        small, paper = get_config("small", method=m), get_config("paper", method=m)
        shared = (small.batch_size, small.image_batch_size, small.steps, small.steps_per_call)
        assert shared == (256, 64, 20_000, 50), m
        assert (small.compute_dtype, small.conv_impl, small.num_success_examples) == (
            "auto",
            "im2col",
            None,
        )
        assert small.conv_layers == ((16, 8, 4), (32, 4, 2)) and paper.compute_dtype == "auto"
        for f in ("critic_hidden", "actor_hidden", "reward_hidden"):
            if hasattr(small, f):
                assert (getattr(small, f), getattr(paper, f)) == ((256, 256), (1024, 1024)), (m, f)
        assert get_config("paper_im2col", method=m) == paper.replace(conv_impl="im2col")
        assert laeo_algo.METHOD_PRESETS[m] is AGENTS[m].presets
    assert get_config("small").repr_dim == get_config("small", method="gcrl").repr_dim == 64


# --------------------------------------------------------------------------- learned reward
@pytest.mark.slow
@pytest.mark.parametrize("method", ["oril", "purl"])
def test_learned_reward_ranks_success_above_failures(method) -> None:
    data = point_dataset(seed=3, episodes=100, horizon=20, n_examples=20)
    agent = _fit(data, method, steps=400, config=tiny(method, steps_per_call=100))
    obs = data.train.observations
    logits = np.asarray(agent.impl.reward_model.logits(agent.params, agent.normalize(obs)))
    ex = np.asarray(
        agent.impl.reward_model.logits(
            agent.params, agent.normalize(data.success_examples.observations)
        )
    )
    failed = logits[~data.train.success]
    # AUC of success examples vs failed dataset states.
    auc = np.mean(ex[:, None] > failed[None, :])
    assert auc > 0.95, auc
    assert np.mean(ex) > np.mean(failed) + 1.0


@pytest.mark.slow
def test_td_target_uses_learned_reward_not_the_oracle(ds) -> None:
    # Data that carries the oracle flags, INVERTED: the ORIL target must ignore them.
    cfg = tiny("oril", policy_noise=0.0)  # no smoothing noise, so the target is computable here
    agent = _fit(ds, "oril", steps=30, config=cfg)
    impl, params = agent.impl, agent.params
    ex = ds.select_success_examples(None)
    honest = device_data(ds.train, ex, use_images=False, with_success=True)
    inverted = honest.replace(success=~honest.success)
    key = jax.random.PRNGKey(7)
    b_h, b_i = sample_transitions(key, honest, 64), sample_transitions(key, inverted, 64)
    y_h, r_h = impl.td_target(params, b_h, key)
    y_i, _ = impl.td_target(params, b_i, key)
    np.testing.assert_array_equal(np.asarray(y_h), np.asarray(y_i))
    # y = sigmoid(D(s')) + gamma * min_h Q'_h(s', pi'(s')), by hand from the networks.
    r = jax.nn.sigmoid(impl.reward_model.net.apply(params["reward"], b_h.next_obs))
    a2 = impl.actor.apply(params["target_actor"], b_h.next_obs)
    q2 = jnp.min(impl.critic.apply(params["target_critic"], b_h.next_obs, a2), axis=0)
    np.testing.assert_allclose(np.asarray(y_h), np.asarray(r + 0.99 * q2), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r_h), np.asarray(r), rtol=1e-6)
    # The oracle agent, same networks, does read the flags (and they flip its reward).
    oracle = AGENTS["td3bc_oracle"](tiny("td3bc_oracle", policy_noise=0.0), impl.spec)
    _, ro_h = oracle.td_target(params, b_h, key)
    _, ro_i = oracle.td_target(params, b_i, key)
    np.testing.assert_array_equal(np.asarray(ro_h), 1.0 - np.asarray(ro_i))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["laeo", "gcrl", "bc", "oril", "purl"])
def test_only_the_oracle_reads_success(ds, method) -> None:
    # Removing or inverting the oracle flags changes nothing bit-for-bit for the other methods.
    base = _fit(ds, method)
    assert not AGENTS[method].needs_success
    assert _same(base, _fit(_with_success(ds, None), method))
    assert _same(base, _fit(_with_success(ds, ~ds.train.success), method))
    assert device_data(ds.train, ds.success_examples, use_images=False).success is None


@pytest.mark.slow
def test_oracle_requires_and_uses_success(ds) -> None:
    assert AGENTS["td3bc_oracle"].needs_success
    with pytest.raises(ValueError, match="success"):
        _fit(_with_success(ds, None), "td3bc_oracle")
    a = _fit(ds, "td3bc_oracle")
    assert not _same(a, _fit(_with_success(ds, ~ds.train.success), "td3bc_oracle"))


def test_bc_success_trains_on_the_succeeding_episodes_only(ds) -> None:
    assert AGENTS["bc_success"].needs_success
    ok = ds.train.episode_success()
    assert 0 < ok.sum() < len(ok)
    raw = {"normalize_obs": False}  # the statistics would come from different splits
    filtered = _fit(ds, "bc_success", seed=3, config=tiny("bc_success", **raw))
    # The same as BC on a dataset that holds only those episodes...
    only_ok = dataclasses.replace(ds, train=ds.train.select_episodes(ok))
    plain = _fit(only_ok, "bc", seed=3, config=tiny("bc", **raw))
    obs = ds.train.observations[:5]
    np.testing.assert_allclose(filtered.act(obs), plain.act(obs), rtol=1e-5, atol=1e-6)
    # ...and not BC on all episodes.
    everything = _fit(ds, "bc", seed=3, config=tiny("bc", **raw))
    assert not np.allclose(filtered.act(obs), everything.act(obs))
    with pytest.raises(laeo_algo.RunError, match="no episode"):
        _fit(_with_success(ds, np.zeros_like(ds.train.success)), "bc_success")


# --------------------------------------------------------------------------- TD3+BC mechanics
@pytest.mark.slow
def test_policy_delay_and_targets(ds) -> None:
    impl = AGENTS["oril"](tiny("oril"), DataSpec((2,), 2, False, 10))
    data = device_data(ds.train, ds.success_examples, use_images=False)
    s0 = impl.init(jax.random.PRNGKey(0))
    step = jax.jit(impl.update)
    s1, m = step(s0, data)  # step 0: actor + targets update
    s2, _ = step(s1, data)  # step 1: critic + reward only

    def changed(a, b, k):
        return any(
            not np.array_equal(x, y)
            for x, y in zip(
                jax.tree_util.tree_leaves(a.params[k]),
                jax.tree_util.tree_leaves(b.params[k]),
                strict=True,
            )
        )

    assert all(changed(s0, s1, k) for k in ("critic", "actor", "target_critic", "reward"))
    assert changed(s1, s2, "critic") and changed(s1, s2, "reward")
    assert not changed(s1, s2, "actor") and not changed(s1, s2, "target_actor")
    assert not changed(s1, s2, "target_critic")
    assert all(np.isfinite(float(v)) for v in m.values())


# --------------------------------------------------------------------------- GCRL averaging
@pytest.mark.slow
@pytest.mark.parametrize("average", ["policy", "pre_tanh"])
def test_gcrl_averaged_policy_is_a_valid_action(ds, average) -> None:
    agent = _fit(ds, "gcrl", config=tiny("gcrl", goal_average=average))
    obs = ds.train.observations[:5]
    a = agent.act(obs)
    assert a.shape == (5, 2) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    assert agent.act(obs[0]).shape == (2,)
    # It is exactly the documented average over the stored success examples.
    # (Networks see standardised observations: the stored goals are the standardised examples.)
    goals = np.asarray(agent.normalize(ds.success_examples.observations))
    np.testing.assert_array_equal(np.asarray(agent.params["goals"]), goals)
    o = np.repeat(np.asarray(agent.normalize(obs[:1])), len(goals), 0)
    mu = np.asarray(
        agent.impl.actor.apply(agent.params["actor"], np.concatenate([o, goals], -1)).mean
    )
    want = np.tanh(mu.mean(0)) if average == "pre_tanh" else np.tanh(mu).mean(0)
    np.testing.assert_allclose(a[0], want, rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_every_method_trains_evaluates_resumes_and_loads(ds, method, tmp_path) -> None:
    full = _fit(ds, method, steps=40, seed=2)
    _fit(ds, method, steps=20, seed=2, checkpoint_dir=tmp_path, checkpoint_every=20)
    resumed = _fit(ds, method, steps=40, seed=2, checkpoint_dir=tmp_path, checkpoint_every=20)
    assert resumed.step == 40 and _same(full, resumed)
    loaded = laeo_algo.load_agent(tmp_path)
    assert loaded.meta["agent"] == method and type(loaded.impl) is type(full.impl)
    obs = ds.train.observations[:4]
    np.testing.assert_array_equal(loaded.act(obs), full.act(obs))
    a = full.act(obs)
    assert a.shape == (4, 2) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    res = laeo_algo.evaluate(loaded, PointEnv(10), episodes=2, seed=0)
    same = laeo_algo.evaluate(full, PointEnv(10), episodes=2, seed=0)
    assert res.episodes == 2 and res.success_rate == float(np.mean(res.successes))
    np.testing.assert_array_equal(res.successes, same.successes)  # the reloaded agent acts alike
    np.testing.assert_array_equal(res.first_success_step, same.first_success_step)
    assert all(np.isfinite(v) for k, v in full.log.metrics[-1].items() if "loss" in k)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["gcrl", "oril"])  # (BC's actor is LAEO's: tested there)
def test_image_datasets(method) -> None:
    data = point_dataset(seed=2, episodes=30, horizon=10, images=True, n_examples=8)
    agent = _fit(data, method, config=tiny(method, conv_impl="im2col"))
    assert agent.spec.is_image
    a = agent.act(data.train.images[:3])
    assert a.shape == (3, 2) and np.all(np.abs(a) <= 1)


@pytest.mark.slow
def test_cli_train_method(ds, tmp_path, monkeypatch) -> None:
    import laeo_data
    from laeo_algo import cli

    monkeypatch.setattr(laeo_data, "load", lambda name: ds)
    out = tmp_path / "run"
    args = "train point --method bc --preset small --steps 50 --eval-every 0 --no-progress"
    cli.main([*args.split(), "--out", str(out)])
    assert laeo_algo.load_agent(out).meta["agent"] == "bc"


@pytest.mark.slow
def test_oril_and_purl_beat_bc_on_point_reaching() -> None:
    """Small task: PointEnv, random-behaviour data (200 episodes x 30 steps, 50 examples in the
    goal disc); evaluation 50 episodes (seeds 1000..1049) with a 100-step limit, so a policy that
    heads for the goal at any speed can reach it while BC of random actions (mean ~ 0) cannot.
    TD3+BC's own alpha = 2.5 here (with the reference's 0.5 ORIL still wins, PURL ties BC: see
    docs/algorithm.md). Hidden 64, 4000 steps, seed 0; about a minute on 2 CPU cores."""
    data = point_dataset(seed=0, episodes=200, horizon=30, n_examples=50)
    rates = {}
    for method in ("bc", "oril", "purl"):
        ov = {"critic_hidden": (64, 64), "actor_hidden": (64, 64), "reward_hidden": (64, 64)}
        names = {f.name for f in dataclasses.fields(CONFIG_CLASSES[method])}
        kw = {k: v for k, v in {**ov, "alpha": 2.5, "steps_per_call": 100}.items() if k in names}
        agent = _fit(data, method, steps=4000, config=get_config("small", method=method, **kw))
        rates[method] = laeo_algo.evaluate(
            agent, PointEnv(100), episodes=50, seed=1000
        ).success_rate
    assert rates["oril"] > rates["bc"] + 0.2, rates
    assert rates["purl"] > rates["bc"], rates


def _fixed_transitions(spec: DataSpec, b: int = 16, seed: int = 0):
    from laeo_algo.sampling import Transitions

    rng = np.random.default_rng(seed)
    d = spec.obs_shape[0]
    return Transitions(
        obs=jnp.asarray(rng.standard_normal((b, d)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-1, 1, (b, spec.action_dim)), jnp.float32),
        next_obs=jnp.asarray(rng.standard_normal((b, d)), jnp.float32),
        next_success=None,
    )


@pytest.mark.slow
def test_td3bc_actor_loss_on_a_fixed_batch() -> None:
    """-(alpha / mean|Q|) mean Q(s, pi(s)) + mean (pi(s) - a)^2, Q the first critic head."""
    spec = DataSpec((3,), 2, False, 4)
    impl = AGENTS["td3bc_oracle"](tiny("td3bc_oracle", alpha=0.7), spec)
    params = impl.init(jax.random.PRNGKey(0)).params
    batch = _fixed_transitions(spec)
    loss, metrics = impl.actor_loss(params["actor"], params["critic"], batch)

    pi = np.asarray(impl.actor.apply(params["actor"], batch.obs))
    q = np.asarray(impl.critic.apply(params["critic"], batch.obs, jnp.asarray(pi)))[0]
    a = np.asarray(batch.actions)
    want = -(0.7 / np.mean(np.abs(q))) * np.mean(q) + np.mean((pi - a) ** 2)
    np.testing.assert_allclose(float(loss), want, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["bc_mse"]), np.mean((pi - a) ** 2), rtol=1e-5)
    # The normaliser alpha / mean|Q| is a constant of the gradient (stop_gradient): the actor
    # gradient equals that of the same formula with lambda fixed at its value.
    lmbda = 0.7 / np.mean(np.abs(q))

    def fixed(actor_params):
        p = impl.actor.apply(actor_params, batch.obs)
        qq = impl.critic.apply(params["critic"], batch.obs, p)[0]
        return -lmbda * jnp.mean(qq) + jnp.mean((p - batch.actions) ** 2)

    g1 = jax.grad(lambda ap: impl.actor_loss(ap, params["critic"], batch)[0])(params["actor"])
    g2 = jax.grad(fixed)(params["actor"])
    for x, y in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_gcrl_actor_loss_on_a_fixed_batch() -> None:
    """lambda NLL(a | s, g) - (1 - lambda) min_h f_h(s, a~pi(.|s, g), g), g the batch future."""
    from laeo_algo.sampling import Batch

    spec = DataSpec((3,), 2, False, 4)
    impl = AGENTS["gcrl"](tiny("gcrl", bc_coef=0.3), spec)
    params = impl.init(jax.random.PRNGKey(1)).params
    rng = np.random.default_rng(2)
    b = 8
    batch = Batch(
        obs=jnp.asarray(rng.standard_normal((b, 3)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-0.9, 0.9, (b, 2)), jnp.float32),
        future=jnp.asarray(rng.standard_normal((b, 3)), jnp.float32),
        episode=jnp.arange(b),
        offset=jnp.ones(b, jnp.int32),
    )
    key = jax.random.PRNGKey(5)
    loss, metrics = impl.actor_loss(params["actor"], params["critic"], batch, None, key)

    dist = impl.actor.apply(params["actor"], jnp.concatenate([batch.obs, batch.future], -1))
    a_pi = dist.sample(key)
    nll = -np.asarray(dist.log_prob(batch.actions, impl.config.log_prob_clip))
    # The critic's own row-wise score of (s_i, a_i, g_i), min over heads.
    q = np.asarray(impl.score(params, batch.obs, a_pi, batch.future))
    want = np.mean(0.3 * nll - 0.7 * q)
    np.testing.assert_allclose(float(loss), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(metrics["q"]), np.mean(q), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(metrics["bc_nll"]), np.mean(nll), rtol=1e-5)
