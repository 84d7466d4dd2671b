"""``laeo`` command line: ``laeo quickstart``, ``laeo train DATASET``, ``laeo eval CHECKPOINT``,
``laeo plot RUN_DIR ...``, ``laeo online``; ``laeo reproduce``, ``laeo reproduce-report`` and
``laeo investigate`` (:mod:`laeo_algo.experiments.cli`); ``laeo reference scores|bc``
(:mod:`laeo_algo.reference_cli`).

Errors are one line on stderr (what is wrong, the file or argument, the fix): exit status 1 for
runtime errors (a bad dataset or checkpoint, a failed run), 2 for usage errors (bad arguments,
an unwritable ``--out``, an unknown ``--env``), found before any training starts. ``--debug``
shows the traceback as well.

Building the parser imports nothing heavy (``laeo --help`` does not import JAX): each command
imports what it needs when it runs, and methods and presets are checked by the registry there.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_algo.errors import LaeoAlgoError
from laeo_data.cli_common import UsageError, int_at_least, one_line, run_command
from laeo_data.eval_protocol import EVAL_SEED


def _check_writable_dir(path: Path, what: str) -> None:
    """Fail now, not after training, if ``path`` cannot hold our files; leaves nothing behind."""
    created: list[Path] = []
    try:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{what} {path} is a file, not a directory; pass a directory path")
        missing = [p for p in (path, *path.parents) if not p.exists()]
        for p in reversed(missing):
            p.mkdir()
            created.append(p)
        probe = path / f".laeo-write-test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except UsageError:
        raise
    except OSError as err:
        raise UsageError(
            f"{what} {path} is not writable ({err.strerror or err}); pass a directory you can "
            "write to"
        ) from None
    finally:
        for p in reversed(created):  # created only to test: training creates it again
            with contextlib.suppress(OSError):
                p.rmdir()


def _check_writable_file(path: Path, what: str) -> None:
    if path.is_dir():
        raise UsageError(f"{what} {path} is a directory; pass a file path")
    _check_writable_dir(path.parent if str(path.parent) else Path("."), f"the folder of {what}")


def _check_env_id(env_id: str) -> None:
    import gymnasium as gym

    import laeo_data  # noqa: F401  registers the LAEO ids

    try:
        gym.spec(env_id)
    except gym.error.Error as err:
        laeo_ids = sorted(i for i in gym.registry if i.startswith("LAEO/"))
        raise UsageError(
            f"--env {env_id!r} is not a registered gymnasium env ({err}); LAEO envs: "
            f"{', '.join(laeo_ids)}"
        ) from None


def _resolve_train_config(args: argparse.Namespace) -> tuple[Any, str, str]:
    """``(config, preset, why)`` of ``laeo train``'s arguments; usage errors before any work."""
    from laeo_algo.config_cli import ConfigArgumentError, did_you_mean, parse_overrides
    from laeo_algo.registry import AGENTS, get_config

    if args.method not in AGENTS:
        raise UsageError(
            f"--method {args.method!r} is not a method{did_you_mean(args.method, AGENTS)}; "
            f"known: {', '.join(AGENTS)}"
        )
    cls = AGENTS[args.method]
    if args.preset is None:
        from laeo_algo.api import default_preset

        preset, reason = default_preset()
        why = f"the default: {reason}; --preset {'small' if preset == 'paper' else 'paper'} to change it"
    else:
        preset, why = args.preset, "chosen with --preset"
        if preset not in cls.presets:
            raise UsageError(
                f"--preset {preset!r} is not a preset of --method {args.method}"
                f"{did_you_mean(preset, cls.presets)}; known: {', '.join(cls.presets)}"
            )
    laeo_only = {"actor_variant": "actor objective", "critic_variant": "critic"}
    shorthands = [f"{k}={getattr(args, k)}" for k in laeo_only if getattr(args, k)]
    for item in shorthands:
        field = item.partition("=")[0]
        if args.method != "laeo":
            flag = "--" + field.replace("_", "-")
            raise UsageError(
                f"{flag} is LAEO's {laeo_only[field]}; --method {args.method} has none "
                f"(drop {flag} or use --method laeo)"
            )
    try:
        overrides = parse_overrides(cls.config_class, [*shorthands, *(args.set or [])])
    except ConfigArgumentError as err:
        raise UsageError(str(err)) from None
    try:  # the config is an argument too: check it before loading anything
        cfg = get_config(preset, method=args.method, **overrides)
    except (KeyError, TypeError, ValueError) as err:
        given = " ".join(f"--set {k}={v}" for k, v in overrides.items())
        raise UsageError(
            f"--preset {preset} --method {args.method} {given}".rstrip() + f": {one_line(err)}"
        ) from None
    return cfg, preset, why


def _train(args: argparse.Namespace) -> None:
    import laeo_data  # lazily: only training needs the dataset layer
    from laeo_algo.api import fit
    from laeo_algo.checkpoint import write_atomic
    from laeo_algo.config_cli import format_config

    cfg, preset, why = _resolve_train_config(args)
    if args.show_config:
        print(f"laeo train: method {args.method}, preset {preset} ({why})")
        print(format_config(cfg))
        return
    stem = Path(str(args.dataset)).stem
    if args.method != "laeo":  # LAEO keeps its historical run name
        stem = f"{stem}-{args.method}"
    out = Path(args.out or f"runs/{stem}-{preset}-s{args.seed}")
    _check_writable_dir(out, "--out")  # before loading or training anything
    if args.tensorboard:
        from laeo_algo.metrics import require_tensorboard

        require_tensorboard()
    dataset = laeo_data.load(args.dataset)
    if args.num_success_examples is not None:
        dataset.select_success_examples(args.num_success_examples)  # too many: fail now
    import jax

    announce = f"laeo train: the {preset} preset ({why})"
    if preset.startswith("paper") and jax.default_backend() == "cpu":
        announce = (
            f"laeo train: warning: the {preset} preset on a CPU is slow ({why}; --preset "
            "small learns in minutes)"
        )
    agent = fit(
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
        log_every=args.log_every,
        progress=not args.no_progress,
        tensorboard_dir=out / "tensorboard" if args.tensorboard else None,
        announce=announce,
    )
    write_atomic(out / "train_log.json", json.dumps(_train_log(out, agent), indent=1).encode())
    print(f"trained {agent.step} steps; checkpoint in {out}, metrics in {out / 'metrics.jsonl'}")


def _train_log(out: Path, agent: Any) -> dict[str, Any]:
    """``train_log.json``: every record of the run's metrics stream (all sessions of a resumed
    run), split into metrics and evaluations."""
    from laeo_algo.metrics import EVAL_PREFIX, read_metrics

    metrics, evals = [], []
    for r in read_metrics(out):
        own = {k: v for k, v in r.items() if not k.startswith(EVAL_PREFIX)}
        if set(own) - {"step", "wall_time", "time"}:
            metrics.append(own)
        ev = {k.removeprefix(EVAL_PREFIX): v for k, v in r.items() if k.startswith(EVAL_PREFIX)}
        if ev:
            evals.append({"step": r["step"], **ev})
    return {"metrics": metrics, "evals": evals, "steps_per_second": agent.log.steps_per_second}


def _eval(args: argparse.Namespace) -> None:
    from laeo_algo.api import load_agent
    from laeo_algo.errors import RunError
    from laeo_algo.evaluate import evaluate, make_env

    if args.env is not None:
        _check_env_id(args.env)
    if args.json is not None:
        _check_writable_file(Path(args.json), "--json")
    video = None
    if args.video is not None:
        from laeo_algo.video import check_video_path

        _check_writable_file(Path(args.video), "--video")
        try:
            video = check_video_path(args.video)
        except ValueError as err:
            raise UsageError(str(err)) from None
    agent = load_agent(args.checkpoint)
    env_id = args.env or agent.meta.get("env_id")
    if env_id is None:
        raise UsageError(
            f"the checkpoint {args.checkpoint} records no env id (its dataset had none); "
            "pass --env ENV_ID"
        )
    kwargs = {} if args.env else dict(agent.meta.get("env_kwargs") or {})
    try:
        if video is not None:
            from laeo_algo.video import make_render_env

            env = make_render_env(env_id, kwargs)
        else:
            env = make_env(env_id, **kwargs)
    except RunError:
        raise
    except Exception as err:  # gymnasium raises many kinds; all mean "cannot build it"
        raise RunError(
            f"cannot build the env {env_id!r} {kwargs or ''} ({type(err).__name__}: {err}); "
            "install what it needs, or pass --env"
        ) from None
    obs_shape = getattr(env.observation_space, "shape", None)
    want = tuple(agent.spec.obs_shape)
    if obs_shape is not None and tuple(obs_shape) != want:
        env.close()
        raise RunError(
            f"the env {env_id!r} observes shape {tuple(obs_shape)}, the checkpoint's agent was "
            f"trained on {want}; pass the --env it was trained for"
        )
    shown = None
    try:
        if video is not None:
            from laeo_algo.video import record_evaluation

            res, shown = record_evaluation(
                agent,
                env,
                video,
                episodes=args.episodes,
                seed=args.seed,
                video_episodes=min(args.video_episodes, args.episodes),
            )
        else:
            res = evaluate(agent, env, args.episodes, args.seed)
    finally:
        env.close()
    summary = {
        "checkpoint": str(args.checkpoint),
        "env_id": env_id,
        "step": agent.step,
        **res.summary(),
    }
    last = int(res.seeds[-1]) if res.episodes else args.seed
    skipped = res.skipped
    print(
        f"{env_id}: success_rate={res.success_rate:.3f} ± {res.stderr:.3f} over {res.episodes} "
        f"episodes (reset seeds {args.seed}..{last}; {skipped} pre-solved "
        f"reset{'' if skipped == 1 else 's'} skipped"
        + (f": {_few(res.skipped_seeds.tolist())})" if skipped else ")")
    )
    if shown is not None:
        marks = ", ".join(
            f"ep {i} ({'success' if e['success'] else 'failure'})"
            for i, e in enumerate(shown["episodes"])
        )
        summary["video"] = shown
        print(
            f"video: {shown['path']} ({shown['frames']} frames of {shown['frame_shape'][1]}x"
            f"{shown['frame_shape'][0]}; green border = success, red = failure: {marks})"
        )
    if args.json:
        from laeo_algo.checkpoint import write_atomic

        write_atomic(Path(args.json), json.dumps(summary, indent=1).encode())


def _few(values: list[int], n: int = 10) -> str:
    """The first ``n`` values, comma-separated, and how many more there are."""
    more = f", ... ({len(values) - n} more)" if len(values) > n else ""
    return ", ".join(map(str, values[:n])) + more


def _plot(args: argparse.Namespace) -> None:
    from laeo_algo.plot import load_runs, plot_runs

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise UsageError(f"--out {out}: laeo plot writes a PNG; end the file name in .png")
    _check_writable_file(out, "--out")
    load_runs(args.runs)  # a missing run or metrics file: one line, before matplotlib
    path = plot_runs(args.runs, out, title=args.title)
    print(f"wrote {path} ({len(args.runs)} run{'' if len(args.runs) == 1 else 's'})")


def _quickstart(args: argparse.Namespace) -> None:
    from laeo_algo.quickstart import report, run

    result = run(
        args.dataset,
        steps=args.steps,
        episodes=args.episodes,
        seeds=args.seeds,
        jobs=args.jobs,
        progress=not args.no_progress,
    )
    print(report(result))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="laeo", description="Offline example-based control (LAEO).")
    p.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    # --debug is accepted after the subcommand too (SUPPRESS: absent there keeps the top value)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )
    sub = p.add_subparsers(dest="command", required=True)
    positive, non_negative = int_at_least(1), int_at_least(0)
    t = sub.add_parser(
        "train",
        parents=[common],
        help="train LAEO on a dataset (name or .h5 path, via laeo_data.load)",
    )
    t.add_argument("dataset")
    # No argparse choices for --method/--preset: listing them would import every agent (and
    # JAX) to build the parser; the registry checks them when the command runs (exit 2).
    t.add_argument(
        "--method",
        default="laeo",
        help='laeo (default) or a baseline (docs/algorithm.md, "Baselines"); an unknown '
        "name is an error that lists them",
    )
    t.add_argument(
        "--preset",
        default=None,
        help="a preset of the method: small, paper or paper_im2col (default: small on a CPU, "
        "paper on a GPU/TPU, as fit() does; it prints the choice and the expected time)",
    )
    t.add_argument(
        "--steps", type=positive, default=None, help="gradient steps, >= 1 (default: the preset's)"
    )
    t.add_argument(
        "--out",
        default=None,
        help="run directory (checkpoint.msgpack, metrics.jsonl, train_log.json)",
    )
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--num-success-examples", type=positive, default=None)
    t.add_argument(
        "--actor-variant",
        choices=["jensen", "logsumexp"],
        default=None,
        help="LAEO's actor objective (laeo only)",
    )
    t.add_argument(
        "--critic-variant",
        choices=["mc_nce", "td_infonce"],
        default=None,
        help="LAEO's critic: mc_nce (the paper's) or td_infonce (laeo only; docs/algorithm.md)",
    )
    t.add_argument("--eval-every", type=non_negative, default=10_000, help="0: never")
    t.add_argument("--eval-episodes", type=positive, default=10)
    t.add_argument("--checkpoint-every", type=positive, default=10_000)
    t.add_argument(
        "--log-every",
        type=positive,
        default=100,
        help="append one line to RUN_DIR/metrics.jsonl every this many steps (default 100)",
    )
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set any config field, type-checked (repeatable), e.g. --set critic_lr=1e-4 "
        "--set actor_hidden=256,256; --show-config lists the fields",
    )
    t.add_argument("--show-config", action="store_true", help="print the resolved config and exit")
    t.add_argument(
        "--tensorboard",
        action="store_true",
        help="also write TensorBoard events to RUN_DIR/tensorboard (pip install "
        "'laeo[tensorboard]')",
    )
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=_train)
    e = sub.add_parser(
        "eval", parents=[common], help="evaluate a checkpoint (any-step success rate)"
    )
    e.add_argument("checkpoint")
    e.add_argument(
        "--env", default=None, help="gymnasium id (default: the one recorded at training)"
    )
    e.add_argument("--episodes", type=positive, default=50)
    e.add_argument("--seed", type=int, default=EVAL_SEED)
    e.add_argument("--json", default=None, help="also write the result as JSON here")
    e.add_argument(
        "--video",
        default=None,
        metavar="OUT.mp4|OUT.gif",
        help="also record evaluation episodes from the env's camera (green border: success, "
        "red: failure); pip install 'laeo[video]'",
    )
    e.add_argument(
        "--video-episodes",
        type=positive,
        default=5,
        help="how many of the episodes the video shows (default 5)",
    )
    e.set_defaults(func=_eval)
    pl = sub.add_parser(
        "plot",
        parents=[common],
        help="draw learning curves (success, critic accuracy over steps) of runs to a PNG",
    )
    pl.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories of laeo train")
    pl.add_argument("--out", default="curves.png", help="PNG to write (default curves.png)")
    pl.add_argument("--title", default=None, help="figure title")
    pl.set_defaults(func=_plot)
    q = sub.add_parser(
        "quickstart",
        parents=[common],
        help="build a small dataset, fit LAEO and BC (small preset), print their success rates",
    )
    q.add_argument("--dataset", default="fetch_push_medium_small")
    q.add_argument("--steps", type=positive, default=5_000, help="gradient steps per method")
    q.add_argument("--episodes", type=positive, default=50, help="evaluation episodes per method")
    q.add_argument("--seeds", type=positive, default=3, help="training seeds per method (0..N-1)")
    q.add_argument(
        "--jobs", type=positive, default=None, help="training processes (default: one per core)"
    )
    q.add_argument("--no-progress", action="store_true")
    q.set_defaults(func=_quickstart)
    from laeo_algo.experiments.cli import add_experiment_parsers
    from laeo_algo.reference_cli import add_reference_parser

    add_experiment_parsers(sub, parents=[common])  # reproduce, reproduce-report, investigate
    add_reference_parser(sub, parents=[common])  # reference scores|bc
    from laeo_algo.online.cli import add_online_parser

    add_online_parser(sub, parents=[common])
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``laeo`` script: 0 on success, 1 runtime error, 2 usage error."""
    args = build_parser().parse_args(argv)  # bad arguments exit 2 here, before any work
    from laeo_algo.train import NonFiniteLossError
    from laeo_data.dataset import DatasetError

    # OSError: a full disk, a file that vanished mid-run.
    return run_command("laeo", args, (LaeoAlgoError, DatasetError, NonFiniteLossError, OSError))


if __name__ == "__main__":
    sys.exit(main())
