"""Correctness on a small MDP with a known answer (2-D point, random-behaviour data).

The success region is a disc around GOAL; the behaviour data are uniform random actions. The
right answer is known: from any state the best action points at the goal. LAEO's critic must
rank that direction highest and its policy must reach success far more often than the
behaviour policy.
"""

from __future__ import annotations

import numpy as np
import pytest
from algo_helpers import GOAL, PointEnv, point_dataset

import laeo_algo

pytestmark = pytest.mark.slow  # the whole module: trains an agent on the point MDP


@pytest.fixture(scope="module")
def trained():
    ds = point_dataset(seed=0, episodes=200, horizon=30, n_examples=50)
    cfg = laeo_algo.get_config(
        "small",
        critic_hidden=(128, 128),
        actor_hidden=(128, 128),
        repr_dim=32,
        actor_lr=1e-3,
        critic_lr=1e-3,
        batch_size=256,
        steps_per_call=50,
    )
    return ds, laeo_algo.fit(ds, cfg, steps=1500, seed=0, eval_every=0, progress=False)


def test_critic_ranks_goal_direction_highest(trained) -> None:
    ds, agent = trained
    rng = np.random.default_rng(0)
    s = rng.uniform(-0.9, 0.9, (200, 2)).astype(np.float32)
    s = s[np.linalg.norm(s - GOAL, axis=1) > 0.3]  # away from the goal, where direction matters
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1).astype(np.float32)
    ex = np.repeat(ds.success_examples.observations[:1], len(s), 0)
    scores = np.stack([agent.critic(s, np.repeat(d[None], len(s), 0), ex) for d in dirs], 1)
    best = dirs[scores.argmax(1)]
    to_goal = (GOAL - s) / np.linalg.norm(GOAL - s, axis=1, keepdims=True)
    cos = np.sum(best * to_goal, 1)
    # 8 directions are 45 deg apart: the nearest one to the goal direction has cos >= 0.92.
    assert np.mean(cos > 0.7) >= 0.8, np.mean(cos > 0.7)


def test_policy_beats_behaviour(trained) -> None:
    _, agent = trained
    rng = np.random.default_rng(0)
    behaviour = laeo_algo.evaluate(
        lambda o: rng.uniform(-1, 1, 2), PointEnv(50), episodes=50, seed=100
    )
    learned = laeo_algo.evaluate(agent, PointEnv(50), episodes=50, seed=100)
    assert learned.success_rate >= 0.6, learned.success_rate
    assert learned.success_rate >= behaviour.success_rate + 0.35, (
        learned.success_rate,
        behaviour.success_rate,
    )
