"""Rerun one cell of the cpu-scale reproduction with changed settings, to investigate a verdict.

Trains ``--method`` on ``--dataset`` as ``laeo reproduce --scale cpu`` does (``small`` preset,
the scale's compute dtype, its evaluation protocol: 50 episodes from reset seed 10000 with
pre-solved resets skipped, at ``--points`` evenly spaced steps), with config fields changed by
``--set FIELD=VALUE`` (e.g. ``actor_variant=logsumexp``, ``repr_dim=32``) and any ``--steps``.
Each (settings, seed) run is appended to ``--out`` (JSON lines) with its learning curve, the
critic's in-batch accuracy at each point and the dataset's content sha256; a rerun skips the
runs on file for the same dataset build.

    python benchmarks/investigate_cell.py fetch_push_hard --set actor_variant=logsumexp
    python benchmarks/investigate_cell.py fetch_push_medium --steps 40000 --points 8
    python benchmarks/investigate_cell.py fetch_push_hard --diagnose   # what the critic rates
    python benchmarks/investigate_cell.py --summary

``--diagnose`` (LAEO) also records what the trained critic rates on the validation split: the
mean over the success examples of log-sum-exp-normalised scores,
``Q(s, a) = logsumexp_k f(s, a, s*_k) - log N``, for the data's actions in episodes that
succeed and in those that fail, and for the policy's own actions in the same states. A critic
that tells good data from bad scores the first group higher; a policy that exploits the
critic's errors scores its own actions far above the data's while failing.
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from pathlib import Path

import numpy as np
from pilot_image_budget import RESULTS, append_record, read_records

DEFAULT_OUT = RESULTS / "investigate_cells.jsonl"


def parse_setting(text: str) -> tuple[str, object]:
    """``FIELD=VALUE``; VALUE is a Python literal where it parses as one, else a string."""
    field, sep, value = text.partition("=")
    if not sep or not field:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        return field, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return field, value


def diagnose(agent: object, dataset: object, rng: np.random.Generator, rows: int = 2_000) -> dict:
    """Critic scores on the validation split (module docstring), mean per group of rows."""
    val = dataset.val
    examples = np.asarray(dataset.success_examples.observations)
    obs = np.asarray(val.observations)[val.transition_obs_index()]
    actions = np.asarray(val.actions)
    succeeded = np.repeat(val.episode_success(), np.asarray(val.lengths))
    result = {}
    for group, mask in (("succeeding episodes", succeeded), ("failing episodes", ~succeeded)):
        idx = np.flatnonzero(mask)
        idx = rng.choice(idx, size=min(rows, len(idx)), replace=False)
        for who, act in (("data", actions[idx]), ("policy", agent.act(obs[idx]))):
            # (rows, N) scores of every (row, example) pair, in chunks of examples.
            scores = np.stack(
                [agent.critic(obs[idx], act, np.broadcast_to(e, obs[idx].shape)) for e in examples],
                axis=1,
            )
            top = scores.max(axis=1, keepdims=True)
            q = top[:, 0] + np.log(np.mean(np.exp(scores - top), axis=1))
            result[f"Q({who} actions, {group})"] = round(float(q.mean()), 3)
    return result


def _key(r: dict) -> tuple:
    return (r["dataset"], r["method"], r["steps"], r["seed"], r["settings"], r["dataset_sha256"])


def run(args: argparse.Namespace) -> None:
    import laeo_algo
    import laeo_data
    from laeo_algo.experiments.runner import learning_curve
    from laeo_algo.experiments.specs import SCALES
    from laeo_algo.registry import get_config
    from laeo_data import build as builder

    scale = SCALES["cpu"]
    dataset = laeo_data.load(builder.build(args.dataset), quiet=True)
    sha = dataset.metadata["content_sha256"]
    settings = dict(args.set)
    steps = args.steps or scale.steps_for(args.dataset)
    cfg = get_config(
        scale.preset, method=args.method, compute_dtype=scale.compute_dtype, **settings
    )
    done = {_key(r) for r in read_records(args.out)}
    label = ", ".join(f"{k}={v!r}" for k, v in sorted(settings.items())) or "as the scale"
    for seed in args.seeds:
        rec = {
            "dataset": args.dataset,
            "method": args.method,
            "steps": steps,
            "seed": seed,
            "settings": label,
            "dataset_sha256": sha,
        }
        if _key(rec) in done:
            continue
        started = time.perf_counter()
        agent = laeo_algo.fit(
            dataset,
            cfg,
            method=args.method,
            steps=steps,
            seed=seed,
            eval_every=steps // args.points,
            eval_episodes=scale.eval_episodes,
            eval_seed=scale.eval_seed,
            progress=False,
        )
        curve = learning_curve(agent.log)
        rec |= {
            "success_rate": curve[-1]["success_rate"] if curve else None,
            "curve": curve,
            "final_metrics": {k: float(v) for k, v in (agent.log.metrics or [{}])[-1].items()},
            "seconds": round(time.perf_counter() - started, 1),
            "eval_episodes": scale.eval_episodes,
        }
        if args.diagnose:
            rec["diagnosis"] = diagnose(agent, dataset, np.random.default_rng(seed))
            print(rec["diagnosis"], flush=True)
        append_record(args.out, rec)
        points = " -> ".join(f"{p['success_rate']:.0%}" for p in curve)
        print(f"{args.dataset} {args.method} [{label}] seed {seed}: {points}", flush=True)


def summary(records: list[dict]) -> str:
    """Final success per (dataset, method, steps, settings): mean ± s.e. over seeds."""
    rows: dict[tuple, list[dict]] = {}
    for r in records:
        rows.setdefault((r["dataset"], r["method"], r["steps"], r["settings"]), []).append(r)
    lines = [
        "| dataset | method | steps | settings | seeds | final success | curve (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (ds, method, steps, label), rs in sorted(rows.items()):
        rates = np.array([r["success_rate"] for r in rs], dtype=float)
        se = rates.std(ddof=1) / np.sqrt(len(rates)) if len(rates) > 1 else float("nan")
        n = min(len(r["curve"]) for r in rs)
        curve = " → ".join(
            f"{np.mean([r['curve'][i]['success_rate'] for r in rs]):.0%}" for i in range(n)
        )
        lines.append(
            f"| {ds} | {method} | {steps:,} | {label} | {len(rs)} | "
            f"{rates.mean():.1%} ± {se:.1%} | {curve} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", nargs="?", help="a dataset recipe name")
    p.add_argument("--method", default="laeo")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--steps", type=int, default=None, help="default: the cpu scale's")
    p.add_argument("--points", type=int, default=4, help="evaluations along the run")
    p.add_argument("--set", type=parse_setting, action="append", default=[], metavar="F=V")
    p.add_argument("--diagnose", action="store_true", help="record the critic's scores (LAEO)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--summary", action="store_true", help="print the table of the records")
    args = p.parse_args(argv)
    if not args.summary:
        if args.dataset is None:
            p.error("a dataset is needed (or --summary)")
        run(args)
    print(summary(read_records(args.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
