"""``laeo reference scores|bc``: measure the reference scores of named datasets and, with
``--write``, record them in the recipe files (the dataset cards of ``datasets/README.md``).

* ``laeo reference scores [NAME ...] [--episodes 100] [--write]``: random and expert success on
  the learners' evaluation protocol, in each dataset's env (an image set's image env); default:
  every paper-size named dataset (a ``_small`` variant shares its base's env, so its scores).
  Each distinct env configuration is measured once. ``--write`` records them under
  ``reference_scores`` (``bc_mean`` / ``bc_se`` are kept as they are).
* ``laeo reference bc NAME ... [--preset small] [--steps N] [--seeds 0 1 2] [--write]``:
  behavioural cloning trained once per seed and evaluated on the same protocol; ``--write``
  records ``bc_mean``, ``bc_se``, ``bc_rates`` and ``bc_protocol`` (for datasets whose
  random/expert scores are recorded already).

Both print a Markdown table and merge their rows, by dataset name, into ``reference_scores.json``
/ ``reference_bc.json`` of the results folder (``--out DIR``, default ``$LAEO_RESULTS_DIR`` or
``~/.laeo/results``; ``--project-results``: the checkout's ``benchmarks/results``). Bad
arguments are one-line usage errors (exit 2), found before anything is measured.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from typing import Any

from laeo_data.cli_common import (
    UsageError,
    add_results_options,
    check_dataset_names,
    int_at_least,
    results_out,
)

#: Where ``--project-results`` writes (the committed measurements of the checkout).
PROJECT_RESULTS = "benchmarks/results"


def add_reference_parser(subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()) -> None:
    """Add ``reference scores`` and ``reference bc`` to ``subparsers`` (``parents``: shared
    options); building them imports nothing heavy."""
    from laeo_data.reference_scores import EVAL_EPISODES, EVAL_SEED

    ref = subparsers.add_parser(
        "reference",
        parents=list(parents),
        help="measure (and with --write record) the reference scores of named datasets",
    )
    sub = ref.add_subparsers(dest="what", required=True, metavar="{scores,bc}")
    s = sub.add_parser(
        "scores",
        parents=list(parents),
        help="random and scripted-expert success on the evaluation protocol",
    )
    s.add_argument("names", nargs="*", help="dataset names (default: every paper-size one)")
    s.add_argument("--episodes", type=int_at_least(50), default=EVAL_EPISODES)
    s.add_argument("--seed", type=int, default=EVAL_SEED, help="first reset seed")
    s.add_argument("--write", action="store_true", help="record the scores in the recipe files")
    add_results_options(s, PROJECT_RESULTS)
    s.set_defaults(func=_scores)
    b = sub.add_parser(
        "bc", parents=list(parents), help="behavioural cloning's score over training seeds"
    )
    b.add_argument("names", nargs="+", help="dataset names")
    b.add_argument("--preset", default="small", help="BC preset (default small)")
    b.add_argument("--steps", type=int_at_least(1), default=None, help="default: the preset's")
    b.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    b.add_argument("--episodes", type=int_at_least(1), default=EVAL_EPISODES)
    b.add_argument("--write", action="store_true", help="record bc_mean/bc_se in the recipes")
    add_results_options(b, PROJECT_RESULTS)
    b.set_defaults(func=_bc)


def _scores(args: argparse.Namespace) -> None:
    from laeo_algo.measure_reference import SCORES_FILE, measure, merge_rows, scores_table
    from laeo_data import recipes
    from laeo_data.reference_scores import record_scores

    check_dataset_names(args.names)
    out = results_out(args)
    names = args.names or [n for n in recipes.known_names() if not n.endswith(recipes.SMALL_SUFFIX)]
    measured_by = f"laeo reference scores --write ({os.cpu_count()}-core machine, pinned versions)"
    measured: dict[str, dict[str, Any]] = {}
    rows = []
    for name in names:
        recipe = recipes.get_recipe(name)
        env_id, kwargs = recipe.env_id, dict(recipe.env_kwargs)
        key = json.dumps([env_id, kwargs], sort_keys=True)
        if key not in measured:
            started = time.time()
            measured[key] = measure(env_id, kwargs, episodes=args.episodes, seed=args.seed)
            measured[key]["seconds"] = round(time.time() - started, 1)
        scores = measured[key]
        row = {
            "name": name,
            "env_id": env_id,
            "env_kwargs": kwargs,
            "data": recipe.frozen_success_rate,
            **scores,
        }
        rows.append(row)
        merge_rows(out / SCORES_FILE, [row])  # as each finishes: a long run can stop any time
        if args.write:
            print(f"recorded in {record_scores(name, scores, measured_by)}", flush=True)
    print(scores_table(rows))
    print(f"wrote {out / SCORES_FILE}")


def _bc(args: argparse.Namespace) -> None:
    from laeo_algo.measure_reference import BC_FILE, bc_table, measure_bc, merge_rows
    from laeo_algo.registry import AGENTS
    from laeo_data import recipes
    from laeo_data.paths import did_you_mean

    check_dataset_names(args.names)
    presets = AGENTS["bc"].presets
    if args.preset not in presets:
        raise UsageError(
            f"--preset {args.preset!r} is not a BC preset{did_you_mean(args.preset, presets)}; "
            f"known: {', '.join(presets)}"
        )
    if len(set(args.seeds)) != len(args.seeds):
        raise UsageError(f"--seeds {args.seeds}: each training seed once")
    if args.write:  # what --write needs, checked before hours of training
        for name in args.names:
            if name.endswith(recipes.SMALL_SUFFIX):
                raise UsageError(
                    f"--write {name}: record BC for the paper-size dataset, not a _small variant"
                )
            if not recipes.get_recipe(name).reference_scores:
                raise UsageError(
                    f"--write {name}: measure random/expert first "
                    f"(`laeo reference scores {name} --write`)"
                )
    out = results_out(args)
    from laeo_data.reference_scores import record_bc

    rows = []
    for name in args.names:
        row = measure_bc(
            name, preset=args.preset, steps=args.steps, seeds=args.seeds, episodes=args.episodes
        )
        rows.append(row)
        merge_rows(out / BC_FILE, [row])  # as each dataset finishes: a long run can stop
        if args.write:
            print(f"recorded in {record_bc(name, row)}", flush=True)
    data = {n: recipes.get_recipe(n).frozen_success_rate for n in args.names}
    print(bc_table(rows, data))
    print(f"wrote {out / BC_FILE}")
