"""``laeo-data``: list, build, inspect and verify named datasets; convert to and from Minari."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence


def _cmd_list(args: argparse.Namespace) -> int:
    from laeo_data import recipes

    root = recipes.data_root()
    print(f"data root: {root}  (set LAEO_DATA_DIR to change it)")
    for name in recipes.known_names():
        recipe = recipes.get_recipe(name)
        built = (root / recipe.file_name).exists()
        band = recipe.success_band
        band_text = f"{band[0]:.0%}-{band[1]:.0%}" if band else "-"
        print(
            f"  {'built' if built else '     '}  {name:<36} v{recipe.version}  "
            f"{recipe.env_id:<32} {recipe.episodes or '':>6} ep  band {band_text}"
        )
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from laeo_data import recipes

    for name in args.names:
        path = recipes.build(
            name,
            workers=args.workers,
            force=args.force,
            check_band=not args.no_band_check,
            backend=args.backend,
            ray_address=args.address,
        )
        print(f"{name}: {path}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    import laeo_data

    dataset = laeo_data.load(args.name, build=False)
    print(dataset.summary() if hasattr(dataset, "summary") else dataset)
    if args.json:
        print(json.dumps(dataset.metadata, indent=2, sort_keys=True))
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    import laeo_data

    for name in args.names:
        report = laeo_data.verify(name)
        print(f"{name}: OK {report if report is not None else ''}")
    return 0


def _cmd_export_minari(args: argparse.Namespace) -> int:
    import laeo_data
    from laeo_data import minari_io

    dataset = laeo_data.load(args.name, build=False)
    minari_io.export_minari(dataset, args.dataset_id)
    print(f"exported {args.name} as Minari dataset {args.dataset_id}")
    return 0


def _cmd_import_minari(args: argparse.Namespace) -> int:
    from laeo_data import minari_io

    dataset = minari_io.import_minari(args.dataset_id, path=args.output)
    print(
        f"imported {args.dataset_id}: {dataset.train.num_episodes} train episodes -> {args.output}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="laeo-data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("list", help="list known datasets and whether they are built").set_defaults(
        func=_cmd_list
    )

    build = sub.add_parser("build", help="build named datasets from their recipes")
    build.add_argument("names", nargs="+")
    build.add_argument("--workers", type=int, default=None, help="worker processes (all cores)")
    build.add_argument("--force", action="store_true", help="rebuild even if the file exists")
    build.add_argument(
        "--no-band-check", action="store_true", help="write even if success is outside the band"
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

    info = sub.add_parser("info", help="summary of a built dataset")
    info.add_argument("name")
    info.add_argument("--json", action="store_true", help="also print the full metadata")
    info.set_defaults(func=_cmd_info)

    verify = sub.add_parser("verify", help="check structure and content checksum")
    verify.add_argument("names", nargs="+")
    verify.set_defaults(func=_cmd_verify)

    export = sub.add_parser("export-minari", help="write a dataset as a Minari dataset")
    export.add_argument("name")
    export.add_argument("dataset_id", help="Minari id, e.g. laeo/fetch_push_medium-v0")
    export.set_defaults(func=_cmd_export_minari)

    imp = sub.add_parser("import-minari", help="convert a local Minari dataset to this format")
    imp.add_argument("dataset_id")
    imp.add_argument("output", help="path of the .h5 file to write")
    imp.set_defaults(func=_cmd_import_minari)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``laeo-data``."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (KeyError, ValueError, RuntimeError, FileNotFoundError) as err:
        message = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"laeo-data {args.command}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
