"""Pilot of the image budget: LAEO vs ORIL learning curves on an occluded-camera image set.

Each (method, seed) run trains to every point of ``--points`` in turn, resuming its own
checkpoint, and is evaluated there (``--episodes`` episodes, pre-solved resets skipped). Every
point is appended to ``--out`` (JSON lines) as soon as it is measured, with the dataset's
content sha256, the run's wall time and the critic's in-batch accuracy (LAEO: the fraction of
rows whose own future scores highest among the batch's). Rerunning the same command skips the
points already on file for the same dataset build, so an interrupted pilot continues where it
stopped, on any machine (a missing checkpoint is retrained from step 0: training is
deterministic, so the curve is the same).

    python benchmarks/pilot_image_budget.py            # 2 methods x 3 seeds, to 20,000 steps
    python benchmarks/pilot_image_budget.py --summary  # the table of what is on file

The records and their summary table (mean +- s.e. over seeds per point) are what the image
budget of the cpu scale is sized from (docs/results/README.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_OUT = RESULTS / "pilot_occluded_0.1x.jsonl"


def read_records(out: Path) -> list[dict]:
    if not out.exists():
        return []
    return [json.loads(line) for line in out.read_text().splitlines() if line.strip()]


def append_record(out: Path, record: dict) -> None:
    """One line per point, appended under a lock (two workers write the same file)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        handle.write(json.dumps(record, sort_keys=True) + "\n")
        handle.flush()
        os.fsync(handle.fileno())


def run_curve(
    dataset_path: str,
    method: str,
    seed: int,
    points: tuple[int, ...],
    episodes: int,
    compute_dtype: str,
    work_dir: str,
    out: str,
) -> list[dict]:
    """Train ``method`` (``small`` preset) to each of ``points`` and evaluate; top level, so a
    worker process can run it."""
    import laeo_algo
    import laeo_data
    from laeo_algo.registry import get_config

    dataset = laeo_data.load(dataset_path, quiet=True)
    sha = dataset.metadata["content_sha256"]
    done = {
        r["steps"]
        for r in read_records(Path(out))
        if (r["method"], r["seed"], r["dataset_sha256"], r["compute_dtype"])
        == (method, seed, sha, compute_dtype)
    }
    cfg = dataclasses.replace(get_config("small", method=method), compute_dtype=compute_dtype)
    ckpt = Path(work_dir) / f"{method}-seed{seed}-{compute_dtype}-{sha[:12]}"
    env = dataset.recover_env()
    written = []
    try:
        for steps in points:
            if steps in done:
                continue
            started = time.perf_counter()
            agent = laeo_algo.fit(
                dataset,
                cfg,
                method=method,
                steps=steps,
                seed=seed,
                eval_every=0,
                checkpoint_dir=ckpt,
                checkpoint_every=max(points),
                progress=False,
            )
            train_s = time.perf_counter() - started
            res = laeo_algo.evaluate(agent, env, episodes, seed=10_000)
            metrics = agent.log.metrics[-10:] if agent.log is not None else []
            acc = [m["critic_acc"] for m in metrics if "critic_acc" in m]
            record = {
                "method": method,
                "seed": seed,
                "steps": steps,
                "success_rate": float(res.success_rate),
                "successes": int(np.sum(res.successes)),
                "episodes": episodes,
                "critic_acc": float(np.mean(acc)) if acc else None,
                "train_s_this_chunk": round(train_s, 1),
                "eval_s": round(time.perf_counter() - started - train_s, 1),
                "dataset": dataset.name,
                "dataset_sha256": sha,
                "train_episodes": int(dataset.train.num_episodes),
                "preset": "small",
                "compute_dtype": compute_dtype,
                "eval_seed": 10_000,
            }
            append_record(Path(out), record)
            written.append(record)
            print(
                f"{method} seed {seed} @ {steps}: {record['success_rate']:.0%} "
                f"(acc {record['critic_acc']}, {train_s:.0f} s)",
                flush=True,
            )
    finally:
        env.close()
    return written


def summary(records: list[dict]) -> str:
    rows = {}
    for r in records:
        rows.setdefault((r["method"], r["steps"]), []).append(r)
    lines = [
        "| method | steps | seeds | success (mean ± s.e.) | critic acc | per seed |",
        "|---|---|---|---|---|---|",
    ]
    for (method, steps), rs in sorted(rows.items()):
        rates = np.array([r["success_rate"] for r in rs])
        se = f"{rates.std(ddof=1) / np.sqrt(len(rates)):.1%}" if len(rates) > 1 else "-"
        accs = [r["critic_acc"] for r in rs if r["critic_acc"] is not None]
        acc = f"{np.mean(accs):.2f}" if accs else "-"
        per = " / ".join(f"{r['success_rate']:.0%}" for r in sorted(rs, key=lambda r: r["seed"]))
        lines.append(
            f"| {method} | {steps:,} | {len(rs)} | {rates.mean():.1%} ± {se} | {acc} | {per} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="fetch_push_occluded_0.1x")
    p.add_argument("--methods", nargs="+", default=["laeo", "oril"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--points", nargs="+", type=int, default=[2_500, 5_000, 10_000, 15_000, 20_000])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--compute-dtype", default="bfloat16", choices=["float32", "bfloat16"])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--work-dir", default=str(Path.home() / ".laeo" / "runs" / "pilot"))
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--summary", action="store_true", help="print the table of the records")
    args = p.parse_args(argv)
    if args.summary:
        print(summary(read_records(args.out)))
        return 0

    from laeo_algo.parallel import run_parallel
    from laeo_data import build as builder

    path = str(builder.build(args.dataset))
    points = tuple(sorted(args.points))
    tasks = [
        (path, m, s, points, args.episodes, args.compute_dtype, args.work_dir, str(args.out))
        for s in args.seeds
        for m in args.methods
    ]
    run_parallel(run_curve, tasks, jobs=args.jobs)
    print(summary(read_records(args.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
