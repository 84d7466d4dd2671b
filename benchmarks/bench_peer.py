"""Our LAEO update against a plain-JAX peer at identical shapes, timed side by side.

    python benchmarks/bench_peer.py                                  # small and paper, both dtypes
    python benchmarks/bench_peer.py --presets small --dtypes float32 --seconds 5

The peer is ``benchmarks/plain_jax_laeo.py``: the same update (hindsight batch, twin
contrastive critics with binary NCE on the B x B logits, Jensen tanh-Gaussian actor with the
BC term, Adam for both) written from the paper's equations in the usual flax.linen + optax
style, independently of ``laeo_algo``'s agent and network code. Both programs take their
shapes from ``laeo_algo.registry.get_config(preset)`` (batch_size, critic/actor widths,
repr_dim, num_critics, steps_per_call) on the same synthetic state data as
``benchmarks/bench_train.py`` (2,000 random 50-step episodes, 25-d states, 4-d actions, 200
success examples), and their parameter counts must match.

What is timed, for both alike: one jitted call of ``steps_per_call`` full training steps
(``lax.scan``), each drawing its hindsight batch on the device (episodes without replacement,
start step, truncated-geometric future), both losses, one backward pass per network (ours: one
joint pass) and both Adam updates; blocked until the metrics are ready. Not timed: compilation
(the first call) and the host. The samplers alone are timed too (``sampler_us_per_step``) so
the share of the step that is sampling is visible. The two programs run interleaved (one call
of each in turn, the order alternating by round), so a load change hits both alike; the
ratio is the median of the per-round ratios. State observations only (no image torso).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
import plain_jax_laeo as plain
from bench_train import flops_per_step, synthetic_data
from load_note import load_record
from machine import machine_record

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent, LAEOConfig
from laeo_algo.dtype_choice import cpu_model
from laeo_algo.registry import get_config
from laeo_algo.sampling import DeviceData
from laeo_algo.train import run_steps

RESULTS = Path(__file__).parent / "results" / "bench_peer.json"
PRESETS = ("small", "paper")
DTYPES = ("float32", "bfloat16")
#: Shape overrides of ``--tiny`` (the test's end-to-end run: compiles in seconds).
TINY: dict[str, Any] = {
    "batch_size": 32,
    "critic_hidden": (32, 32),
    "actor_hidden": (32, 32),
    "repr_dim": 16,
    "steps_per_call": 2,
}
TINY_EPISODES = 64


def peer_config(cfg: LAEOConfig, spec: DataSpec) -> plain.PlainConfig:
    """The plain update at ``cfg``'s shapes and hyper-parameters (state data of ``spec``).

    Only the options the peer implements are allowed: the paper's critic (``mc_nce``, no
    action negatives) and actor (``jensen``) on state observations, in a concrete dtype (pass
    ``LAEOAgent(cfg, spec).config``, whose ``"auto"`` is resolved, to compare like with like).
    """
    if cfg.compute_dtype not in DTYPES:
        raise ValueError(
            f"compute_dtype must be one of {DTYPES} for the peer, got {cfg.compute_dtype!r}; "
            "pass LAEOAgent(cfg, spec).config (resolved) or set it explicitly"
        )
    if spec.is_image:
        raise ValueError("the plain-JAX peer has no image torso; benchmark state data only")
    unsupported = {
        "critic_variant": (cfg.critic_variant, "mc_nce"),
        "actor_variant": (cfg.actor_variant, "jensen"),
        "action_negative_weight": (cfg.action_negative_weight, 0.0),
    }
    for name, (got, want) in unsupported.items():
        if got != want:
            raise ValueError(f"the plain-JAX peer implements {name}={want!r} only, got {got!r}")
    return plain.PlainConfig(
        obs_dim=int(np.prod(spec.obs_shape)),
        action_dim=spec.action_dim,
        batch_size=cfg.batch_size,
        critic_hidden=tuple(cfg.critic_hidden),
        actor_hidden=tuple(cfg.actor_hidden),
        repr_dim=cfg.repr_dim,
        num_critics=cfg.num_critics,
        steps_per_call=cfg.steps_per_call,
        discount=cfg.discount,
        distinct_episodes=cfg.distinct_episodes,
        bc_coef=cfg.bc_coef,
        min_std=cfg.min_std,
        log_prob_clip=cfg.log_prob_clip,
        actor_lr=cfg.actor_lr,
        critic_lr=cfg.critic_lr,
        adam_eps=cfg.adam_eps,
        compute_dtype=cfg.compute_dtype,
    )


def plain_data(data: DeviceData) -> plain.PlainData:
    """The same device arrays in the peer's container."""
    return plain.PlainData(
        data.obs, data.actions, data.lengths, data.obs_starts, data.act_starts, data.examples
    )


class _Program:
    """One compiled training program and its timed calls."""

    def __init__(self, run: Callable[[Any, Any], tuple[Any, dict]], state: Any, data: Any) -> None:
        self.run, self.state, self.data = run, state, data
        t0 = time.perf_counter()
        self.call()  # compile + first call
        self.compile_s = time.perf_counter() - t0

    def call(self) -> float:
        t0 = time.perf_counter()
        self.state, metrics = self.run(self.state, self.data)
        jax.block_until_ready(metrics)
        self.metrics = metrics
        return time.perf_counter() - t0

    def check_finite(self) -> bool:
        """Whether every metric (losses included) of the last call was finite."""
        return all(bool(np.isfinite(np.asarray(v)).all()) for v in self.metrics.values())


def _checksum(*arrays: jax.Array) -> jax.Array:
    return sum(jnp.sum(a.astype(jnp.float32)) for a in arrays)


def sampler_seconds(draw: Callable[[jax.Array], tuple[jax.Array, ...]], steps: int = 100) -> float:
    """Median seconds per batch of ``draw(key)`` alone, ``steps`` draws per jitted scan (a
    checksum of every batch is returned so that nothing is optimised away; enough draws per
    call that the dispatch is a small part)."""

    @jax.jit
    def many(key: jax.Array) -> jax.Array:
        def body(acc: jax.Array, k: jax.Array) -> tuple[jax.Array, None]:
            return acc + _checksum(*draw(k)), None

        return jax.lax.scan(body, jnp.float32(0), jax.random.split(key, steps))[0]

    key = jax.random.PRNGKey(1)
    many(key).block_until_ready()
    times = []
    for i in range(5):
        t0 = time.perf_counter()
        many(jax.random.fold_in(key, i)).block_until_ready()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / steps


def bench_pair(
    preset: str,
    dtype: str,
    data: DeviceData,
    seconds: float,
    overrides: dict[str, Any] | None = None,
    flops: bool = True,
) -> dict[str, Any]:
    """Ours and the peer at ``preset``'s shapes in ``dtype``, timed interleaved for about
    ``seconds`` each; one result row."""
    cfg = get_config(preset, **{**(overrides or {}), "compute_dtype": dtype})
    spec = DataSpec.from_data(data)
    agent = LAEOAgent(cfg, spec)
    pcfg = peer_config(agent.config, spec)
    pdata = plain_data(data)
    ours_state = agent.init(jax.random.PRNGKey(0))
    peer_state = plain.init(pcfg, jax.random.PRNGKey(0))
    counts = {
        "ours": {k: plain.param_count(ours_state.params[k]) for k in ("critic", "actor")},
        "plain": {k: plain.param_count(peer_state.params[k]) for k in ("critic", "actor")},
    }
    if counts["ours"] != counts["plain"]:
        raise RuntimeError(f"{preset}/{dtype}: parameter counts differ: {counts}")
    gflop = {"ours": float("nan"), "plain": float("nan")}
    if flops:  # XLA cost analysis of one (unscanned) step: the work per step of each
        gflop["ours"] = flops_per_step(agent, ours_state, data) / 1e9
        one = jax.jit(partial(plain.update, pcfg)).lower(peer_state, pdata).compile()
        cost = one.cost_analysis()
        cost = cost[0] if isinstance(cost, list | tuple) else cost
        gflop["plain"] = float(cost.get("flops", float("nan"))) / 1e9
    n = cfg.steps_per_call
    programs = {
        "ours": _Program(lambda s, d: run_steps(agent, s, d, n), ours_state, data),
        "plain": _Program(plain.make_run_steps(pcfg), peer_state, pdata),
    }
    names = list(programs)
    rounds: list[dict[str, float]] = []
    t_end = time.perf_counter() + 2 * seconds
    while time.perf_counter() < t_end or len(rounds) < 3:
        order = names if len(rounds) % 2 == 0 else names[::-1]
        rounds.append({name: programs[name].call() for name in order})
    t = {name: np.asarray([r[name] for r in rounds]) for name in names}
    sampler_us = {
        "ours": 1e6 * sampler_seconds(lambda k: _batch_arrays(agent.draw_batch(k, data))),
        "plain": 1e6 * sampler_seconds(lambda k: plain.sample(k, pdata, pcfg)),
    }
    row: dict[str, Any] = {
        "preset": preset,
        "dtype": dtype,
        "overrides": {
            k: list(v) if isinstance(v, tuple) else v for k, v in (overrides or {}).items()
        },
        "batch": cfg.batch_size,
        "critic_hidden": list(cfg.critic_hidden),
        "actor_hidden": list(cfg.actor_hidden),
        "repr_dim": cfg.repr_dim,
        "num_critics": cfg.num_critics,
        "steps_per_call": n,
        "rounds": len(rounds),
        "params": counts,
        # median over rounds of (peer time / our time) = our steps/s over the peer's
        "ours_over_plain": float(np.median(t["plain"] / t["ours"])),
    }
    for name in names:
        row[f"{name}_steps_per_s"] = n / float(np.median(t[name]))
        row[f"{name}_compile_s"] = programs[name].compile_s
        row[f"{name}_gflop_per_step"] = gflop[name]
        row[f"{name}_sampler_us_per_step"] = sampler_us[name]
        row[f"{name}_loss_finite"] = programs[name].check_finite()
        row[f"{name}_call_s"] = t[name].tolist()  # every timed call, in round order
    return row


def _batch_arrays(batch: Any) -> tuple[jax.Array, ...]:
    return batch.obs, batch.actions, batch.future


def print_table(rows: list[dict[str, Any]]) -> None:
    header = (
        f"{'preset':<7} {'dtype':<9} {'batch':>5} {'ours steps/s':>12} {'plain steps/s':>13} "
        f"{'ours/plain':>10} {'GFLOP/step o|p':>15} {'params (critic+actor)':>22}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        p = r["params"]["ours"]
        same = "=" if r["params"]["ours"] == r["params"]["plain"] else "!="
        print(
            f"{r['preset']:<7} {r['dtype']:<9} {r['batch']:>5} {r['ours_steps_per_s']:>12.2f} "
            f"{r['plain_steps_per_s']:>13.2f} {r['ours_over_plain']:>10.2f} "
            f"{r['ours_gflop_per_step']:>7.2f}|{r['plain_gflop_per_step']:<7.2f} "
            f"{p['critic']:>10,}+{p['actor']:,} {same}"
        )


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", choices=PRESETS, default=list(PRESETS))
    ap.add_argument("--dtypes", nargs="+", choices=DTYPES, default=list(DTYPES))
    ap.add_argument("--seconds", type=float, default=20.0, help="timed seconds per program")
    ap.add_argument(
        "--steps-per-call",
        type=int,
        help="steps per jitted call of both programs (default: each preset's steps_per_call)",
    )
    ap.add_argument("--out", type=Path, default=RESULTS, help=f"results JSON (default {RESULTS})")
    ap.add_argument("--no-flops", action="store_true", help="skip the XLA cost analysis")
    ap.add_argument(
        "--no-machine", action="store_true", help="skip the machine record (matmul peaks)"
    )
    ap.add_argument(
        "--tiny",
        action="store_true",
        help=f"tiny shapes ({TINY}, {TINY_EPISODES} episodes): checks the script end to end",
    )
    args = ap.parse_args(argv)
    if args.seconds <= 0:
        ap.error(f"--seconds must be > 0, got {args.seconds}")
    if args.steps_per_call is not None and args.steps_per_call < 1:
        ap.error(f"--steps-per-call must be >= 1, got {args.steps_per_call}")
    overrides = dict(TINY) if args.tiny else {}
    if args.steps_per_call is not None:
        overrides["steps_per_call"] = args.steps_per_call
    data = synthetic_data(False, episodes=TINY_EPISODES if args.tiny else 2000)
    rows = []
    for preset in args.presets:
        for dtype in args.dtypes:
            row = bench_pair(preset, dtype, data, args.seconds, overrides, not args.no_flops)
            rows.append(row)
            print(
                f"  {preset} {dtype}: ours {row['ours_steps_per_s']:.2f} steps/s, plain "
                f"{row['plain_steps_per_s']:.2f} ({row['ours_over_plain']:.2f}x)",
                flush=True,
            )
    model = cpu_model()
    print(
        f"\n{model}, {os.cpu_count()} CPUs, jax {jax.__version__}, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    print_table(rows)
    report = {
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "platform": platform.platform(),
        "seconds": args.seconds,
        "tiny": args.tiny,
        **load_record(),
        "machine": None if args.no_machine else machine_record(),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")
    return report


if __name__ == "__main__":
    main()
