"""Measure behavioural cloning's reference score on named datasets (the ``bc_mean`` / ``bc_se``
fields of ``laeo_data.reference_scores``).

    python benchmarks/reference_bc.py NAME [NAME ...] [--preset small] [--steps N]
        [--seeds 0 1 2] [--episodes 100] [--write]

For each dataset: train BC (``laeo_algo.fit(..., method="bc")``, the preset's defaults and
``--steps`` gradient steps, default the preset's) once per training seed, evaluate each policy
on the learners' protocol (``laeo_algo.evaluate``, ``--episodes`` episodes from reset seed
10000) in the dataset's env, and report the mean over seeds with its standard error
(sample std / sqrt(seeds)). Prints a table, writes ``benchmarks/results/reference_bc.json`` and,
with ``--write``, records ``bc_mean``, ``bc_se`` and ``bc_protocol`` in the recipe files (only
for reference scores that exist already; measure those with ``reference_scores.py``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import laeo_data
from laeo_data import recipes, reference

RESULTS = Path(__file__).parent / "results" / "reference_bc.json"


def measure_bc(
    name: str, *, preset: str, steps: int | None, seeds: list[int], episodes: int
) -> dict:
    """BC's success rate on ``name`` per training seed, with mean and standard error."""
    from laeo_algo import fit
    from laeo_algo.evaluate import evaluate, make_env

    recipe = recipes.get_recipe(name)
    dataset = laeo_data.load(name, quiet=True)
    rates = []
    started = time.time()
    for seed in seeds:
        agent = fit(
            dataset, preset, method="bc", steps=steps, seed=seed, eval_every=0, progress=False
        )
        env = make_env(recipe.env_id, **recipe.env_kwargs)
        try:
            rates.append(
                evaluate(agent, env, episodes=episodes, seed=reference.EVAL_SEED).success_rate
            )
        finally:
            env.close()
    mean = float(np.mean(rates))
    se = float(np.std(rates, ddof=1) / np.sqrt(len(rates))) if len(rates) > 1 else None
    return {
        "name": name,
        "version": recipe.version,
        "dataset_sha256": dataset.metadata.get("content_sha256"),
        "bc_rates": rates,
        "bc_mean": mean,
        "bc_se": se,
        "seconds": round(time.time() - started, 1),
        "bc_protocol": (
            f"laeo_algo.fit(method='bc', config={preset!r}, steps={steps or 'preset default'}), "
            f"training seeds {seeds}; each policy evaluated with laeo_algo.evaluate over "
            f"{episodes} episodes from reset seed {reference.EVAL_SEED}; mean and standard "
            "error over training seeds"
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="+")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=reference.EVAL_EPISODES)
    parser.add_argument("--write", action="store_true", help="record bc_mean/bc_se in datasets/")
    args = parser.parse_args()
    rows = []
    for name in args.names:
        row = measure_bc(
            name, preset=args.preset, steps=args.steps, seeds=args.seeds, episodes=args.episodes
        )
        rows.append(row)
        _save(row)  # as each dataset finishes: a long run can stop at any time
        if args.write:
            _record(name, row)
    print("| dataset | BC mean ± s.e. | per seed | data | s |")
    print("|---|---|---|---|---|")
    for r in rows:
        data = recipes.get_recipe(r["name"]).frozen_success_rate
        se = "—" if r["bc_se"] is None else f"{r['bc_se']:.1%}"
        print(
            f"| `{r['name']}` | {r['bc_mean']:.1%} ± {se} | "
            f"{', '.join(f'{x:.0%}' for x in r['bc_rates'])} | "
            f"{'—' if data is None else f'{data:.1%}'} | {r['seconds']} |"
        )


def _save(row: dict) -> None:
    """Merge one dataset's row into the results file (rows of other datasets are kept)."""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    rows = json.loads(RESULTS.read_text()) if RESULTS.exists() else []
    rows = [r for r in rows if r["name"] != row["name"]] + [row]
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(json.dumps(sorted(rows, key=lambda r: r["name"]), indent=2) + "\n")
    tmp.replace(RESULTS)


def _record(name: str, row: dict) -> None:
    if name.endswith(recipes.SMALL_SUFFIX):
        raise SystemExit(f"{name}: record BC for the paper-size dataset, not a _small variant")
    path = recipes.recipe_file(name, row["version"])
    raw = json.loads(path.read_text())
    if not raw.get("reference_scores"):
        raise SystemExit(f"{name}: measure random/expert first (benchmarks/reference_scores.py)")
    raw["reference_scores"].update(
        bc_mean=row["bc_mean"],
        bc_se=row["bc_se"],
        bc_rates=row["bc_rates"],
        bc_protocol=f"{row['bc_protocol']}; dataset content sha256 {row['dataset_sha256']}",
    )
    recipes.write_recipe_file(path, raw)


if __name__ == "__main__":
    main()
