"""Measured facts for the dataset cards in ``datasets/README.md``.

    LAEO_DATA_DIR=... python benchmarks/dataset_cards.py [NAME ...]
    python benchmarks/dataset_cards.py --recipes

For every built dataset (default: all that are built under ``$LAEO_DATA_DIR``): episodes,
transitions, measured episode success rate, the fingerprint check of the build, success
examples, file size, raw array bytes and the build time recorded in its metadata. Prints a
Markdown table and writes ``benchmarks/results/dataset_cards.json``.

``--recipes`` needs no builds: for every paper-size named dataset it prints what its recipe
file records (frozen success rate and where it was measured, acceptance band, calibration band,
fingerprint, reference scores) and writes ``benchmarks/results/dataset_cards_recipes.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import laeo_data
from laeo_data import paths, recipes

RESULTS = Path(__file__).parent / "results" / "dataset_cards.json"


def card(name: str) -> dict:
    recipe = recipes.get_recipe(name)
    path = paths.data_dir() / recipe.file_name
    ds = laeo_data.load(path, quiet=True)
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


def recipe_card(recipe: recipes.Recipe) -> dict:
    """What the recipe file records about a named dataset version (no build needed)."""
    from laeo_data import reference

    try:
        scores = reference.reference_scores(recipe).as_dict()
    except KeyError:
        scores = {}
    return {
        "name": recipe.name,
        "version": recipe.version,
        "behaviour": "v2 checkpoints" if recipe.stream.behaviour else "v1 noise",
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


def _pct(value) -> str:
    return "—" if value is None else f"{value:.1%}"


def recipes_table() -> None:
    """Every version of every paper-size recipe, latest versions first."""
    chosen = [r for r in recipes.all_recipes() if not r.name.endswith(recipes.SMALL_SUFFIX)]
    chosen.sort(key=lambda r: (-r.version, r.name))
    rows = [recipe_card(r) for r in chosen]
    print(
        "| dataset | v | behaviour | episodes | data (frozen) | acceptance band | calibrated to "
        "| fingerprint | random | expert | BC |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        band = r["acceptance_band"]
        cal = r["calibration_band"]
        bc = "—" if r["bc_mean"] is None else f"{r['bc_mean']:.1%} ± {r['bc_se']:.1%}"
        print(
            f"| `{r['name']}` | {r['version']} | {r['behaviour']} | {r['episodes']} | "
            f"{_pct(r['frozen_success_rate'])} | "
            f"{f'{band[0]:.1%}–{band[1]:.1%}' if band else '—'} | "
            f"{f'{cal[0]:.0%}–{cal[1]:.0%}' if cal else '—'} | "
            f"`{(r['fingerprint'] or '—')[:12]}` | {_pct(r['random'])} | {_pct(r['expert'])} | "
            f"{bc} |"
        )
    out = RESULTS.with_name("dataset_cards_recipes.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2) + "\n")


def main() -> None:
    if sys.argv[1:] == ["--recipes"]:
        recipes_table()
        return
    names = sys.argv[1:] or [
        n
        for n in recipes.known_names()
        if (paths.data_dir() / recipes.get_recipe(n).file_name).exists()
    ]
    rows = [card(n) for n in names]
    print(
        "| dataset | env | episodes | transitions | success | band | fingerprint | examples "
        "| file MB | raw MB | build s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        band = f"{r['band'][0]:.1%}–{r['band'][1]:.1%}" if r["band"] else "—"
        match = {True: "matches", False: "DIFFERS", None: "—"}[r["fingerprint_matches"]]
        print(
            f"| `{r['name']}` | `{r['env_id']}` | {r['episodes']} | {r['transitions']} | "
            f"{r['success_rate']:.1%} | {band} | {match} | {r['success_examples']} | "
            f"{r['file_mb']:.1f} | {r['raw_mb']:.1f} | {r['build_seconds']:.0f} |"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
