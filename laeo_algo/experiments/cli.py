"""The experiments' command lines: ``laeo reproduce``, ``laeo reproduce-report`` and
``laeo investigate``.

Every one writes to a results folder the user picks: ``--out DIR``, default
``$LAEO_RESULTS_DIR`` or ``~/.laeo/results`` (outside the checkout). ``--project-results``
writes the project's own: ``docs/results`` of the checkout for ``reproduce`` and
``reproduce-report`` (the committed tables), ``benchmarks/results`` for ``investigate`` (the
committed study records).

``laeo reproduce ... --backend ray [--address ADDR]`` trains each run as a Ray task on a
cluster (:mod:`laeo_algo.experiments.ray_backend`, docs/distributed.md); with ``--plan`` it
prints the cluster-sized plan (``--workers N ...``: the cluster sizes).

``laeo investigate DATASET [--method M] [--set FIELD=VALUE ...] [--seeds S ...]`` reruns one
cell of a reproduction as ``laeo reproduce --scale cpu`` does (its preset, compute dtype and
evaluation protocol), with config fields changed and any ``--steps`` / ``--points``
(:func:`laeo_algo.experiments.runner.run_cell`). Each (settings, seed) record is appended to
``OUT/investigate_cells.jsonl`` with its learning curve, the critic's in-batch accuracy at each
point and the dataset's content sha256; a rerun skips the records on file for the same dataset
build and settings. ``--diagnose`` (LAEO) also records what the trained critic rates
(:func:`laeo_algo.diagnostics.q_by_episode_outcome`); ``--summary`` prints the table of the
records (mean ± s.e. over seeds).

Building the parsers imports nothing heavy; bad arguments are one-line usage errors (exit 2),
found before any training starts.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from laeo_data.cli_common import UsageError, add_results_options, int_at_least, results_out

#: The checkout folders ``--project-results`` names.
PROJECT_TABLES = "docs/results"
PROJECT_STUDIES = "benchmarks/results"
#: ``laeo investigate``'s record store in the results folder, and its key.
INVESTIGATE_FILE = "investigate_cells.jsonl"
INVESTIGATE_KEY = ("dataset", "method", "steps", "seed", "settings", "dataset_sha256")


def add_experiment_parsers(
    subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()
) -> None:
    """Add ``reproduce``, ``reproduce-report`` and ``investigate`` to ``laeo``'s parser."""
    from laeo_algo.experiments.specs import EXPERIMENTS, SCALES, VARIANTS

    positive = int_at_least(1)
    r = subparsers.add_parser(
        "reproduce",
        parents=list(parents),
        help="run the paper's experiments (resumable), write JSON, tables and figures",
    )
    r.add_argument(
        "experiments", nargs="+", choices=["all", *EXPERIMENTS], help="experiment names or all"
    )
    r.add_argument("--scale", default="cpu", choices=list(SCALES))
    add_results_options(r, PROJECT_TABLES)
    r.add_argument(
        "--jobs",
        type=positive,
        default=None,
        help="training runs at once: worker processes on this machine (default 1); with "
        "--backend ray, the most Ray tasks in flight (default: no cap, Ray runs as many as "
        "the cluster's CPUs/GPUs allow at the scale's resources per run)",
    )
    r.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local worker processes (default) or one Ray task per training run on a cluster "
        "(pip install 'laeo[ray]'; docs/distributed.md); records are written here either way",
    )
    r.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (auto, or ray://head:10001), with --backend ray; default: "
        "start a local Ray instance",
    )
    r.add_argument(
        "--workers",
        type=positive,
        nargs="+",
        default=None,
        metavar="N",
        help="with --plan --backend ray: the cluster sizes to give the wall time for, in GPUs "
        "(in CPUs at a scale whose runs take no GPU; default 1 8 32)",
    )
    r.add_argument("--force", action="store_true", help="rerun cells that have results")
    r.add_argument(
        "--rows",
        nargs="+",
        default=None,
        metavar="ROW",
        help="only these table rows (e.g. FetchReach FetchPush), to run a long reproduction in "
        "chunks; the results files keep every row",
    )
    r.add_argument(
        "--plan",
        action="store_true",
        help="print the runs, builds and expected wall time; run nothing",
    )
    r.add_argument("--data-dir", default=None, help="dataset root (default $LAEO_DATA_DIR)")
    r.add_argument("--no-progress", action="store_true")
    r.set_defaults(func=_reproduce)
    rr = subparsers.add_parser(
        "reproduce-report",
        parents=list(parents),
        help="render results JSON into tables and figures (no training)",
    )
    rr.add_argument("--scale", default="cpu", choices=list(SCALES))
    add_results_options(rr, PROJECT_TABLES)
    rr.set_defaults(func=_report)
    i = subparsers.add_parser(
        "investigate",
        parents=list(parents),
        help="rerun one cell of a reproduction with changed settings, resumably, to "
        "investigate a verdict",
    )
    i.add_argument("dataset", nargs="?", help="a dataset recipe name (name-vN pins a version)")
    i.add_argument("--method", default="laeo")
    i.add_argument(
        "--variant", default="", choices=["", *VARIANTS], help="a named variant of --method"
    )
    i.add_argument("--seeds", nargs="+", type=int, default=[0], help="training seeds")
    i.add_argument("--steps", type=positive, default=None, help="default: the scale's")
    i.add_argument("--points", type=positive, default=4, help="evaluations along the run")
    i.add_argument("--episodes", type=positive, default=None, help="default: the scale's")
    i.add_argument("--scale", default="cpu", choices=list(SCALES), help="default cpu")
    i.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set a config field of the method, type-checked (repeatable), e.g. --set "
        "actor_variant=logsumexp --set repr_dim=32",
    )
    i.add_argument("--diagnose", action="store_true", help="record the critic's scores (LAEO)")
    i.add_argument("--data-dir", default=None, help="dataset root (default $LAEO_DATA_DIR)")
    i.add_argument("--summary", action="store_true", help="print the table of the records")
    add_results_options(i, PROJECT_STUDIES)
    i.set_defaults(func=_investigate)


def _reproduce(args: argparse.Namespace) -> None:
    from laeo_algo.experiments.report import write_report
    from laeo_algo.experiments.runner import run_experiments
    from laeo_algo.experiments.specs import EXPERIMENTS

    if args.address is not None and args.backend != "ray":
        raise UsageError("--address is the Ray cluster's: use it with --backend ray")
    if args.workers is not None and not (args.plan and args.backend == "ray"):
        raise UsageError("--workers sizes the cluster of a plan: use it with --plan --backend ray")
    if args.backend == "ray" and not args.plan:  # the plan needs no Ray: size a cluster first
        from laeo_data.ray_backend import _require_ray

        try:
            _require_ray()
        except ImportError as err:
            raise UsageError(
                f"--backend ray: {err}, with the same laeo version on every node of the cluster"
            ) from None
    out = results_out(args)
    names = list(EXPERIMENTS) if "all" in args.experiments else args.experiments
    if args.rows:  # an unknown row is a usage error, before any build or run
        from laeo_algo.experiments.records import select_groups
        from laeo_algo.experiments.specs import SCALES
        from laeo_data.cli_common import one_line

        try:
            select_groups({n: EXPERIMENTS[n].cells(SCALES[args.scale]) for n in names}, args.rows)
        except KeyError as err:
            raise UsageError(f"--rows: {one_line(err)}") from None
    # What the plan and the run share: which runs, where, how many at once.
    common = {"data_root": args.data_dir, "groups": args.rows, "jobs": args.jobs}
    if args.plan:
        from laeo_algo.experiments.plan import plan

        print(plan(names, args.scale, out, backend=args.backend, workers=args.workers, **common))
        return
    paths = run_experiments(
        names,
        args.scale,
        out,
        force=args.force,
        progress=not args.no_progress,
        backend=args.backend,
        address=args.address,
        **common,
    )
    for path in write_report(out, args.scale):
        print(f"wrote {path}")
    print("results: " + ", ".join(str(p) for p in paths.values()))


def _report(args: argparse.Namespace) -> None:
    from laeo_algo.experiments.report import write_report

    for path in write_report(results_out(args), args.scale):
        print(f"wrote {path}")


def _settings(args: argparse.Namespace) -> tuple[dict[str, Any], int]:
    """The typed ``--set`` fields and the config's steps per jitted call; the config they give
    is checked before any work."""
    from laeo_algo.config_cli import ConfigArgumentError, did_you_mean, parse_overrides
    from laeo_algo.experiments.specs import SCALES, VARIANTS
    from laeo_algo.registry import AGENTS, get_config
    from laeo_data.cli_common import one_line

    if args.method not in AGENTS:
        raise UsageError(
            f"--method {args.method!r} is not a method{did_you_mean(args.method, AGENTS)}; "
            f"known: {', '.join(AGENTS)}"
        )
    if args.variant and VARIANTS[args.variant][0] != args.method:
        raise UsageError(f"--variant {args.variant} is a variant of {VARIANTS[args.variant][0]}")
    if args.diagnose and args.method != "laeo":
        raise UsageError(f"--diagnose reads LAEO's critic; --method {args.method} has none")
    try:
        settings = parse_overrides(AGENTS[args.method].config_class, args.set)
    except ConfigArgumentError as err:
        raise UsageError(str(err)) from None
    scale = SCALES[args.scale]
    dtype = {"compute_dtype": scale.compute_dtype} if scale.compute_dtype else {}
    try:
        cfg = get_config(scale.preset, method=args.method, **{**dtype, **settings})
    except (KeyError, TypeError, ValueError) as err:
        raise UsageError(f"--set {' '.join(args.set)}: {one_line(err)}") from None
    return settings, cfg.steps_per_call


def _investigate(args: argparse.Namespace) -> None:
    from laeo_algo.experiments.records import RecordStore

    store = RecordStore(results_out(args) / INVESTIGATE_FILE, INVESTIGATE_KEY)
    if not args.summary:
        if args.dataset is None:
            raise UsageError("laeo investigate needs a dataset (or --summary)")
        _run_investigation(args, store)
    records = store.records()
    print(investigation_table(records) if records else f"no records in {store.path} yet")


def _run_investigation(args: argparse.Namespace, store: Any) -> None:
    import numpy as np

    from laeo_algo.experiments.runner import run_cell
    from laeo_algo.experiments.specs import SCALES, settings_label
    from laeo_data import build as builder
    from laeo_data import recipes
    from laeo_data.cli_common import one_line
    from laeo_data.format import content_hash
    from laeo_data.paths import did_you_mean, parse_name

    settings, steps_per_call = _settings(args)
    if len(set(args.seeds)) != len(args.seeds):
        raise UsageError(f"--seeds {args.seeds}: each training seed once")
    base, _ = parse_name(args.dataset)
    known = recipes.known_names()
    if base not in known:
        raise UsageError(
            f"{args.dataset!r} is not a named dataset{did_you_mean(base, known)}; "
            "`laeo-data list` shows them"
        )
    scale = SCALES[args.scale]
    try:
        scale.dataset_ref(args.dataset)
        steps = args.steps or scale.steps_for(args.dataset)
    except (KeyError, ValueError) as err:
        raise UsageError(one_line(err)) from None
    every = steps // args.points
    if args.points > 1 and (every * args.points != steps or every % steps_per_call):
        raise UsageError(
            f"--steps {steps} --points {args.points}: the points must split the run into whole "
            f"jitted calls of {steps_per_call} steps (e.g. --points 4 with a multiple of "
            f"{4 * steps_per_call} steps)"
        )
    # The build the runs train on: a record measured on another build is not reused.
    path = builder.build(scale.dataset_ref(args.dataset), root=args.data_dir)
    sha = content_hash(path)
    label = settings_label(settings)
    method = args.variant or args.method

    def diagnosis(seed: int) -> Any:
        """What the trained critic rates (drawn with the run's seed), printed and recorded."""
        from laeo_algo.diagnostics import q_by_episode_outcome

        def after_fit(agent: Any, dataset: Any) -> dict[str, Any]:
            found = q_by_episode_outcome(agent, dataset, np.random.default_rng(seed))
            print(found, flush=True)
            return {"diagnosis": found}

        return after_fit

    for seed in args.seeds:
        key = {"dataset": args.dataset, "method": method, "steps": steps, "seed": seed}
        if store.has(key | {"settings": label, "dataset_sha256": sha}):
            print(f"{args.dataset} {method} [{label}] seed {seed}: on file, skipped", flush=True)
            continue
        after_fit = diagnosis(seed) if args.diagnose else None
        rec = run_cell(
            args.dataset,
            args.method,
            seed=seed,
            scale=scale,
            steps=steps,
            points=args.points,
            episodes=args.episodes,
            settings=settings,
            variant=args.variant,
            after_fit=after_fit,
            data_root=args.data_dir,
        )
        store.add(rec)
        points = " -> ".join(f"{p['success_rate']:.0%}" for p in rec.get("curve", []))
        final = points or f"{rec['success_rate']:.0%}"
        print(f"{args.dataset} {method} [{label}] seed {seed}: {final}", flush=True)


def investigation_table(records: list[dict[str, Any]]) -> str:
    """Final success per (dataset, method, steps, settings): mean ± s.e. over seeds, and the
    mean learning curve over the points every seed has."""
    import numpy as np

    from laeo_algo.experiments.records import seed_stats

    stats = seed_stats(records, ("dataset", "method", "steps", "settings"))
    lines = [
        "| dataset | method | steps | settings | seeds | final success | curve (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for (ds, method, steps, label), s in stats.items():
        rs = [
            r
            for r in records
            if (r["dataset"], r["method"], r["steps"], r["settings"]) == (ds, method, steps, label)
        ]
        n = min(len(r.get("curve") or []) for r in rs)
        curve = " → ".join(
            f"{np.mean([r['curve'][i]['success_rate'] for r in rs]):.0%}" for i in range(n)
        )
        lines.append(
            f"| {ds} | {method} | {steps:,} | {label} | {s.n} | {s.format()} | {curve or '—'} |"
        )
    return "\n".join(lines)


__all__ = ["add_experiment_parsers", "investigation_table"]
