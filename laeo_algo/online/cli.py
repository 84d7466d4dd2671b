"""``laeo online TASK --seed S --out DIR``: the command line of the online trainer.

:func:`add_online_parser` adds the subcommand to ``laeo``'s parser; building it imports
nothing heavy (JAX and the envs load when the command runs). Bad arguments are usage errors
(exit 2, one line), found before any training starts.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_data.cli_common import UsageError, int_at_least, one_line

#: Names of the presets (kept here so that building the parser imports no JAX; a test checks
#: them against ``laeo_algo.online.config.PRESETS``).
PRESET_NAMES = ("small", "paper")


def add_online_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()) -> None:
    """Add the ``online`` subcommand to ``subparsers`` (``parents``: shared options)."""
    o = subparsers.add_parser(
        "online",
        parents=list(parents),
        help="train online goal-conditioned contrastive RL on a state task, saving the actor "
        "at every evaluation (docs/online.md)",
    )
    o.add_argument("task", help="a state env id, e.g. LAEO/FetchReach-v0 or LAEO/FetchPush-v0")
    o.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    o.add_argument(
        "--out",
        required=True,
        help="run folder (curve.json, actors/*.npz, checkpoint); an existing run there resumes",
    )
    o.add_argument(
        "--preset",
        default="small",
        help=f"{' or '.join(PRESET_NAMES)} (default small: sized to a 2-core CPU)",
    )
    o.add_argument(
        "--env-steps",
        type=int_at_least(1),
        default=None,
        help="total env steps, >= 1 (default: the preset's); a resumed run may extend it",
    )
    o.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set a config field, type-checked (repeatable): a field of OnlineConfig (e.g. "
        "grad_steps_per_env_step=0.5, eval_every=10000, goal=per_reset) or of its agent (e.g. actor_lr=1e-5, "
        "min_std=0.1, target_entropy=none; agent.FIELD also works)",
    )
    o.add_argument("--no-progress", action="store_true", help="no progress line")
    o.set_defaults(func=run_online)

    ship = subparsers.add_parser(
        "online-ship",
        parents=list(parents),
        help="copy an online run's actors (float16), config and curve for shipping, "
        "re-evaluating every shipped actor (docs/online.md)",
    )
    ship.add_argument("run", help="the run folder of `laeo online`")
    ship.add_argument("dest", help="where the shipped run goes, e.g. datasets/agents/TASK/RUN")
    ship.add_argument(
        "--dtype", choices=["float16", "float32"], default="float16", help="weights (float16)"
    )
    ship.add_argument(
        "--until",
        type=int_at_least(0),
        default=None,
        metavar="ENV_STEPS",
        help="ship only the actors up to this many env steps (default: all)",
    )
    ship.add_argument(
        "--since",
        type=int_at_least(0),
        default=None,
        metavar="ENV_STEPS",
        help="ship only the actors from this many env steps on (default: all)",
    )
    ship.add_argument(
        "--add",
        action="store_true",
        help="add these actors to the run already shipped at DEST (a rerun of the same run: "
        "checkpoints both hold must be byte-identical)",
    )
    ship.add_argument("--no-progress", action="store_true", help="no progress bar")
    ship.set_defaults(func=run_ship)


def run_ship(args: argparse.Namespace) -> None:
    """The ``online-ship`` subcommand."""
    run = Path(args.run)
    if not (run / "curve.json").is_file():
        raise UsageError(f"{run}: not an online run folder (no curve.json)")
    from laeo_algo.online.ship import ship_run

    doc = ship_run(
        run,
        args.dest,
        dtype=args.dtype,
        progress=not args.no_progress,
        until=args.until,
        since=args.since,
        add=args.add,
    )
    rates = ", ".join(f"{p['success_rate']:.0%}" for p in doc["points"])
    size = sum(f.stat().st_size for f in Path(args.dest).rglob("*") if f.is_file())
    print(
        f"{args.dest}: {len(doc['points'])} actors ({args.dtype}), {size / 1e6:.1f} MB; "
        f"success of the shipped actors: {rates}"
    )


def _check_task(task: str, goal: str = "fixed") -> None:
    """A registered state task; a fixed ``goal`` on a task whose goal varies per reset is
    refused (one line naming ``--set goal=per_reset``)."""
    import gymnasium as gym

    import laeo_data  # noqa: F401  registers the LAEO ids
    from laeo_algo.errors import RunError
    from laeo_algo.evaluate import make_env
    from laeo_algo.online.trainer import check_task
    from laeo_data.goals import goal_varies_per_reset

    try:
        gym.spec(task)
    except gym.error.Error:
        laeo_ids = sorted(i for i in gym.registry if i.startswith("LAEO/"))
        raise UsageError(
            f"TASK {task!r} is not a registered gymnasium env; LAEO envs: {', '.join(laeo_ids)}"
        ) from None
    env = make_env(task)
    try:
        check_task(env, task)
        if goal == "fixed" and goal_varies_per_reset(env):
            raise UsageError(
                f"TASK {task}: its goal varies per reset (the env declares goal_per_reset), so "
                "one fixed goal is wrong; pass --set goal=per_reset"
            )
    except RunError as err:
        raise UsageError(f"TASK {one_line(err)}") from None
    finally:
        env.close()


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; pass a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {out} cannot be created ({err.strerror or err})") from None


def resolve_config(preset: str, items: Sequence[str], env_steps: int | None = None) -> Any:
    """The :class:`~laeo_algo.online.config.OnlineConfig` of ``--preset`` and ``--set`` items;
    a bad item or value is a :class:`UsageError` (one line)."""
    import dataclasses

    from laeo_algo.config_cli import ConfigArgumentError, did_you_mean, parse_overrides
    from laeo_algo.online.agent import OnlineAgentConfig
    from laeo_algo.online.config import OnlineConfig, get_online_config

    top_names = {f.name for f in dataclasses.fields(OnlineConfig)} - {"agent"}
    agent_names = {f.name for f in dataclasses.fields(OnlineAgentConfig)}
    top, agent = [], []
    for item in items:
        name = item.partition("=")[0].strip().replace("-", "_")
        if name.startswith("agent."):
            agent.append(item.strip()[len("agent.") :])
        elif name in top_names:
            top.append(item)
        elif name in agent_names or "=" not in item:
            agent.append(item)
        else:
            known = top_names | agent_names
            raise UsageError(
                f"--set {name}: no such field of the online config or its agent"
                f"{did_you_mean(name, known)}; valid fields: {', '.join(sorted(known))}"
            )
    try:
        changes: dict[str, Any] = parse_overrides(OnlineConfig, top)
        agent_changes = parse_overrides(OnlineAgentConfig, agent)
    except ConfigArgumentError as err:
        raise UsageError(str(err)) from None
    if env_steps is not None:
        changes["env_steps"] = env_steps
    try:
        return get_online_config(preset).replace(**changes, agent=agent_changes)
    except (TypeError, ValueError) as err:
        given = " ".join(f"--set {i}" for i in items)
        raise UsageError(f"--preset {preset} {given}".rstrip() + f": {one_line(err)}") from None


def run_online(args: argparse.Namespace) -> None:
    """The ``online`` subcommand: check the arguments, train, print where the run is."""
    if args.preset not in PRESET_NAMES:
        raise UsageError(f"--preset {args.preset!r} is not an online preset; known: small, paper")
    config = resolve_config(args.preset, args.set, args.env_steps)
    _check_task(args.task, config.goal)
    out = Path(args.out)
    _check_out(out)
    from laeo_algo.online.trainer import train_online

    words = ["laeo", "online", args.task, "--seed", str(args.seed), "--out", str(out)]
    words += ["--preset", args.preset]
    if args.env_steps is not None:
        words += ["--env-steps", str(args.env_steps)]
    for item in args.set:
        words += ["--set", item]
    result = train_online(
        args.task,
        seed=args.seed,
        out=out,
        config=config,
        progress=not args.no_progress,
        command=shlex.join(words),
    )
    c = result.costs()
    grad = (
        f"{c['s_per_grad_step'] * 1e3:.2f} ms per gradient step"
        if result.grad_steps
        else "no gradient step yet (still in the warm-up)"
    )
    print(
        f"{args.task}: {result.env_steps} env steps, {result.grad_steps} gradient steps, "
        f"evaluator success {result.final_success:.0%}; "
        f"{c['s_per_env_step'] * 1e3:.2f} ms per env step, {grad}; run in {out}"
    )
