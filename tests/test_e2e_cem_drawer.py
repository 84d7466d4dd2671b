"""End to end: a LAEO critic trained on RandomX drawer data, used by CEM on the multitask drawer.

SPEC section 5 item 7 (paper appendix "Multitask Critic"): train the critic on RandomX data,
then at test time run CEM over ``min_h f_h(s, a, g)`` with ``g`` one success example of a
multitask task. The critic here: the ``small`` preset, 12,000 steps on
``sawyer_drawer_random_x_medium_small`` (90 train episodes), training seed 2.

Measured in issue 5 (2 CPU cores; CEM 4 rounds x 1,000 samples, 100 elites, episodes of 150
steps, reset seeds 0-15, CEM key 0):

* ``half_closed`` (push the open drawer 0.01-0.04 m in): 16/16 episodes for training seed 2
  (first success at steps 27-48), 3/16 for seed 0, 5/16 for seed 1. Uniform random actions:
  0/32. The test asserts at least one CEM success and no random success, on seed 2.
* The other five tasks, seed 2, 8 episodes each: 0/8 on all of them. ``close`` needs more
  training: seed 0 at 24,000 steps closed it 8/8 (half_closed 3/16). After 4,000 steps (the
  budget of the first attempt) CEM succeeded on no task reliably (half_closed 1/8, 0/8, 0/8 for
  seeds 0-2). The paper-size RandomX data (3,600 train episodes) at 12,000 steps: half_closed
  0/8, 6/8, 8/8 for seeds 0-2, so more data alone does not make it reliable.
* The critic ranks the scripted expert's action above most uniform random actions along an
  expert ``close`` rollout: mean percentile 0.95 (seed 2; 0.98 for seeds 0 and 1 at 12,000
  steps, 0.92 / 0.94 / 0.66 at 4,000).

Training dominates the module's time (about 3-4 minutes on 2 CPU cores).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import laeo_algo
import laeo_data
from laeo_algo.cem import CEMConfig, CEMPolicy, population_score
from laeo_algo.config import get_config
from laeo_algo.evaluate import make_env

ENV_ID = "LAEO/SawyerDrawerMultitask-v0"
#: A test-budget CEM (the paper's is 10 x 10,000 / 2,000: ~25x the compute per env step).
TEST_CEM = CEMConfig(iterations=4, population=1_000, elites=100)


@pytest.fixture(scope="module")
def drawer_agent(build_small):
    """The small LAEO preset trained 12,000 steps on the small RandomX drawer dataset."""
    dataset = laeo_data.load(build_small("sawyer_drawer_random_x_medium_small"), quiet=True)
    cfg = get_config("small", method="laeo")
    return laeo_algo.fit(dataset, cfg, steps=12_000, seed=2, eval_every=0, progress=False)


def _example(build_small, task: str) -> np.ndarray:
    ds = laeo_data.load(build_small(f"sawyer_drawer_multitask_{task}_small"), quiet=True)
    return ds.success_examples.observations[0]


@pytest.mark.slow
def test_cem_over_randomx_critic_closes_drawer_halfway(drawer_agent, build_small) -> None:
    example = _example(build_small, "half_closed")
    env = make_env(ENV_ID, task="half_closed")
    try:
        cem = laeo_algo.evaluate(
            CEMPolicy.from_agent(drawer_agent, example, TEST_CEM, seed=0), env, 16, seed=0
        )
        rng = np.random.default_rng(0)
        rand = laeo_algo.evaluate(
            lambda obs: rng.uniform(-1.0, 1.0, 4).astype(np.float32), env, 16, seed=0
        )
    finally:
        env.close()
    assert env.spec.max_episode_steps == 150
    assert cem.successes.sum() >= 1, cem.first_success_step
    assert rand.successes.sum() == 0, rand.first_success_step


@pytest.mark.slow
def test_critic_ranks_expert_action_above_random(drawer_agent, build_small) -> None:
    agent = drawer_agent
    example = jnp.asarray(_example(build_small, "close"))
    score = jax.jit(lambda o, a: population_score(agent.impl, agent.params, o, a, example))
    env = make_env(ENV_ID, task="close")
    try:
        expert = env.unwrapped.scripted_expert()
        expert.reset()
        obs, info = env.reset(seed=100)
        key = jax.random.PRNGKey(0)
        percentiles = []
        for t in range(150):
            action = expert(obs, info)
            rand = jax.random.uniform(jax.random.fold_in(key, t), (999, 4), minval=-1, maxval=1)
            s = np.asarray(score(jnp.asarray(obs), jnp.concatenate([action[None], rand])))
            assert np.all(np.isfinite(s))
            percentiles.append(float(np.mean(s[1:] < s[0])))
            obs, _, _, _, info = env.step(action)
            if info["is_success"]:
                break
        assert info["is_success"], "the scripted expert should close the drawer"
    finally:
        env.close()
    assert np.mean(percentiles) > 0.8, percentiles
