"""Why CEM over the RandomX critic scores 0% on some multitask drawer tasks: the CEM budget or
the choice of success example?

Trains the cpu scale's RandomX LAEO critic (``small`` preset, bf16, 20,000 steps) for each
``--seeds`` seed, as ``laeo reproduce multitask --scale cpu`` does, then plans over it on each
``--tasks`` task with each ``--cem`` setting (``cpu``: the cpu scale's 5 x 1,000 / 200;
``paper``: 10 x 10,000 / 2,000) and each of ``--examples`` success examples of the task (the
reproduction uses example ``seed % 200``; here examples ``seed, seed + 1, ...``). Every
evaluation (10 episodes, reset seeds from 10000, pre-solved resets skipped) is appended to
``--out`` (JSON lines) as it finishes; a rerun skips what is on file for the same dataset build.

    python benchmarks/investigate_multitask_cem.py --seeds 2 --tasks open reach_medium close
    python benchmarks/investigate_multitask_cem.py --summary
    python benchmarks/investigate_multitask_cem.py --coverage  # what the critic's data contains

``--coverage`` measures how much of each task the RandomX training data covers: how often the
drawer moves outward (the ``open`` task pulls it out) and how close the hand comes to each
reach target.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from pilot_image_budget import RESULTS, append_record, read_records

DEFAULT_OUT = RESULTS / "multitask_cem_budget.jsonl"
TASKS = ("close", "half_closed", "open", "reach_near", "reach_medium", "reach_far")


def _key(r: dict) -> tuple:
    return (r["seed"], r["task"], r["cem"], r["example"], r["episodes"], r["dataset_sha256"])


def run(args: argparse.Namespace) -> None:
    import laeo_algo
    import laeo_data
    from laeo_algo.cem import CEMPolicy
    from laeo_algo.cem_config import CEMConfig
    from laeo_algo.evaluate import make_env
    from laeo_algo.experiments.specs import SCALES
    from laeo_algo.registry import get_config
    from laeo_data import build as builder

    scale = SCALES["cpu"]
    cems = {"cpu": scale.cem, "paper": CEMConfig()}
    dataset = laeo_data.load(builder.build("sawyer_drawer_random_x_medium"), quiet=True)
    sha = dataset.metadata["content_sha256"]
    done = {_key(r) for r in read_records(args.out)}
    cfg = get_config(scale.preset, method="laeo", compute_dtype=scale.compute_dtype)
    for seed in args.seeds:
        started = time.perf_counter()
        agent = laeo_algo.fit(
            dataset,
            cfg,
            method="laeo",
            steps=scale.cem_critic_steps or scale.steps_for(dataset.name),
            seed=seed,
            eval_every=0,
            checkpoint_dir=Path(args.work_dir) / f"randomx-laeo-seed{seed}-{sha[:12]}",
            progress=False,
        )
        print(f"critic seed {seed}: {time.perf_counter() - started:.0f} s", flush=True)
        for task in args.tasks:
            pool = laeo_data.load(
                builder.build(f"sawyer_drawer_multitask_{task}"), quiet=True
            ).success_examples.observations
            for cem in args.cem:
                for example in range(seed, seed + args.examples):
                    rec = {
                        "seed": seed,
                        "task": task,
                        "cem": cem,
                        "example": example % len(pool),
                        "episodes": args.episodes,
                        "dataset_sha256": sha,
                    }
                    if _key(rec) in done:
                        continue
                    env = make_env("LAEO/SawyerDrawerMultitask-v0", task=task)
                    policy = CEMPolicy.from_agent(agent, pool[rec["example"]], cems[cem], seed)
                    started = time.perf_counter()
                    try:
                        res = laeo_algo.evaluate(policy, env, args.episodes, seed=scale.eval_seed)
                    finally:
                        env.close()
                    rec |= {
                        "success_rate": float(res.success_rate),
                        "successes": [bool(s) for s in res.successes],
                        "eval_s": round(time.perf_counter() - started, 1),
                        "cem_config": {
                            k: getattr(cems[cem], k) for k in ("iterations", "population", "elites")
                        },
                    }
                    append_record(args.out, rec)
                    print(
                        f"seed {seed} {task} cem={cem} example {rec['example']}: "
                        f"{rec['success_rate']:.0%} ({rec['eval_s']:.0f} s)",
                        flush=True,
                    )


def coverage() -> str:
    """How much of each multitask target the RandomX training data visits."""
    import laeo_data
    from laeo_data import build as builder
    from laeo_data.envs.sawyer.tasks import MULTITASK_TASKS

    train = laeo_data.load(builder.build("sawyer_drawer_random_x_medium"), quiet=True).train
    obs = np.asarray(train.observations)  # [tcp xyz, drawer x, drawer y]
    episode = np.repeat(np.arange(train.num_episodes), np.asarray(train.lengths) + 1)
    same = np.diff(episode) == 0
    dy = np.diff(obs[:, 4])[same]
    starts = np.asarray(train.obs_starts)
    # The drawer's y relative to where its episode started (y falls as the drawer opens).
    outward = np.minimum.reduceat(obs[:, 4] - obs[starts, 4][episode], starts)
    lines = [
        f"transitions moving the drawer inward (dy > 1 mm): {np.mean(dy > 1e-3):.2%}, "
        f"outward (dy < -1 mm): {np.mean(dy < -1e-3):.3%}; the most any episode pulls the "
        f"drawer out from its start: {-min(outward) * 100:.1f} cm",
    ]
    for name in ("reach_near", "reach_medium", "reach_far"):
        task = MULTITASK_TASKS[name]
        dist = np.linalg.norm(obs[:, :3] - np.array(task.target), axis=1)
        lines.append(
            f"{name}: hand within the success radius {task.threshold} m of {task.target} in "
            f"{np.mean(dist < task.threshold):.3%} of states (closest {dist.min() * 100:.1f} cm)"
        )
    return "\n".join(lines)


def summary(records: list[dict]) -> str:
    """Success per (task, CEM setting): mean over the (seed, example) evaluations on file."""
    rows: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        rows.setdefault((r["task"], r["cem"]), []).append(r)
    lines = [
        "| task | CEM | evaluations | success (mean) | per (seed, example) |",
        "|---|---|---|---|---|",
    ]
    order = {t: i for i, t in enumerate(TASKS)}
    for (task, cem), rs in sorted(rows.items(), key=lambda kv: (order[kv[0][0]], kv[0][1])):
        per = ", ".join(
            f"s{r['seed']}/e{r['example']}: {r['success_rate']:.0%}"
            for r in sorted(rs, key=lambda r: (r["seed"], r["example"]))
        )
        mean = np.mean([r["success_rate"] for r in rs])
        lines.append(f"| {task} | {cem} | {len(rs)} | {mean:.0%} | {per} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS))
    p.add_argument("--cem", nargs="+", choices=["cpu", "paper"], default=["cpu", "paper"])
    p.add_argument("--examples", type=int, default=1, help="success examples tried per task")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--work-dir", default=str(Path.home() / ".laeo" / "runs" / "multitask_cem"))
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--summary", action="store_true", help="print the table of the records")
    p.add_argument("--coverage", action="store_true", help="what the training data contains")
    args = p.parse_args(argv)
    if args.coverage:
        print(coverage())
        return 0
    if not args.summary:
        run(args)
    print(summary(read_records(args.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
