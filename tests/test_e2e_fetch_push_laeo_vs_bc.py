"""End to end: on noisy FetchPush data LAEO (default config) beats behavioural cloning.

``fetch_push_medium_small-v1``: 200 noisy pushing-controller episodes (180 train; the v1
data, zero-mean noise around the expert, on which the numbers below were measured). Both methods
run the quickstart's budget (``small`` preset, 5,000 gradient steps) for training seeds 0 and 1,
one process per core, and are evaluated with the standard protocol (50 episodes per run, reset
seeds from 10,000, pre-solved resets skipped).

Measured (benchmarks/results/normalization_runs.jsonl, 5 seeds, standardised inputs): LAEO 40 / 58 /
68 / 46 / 68% (56.0 ± 5.6%), BC 26 / 24 / 20 / 20 / 20% (22.0 ± 1.3%); for the seeds used here
LAEO 49% and BC 25% on average. The asserted margin, 10 points, is well inside that gap.
"""

from __future__ import annotations

import numpy as np
import pytest

from laeo_algo.parallel import run_parallel
from laeo_algo.quickstart import fit_and_evaluate

pytestmark = pytest.mark.slow  # the whole module: end-to-end training on built datasets


STEPS, EPISODES, SEEDS = 5_000, 50, (0, 1)


def test_laeo_beats_bc_on_noisy_fetch_push_over_two_seeds(build_small):
    path = str(build_small("fetch_push_medium_small-v1"))
    tasks = [(path, m, s, STEPS, EPISODES) for m in ("laeo", "bc") for s in SEEDS]
    runs = run_parallel(fit_and_evaluate, tasks, jobs=2)
    rate = {
        m: float(np.mean([r["success_rate"] for r in runs if r["method"] == m]))
        for m in ("laeo", "bc")
    }
    summary = {f"{r['method']} seed {r['seed']}": r["success_rate"] for r in runs}
    assert rate["laeo"] >= rate["bc"] + 0.10, summary
    assert rate["laeo"] >= 0.3, summary
