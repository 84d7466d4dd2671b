"""End to end: a LAEO critic trained on RandomX drawer data, used by CEM on the multitask drawer.

Experiment 7 of docs/results/README.md (paper appendix "Multitask Critic"): train the critic on RandomX data,
then at test time run CEM over ``min_h f_h(s, a, g)`` with ``g`` one success example of a
multitask task. The critic here: the ``small`` preset, 12,000 steps on
``sawyer_drawer_random_x_medium_small`` (90 train episodes), training seed 0.

Measured in issue 5 on fresh builds of the ``_small`` datasets (2 CPU cores; CEM 4 rounds x
1,000 samples, 100 elites, episodes of 150 steps, reset seeds 0-15, CEM key 0), successes out of
16 for training seeds 0 / 1 / 2:

* ``half_closed`` (push the open drawer about 0.02 m in): 8 / 14 / 0;
* ``reach_near`` (hand to a point in front of the drawer): 0 / 0 / 13;
* seed 2 only: ``close`` 0/16; ``open``, ``reach_medium``, ``reach_far`` 0/8 each.

Which of the two tasks a critic solves depends on the seed, but every seed solves one of them.
So the test asserts at least one CEM success over both tasks (16 episodes each), at least three
more than uniform random actions get on the same resets (measured 0/16 on ``half_closed`` and
1/16 on ``reach_near``), and no random success on ``half_closed``. After 4,000 steps CEM
succeeded on no task reliably. The second test asserts that the critic ranks the scripted
expert's action above most random actions along an expert ``close`` rollout.

Training dominates the module's time (about 3-5 minutes on 2 CPU cores).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import laeo_algo
import laeo_data
from laeo_algo.cem import CEMConfig, CEMPolicy, population_score
from laeo_algo.evaluate import make_env
from laeo_algo.experiments.runner import RandomPolicy
from laeo_algo.registry import get_config

pytestmark = pytest.mark.slow  # the whole module: end-to-end training on built datasets


ENV_ID = "LAEO/SawyerDrawerMultitask-v0"
#: A test-budget CEM (the paper's is 10 x 10,000 / 2,000: ~25x the compute per env step).
TEST_CEM = CEMConfig(iterations=4, population=1_000, elites=100)


@pytest.fixture(scope="module")
def drawer_agent(build_small):
    """The small LAEO preset trained 12,000 steps on the small RandomX drawer dataset (seed 0;
    version 1, the data the numbers above were measured on)."""
    dataset = laeo_data.load(build_small("sawyer_drawer_random_x_medium_small-v1"), quiet=True)
    cfg = get_config("small", method="laeo")
    return laeo_algo.fit(dataset, cfg, steps=12_000, seed=0, eval_every=0, progress=False)


def _example(build_small, task: str) -> np.ndarray:
    ds = laeo_data.load(build_small(f"sawyer_drawer_multitask_{task}_small"), quiet=True)
    return ds.success_examples.observations[0]


def test_cem_over_randomx_critic_solves_a_multitask_drawer_task(drawer_agent, build_small) -> None:
    cem_successes, random_successes = {}, {}
    for task in ("half_closed", "reach_near"):
        env = make_env(ENV_ID, task=task)
        try:
            policy = CEMPolicy.from_agent(
                drawer_agent, _example(build_small, task), TEST_CEM, seed=0
            )
            cem = laeo_algo.evaluate(policy, env, 16, seed=0)
            rand = laeo_algo.evaluate(RandomPolicy(env.action_space, seed=0), env, 16, seed=0)
        finally:
            env.close()
        assert env.spec.max_episode_steps == 150
        cem_successes[task] = int(cem.successes.sum())
        random_successes[task] = int(rand.successes.sum())
    # Random actions reach reach_near's target now and then (1 of 16 measured), never as often.
    assert sum(cem_successes.values()) >= 1, (cem_successes, random_successes)
    assert sum(cem_successes.values()) > sum(random_successes.values()) + 2, (
        cem_successes,
        random_successes,
    )
    assert random_successes["half_closed"] == 0, random_successes


def test_critic_ranks_expert_action_above_random(drawer_agent, build_small) -> None:
    agent = drawer_agent
    example = agent.normalize(_example(build_small, "close"))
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
            s = np.asarray(score(agent.normalize(obs), jnp.concatenate([action[None], rand])))
            assert np.all(np.isfinite(s))
            percentiles.append(float(np.mean(s[1:] < s[0])))
            obs, _, _, _, info = env.step(action)
            if info["is_success"]:
                break
        assert info["is_success"], "the scripted expert should close the drawer"
    finally:
        env.close()
    assert np.mean(percentiles) > 0.8, percentiles
