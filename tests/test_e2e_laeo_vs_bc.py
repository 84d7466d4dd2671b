"""End to end: LAEO clearly beats behavioural cloning on data with systematic errors.

``fetch_reach_biased_small``: 200 FetchReach episodes of the P-controller plus a per-episode
constant action bias, U(0, 2.5), along a fixed direction across the start->goal line (and
some zero-mean noise); 46.5% of the episodes succeed, the low-bias ones. The average action
carries the mean bias, so BC (which imitates it) flies past the goal, while LAEO's
example-based critic prefers the actions of the episodes that reach the success examples.

Evaluation is the standard protocol: FetchReach starts perturbed by its declared
``start_offset`` (so the episodes are different trajectories), reset seeds from 10,000.
Measured at this budget (5,000 steps each, ``small`` preset, 50 evaluation episodes,
benchmarks/results/normalization_runs.jsonl, training seeds 0-4): LAEO 100% for each, BC 0% for
seeds 0-3 and 10% for seed 4 (docs/algorithm.md, "LAEO vs BC at the quickstart budget"). The
test runs seed 0 on the first 20 of those episodes; the closest approach is measured from the
plain reset.
"""

from __future__ import annotations

import numpy as np
import pytest

import laeo_algo
import laeo_data
from laeo_algo.parallel import run_parallel

pytestmark = pytest.mark.slow  # the whole module: end-to-end training on built datasets


STEPS = 5_000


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


def fit_and_measure(path: str, method: str) -> dict[str, float]:
    """Fit ``method`` on the dataset at ``path`` (seed 0); its success rate on 20 evaluation
    episodes and its closest approach. Top level, so a worker process can run it."""
    dataset = laeo_data.load(path, quiet=True)
    agent = laeo_algo.fit(
        dataset, "small", method=method, steps=STEPS, seed=0, eval_every=0, progress=False
    )
    env = dataset.recover_env()
    try:
        rate = laeo_algo.evaluate(agent, env, 20).success_rate
        closest = _closest_approach(agent, env)
    finally:
        env.close()
    return {"rate": rate, "closest": closest}


def test_laeo_beats_bc_on_systematically_biased_fetch_reach(build_small):
    path = build_small("fetch_reach_biased_small")
    dataset = laeo_data.load(path, quiet=True)
    assert 0.35 <= dataset.metadata["success_rate"] <= 0.60
    # The two runs at once, one per core (one core: both here, one after the other).
    runs = run_parallel(fit_and_measure, [(str(path), m) for m in ("laeo", "bc")], jobs=2)
    rates = {m: r["rate"] for m, r in zip(("laeo", "bc"), runs, strict=True)}
    closest = {m: r["closest"] for m, r in zip(("laeo", "bc"), runs, strict=True)}
    summary = f"success {rates}, closest approach (m) {closest}"
    assert rates["laeo"] >= 0.8, summary
    assert rates["bc"] <= rates["laeo"] - 0.6, summary
    # BC's failure is not a near miss: it imitates the mean bias and passes far from the goal.
    assert closest["bc"] > 0.15, summary
