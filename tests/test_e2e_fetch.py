"""End to end on a small built dataset: build it from its recipe, fit LAEO, evaluate.

``fetch_reach_medium_small-v1``: 200 noisy-expert FetchReach episodes, about half of them
successful. The ``small`` preset for 3,000 gradient steps reaches the goal from FetchReach's
(deterministic) reset; measured 100% on 30 episodes.
"""

from __future__ import annotations

import pytest

import laeo_algo
import laeo_data

pytestmark = pytest.mark.slow  # the whole module: end-to-end training on built datasets


def test_laeo_learns_fetch_reach_from_a_small_built_dataset(build_small, tmp_path):
    # Version 1: the data the numbers above were measured on.
    dataset = laeo_data.load(build_small("fetch_reach_medium_small-v1"), quiet=True)
    assert 0.35 <= dataset.metadata["success_rate"] <= 0.60
    agent = laeo_algo.fit(
        dataset,
        "small",
        steps=3_000,
        seed=0,
        eval_every=0,
        progress=False,
        checkpoint_dir=tmp_path / "run",
    )
    result = laeo_algo.evaluate(agent, dataset.recover_env(), 10, seed=0)
    assert result.success_rate >= 0.9, result.summary()
    # The checkpoint rebuilds the same policy.
    reloaded = laeo_algo.load_agent(tmp_path / "run")
    obs = dataset.val.observations[:5]
    assert (reloaded.act(obs) == agent.act(obs)).all()
