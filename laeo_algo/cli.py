"""``laeo`` command line: ``laeo quickstart``, ``laeo train DATASET``, ``laeo eval CHECKPOINT``."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from laeo_algo.config import CONFIG_CLASSES, PRESETS


def _train(args: argparse.Namespace) -> None:
    import laeo_algo
    import laeo_data  # lazily: only training needs the dataset layer

    dataset = laeo_data.load(args.dataset)
    overrides = {"actor_variant": args.actor_variant} if args.actor_variant else {}
    cfg = laeo_algo.get_config(args.preset, method=args.method, **overrides)
    stem = Path(str(args.dataset)).stem
    if args.method != "laeo":  # LAEO keeps its historical run name
        stem = f"{stem}-{args.method}"
    out = Path(args.out or f"runs/{stem}-{args.preset}-s{args.seed}")
    agent = laeo_algo.fit(
        dataset,
        cfg,
        method=args.method,
        steps=args.steps,
        seed=args.seed,
        num_success_examples=args.num_success_examples,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        checkpoint_dir=out,
        checkpoint_every=args.checkpoint_every,
        progress=not args.no_progress,
    )
    (out / "train_log.json").write_text(
        json.dumps(
            {
                "metrics": agent.log.metrics,
                "evals": agent.log.evals,
                "steps_per_second": agent.log.steps_per_second,
            },
            indent=1,
        )
    )
    print(f"trained {agent.step} steps; checkpoint in {out}")


def _eval(args: argparse.Namespace) -> None:
    import laeo_algo
    from laeo_algo.evaluate import make_env

    agent = laeo_algo.load_agent(args.checkpoint)
    env_id = args.env or agent.meta.get("env_id")
    if env_id is None:
        raise SystemExit("the checkpoint records no env id; pass --env")
    kwargs = {} if args.env else dict(agent.meta.get("env_kwargs") or {})
    env = make_env(env_id, **kwargs)
    try:
        res = laeo_algo.evaluate(agent, env, args.episodes, args.seed)
    finally:
        env.close()
    summary = {
        "checkpoint": str(args.checkpoint),
        "env_id": env_id,
        "step": agent.step,
        **res.summary(),
    }
    print(
        f"{env_id}: success_rate={res.success_rate:.3f} ± {res.stderr:.3f} over {res.episodes} episodes (seeds {args.seed}..{args.seed + args.episodes - 1})"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))


def _quickstart(args: argparse.Namespace) -> None:
    from laeo_algo import quickstart

    result = quickstart.run(
        args.dataset,
        steps=args.steps,
        episodes=args.episodes,
        seed=args.seed,
        progress=not args.no_progress,
    )
    print(quickstart.report(result))


def _reproduce(args: argparse.Namespace) -> None:
    from laeo_algo.experiments import EXPERIMENTS, run_experiments, write_report

    names = list(EXPERIMENTS) if "all" in args.experiments else args.experiments
    paths = run_experiments(
        names,
        args.scale,
        args.out,
        jobs=args.jobs,
        force=args.force,
        data_root=args.data_dir,
        progress=not args.no_progress,
    )
    for path in write_report(args.out, args.scale):
        print(f"wrote {path}")
    print("results: " + ", ".join(str(p) for p in paths.values()))


def _report(args: argparse.Namespace) -> None:
    from laeo_algo.experiments import write_report

    for path in write_report(args.out, args.scale):
        print(f"wrote {path}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="laeo", description="Offline example-based control (LAEO).")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser(
        "train", help="train LAEO on a dataset (name or .h5 path, via laeo_data.load)"
    )
    t.add_argument("dataset")
    t.add_argument(
        "--method",
        default="laeo",
        choices=list(CONFIG_CLASSES),
        help="laeo (default) or a baseline: gcrl, bc, oril, purl, td3bc_oracle (oracle reward)",
    )
    t.add_argument("--preset", default="paper", choices=sorted(PRESETS))
    t.add_argument("--steps", type=int, default=None, help="gradient steps (default: the preset's)")
    t.add_argument("--out", default=None, help="run directory (checkpoint.msgpack, train_log.json)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--num-success-examples", type=int, default=None)
    t.add_argument(
        "--actor-variant",
        choices=["jensen", "logsumexp"],
        default=None,
        help="LAEO's actor objective (laeo only)",
    )
    t.add_argument("--eval-every", type=int, default=10_000)
    t.add_argument("--eval-episodes", type=int, default=10)
    t.add_argument("--checkpoint-every", type=int, default=10_000)
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_train)
    e = sub.add_parser("eval", help="evaluate a checkpoint (any-step success rate)")
    e.add_argument("checkpoint")
    e.add_argument(
        "--env", default=None, help="gymnasium id (default: the one recorded at training)"
    )
    e.add_argument("--episodes", type=int, default=50)
    e.add_argument("--seed", type=int, default=10_000)
    e.add_argument("--json", default=None, help="also write the result as JSON here")
    e.set_defaults(func=_eval)
    q = sub.add_parser(
        "quickstart",
        help="build a small dataset, fit LAEO and BC (small preset), print their success rates",
    )
    q.add_argument("--dataset", default="fetch_push_medium_small")
    q.add_argument("--steps", type=int, default=5_000, help="gradient steps per method")
    q.add_argument("--episodes", type=int, default=50, help="evaluation episodes per method")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--no-progress", action="store_true")
    q.set_defaults(func=_quickstart)
    from laeo_algo.experiments.specs import EXPERIMENTS, SCALES

    r = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (resumable), write JSON, tables and figures",
    )
    r.add_argument(
        "experiments", nargs="+", choices=["all", *EXPERIMENTS], help="experiment names or all"
    )
    r.add_argument("--scale", default="cpu", choices=list(SCALES))
    r.add_argument("--out", default="docs/results", help="results folder (SCALE/NAME.json)")
    r.add_argument("--jobs", type=int, default=1, help="training runs at once (processes)")
    r.add_argument("--force", action="store_true", help="rerun cells that have results")
    r.add_argument("--data-dir", default=None, help="dataset root (default $LAEO_DATA_DIR)")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=_reproduce)
    rr = sub.add_parser(
        "reproduce-report", help="render results JSON into tables and figures (no training)"
    )
    rr.add_argument("--scale", default="cpu", choices=list(SCALES))
    rr.add_argument("--out", default="docs/results")
    rr.set_defaults(func=_report)
    return p


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of the ``laeo`` script."""
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
