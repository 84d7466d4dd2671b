"""Measured facts for the dataset cards in ``datasets/README.md``.

    LAEO_DATA_DIR=... python benchmarks/dataset_cards.py [NAME ...]

For every built dataset (default: all that are built under ``$LAEO_DATA_DIR``): episodes,
transitions, measured episode success rate, success examples, file size, raw array bytes and the
build time recorded in its metadata. Prints a Markdown table and writes
``benchmarks/results/dataset_cards.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import laeo_data
from laeo_data import recipes

RESULTS = Path(__file__).parent / "results" / "dataset_cards.json"


def card(name: str) -> dict:
    recipe = recipes.get_recipe(name)
    path = recipes.data_root() / recipe.file_name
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
        "band": recipe.success_band,
        "success_examples": len(ds.success_examples),
        "file_mb": path.stat().st_size / 1e6,
        "raw_mb": raw / 1e6,
        "build_seconds": ds.metadata.get("build_seconds"),
    }


def main() -> None:
    names = sys.argv[1:] or [
        n
        for n in recipes.known_names()
        if (recipes.data_root() / recipes.get_recipe(n).file_name).exists()
    ]
    rows = [card(n) for n in names]
    print(
        "| dataset | env | episodes | transitions | success | band | examples | file MB | raw MB | build s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        band = f"{r['band'][0]:.0%}–{r['band'][1]:.0%}" if r["band"] else "—"
        print(
            f"| `{r['name']}` | `{r['env_id']}` | {r['episodes']} | {r['transitions']} | "
            f"{r['success_rate']:.1%} | {band} | {r['success_examples']} | {r['file_mb']:.1f} | "
            f"{r['raw_mb']:.1f} | {r['build_seconds']:.0f} |"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
