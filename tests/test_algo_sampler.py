"""Hindsight sampler: truncated-geometric offsets, same-episode futures, distinct episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from laeo_algo.sampling import (
    device_data,
    sample_batch,
    sample_offsets,
    sample_transitions,
    truncated_geometric_pmf,
)
from laeo_data.dataset import SuccessExamples, concat_episodes

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _split(lengths: list[int], seed: int = 0):
    rng = np.random.default_rng(seed)
    eps = []
    for e, t in enumerate(lengths):
        # observation = (episode id, step) so every sampled row can be decoded exactly.
        obs = np.stack([np.full(t + 1, e), np.arange(t + 1)], 1).astype(np.float32)
        eps.append(
            {
                "observations": obs,
                "actions": rng.uniform(-1, 1, (t, 2)),
                "success": np.zeros(t + 1, bool),
            }
        )
    return concat_episodes(eps)


def _data(lengths: list[int]):
    split = _split(lengths)
    return device_data(
        split, SuccessExamples(np.zeros((3, 2), np.float32)), use_images=False
    ), split


@pytest.mark.parametrize("horizon", [1, 7, 50, 300])
def test_offsets_follow_truncated_geometric(horizon: int) -> None:
    gamma, n = 0.9, 200_000
    k = np.asarray(sample_offsets(jax.random.PRNGKey(1), jnp.full((n,), horizon), gamma))
    assert k.min() >= 1 and k.max() <= horizon
    pmf = truncated_geometric_pmf(horizon, gamma)
    counts = np.bincount(k, minlength=horizon + 1)[1:]
    if horizon == 1:
        assert counts[0] == n
        return
    # Chi-square on bins with enough expected mass (pool the tail).
    exp = pmf * n
    keep = exp >= 20
    obs_b = np.append(counts[keep], counts[~keep].sum())
    exp_b = np.append(exp[keep], exp[~keep].sum())
    if exp_b[-1] == 0:
        obs_b, exp_b = obs_b[:-1], exp_b[:-1]
    p = stats.chisquare(obs_b, exp_b).pvalue
    assert p > 1e-3, p


def test_batch_futures_same_episode_and_law() -> None:
    lengths = [50] * 300 + [5] * 100 + [1] * 20
    data, split = _data(lengths)
    gamma = 0.99
    sample = jax.jit(lambda k: sample_batch(k, data, 256, gamma, True))
    ks, ms = [], []
    for i in range(40):
        b = sample(jax.random.PRNGKey(i))
        obs, fut, ep = np.asarray(b.obs), np.asarray(b.future), np.asarray(b.episode)
        # Decoded (episode, step) of state and future.
        assert np.all(obs[:, 0] == ep) and np.all(fut[:, 0] == ep), "future from another episode"
        k = fut[:, 1] - obs[:, 1]
        assert np.all(k == np.asarray(b.offset))
        t_len = np.asarray(split.lengths)[ep]
        assert np.all(k >= 1) and np.all(fut[:, 1] <= t_len), (
            "future beyond the episode's final observation"
        )
        # Action row is the action taken at the sampled step.
        act_idx = np.asarray(split.act_starts)[ep] + obs[:, 1].astype(int)
        np.testing.assert_array_equal(np.asarray(b.actions), split.actions[act_idx])
        ks.append(k)
        ms.append(t_len - obs[:, 1])
    k, m = np.concatenate(ks).astype(int), np.concatenate(ms).astype(int)
    # Pooled chi-square: expected counts = sum over rows of each row's truncated pmf.
    kmax = int(m.max())
    exp = np.zeros(kmax)
    for mm, cnt in zip(*np.unique(m, return_counts=True), strict=True):
        exp[:mm] += cnt * truncated_geometric_pmf(int(mm), gamma)
    counts = np.bincount(k, minlength=kmax + 1)[1:]
    edges = np.linspace(0, kmax, 11).astype(int)  # 10 bins
    o = np.add.reduceat(counts, edges[:-1])
    e = np.add.reduceat(exp, edges[:-1])
    assert stats.chisquare(o, e * o.sum() / e.sum()).pvalue > 1e-3
    # The final observation (k = T - t) is reachable.
    assert np.any(k == m)


@pytest.mark.slow
def test_rows_from_distinct_episodes() -> None:
    data, _ = _data([30] * 500)
    b = sample_batch(jax.random.PRNGKey(0), data, 256, 0.99, True)
    assert len(np.unique(np.asarray(b.episode))) == 256


@pytest.mark.slow
def test_start_index_uniform_over_transitions() -> None:
    # With replacement the start is exactly uniform over transitions: long episodes proportionally
    # more often.
    data, _ = _data([40] * 50 + [10] * 50)
    eps = np.concatenate(
        [
            np.asarray(sample_batch(jax.random.PRNGKey(i), data, 512, 0.99, False).episode)
            for i in range(20)
        ]
    )
    frac_long = np.mean(eps < 50)
    assert abs(frac_long - 0.8) < 0.02


@pytest.mark.slow
def test_fewer_episodes_than_batch_falls_back_to_replacement() -> None:
    data, _ = _data([10] * 8)
    b = sample_batch(jax.random.PRNGKey(0), data, 64, 0.99, True)
    assert np.asarray(b.episode).shape == (64,)


@pytest.mark.slow
def test_transition_next_state_is_the_next_step_of_the_same_episode() -> None:
    lengths = [1, 2, 30, 7] * 25
    data, _ = _data(lengths)
    b = sample_transitions(jax.random.PRNGKey(3), data, 4096)
    obs, nxt = np.asarray(b.obs), np.asarray(b.next_obs)
    # observation = (episode id, step): s' is step t + 1 of the same episode, never the first
    # state of the next episode (which an off-by-one in the flat indices would give).
    np.testing.assert_array_equal(nxt[:, 0], obs[:, 0])
    np.testing.assert_array_equal(nxt[:, 1], obs[:, 1] + 1)
    ep = obs[:, 0].astype(int)
    assert np.all(obs[:, 1] < np.asarray(lengths)[ep])
    # The last transition of an episode is sampled too (it pairs with the final observation).
    assert np.any(obs[:, 1] == np.asarray(lengths)[ep] - 1)
