"""CEM: finds known maxima, stays finite on degenerate scores, works as an evaluate() policy."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import PointEnv, point_dataset

import laeo_algo
from laeo_algo.cem import CEMConfig, CEMPolicy, cem_maximize, folded_scorer, population_score

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


PAPER = CEMConfig()  # 10 rounds, population 10,000, elites 2,000, cov 2 I


def _run(score_fn, dim: int, cfg: CEMConfig = PAPER, seed: int = 0):
    fn = jax.jit(partial(cem_maximize, score_fn, action_dim=dim, config=cfg))
    a, s = fn(jax.random.PRNGKey(seed))
    return np.asarray(a), float(s)


def test_paper_defaults() -> None:
    assert (PAPER.iterations, PAPER.population, PAPER.elites, PAPER.init_var) == (
        10,
        10_000,
        2_000,
        2.0,
    )
    with pytest.raises(ValueError):
        CEMConfig(elites=20_000)
    assert (PAPER.scoring, PAPER.compute_dtype) == ("folded", "bfloat16")
    with pytest.raises(ValueError, match="scoring must be 'folded' or 'apply'"):
        CEMConfig(scoring="fast")
    with pytest.raises(ValueError, match="compute_dtype must be"):
        CEMConfig(compute_dtype="float16")


def test_finds_maximum_of_concave_score() -> None:
    target = jnp.array([0.3, -0.5, 0.1, 0.8])
    a, s = _run(lambda x: -jnp.sum((x - target) ** 2, axis=-1), 4)
    np.testing.assert_allclose(a, np.asarray(target), atol=1e-2)
    assert s <= 0 and s > -1e-3


def test_corner_maximum_and_collapsed_covariance_stay_finite() -> None:
    # Maximised at the corner (1, 1, -1): elites clip onto it and the covariance collapses.
    w = jnp.array([1.0, 1.0, -1.0])
    a, _ = _run(lambda x: x @ w, 3)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, [1.0, 1.0, -1.0], atol=1e-2)


@pytest.mark.parametrize(
    "score",
    [
        lambda x: jnp.zeros(x.shape[0]),  # flat
        lambda x: jnp.full(x.shape[0], jnp.nan),  # all NaN
        lambda x: jnp.where(x[:, 0] > 0, jnp.nan, -jnp.sum(x**2, -1)),  # NaN on half the box
        lambda x: jnp.full(x.shape[0], -jnp.inf),
    ],
)
def test_degenerate_scores_give_a_valid_action(score) -> None:
    a, _ = _run(score, 2, CEMConfig(population=500, elites=100))
    assert a.shape == (2,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)


def test_fresh_keys_every_round() -> None:
    # With one reused key every round would redraw the same normal noise; check the samples of
    # two rounds differ by recording them through the score function.
    seen = []

    def score(x):
        jax.debug.callback(lambda v: seen.append(np.asarray(v)), x[:4])
        return -jnp.sum(x**2, -1)

    _run(score, 2, CEMConfig(iterations=2, population=64, elites=8, init_var=1e-6, min_var=1e-6))
    # Round 1 mean is ~0 and cov tiny in both rounds: equal noise would give ~equal samples.
    z0, z1 = (s / np.maximum(np.abs(s).max(), 1e-30) for s in seen)
    assert not np.allclose(z0, z1)


TINY = laeo_algo.get_config(
    "small",
    critic_hidden=(32, 32),
    repr_dim=16,
    actor_hidden=(32, 32),
    batch_size=32,
    steps_per_call=10,
)


@pytest.fixture(scope="module")
def agent():
    ds = point_dataset(seed=1, episodes=60, horizon=20, n_examples=10)
    return laeo_algo.fit(ds, TINY, steps=20, eval_every=0, progress=False), ds


@pytest.mark.slow
def test_population_score_matches_agent_critic(agent) -> None:
    ag, ds = agent
    obs, ex = ds.train.observations[3], ds.success_examples.observations[0]
    acts = np.random.default_rng(0).uniform(-1, 1, (7, 2)).astype(np.float32)
    fast = population_score(
        ag.impl, ag.params, ag.normalize(obs), jnp.asarray(acts), ag.normalize(ex)
    )
    np.testing.assert_allclose(
        np.asarray(fast),
        ag.critic(np.stack([obs] * 7), acts, np.stack([ex] * 7)),
        rtol=1e-5,
        atol=1e-5,
    )


@pytest.mark.slow
def test_folded_score_equals_apply_score(agent) -> None:
    """The folded scorer is the same function: exact in f32, within bf16 rounding in bf16."""
    ag, ds = agent
    obs = ag.normalize(ds.train.observations[5])
    ex = ag.normalize(ds.success_examples.observations[1])
    acts = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (300, 2)).astype(np.float32))
    ref = np.asarray(population_score(ag.impl, ag.params, obs, acts, ex))
    cp = ag.params["critic"]
    f32 = np.asarray(folded_scorer(ag.impl.critic, cp, obs, ex, "float32")(acts))
    bf16 = np.asarray(folded_scorer(ag.impl.critic, cp, obs, ex, "bfloat16")(acts))
    np.testing.assert_allclose(f32, ref, rtol=1e-5, atol=1e-5)
    assert np.max(np.abs(bf16 - ref)) < 0.02 * np.max(np.abs(ref))
    assert not np.array_equal(bf16, f32)  # bf16 really ran
    # Both paths rank the population nearly alike (CEM only uses the ranking).
    assert np.corrcoef(bf16, ref)[0, 1] > 0.999


@pytest.mark.slow
def test_cem_paths_pick_nearby_actions(agent) -> None:
    ag, ds = agent
    ex, obs = ds.success_examples.observations[0], ds.train.observations[0]
    acts = [
        CEMPolicy.from_agent(ag, ex, CEMConfig(scoring=sc, compute_dtype=dt), seed=3).act(obs)
        for sc, dt in (("apply", "float32"), ("folded", "float32"), ("folded", "bfloat16"))
    ]
    np.testing.assert_allclose(acts[1], acts[0], atol=1e-4)  # same draws, same scores
    assert np.all(np.isfinite(acts[2])) and np.all(np.abs(acts[2]) <= 1)


@pytest.mark.slow
def test_cem_policy_in_evaluate(agent) -> None:
    ag, ds = agent
    cfg = CEMConfig(iterations=3, population=256, elites=32)
    pol = CEMPolicy.from_agent(ag, ds.success_examples.observations[0], cfg, seed=1)
    a = pol.act(ds.train.observations[0])
    assert a.shape == (2,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)
    assert np.isfinite(pol.last_score)
    res = laeo_algo.evaluate(pol, PointEnv(5), episodes=2, seed=0)
    assert res.episodes == 2 and pol._episode == 2  # evaluate() reset it per episode
    with pytest.raises(ValueError):
        CEMPolicy(ag, np.zeros(3), cfg)
