"""Per-env-step latency of CEM over a contrastive critic (paper settings: 10 rounds, population
10,000, elites 2,000), for hidden-256 and hidden-1024 critics, by scoring path and precision.

    python benchmarks/bench_cem.py                  # both sizes (a few minutes on 2 cores)
    python benchmarks/bench_cem.py --reps 3 --only 1024

Writes benchmarks/results/bench_cem.json. Random (untrained) LAEO critics with Sawyer-drawer
shapes (4-D state, 4-D action, repr 256, twin heads); the latency of one ``CEMPolicy.act`` call
(one env step) does not depend on the weights. Compilation is excluded (one warm-up call).

Three paths, timed interleaved (one call of each in turn, so load changes hit all alike):
``apply`` (the critic applied to the tiled population, f32: what CEM did before), ``folded f32``
and ``folded bf16`` (the action-independent work done once, the last layer folded into psi(g);
hidden GEMMs in f32 or bf16-in/f32-out). Each row also gives the XLA FLOPs of one env step, and
the seconds of the CEM machinery alone (sampling, top-k, covariance) with a free score.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from load_note import load_record
from machine import machine_record

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.api import Agent
from laeo_algo.cem import CEMConfig, CEMPolicy, cem_action, cem_maximize
from laeo_algo.registry import get_config

RESULTS = Path(__file__).parent / "results" / "bench_cem.json"


PATHS: dict[str, CEMConfig] = {
    "apply": CEMConfig(scoring="apply"),
    "folded f32": CEMConfig(scoring="folded", compute_dtype="float32"),
    "folded bf16": CEMConfig(scoring="folded", compute_dtype="bfloat16"),
}


def _flops(impl: LAEOAgent, params: Any, obs: Any, ex: Any, cfg: CEMConfig) -> float:
    key = jax.random.PRNGKey(0)
    lowered = cem_action.lower(impl, params, obs, ex, key, cfg)
    cost = lowered.compile().cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0]
    return float(cost.get("flops", float("nan")))


def bench(hidden: int, reps: int, obs_dim: int = 4, action_dim: int = 4) -> list[dict[str, Any]]:
    """Seconds per CEM env step for each scoring path, critic hidden layers of ``hidden``."""
    cfg = get_config("paper", critic_hidden=(hidden, hidden), repr_dim=256, compute_dtype="float32")
    impl = LAEOAgent(cfg, DataSpec((obs_dim,), action_dim, False, 1))
    agent = Agent(impl, impl.init(jax.random.PRNGKey(0)))
    rng = np.random.default_rng(0)
    example = rng.standard_normal(obs_dim).astype(np.float32)
    obs = rng.standard_normal(obs_dim).astype(np.float32)
    policies = {n: CEMPolicy.from_agent(agent, example, c) for n, c in PATHS.items()}
    first = {}
    for name, policy in policies.items():
        t0 = time.perf_counter()
        policy.act(obs)  # compile + first run
        first[name] = time.perf_counter() - t0
    times: dict[str, list[float]] = {n: [] for n in policies}
    for _ in range(reps):
        for name, policy in policies.items():
            t0 = time.perf_counter()
            policy.act(obs)  # act() returns numpy: the device work has finished
            times[name].append(time.perf_counter() - t0)
    # The CEM machinery alone: the same rounds with a score that costs nothing.
    free = jax.jit(lambda k: cem_maximize(lambda a: a[:, 0], k, action_dim, CEMConfig()))
    jax.block_until_ready(free(jax.random.PRNGKey(0)))
    t0 = time.perf_counter()
    jax.block_until_ready(free(jax.random.PRNGKey(1)))
    machinery = time.perf_counter() - t0
    p = policies["apply"]
    o = p.agent.normalize(obs)
    apply_t = np.asarray(times["apply"])
    rows = []
    for name, ts in times.items():
        rows.append(
            {
                "hidden": hidden,
                "path": name,
                "seconds_per_step_median": float(np.median(ts)),
                "seconds_per_step_min": float(np.min(ts)),
                "speedup_vs_apply": float(np.median(apply_t / np.asarray(ts))),
                "gflop_per_step": _flops(impl, agent.params, o, p.example, PATHS[name]) / 1e9,
                "machinery_seconds": machinery,
                "reps": reps,
                "first_call_seconds": first[name],
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--only", type=int, nargs="*", default=[256, 1024])
    args = ap.parse_args()
    rows = [r for h in args.only for r in bench(h, args.reps)]
    print(
        f"{'hidden':>6} {'path':<12} {'s / env step':>12} {'min':>7} {'x apply':>8} "
        f"{'GFLOP/step':>10} {'GFLOP/s':>8} {'first call':>10}"
    )
    for r in rows:
        print(
            f"{r['hidden']:>6} {r['path']:<12} {r['seconds_per_step_median']:>12.3f} "
            f"{r['seconds_per_step_min']:>7.3f} {r['speedup_vs_apply']:>8.2f} "
            f"{r['gflop_per_step']:>10.1f} "
            f"{r['gflop_per_step'] / r['seconds_per_step_median']:>8.0f} "
            f"{r['first_call_seconds']:>10.2f}"
        )
    print(f"CEM machinery alone (free score): {rows[0]['machinery_seconds'] * 1e3:.1f} ms / step")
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
                **load_record(),
                "machine": machine_record(),
                "platform": platform.platform(),
                "jax": jax.__version__,
            },
            indent=1,
        )
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
