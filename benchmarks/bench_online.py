"""Cost of the online trainer (``laeo_algo.online``) per env step and per gradient step.

A short run cannot reach the first gradient step of a preset (the ``small`` warm-up is 256
episodes, 12,800 env steps on Fetch), so the two costs are timed apart, with the preset's own
agent, buffer and actors (``_Run``, the trainer's state):

1. env steps: ``--rounds`` rounds of ``num_envs`` episodes of the stochastic policy (env steps,
   the batched policy call, buffer inserts);
2. gradient steps: the buffer is filled up to the warm-up with copies of those episodes (same
   shapes, so the same compiled program), then ``--grad-calls`` jitted calls of
   ``steps_per_call`` steps are timed after one untimed compile call;
3. one evaluation (save the actor, evaluate the npz policy, curve, checkpoint).

    python benchmarks/bench_online.py LAEO/FetchReach-v0 LAEO/FetchPush-v0 --preset small

It prints one line per task and writes ``results/online_cost.json``; the projected time of a
whole preset run is ``env_steps * env + grad_steps * grad + evaluations * eval``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import jax
from machine import machine_record

from laeo_algo.agents.base import run_steps
from laeo_algo.online.config import get_online_config
from laeo_algo.online.trainer import _Run

RESULTS = Path(__file__).resolve().parent / "results"


def measure(task: str, preset: str, rounds: int, grad_calls: int) -> dict[str, float]:
    """Seconds per env step, per gradient step and per evaluation of ``preset`` on ``task``."""
    cfg = get_online_config(preset)
    with tempfile.TemporaryDirectory(prefix="bench-online-") as tmp:
        run = _Run(task, 0, Path(tmp), cfg)
        try:
            run.round()  # compiles the policy call
            t0 = time.perf_counter()
            steps0 = run.env_steps
            for _ in range(rounds):
                run.round()
            env_s = (time.perf_counter() - t0) / (run.env_steps - steps0)
            stored = run.buffer.num_episodes
            while run.buffer.num_episodes < cfg.warmup_episodes(run.horizon):
                run.buffer.add(*run.buffer.episode(run.buffer.num_episodes % stored))
            data = run.buffer.device_data()
            spc = cfg.agent.steps_per_call
            run.state, m = run_steps(run.agent, run.state, data, spc)  # compile
            jax.block_until_ready(m)
            t0 = time.perf_counter()
            for _ in range(grad_calls):
                run.state, m = run_steps(run.agent, run.state, data, spc)
            jax.block_until_ready(m)
            grad_s = (time.perf_counter() - t0) / (grad_calls * spc)
            t0 = time.perf_counter()
            run.evaluate_and_save()
            eval_s = time.perf_counter() - t0
        finally:
            run.close()
    warm = cfg.warmup_episodes(run.horizon) * run.horizon
    grad_steps = cfg.grad_steps_per_env_step * max(cfg.env_steps - warm, 0)
    evals = math.ceil(cfg.env_steps / cfg.eval_every) + 1
    projected = cfg.env_steps * env_s + grad_steps * grad_s + evals * eval_s
    return {
        "env_steps_timed": rounds * cfg.num_envs * run.horizon,
        "grad_steps_timed": grad_calls * cfg.agent.steps_per_call,
        "s_per_env_step": env_s,
        "s_per_grad_step": grad_s,
        "s_per_eval": eval_s,
        "preset_env_steps": cfg.env_steps,
        "preset_grad_steps": grad_steps,
        "projected_run_s": projected,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("tasks", nargs="+")
    p.add_argument("--preset", default="small")
    p.add_argument("--rounds", type=int, default=5, help="timed rounds of num_envs episodes")
    p.add_argument("--grad-calls", type=int, default=20, help="timed jitted calls")
    p.add_argument("--out", type=Path, default=RESULTS / "online_cost.json")
    args = p.parse_args(argv)
    rows = {}
    load = os.getloadavg()
    for task in args.tasks:
        r = measure(task, args.preset, args.rounds, args.grad_calls)
        rows[task] = r
        print(
            f"{task} ({args.preset}): {r['s_per_env_step'] * 1e3:.2f} ms/env step, "
            f"{r['s_per_grad_step'] * 1e3:.2f} ms/gradient step, {r['s_per_eval']:.1f} s/eval; "
            f"a whole run ({r['preset_env_steps']} env, {r['preset_grad_steps']:.0f} gradient "
            f"steps) ~ {r['projected_run_s'] / 60:.0f} min",
            flush=True,
        )
    doc = {
        "preset": args.preset,
        "cpu_count": os.cpu_count(),
        "load_average_at_start": load,
        "load_average_at_end": os.getloadavg(),
        "tasks": rows,
        "machine": machine_record(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
