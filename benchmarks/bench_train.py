"""Training throughput of LAEO: gradient steps/s, XLA FLOPs per step, fraction of matmul peak.

    python benchmarks/bench_train.py                 # default table (a few minutes on 2 cores)
    python benchmarks/bench_train.py --only small-state --seconds 5

Writes benchmarks/results/bench_train.json. Synthetic data (random states / uint8 images with
50-step episodes) so the benchmark needs no dataset; the sampler and every loss term run exactly
as in training. The peak is a large float32 ``jnp.dot`` timed in the same process, so the
fraction is robust to what the machine is doing; background load still lowers both.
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
import jax.numpy as jnp
import numpy as np

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.config import get_config
from laeo_algo.sampler import DeviceData
from laeo_algo.train import run_steps

RESULTS = Path(__file__).parent / "results" / "bench_train.json"

#: name -> (preset, overrides, is_image)
CASES: dict[str, tuple[str, dict[str, Any], bool]] = {
    "paper-state": ("paper", {}, False),
    "small-state": ("small", {}, False),
    # 2 steps per call: a paper image step takes ~1 s on 2 cores, keep the default run short.
    "paper-image-xla": ("paper", {"conv_impl": "xla", "steps_per_call": 2}, True),
    "paper-image-im2col": ("paper", {"conv_impl": "im2col", "steps_per_call": 2}, True),
    "small-image": ("small", {}, True),
}
DEFAULT = ["paper-state", "small-state", "paper-image-xla", "paper-image-im2col", "small-image"]


def synthetic_data(
    is_image: bool,
    episodes: int = 2000,
    horizon: int = 50,
    state_dim: int = 25,
    image: int = 64,
    n_ex: int = 200,
    seed: int = 0,
) -> DeviceData:
    """Random episodes in the laeo_data flat layout, uploaded to the device."""
    rng = np.random.default_rng(seed)
    n_obs = episodes * (horizon + 1)
    lengths = np.full(episodes, horizon, np.int32)
    act_starts = np.arange(episodes, dtype=np.int32) * horizon
    if is_image:
        obs = rng.integers(0, 256, (n_obs, image, image, 3), dtype=np.uint8)
        ex = rng.integers(0, 256, (n_ex, image, image, 3), dtype=np.uint8)
    else:
        obs = rng.standard_normal((n_obs, state_dim), dtype=np.float32)
        ex = rng.standard_normal((n_ex, state_dim), dtype=np.float32)
    return DeviceData(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(rng.uniform(-1, 1, (episodes * horizon, 4)).astype(np.float32)),
        lengths=jnp.asarray(lengths),
        obs_starts=jnp.asarray(act_starts + np.arange(episodes, dtype=np.int32)),
        act_starts=jnp.asarray(act_starts),
        examples=jnp.asarray(ex),
    )


def matmul_peak(n: int = 2048, seconds: float = 2.0) -> float:
    """Best float32 GFLOP/s of an n x n x n jnp.dot over repeated timings."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    best, t_end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        f(a).block_until_ready()
        best = max(best, 2 * n**3 / (time.perf_counter() - t) / 1e9)
    return best


def flops_per_step(agent: LAEOAgent, state: Any, data: DeviceData) -> float:
    """XLA cost analysis of ONE update (not scanned: XLA does not multiply loop bodies)."""
    compiled = jax.jit(agent.update).lower(state, data).compile()
    cost = compiled.cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0]
    return float(cost.get("flops", float("nan")))


def bench_case(name: str, seconds: float) -> dict[str, Any]:
    preset, overrides, is_image = CASES[name]
    cfg = get_config(preset, **overrides)
    data = synthetic_data(is_image)
    agent = LAEOAgent(cfg, DataSpec.from_data(data))
    state = agent.init(jax.random.PRNGKey(0))
    flops = flops_per_step(agent, state, data)
    n = cfg.steps_per_call
    t0 = time.perf_counter()
    state, m = run_steps(agent, state, data, n)  # compile + first call
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    calls, t0 = 0, time.perf_counter()
    while True:
        state, m = run_steps(agent, state, data, n)
        jax.block_until_ready(m)
        calls += 1
        if time.perf_counter() - t0 >= seconds and calls >= 2:
            break
    dt = time.perf_counter() - t0
    sps = calls * n / dt
    return {
        "case": name,
        "preset": preset,
        "overrides": overrides,
        "image": is_image,
        "batch": cfg.batch_for(is_image),
        "steps_per_call": n,
        "steps_per_s": sps,
        "gflop_per_step": flops / 1e9,
        "gflop_per_s": sps * flops / 1e9,
        "compile_s": compile_s,
        "timed_steps": calls * n,
        "loss_finite": bool(np.isfinite(np.asarray(m["critic_loss"])).all()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--only", nargs="*", choices=sorted(CASES), help="cases to run (default: all default cases)"
    )
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="timed seconds per case (after compile)"
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    peak_before = matmul_peak()
    rows = []
    for name in args.only or DEFAULT:
        rows.append(bench_case(name, args.seconds))
        r = rows[-1]
        print(
            f"  {name}: {r['steps_per_s']:.2f} steps/s, {r['gflop_per_step']:.2f} GFLOP/step",
            flush=True,
        )
    peak = max(peak_before, matmul_peak())
    for r in rows:
        r["fraction_of_peak"] = r["gflop_per_s"] / peak
    header = f"{'case':<20} {'batch':>5} {'steps/s':>9} {'GFLOP/step':>11} {'GFLOP/s':>8} {'% peak':>7} {'compile s':>9}"
    print(
        f"\nfloat32 matmul peak (2048^3 jnp.dot, best of runs): {peak:.1f} GFLOP/s on {os.cpu_count()} CPUs, {jax.devices()[0].platform}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['case']:<20} {r['batch']:>5} {r['steps_per_s']:>9.2f} {r['gflop_per_step']:>11.2f} "
            f"{r['gflop_per_s']:>8.1f} {100 * r['fraction_of_peak']:>6.1f}% {r['compile_s']:>9.1f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "peak_gflop_per_s": peak,
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "platform": platform.platform(),
        "load_average": os.getloadavg(),
        "cases": rows,
    }
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
