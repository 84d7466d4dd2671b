"""A short learning check of the online trainer (docs/online.md, "Observation standardisation").

The ``small`` preset with batch 32, a warm-up of 32 episodes, 0.5 gradient steps per env step
and 6,000 env steps (evaluations every 1,000, 10 episodes), in three variants: standardised
observations (the ``small`` agent), raw observations, and standardised with the reference's
adaptive entropy (the ``paper`` agent); prints each success curve. About a minute per run on
2 cores.

    python benchmarks/online_check.py LAEO/FetchReach-v0 --seed 0
"""

from __future__ import annotations

import argparse
import json
import tempfile

from laeo_algo.online.config import PRESETS
from laeo_algo.online.trainer import train_online


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env-steps", type=int, default=6_000)
    args = p.parse_args(argv)
    variants = {
        "standardised, min std 0.1 (small)": {"normalize_obs": True},
        "raw, min std 0.1": {"normalize_obs": False},
        "standardised, adaptive entropy (paper)": {
            "normalize_obs": True,
            "target_entropy": 0.0,
            "min_std": 1e-6,
        },
    }
    for name, agent in variants.items():
        cfg = PRESETS["small"].replace(
            env_steps=args.env_steps,
            min_buffer_transitions=0,
            eval_every=1_000,
            eval_episodes=10,
            grad_steps_per_env_step=0.5,
            agent={"batch_size": 32, **agent},
        )
        with tempfile.TemporaryDirectory(prefix="online-check-") as out:
            r = train_online(args.task, seed=args.seed, out=out, config=cfg, progress=False)
        curve = [(q["env_steps"], q["grad_steps"], q["success_rate"]) for q in r.curve]
        print(f"{name}: (env steps, gradient steps, success) {json.dumps(curve)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
