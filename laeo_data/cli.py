"""``laeo-data``: list, build, inspect, show and verify named datasets; convert to and from Minari;
the dataset cards' measured facts (``cards``, ``fresh-load``: :mod:`laeo_data.curation`).

Errors are one line on stderr (what is wrong, the file or argument, the fix): exit status 1 for
runtime errors (a bad file, a failed build), 2 for usage errors (bad arguments, unknown names).
``--debug`` shows the traceback as well.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_data.cli_common import UsageError, int_at_least, run_command


def _recipe_episodes(recipes: Any, recipe: Any) -> int | None:
    """Episodes a recipe collects; ``episodes: 0`` of a render recipe means all of its source."""
    if recipe.episodes:
        return int(recipe.episodes)
    if recipe.kind == "render" and recipe.render_from:
        return int(recipes.render_source(recipe).episodes) or None
    return None


def _size(n_bytes: int) -> str:
    """A file size in B, kB, MB or GB (powers of 1000)."""
    value = float(n_bytes)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    return f"{value:.1f} GB"


def _cmd_list(args: argparse.Namespace) -> int:
    from laeo_data import paths, recipes

    root = paths.data_dir()
    print(f"data root: {root}  (set LAEO_DATA_DIR to change it)")
    rows = []
    for name in recipes.known_names():
        recipe = recipes.get_recipe(name)
        path = root / recipe.file_name
        band = recipe.success_band
        episodes = _recipe_episodes(recipes, recipe)
        rows.append(
            (
                _size(path.stat().st_size) if path.exists() else "-",
                name,
                f"v{recipe.version}",
                recipe.env_id,
                f"{episodes or '?'} ep",
                f"{band[0]:.0%}-{band[1]:.0%}" if band else "-",
            )
        )
    header = ("built", "name", "ver", "env", "episodes", "band")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    right = {0, 4}  # sizes and counts line up on the right

    def line(cells: Sequence[str]) -> str:
        return "  ".join(
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    print(line(header))
    for row in rows:
        print(line(row))
    print(
        "built: the file's size ('-': not built yet; `laeo-data build NAME` builds it).\n"
        "band: the episode success rate a build must land in (outside it warns; '-': none)."
    )
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from laeo_data import build as builder
    from laeo_data import recipes

    known = set(recipes.known_names())
    unknown = [name for name in args.names if name not in known]
    if unknown:  # before building any of them
        from laeo_data.paths import did_you_mean

        raise UsageError(
            f"no dataset recipe named {', '.join(map(repr, unknown))}"
            f"{did_you_mean(unknown[0], known)}; `laeo-data list` shows the {len(known)} names"
        )
    for name in args.names:
        path = builder.build(
            name,
            workers=args.workers,
            force=args.force,
            check_band=not args.no_band_check,
            strict=args.strict,
            backend=args.backend,
            ray_address=args.address,
        )
        print(f"{name}: {path}")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    """Roll out a user's own npz actors into a dataset file (a recipe of kind ``collect`` with
    a ``policy`` behaviour, built by the same code as the named datasets)."""
    from laeo_data import build as builder
    from laeo_data import envs, recipes

    if args.env not in envs.ENV_IDS:
        raise UsageError(f"unknown env {args.env!r}; state envs: {', '.join(envs.ENV_IDS)}")
    name = args.name or Path(args.policy[0]).stem
    behaviour: dict[str, Any] = {"kind": "policy", "files": list(args.policy)}
    for key in ("gaussian_std", "random_action_prob", "noise_correlation"):
        value = getattr(args, key)
        if value is not None:
            behaviour[key] = list(value)
    raw = {
        "name": name,
        "version": 1,
        "kind": "collect",
        "env_id": args.env,
        "description": f"rollouts of {', '.join(args.policy)} (laeo-data collect)",
        "episodes": args.episodes,
        "seed": args.seed,
        "behaviour": behaviour,
        "success_examples": {"source": args.success_examples, "pool": args.pool},
    }
    try:
        recipe = recipes.parse_recipe(raw, "laeo-data collect")
    except ValueError as err:
        raise UsageError(str(err)) from None
    try:
        path = builder.build(
            recipe, root=args.out, workers=args.workers, force=args.force, check_band=False
        )
    except RuntimeError as err:
        if "no successful state" in str(err):
            raise RuntimeError(
                f"{err}: the actors never succeeded, so the data hold no success example; "
                "pass --success-examples expert (scripted-expert rollouts) instead"
            ) from None
        raise
    print(f"{name}: {path}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from laeo_data import catalog, paths, recipes

    recipe = None
    if not paths.looks_like_path(args.name):
        try:
            recipe = recipes.get_recipe(args.name)
        except KeyError:
            recipe = None  # a dataset without a recipe: only the file can tell
    if recipe is not None and not (paths.data_dir() / recipe.file_name).exists():
        _print_recipe(recipes, recipe)  # not built yet: what the recipe says
        _print_reference_scores(args.name)
        if args.json:
            print(json.dumps(recipe.raw, indent=2, sort_keys=True))
        return 0
    dataset = catalog.load(args.name, build=False)
    print(dataset.summary() if hasattr(dataset, "summary") else dataset)
    _print_reference_scores(args.name)
    if args.json:
        print(json.dumps(dataset.metadata, indent=2, sort_keys=True))
    return 0


def _print_recipe(recipes: Any, recipe: Any) -> None:
    """What ``info`` says of a dataset that is not built yet: its recipe."""
    from laeo_data import paths

    band = recipe.success_band
    episodes = _recipe_episodes(recipes, recipe)
    print(
        f"dataset {recipe.name} v{recipe.version}  env {recipe.env_id} "
        f"{recipe.env_kwargs or ''}".rstrip()
    )
    print(
        f"  not built yet (in {paths.data_dir()}); `laeo-data build {recipe.name}` builds it, "
        "or laeo_data.load() on first use"
    )
    if recipe.description:
        print(f"  recipe  {' '.join(recipe.description.split())}")
    print(
        f"  {recipe.kind} recipe, {episodes or '?'} episodes, seed {recipe.seed}"
        + (f", success band {band[0]:.0%}-{band[1]:.0%}" if band else "")
        + (
            f", measured success {recipe.measured_success_rate:.1%}"
            if recipe.measured_success_rate is not None
            else ""
        )
    )


def _print_reference_scores(name: str) -> None:
    """The dataset card's reference scores, when the name has a recipe that records them."""
    from laeo_data.reference_scores import reference_scores

    try:
        scores = reference_scores(name)
    except KeyError as err:
        print(f"reference scores: none ({err.args[0] if err.args else err})")
        return

    def pct(value: float | None) -> str:
        return "-" if value is None else f"{value:.1%}"

    bc = "-" if scores.bc_mean is None else f"{scores.bc_mean:.1%} ± {pct(scores.bc_se)}"
    print(
        f"reference scores: random {pct(scores.random)}, expert {pct(scores.expert)}, "
        f"data {pct(scores.data)}, BC {bc}  "
        "(normalised score = 100 * (s - random) / (expert - random))"
    )
    print(f"  protocol: {scores.protocol}")


def _cmd_verify(args: argparse.Namespace) -> int:
    from laeo_data import catalog

    for name in args.names:
        report = catalog.verify(name) or {}
        print(f"{name}: OK")
        if report.get("path"):
            print(f"  file     {report['path']}")
        if report.get("content_sha256"):
            print(f"  content  sha256 {report['content_sha256']} (matches the recorded one)")
        for split in ("train", "val"):
            rows = report.get(split)
            if isinstance(rows, dict):
                print(
                    f"  {split:<8} {rows.get('episode', '?')} episodes, {rows.get('act', '?')} "
                    f"transitions, {rows.get('obs', '?')} observations"
                )
        if "success_examples" in report:
            print(f"  success examples  {report['success_examples']}")
    return 0


def _cmd_export_minari(args: argparse.Namespace) -> int:
    from laeo_data import catalog, minari_io

    minari_io.require_minari()  # before loading anything
    if args.dataset_id is not None:
        minari_io.check_dataset_id(args.dataset_id)
    dataset = catalog.load(args.name, build=False)
    dataset_id = args.dataset_id or minari_io.minari_dataset_id(dataset.name or args.name)
    env, why = (None, "--no-env-spec") if args.no_env_spec else minari_io.default_env_spec(dataset)
    out = minari_io.export_minari(dataset, dataset_id, env=env)
    where = Path(out.storage.data_path).parent
    spec = (
        f"env spec {why} recorded: minari.load_dataset({dataset_id!r}).recover_environment() "
        "rebuilds it"
        if env is not None
        else f"no env spec recorded: {why}"
    )
    print(f"exported {args.name} as Minari dataset {dataset_id} to {where} ({spec})")
    return 0


def _cmd_import_minari(args: argparse.Namespace) -> int:
    from laeo_data import minari_io

    minari_io.require_minari()
    output = Path(args.output).expanduser()
    if output.is_dir():
        raise UsageError(f"output {output} is a directory; give the path of the .h5 file to write")
    parent = next((p for p in (output.parent, *output.parents) if p.exists()), Path("."))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        # checked before converting anything, so a long import is not lost at the end
        raise UsageError(f"output {output}: {parent} is not a writable directory")
    dataset = minari_io.import_minari(args.dataset_id, path=output)
    print(
        f"imported {args.dataset_id}: {dataset.train.num_episodes} train episodes -> {args.output}"
    )
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from laeo_data import catalog

    out = Path(args.filmstrip).expanduser() if args.filmstrip else None
    if out is not None:
        if out.suffix.lower() != ".png":
            raise UsageError(f"--filmstrip {out}: a filmstrip is a PNG; end the file name in .png")
        _check_output_file(out, "--filmstrip")
    dataset = catalog.load(args.name, build=False)
    split = getattr(dataset, args.split)
    if not 0 <= args.episode < split.num_episodes:
        raise UsageError(
            f"--episode {args.episode}: the {args.split} split of {dataset.name or args.name} "
            f"has episodes 0..{split.num_episodes - 1}; pass one of those"
        )
    ep = split.episode(args.episode)
    success = ep["success"]
    first = next((t for t, ok in enumerate(success) if ok), None)
    seed = ep.get("reset_seed")
    print(
        f"{dataset.name or args.name} {args.split} episode {args.episode}: "
        f"{len(ep['actions'])} steps, "
        + (f"first success at step {first}" if first is not None else "no success")
        + (f", reset seed {int(seed)}" if seed is not None else "")
    )
    if out is not None:
        from laeo_data.pictures import filmstrip

        drawn = filmstrip(dataset, args.episode, out, split=args.split, frames=args.frames)
        w, h = drawn["size"]
        print(
            f"wrote {out} ({len(drawn['steps'])} frames at steps "
            f"{', '.join(map(str, drawn['steps']))}; {w}x{h} px; green border: a success "
            "state, red: an episode without success, grey: before the first success)"
        )
    return 0


def _check_output_file(out: Path, flag: str) -> None:
    """Usage error now, before any work, when ``out`` cannot be written."""
    if out.is_dir():
        raise UsageError(f"{flag} {out} is a directory; give the path of the file to write")
    parent = next((p for p in (out.parent, *out.parents) if p.exists()), Path("."))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {out}: {parent} is not a writable directory; pass another path")


def _cmd_fingerprint(args: argparse.Namespace) -> int:
    from laeo_data import fingerprint, recipes

    chosen = [recipes.get_recipe(n) for n in args.names]
    if args.action == "record":
        if not chosen:
            raise UsageError("record needs the NAMEs (name-vN for an older version) to record")
        for recipe in chosen:
            _record_fingerprint(recipes, recipe, fingerprint.rebuild(recipe))
        return 0
    failed = 0
    for recipe in chosen or recipes.all_recipes():
        check = fingerprint.rebuild(recipe)
        failed += check.recorded and not check.matches
        print(f"{recipe.name} v{recipe.version}: {check.describe()}")
    return 1 if failed else 0


def _record_fingerprint(recipes: Any, recipe: Any, check: Any) -> None:
    """Write a rebuilt fingerprint into the recipe's file (a ``_small`` variant records its
    own only when it differs from its base's)."""
    entry = {
        "episodes": list(check.episodes),
        "expert_rollouts": check.expert_rollouts,
        "sha256": check.actual,
    }
    base = recipe.name.removesuffix(recipes.SMALL_SUFFIX)
    path = recipes.recipe_file(base, recipe.version)
    raw = json.loads(path.read_text())
    if recipe.name == base:
        raw["fingerprint"] = entry
    elif raw.get("fingerprint") != entry:
        raw.setdefault("small", {})["fingerprint"] = entry
    else:
        raw.get("small", {}).pop("fingerprint", None)
    recipes.write_recipe_file(path, raw)
    print(f"{recipe.name} v{recipe.version}: {check.actual}  episodes {list(check.episodes)}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="laeo-data",
        description=(__doc__ or "").replace("``", ""),
        formatter_class=argparse.RawTextHelpFormatter,
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    # --debug is accepted after the subcommand too (SUPPRESS: absent there keeps the top value)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def add(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return sub.add_parser(name, parents=[common], **kwargs)

    add("list", help="list known datasets, whether they are built and their sizes").set_defaults(
        func=_cmd_list
    )

    build = add("build", help="build named datasets from their recipes")
    build.add_argument("names", nargs="+")
    build.add_argument(
        "--workers", type=int_at_least(1), default=None, help="worker processes, >= 1 (all cores)"
    )
    build.add_argument("--force", action="store_true", help="rebuild even if the file exists")
    build.add_argument(
        "--no-band-check",
        action="store_true",
        help="skip the success-rate check (no band warning, and --strict ignores the rate)",
    )
    build.add_argument(
        "--strict",
        action="store_true",
        help="fail (write nothing) when the success rate misses its band or the stream its "
        "fingerprint; default: warn and write",
    )
    build.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local worker processes (default) or Ray tasks (pip install 'laeo[ray]')",
    )
    build.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (e.g. ray://head:10001 or auto); default: start Ray locally",
    )
    build.set_defaults(func=_cmd_build)

    coll = add(
        "collect",
        help="roll out your own npz actors (laeo online's actors/*.npz) into a dataset file",
    )
    coll.add_argument(
        "--policy",
        action="append",
        required=True,
        metavar="PATH",
        help="an npz actor (repeatable: each episode rolls out one of them, equal shares)",
    )
    coll.add_argument("--env", required=True, help="the state env id, e.g. LAEO/FetchPush-v0")
    coll.add_argument("--episodes", type=int_at_least(2), default=100, help="episodes (100)")
    coll.add_argument("--seed", type=int, default=0, help="seed of the reset/noise stream (0)")
    coll.add_argument(
        "--out", required=True, help="folder for the file (NAME-v1.h5) and its build shards"
    )
    coll.add_argument("--name", default=None, help="dataset name (default: the first file's stem)")
    for flag in ("gaussian-std", "random-action-prob", "noise-correlation"):
        coll.add_argument(
            f"--{flag}",
            type=float,
            nargs=2,
            metavar=("LOW", "HIGH"),
            default=None,
            help=f"per-episode {flag.replace('-', ' ')} drawn uniformly from [LOW, HIGH] (0 0)",
        )
    coll.add_argument(
        "--success-examples",
        choices=["dataset", "expert"],
        default="dataset",
        help="success examples: successful states of the train split (default) or "
        "scripted-expert rollouts",
    )
    coll.add_argument("--pool", type=int_at_least(1), default=500, help="success examples kept")
    coll.add_argument(
        "--workers", type=int_at_least(1), default=None, help="worker processes (all cores)"
    )
    coll.add_argument("--force", action="store_true", help="rebuild even if the file exists")
    coll.set_defaults(func=_cmd_collect)

    info = add("info", help="summary of a dataset (its recipe before it is built) and its scores")
    info.add_argument("name")
    info.add_argument("--json", action="store_true", help="also print the full metadata")
    info.set_defaults(func=_cmd_info)

    verify = add("verify", help="check a built dataset's structure and content checksum")
    verify.add_argument("names", nargs="+")
    verify.set_defaults(func=_cmd_verify)

    export = add("export-minari", help="write a dataset as a Minari dataset")
    export.add_argument("name")
    export.add_argument(
        "dataset_id",
        nargs="?",
        default=None,
        help="Minari id (default laeo/NAME-v0, '.' in NAME written as 'p')",
    )
    export.add_argument(
        "--no-env-spec",
        action="store_true",
        help="record no env spec (default: the dataset's env, so recover_environment() works)",
    )
    export.set_defaults(func=_cmd_export_minari)

    imp = add("import-minari", help="convert a local Minari dataset to this format")
    imp.add_argument("dataset_id")
    imp.add_argument("output", help="path of the .h5 file to write")
    imp.set_defaults(func=_cmd_import_minari)

    show = add(
        "show",
        help="describe one episode of a dataset; --filmstrip draws it as a strip of frames",
    )
    show.add_argument("name")
    show.add_argument("--episode", type=int_at_least(0), default=0, help="episode index (0)")
    show.add_argument("--split", choices=["train", "val"], default="train")
    show.add_argument(
        "--filmstrip",
        default=None,
        metavar="OUT.png",
        help="draw the episode to this PNG (state sets: rendered from the stored qpos/qvel)",
    )
    show.add_argument(
        "--frames", type=int_at_least(1), default=8, help="frames in the strip (default 8)"
    )
    show.set_defaults(func=_cmd_show)

    fp = add(
        "fingerprint",
        help="check recipes' stream fingerprints (rebuilds a few episodes each), or record them",
    )
    fp.add_argument("action", choices=["check", "record"])
    fp.add_argument("names", nargs="*", help="default for check: every version of every recipe")
    fp.set_defaults(func=_cmd_fingerprint)
    from laeo_data.curation import add_curation_parsers

    add_curation_parsers(sub, parents=[common])  # cards, fresh-load
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``laeo-data``: 0 on success, 1 runtime error, 2 usage error."""
    parser = build_parser()
    args = parser.parse_args(argv)  # usage errors exit 2 here, before any work
    from laeo_data.dataset import DatasetError

    # Recipes and builds report problems with KeyError, ValueError, RuntimeError or OSError (a
    # band check, a bad recipe file, a disk); ImportError: an optional extra is not installed;
    # MemoryError: a build that cannot fit in memory, refused up front.
    runtime = (DatasetError, ImportError, KeyError, ValueError, RuntimeError, OSError, MemoryError)
    return run_command("laeo-data", args, runtime)


if __name__ == "__main__":
    sys.exit(main())
