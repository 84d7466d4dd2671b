"""Per-env-step latency of CEM over a contrastive critic (paper settings: 10 rounds, population
10,000, elites 2,000), for hidden-256 and hidden-1024 critics.

    python benchmarks/bench_cem.py                  # both sizes (about a minute on 2 cores)
    python benchmarks/bench_cem.py --reps 3 --only 256

Writes benchmarks/results/bench_cem.json. Random (untrained) LAEO critics with Sawyer-drawer
shapes (4-D state, 4-D action, repr 256, twin heads); the latency of one ``CEMPolicy.act`` call
(one env step) does not depend on the weights. Compilation is excluded (one warm-up call).
SPEC reference: about 1.3 s per env step at hidden 1024 and 0.14 s at hidden 256.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.api import Agent
from laeo_algo.cem import CEMConfig, CEMPolicy
from laeo_algo.config import get_config

RESULTS = Path(__file__).parent / "results" / "bench_cem.json"


def bench(hidden: int, reps: int, obs_dim: int = 4, action_dim: int = 4) -> dict[str, float]:
    """Seconds per CEM env step for a twin critic with two hidden layers of ``hidden`` units."""
    cfg = get_config("paper", critic_hidden=(hidden, hidden), repr_dim=256)
    impl = LAEOAgent(cfg, DataSpec((obs_dim,), action_dim, False, 1))
    agent = Agent(impl, impl.init(jax.random.PRNGKey(0)))
    rng = np.random.default_rng(0)
    policy = CEMPolicy.from_agent(
        agent, rng.standard_normal(obs_dim).astype(np.float32), CEMConfig()
    )
    obs = rng.standard_normal(obs_dim).astype(np.float32)
    t0 = time.perf_counter()
    policy.act(obs)  # compile + first run
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        policy.act(obs)  # act() returns numpy: the device work has finished
        times.append(time.perf_counter() - t0)
    return {
        "hidden": hidden,
        "seconds_per_step_median": float(np.median(times)),
        "seconds_per_step_min": float(np.min(times)),
        "reps": reps,
        "first_call_seconds": compile_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--only", type=int, nargs="*", default=[256, 1024])
    args = ap.parse_args()
    rows = [bench(h, args.reps) for h in args.only]
    print(f"{'critic hidden':>14} {'s / env step (median)':>22} {'min':>8} {'first call':>11}")
    for r in rows:
        print(
            f"{r['hidden']:>14} {r['seconds_per_step_median']:>22.3f} "
            f"{r['seconds_per_step_min']:>8.3f} {r['first_call_seconds']:>11.2f}"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "cem": {"iterations": 10, "population": 10_000, "elites": 2_000},
                "shapes": {"obs_dim": 4, "action_dim": 4, "repr_dim": 256, "num_critics": 2},
                "results": rows,
                "backend": jax.default_backend(),
                "devices": [str(d) for d in jax.devices()],
                "cpu_count": os.cpu_count(),
                "load_average": os.getloadavg(),
                "platform": platform.platform(),
                "jax": jax.__version__,
            },
            indent=1,
        )
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
