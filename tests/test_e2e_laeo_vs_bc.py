"""End to end: LAEO clearly beats behavioural cloning on data with systematic errors.

``fetch_reach_biased_small``: 200 FetchReach episodes of the P-controller plus a per-episode
constant action bias, U(0, 2.5), along a fixed direction across the start->goal line (and
some zero-mean noise); 46.5% of the episodes succeed, the low-bias ones. The average action
carries the mean bias, so BC (which imitates it) flies past the goal, while LAEO's
example-based critic prefers the actions of the episodes that reach the success examples.

FetchReach's reset is deterministic and both policies act with their mode, so every evaluation
episode is the same trajectory: success is 0 or 1 per trained agent. Measured with this
budget (3,000 steps each, ``small`` preset), training seeds 0, 1, 2: LAEO 100% for each
(closest approach 0.012, 0.040, 0.031 m; success radius 0.05 m), BC 0% for each (closest
approach ~0.32 m). See docs/algorithm.md, "Known gaps".
"""

from __future__ import annotations

import numpy as np
import pytest

import laeo_algo
import laeo_data

STEPS = 3_000


def _closest_approach(agent, env) -> float:
    """Smallest gripper-to-goal distance (m) in one episode from the reset seed 0."""
    obs, _ = env.reset(seed=0)
    best = np.inf
    for _ in range(50):
        obs, _, terminated, truncated, _ = env.step(np.asarray(agent.act(obs)))
        best = min(best, float(np.linalg.norm(env.unwrapped.achieved() - env.unwrapped.goal)))
        if terminated or truncated:
            break
    return best


@pytest.mark.slow
def test_laeo_beats_bc_on_systematically_biased_fetch_reach(build_small):
    dataset = laeo_data.load(build_small("fetch_reach_biased_small"), quiet=True)
    assert 0.35 <= dataset.metadata["success_rate"] <= 0.60
    rates, closest = {}, {}
    for method in ("laeo", "bc"):
        agent = laeo_algo.fit(
            dataset, "small", method=method, steps=STEPS, seed=0, eval_every=0, progress=False
        )
        env = dataset.recover_env()
        rates[method] = laeo_algo.evaluate(agent, env, 5, seed=0).success_rate
        closest[method] = _closest_approach(agent, env)
        env.close()
    summary = f"success {rates}, closest approach (m) {closest}"
    assert rates["laeo"] >= 0.8, summary
    assert rates["bc"] <= rates["laeo"] - 0.6, summary
    # BC's failure is not a near miss: it imitates the mean bias and passes far from the goal.
    assert closest["bc"] > 0.15, summary
