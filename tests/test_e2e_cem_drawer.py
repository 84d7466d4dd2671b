"""End to end: a LAEO critic trained on RandomX drawer data, used by CEM on the multitask drawer.

SPEC section 5 item 7 (paper appendix "Multitask Critic"): train the critic on RandomX data,
then at test time run CEM over ``min_h f_h(s, a, g)`` with ``g`` one success example of a
multitask task.

What is tested, and why only this much (measured in issue 5, 2 shared CPU cores):

* ``test_critic_ranks_expert_action_above_random`` (runs): the small preset trained 4,000 steps
  on ``sawyer_drawer_random_x_medium_small`` scores the scripted expert's action above most of
  999 uniform random actions at the states of an expert ``close`` rollout at X = 0.3 (reset seed
  100), conditioned on the ``close`` success example. Mean percentile measured 0.92 / 0.94 / 0.66
  for training seeds 0 / 1 / 2 (the test uses seed 0, threshold 0.6). Measured 146 s for this
  module, dataset builds included, on 2 CPU cores shared with another job (load ~5); training
  dominates.
CEM's own success on the six tasks is measured by the multitask experiment (``laeo reproduce
multitask``, docs/results/README.md), not asserted here: no CPU-cheap setting was found where
CEM reaches non-zero success reliably. Small preset, 4k steps, small RandomX data, CEM 4 rounds
x 1,000 (elites 100), 4 episodes of 150 steps, reset seeds 0-3: 0/4 on close, reach_near and
reach_medium (seed 0); half_closed 1/4 for training seed 0 but 0/4 for seeds 1 and 2; reach_far
0/4 for seeds 0-2. Paper-size RandomX data, 4k steps: reach_medium 4/4 for seed 0, 0/4 for
seed 1. Paper-size data, 12k steps, seed 1 (episodes of 100 steps): half_closed 1/4, the other
five 0/4. Random actions: 0/4 in every case.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import laeo_algo
import laeo_data
from laeo_algo.cem import population_score
from laeo_algo.config import get_config
from laeo_algo.evaluate import make_env

ENV_ID = "LAEO/SawyerDrawerMultitask-v0"


@pytest.fixture(scope="module")
def drawer_agent(build_small):
    """The small LAEO preset trained 4,000 steps on the small RandomX drawer dataset (seed 0)."""
    dataset = laeo_data.load(build_small("sawyer_drawer_random_x_medium_small"), quiet=True)
    cfg = get_config("small", method="laeo")
    return laeo_algo.fit(dataset, cfg, steps=4_000, seed=0, eval_every=0, progress=False)


def _example(build_small, task: str) -> np.ndarray:
    ds = laeo_data.load(build_small(f"sawyer_drawer_multitask_{task}_small"), quiet=True)
    return ds.success_examples.observations[0]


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
    assert np.mean(percentiles) > 0.6, percentiles
