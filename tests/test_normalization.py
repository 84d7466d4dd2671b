"""Observation standardisation: statistics, where it is applied, checkpoints, the off switch."""

from __future__ import annotations

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import point_dataset, tiny

import laeo_algo
from laeo_algo.cem import CEMConfig, CEMPolicy
from laeo_algo.checkpoint import CHECKPOINT_NAME, FORMAT
from laeo_algo.errors import CheckpointError
from laeo_algo.normalization import STD_FLOOR, ObsNormalizer
from laeo_algo.sampling import device_data

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


@pytest.fixture(scope="module")
def ds():
    # Point data in [-1, 1]^2 (std about 0.5): standardising it changes the inputs clearly.
    return point_dataset(seed=3, episodes=40, n_examples=10)


def test_statistics_are_the_train_split_mean_and_floored_std() -> None:
    x = np.array([[1.0, 5.0, 2.0], [3.0, 5.0, 2.0 + 1e-4]], np.float32)
    n = ObsNormalizer.from_observations(x)
    np.testing.assert_allclose(n.mean, [2.0, 5.0, 2.00005], rtol=1e-6)
    np.testing.assert_allclose(n.std, [1.0, STD_FLOOR, STD_FLOOR])
    np.testing.assert_allclose(n(x)[:, 0], [-1.0, 1.0])
    # The constant dimension maps to 0, not to 0/0.
    assert np.all(n(x)[:, 1] == 0.0)
    # numpy on the host and JAX on the device agree bit for bit.
    np.testing.assert_array_equal(n(x), np.asarray(jax.jit(n.__call__)(jnp.asarray(x))))
    assert ObsNormalizer.from_dict(n.to_dict()) == n
    with pytest.raises(ValueError, match="NaN"):
        ObsNormalizer.from_observations(np.array([[np.nan]]))
    with pytest.raises(ValueError, match="non-empty"):
        ObsNormalizer.from_observations(np.zeros((0, 3)))


def test_device_data_standardises_states_futures_and_examples(ds) -> None:
    n = ObsNormalizer.from_observations(ds.train.observations)
    data = device_data(ds.train, ds.success_examples, use_images=False, normalizer=n)
    np.testing.assert_array_equal(np.asarray(data.obs), n(ds.train.observations))
    np.testing.assert_array_equal(np.asarray(data.examples), n(ds.success_examples.observations))
    np.testing.assert_allclose(np.asarray(data.obs).mean(0), 0.0, atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["laeo", "bc", "oril", "gcrl"])
def test_fit_stores_statistics_and_act_standardises_raw_observations(ds, method, tmp_path) -> None:
    agent = laeo_algo.fit(
        ds,
        tiny(method),
        method=method,
        steps=20,
        eval_every=0,
        progress=False,
        checkpoint_dir=tmp_path,
    )
    want = ObsNormalizer.from_observations(ds.train.observations)
    assert agent.normalizer == want
    obs = ds.val.observations[:7]
    direct = np.asarray(agent.impl.act(agent.params, jnp.asarray(want(obs))))
    np.testing.assert_array_equal(agent.act(obs), direct)
    # Raw inputs would give other actions: the standardisation is really applied.
    raw = np.asarray(agent.impl.act(agent.params, jnp.asarray(obs)))
    assert not np.allclose(raw, direct)
    # The checkpoint carries the statistics: a reloaded agent acts identically.
    again = laeo_algo.load_agent(tmp_path)
    assert again.normalizer == want
    np.testing.assert_array_equal(again.act(obs), agent.act(obs))


@pytest.mark.slow
def test_critic_and_cem_see_standardised_observation_and_example(ds) -> None:
    agent = laeo_algo.fit(ds, tiny("laeo"), steps=20, eval_every=0, progress=False)
    n = agent.normalizer
    obs, ex = ds.val.observations[:4], ds.success_examples.observations[:4]
    act = np.zeros((4, 2), np.float32)
    want = agent.impl.score(agent.params, jnp.asarray(n(obs)), jnp.asarray(act), n(ex))
    np.testing.assert_allclose(agent.critic(obs, act, ex), np.asarray(want), rtol=1e-6)
    policy = CEMPolicy(agent, ex[0], CEMConfig(iterations=1, population=16, elites=4))
    np.testing.assert_array_equal(np.asarray(policy.example), n(ex[0]))


@pytest.mark.slow
def test_normalize_obs_false_trains_on_raw_inputs(ds) -> None:
    agent = laeo_algo.fit(
        ds, tiny("laeo", normalize_obs=False), steps=20, eval_every=0, progress=False
    )
    assert agent.normalizer is None and agent.meta["obs_norm"] is None
    obs = ds.val.observations[:3]
    direct = np.asarray(agent.impl.act(agent.params, jnp.asarray(obs)))
    np.testing.assert_array_equal(agent.act(obs), direct)


@pytest.mark.slow
def test_images_are_not_standardised() -> None:
    d = point_dataset(seed=1, episodes=12, images=True, n_examples=4)
    cfg = tiny("bc", conv_layers=((4, 4, 2),), image_batch_size=8)
    agent = laeo_algo.fit(d, cfg, method="bc", steps=10, eval_every=0, progress=False)
    assert agent.normalizer is None
    assert agent.normalize(d.train.images[:2]).dtype == jnp.uint8


@pytest.mark.slow
def test_wrong_observation_shape_is_a_clear_error(ds) -> None:
    agent = laeo_algo.fit(ds, tiny("bc"), method="bc", steps=10, eval_every=0, progress=False)
    with pytest.raises(ValueError, match=r"observation shape \(3,\)"):
        agent.act(np.zeros(3))


def test_a_checkpoint_from_before_standardisation_is_refused(ds, tmp_path) -> None:
    agent = laeo_algo.fit(ds, tiny("bc"), method="bc", steps=10, eval_every=0, progress=False)
    path = agent.save(tmp_path)
    raw = flax.serialization.msgpack_restore(path.read_bytes())
    assert raw["format"] == FORMAT and raw["version"] == 2
    raw["version"] = 1
    (tmp_path / CHECKPOINT_NAME).write_bytes(flax.serialization.msgpack_serialize(raw))
    with pytest.raises(CheckpointError, match=r"version 1.*predates observation standardisation"):
        laeo_algo.load_agent(tmp_path)
    with pytest.raises(CheckpointError, match="retrain"):
        laeo_algo.load_agent(tmp_path)


def test_resume_refuses_other_statistics(ds, tmp_path) -> None:
    laeo_algo.fit(ds, tiny("bc"), method="bc", steps=10, eval_every=0, progress=False,
                  checkpoint_dir=tmp_path)  # fmt: skip
    other = point_dataset(seed=4, episodes=40, n_examples=10)
    with pytest.raises(laeo_algo.errors.RunError, match="obs_norm differs"):
        laeo_algo.fit(other, tiny("bc"), method="bc", steps=20, eval_every=0, progress=False,
                      checkpoint_dir=tmp_path)  # fmt: skip
