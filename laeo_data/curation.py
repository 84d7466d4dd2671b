"""Measured facts for the dataset cards of ``datasets/README.md``: ``laeo-data cards`` and
``laeo-data fresh-load``.

* ``laeo-data cards [NAME ...]``: for every built dataset (default: all that are built in the
  data root, ``$LAEO_DATA_DIR``): episodes, transitions, measured episode success rate, the
  fingerprint check of the build, success examples, file size, raw array bytes and the build
  time recorded in its metadata (:func:`card`). Writes ``dataset_cards.json``.
* ``laeo-data cards --recipes``: needs no builds. For every version of every paper-size recipe
  what its file records: frozen success rate and where it was measured, acceptance and
  calibration bands, fingerprint, reference scores (:func:`recipe_card`). Writes
  ``dataset_cards_recipes.json``.
* ``LAEO_DATA_DIR=$(mktemp -d) laeo-data fresh-load [NAME ...]``: builds and loads named
  datasets on a fresh data root and records every warning raised (default: ``fetch_push_hard``
  and ``sawyer_window_open_medium``, the two recipes whose streams moved between calibration
  and the v1 freeze); a dataset already built in the root is an error (nothing would be
  built). Merges its rows, keyed by ``name-vN``, into ``fresh_load.json``.

Each prints a Markdown table (fresh-load: one JSON line per dataset) and writes into the
results folder (``--out DIR``, default ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``;
``--project-results``: the checkout's ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_data import paths, recipes
from laeo_data.cli_common import (
    UsageError,
    add_results_options,
    check_dataset_names,
    results_out,
)
from laeo_data.fileio import atomic_write, file_lock

#: Where ``--project-results`` writes (the committed measurements of the checkout).
PROJECT_RESULTS = "benchmarks/results"
CARDS_FILE = "dataset_cards.json"
RECIPE_CARDS_FILE = "dataset_cards_recipes.json"
FRESH_LOAD_FILE = "fresh_load.json"
#: The recipes ``fresh-load`` builds by default.
FRESH_LOAD_DEFAULT = ("fetch_push_hard", "sawyer_window_open_medium")


def card(name: str) -> dict[str, Any]:
    """The measured facts of the built dataset ``name`` (its latest recipe version, in the
    data root); a dataset that is not built is a ``DatasetError`` that says how to build it."""
    from laeo_data.catalog import load
    from laeo_data.dataset import DatasetError

    recipe = recipes.get_recipe(name)
    path = paths.data_dir() / recipe.file_name
    if not path.is_file():
        raise DatasetError(
            f"{name} is not built in {paths.data_dir()} (no {recipe.file_name})",
            fix=f"build it with `laeo-data build {name}`, or set LAEO_DATA_DIR to its root",
        )
    ds = load(path, quiet=True)
    splits = (ds.train, ds.val)
    raw = sum(
        a.nbytes
        for s in splits
        for a in (s.observations, s.actions, s.success, s.qpos, s.qvel, s.images)
        if a is not None and hasattr(a, "nbytes")
    )
    return {
        "name": name,
        "env_id": ds.env_id,
        "episodes": sum(s.num_episodes for s in splits),
        "transitions": sum(s.num_transitions for s in splits),
        "success_rate": ds.metadata["success_rate"],
        "band": recipe.acceptance_band,
        "fingerprint_matches": (
            ds.metadata.get("fingerprint_check") or ds.metadata.get("fingerprint") or {}
        ).get("matches"),
        "success_examples": len(ds.success_examples),
        "file_mb": path.stat().st_size / 1e6,
        "raw_mb": raw / 1e6,
        "build_seconds": ds.metadata.get("build_seconds"),
    }


def behaviour_label(behaviour: dict[str, Any]) -> str:
    """A card's short name for what collected a stream: v1 noise around the expert, v2
    emulated checkpoints, or v3 rollouts of a real agent's checkpoints (``policy``)."""
    if not behaviour:
        return "v1 noise"
    if behaviour.get("kind") != "policy":
        return "v2 checkpoints"
    source = behaviour.get("run") or f"{len(behaviour.get('files', []))} actor files"
    parts = [f"policy {source}"]
    if behaviour.get("window"):
        lo, hi = behaviour["window"]
        parts.append(f"checkpoints {lo:,}-{hi:,}")
    if behaviour.get("checkpoints"):
        parts.append(f"+{len(behaviour['checkpoints'])} weighted")
    return ", ".join(parts)


def recipe_card(recipe: recipes.Recipe) -> dict[str, Any]:
    """What the recipe file records about a named dataset version (no build needed)."""
    from laeo_data.reference_scores import reference_scores

    try:
        scores = reference_scores(recipe).as_dict()
    except KeyError:
        scores = {}
    return {
        "name": recipe.name,
        "version": recipe.version,
        "behaviour": behaviour_label(recipe.stream.behaviour),
        "env_id": recipe.env_id,
        "episodes": recipe.total_episodes,
        "frozen_success_rate": recipe.frozen_success_rate,
        "measured_by": recipe.measured_by,
        "acceptance_band": recipe.acceptance_band,
        "calibration_band": recipe.success_band,
        "fingerprint": (recipe.fingerprint or {}).get("sha256"),
        "fingerprint_episodes": (recipe.fingerprint or {}).get("episodes"),
        "random": scores.get("random"),
        "expert": scores.get("expert"),
        "bc_mean": scores.get("bc_mean"),
        "bc_se": scores.get("bc_se"),
    }


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value:.1%}"


def cards_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`card` rows."""
    lines = [
        "| dataset | env | episodes | transitions | success | band | fingerprint | examples "
        "| file MB | raw MB | build s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        band = f"{r['band'][0]:.1%}–{r['band'][1]:.1%}" if r["band"] else "—"
        match = {True: "matches", False: "DIFFERS", None: "—"}[r["fingerprint_matches"]]
        seconds = "—" if r["build_seconds"] is None else f"{r['build_seconds']:.0f}"
        lines.append(
            f"| `{r['name']}` | `{r['env_id']}` | {r['episodes']} | {r['transitions']} | "
            f"{r['success_rate']:.1%} | {band} | {match} | {r['success_examples']} | "
            f"{r['file_mb']:.1f} | {r['raw_mb']:.1f} | {seconds} |"
        )
    return "\n".join(lines)


def recipes_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown table of :func:`recipe_card` rows."""
    lines = [
        "| dataset | v | behaviour | episodes | data (frozen) | acceptance band | calibrated to "
        "| fingerprint | random | expert | BC |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        band, cal = r["acceptance_band"], r["calibration_band"]
        bc = "—" if r["bc_mean"] is None else f"{r['bc_mean']:.1%} ± {_pct(r['bc_se'])}"
        lines.append(
            f"| `{r['name']}` | {r['version']} | {r['behaviour']} | {r['episodes']} | "
            f"{_pct(r['frozen_success_rate'])} | "
            f"{f'{band[0]:.1%}–{band[1]:.1%}' if band else '—'} | "
            f"{f'{cal[0]:.0%}–{cal[1]:.0%}' if cal else '—'} | "
            f"`{(r['fingerprint'] or '—')[:12]}` | {_pct(r['random'])} | {_pct(r['expert'])} | "
            f"{bc} |"
        )
    return "\n".join(lines)


def fresh_load(name: str) -> tuple[str, dict[str, Any]]:
    """Build and load ``name`` in the data root, recording every warning raised: ``(name-vN,
    row)``. The caller checks that the root is fresh."""
    from laeo_data.catalog import load

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        started = time.time()
        ds = load(name)
    key = f"{ds.name}-v{ds.metadata['dataset_version']}"
    return key, {
        "success_rate": ds.metadata["success_rate"],
        "fingerprint": ds.metadata["fingerprint"],
        "fingerprint_check": ds.metadata.get("fingerprint_check"),
        "episodes": ds.train.num_episodes + ds.val.num_episodes,
        "seconds": time.time() - started,
        "package_versions": ds.metadata["package_versions"],
        "content_sha256": ds.metadata.get("content_sha256"),
        "warnings": [f"{w.category.__name__}: {w.message}" for w in caught],
    }


def _read_json(path: Path, empty: Any) -> Any:
    if not path.exists():
        return empty
    try:
        value = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err}); move it away to start anew") from None
    if not isinstance(value, type(empty)):
        raise ValueError(f"{path} does not hold {type(empty).__name__} rows; move it away")
    return value


def _cmd_cards(args: argparse.Namespace) -> int:
    out = results_out(args)
    if args.recipes:
        if args.names:
            raise UsageError("--recipes lists every paper-size recipe; give it no names")
        chosen = [r for r in recipes.all_recipes() if not r.name.endswith(recipes.SMALL_SUFFIX)]
        chosen.sort(key=lambda r: (-r.version, r.name))
        rows = [recipe_card(r) for r in chosen]
        print(recipes_table(rows))
        path = atomic_write(out / RECIPE_CARDS_FILE, json.dumps(rows, indent=2) + "\n")
    else:
        check_dataset_names(args.names)
        names = args.names or [
            n
            for n in recipes.known_names()
            if (paths.data_dir() / recipes.get_recipe(n).file_name).exists()
        ]
        if not names:
            raise UsageError(
                f"no named dataset is built in {paths.data_dir()}; build some "
                "(`laeo-data build NAME`) or pass --recipes"
            )
        rows = [card(n) for n in names]
        print(cards_table(rows))
        path = atomic_write(out / CARDS_FILE, json.dumps(rows, indent=2))
    print(f"wrote {path}")
    return 0


def _cmd_fresh_load(args: argparse.Namespace) -> int:
    names = list(args.names or FRESH_LOAD_DEFAULT)
    check_dataset_names(names)
    root = paths.data_dir()
    built = [n for n in names if (root / recipes.get_recipe(n).file_name).exists()]
    if built:
        raise UsageError(
            f"{', '.join(built)} already built in {root}: fresh-load builds on a fresh data "
            "root (LAEO_DATA_DIR=$(mktemp -d) laeo-data fresh-load ...)"
        )
    path = results_out(args) / FRESH_LOAD_FILE
    for name in names:
        key, row = fresh_load(name)
        print(key, json.dumps(row), flush=True)
        # Earlier runs (other versions, other names) are kept: results are keyed by name-vN.
        with file_lock(path):
            rows = _read_json(path, {})
            rows[key] = row
            atomic_write(path, json.dumps(rows, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


def add_curation_parsers(subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()) -> None:
    """Add ``cards`` and ``fresh-load`` to ``laeo-data``'s ``subparsers``."""
    cards = subparsers.add_parser(
        "cards",
        parents=list(parents),
        help="the dataset cards' measured facts of built datasets (or, --recipes, of the "
        "recipe files), as a Markdown table and JSON",
    )
    cards.add_argument("names", nargs="*", help="default: every built named dataset")
    cards.add_argument(
        "--recipes", action="store_true", help="what every recipe file records (no builds)"
    )
    add_results_options(cards, PROJECT_RESULTS)
    cards.set_defaults(func=_cmd_cards)
    fresh = subparsers.add_parser(
        "fresh-load",
        parents=list(parents),
        help="build and load datasets on a fresh data root, recording every warning",
    )
    fresh.add_argument("names", nargs="*", help=f"default: {' and '.join(FRESH_LOAD_DEFAULT)}")
    add_results_options(fresh, PROJECT_RESULTS)
    fresh.set_defaults(func=_cmd_fresh_load)
