"""Measure the reference scores of named datasets: random and expert success on the learners'
evaluation protocol, in each dataset's env (an image set's image env).

    python benchmarks/reference_scores.py [--episodes 100] [--write] [NAME ...]

Default: every paper-size named dataset (a ``_small`` variant shares its base's env, so its
scores). Each distinct env configuration is measured once. Prints a Markdown table, writes
``benchmarks/results/reference_scores.json`` and, with ``--write``, records the scores under
``reference_scores`` in each recipe file (``bc_mean`` / ``bc_se`` are kept as they are: BC is
measured separately, over 3 training seeds, once the learner defaults are settled).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import laeo_data  # noqa: F401  registers the envs
from laeo_algo.reference import measure
from laeo_data import recipes, reference

RESULTS = Path(__file__).parent / "results" / "reference_scores.json"


def env_config(recipe: recipes.Recipe) -> tuple[str, dict]:
    """The env a dataset's learners are evaluated in: the recipe's own (images for render)."""
    return recipe.env_id, dict(recipe.env_kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*")
    parser.add_argument("--episodes", type=int, default=reference.EVAL_EPISODES)
    parser.add_argument("--seed", type=int, default=reference.EVAL_SEED)
    parser.add_argument("--write", action="store_true", help="record the scores in datasets/")
    args = parser.parse_args()
    if args.episodes < 50:
        parser.error("reference scores need at least 50 episodes")
    names = args.names or [n for n in recipes.known_names() if not n.endswith(recipes.SMALL_SUFFIX)]

    measured: dict[str, dict] = {}
    rows = []
    for name in names:
        recipe = recipes.get_recipe(name)
        env_id, kwargs = env_config(recipe)
        key = json.dumps([env_id, kwargs], sort_keys=True)
        if key not in measured:
            started = time.time()
            measured[key] = measure(env_id, kwargs, episodes=args.episodes, seed=args.seed)
            measured[key]["seconds"] = round(time.time() - started, 1)
        scores = measured[key]
        rows.append(
            {
                "name": name,
                "env_id": env_id,
                "env_kwargs": kwargs,
                "data": recipe.frozen_success_rate,
                **scores,
            }
        )
        if args.write:
            _record(name, scores)

    print("| dataset | env | random | expert | data | already-solved resets (skipped) | s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        data = f"{r['data']:.1%}" if r["data"] is not None else "—"
        print(
            f"| `{r['name']}` | `{r['env_id']}` | {r['random']:.1%} ± {r['random_se']:.1%} | "
            f"{r['expert']:.1%} ± {r['expert_se']:.1%} | {data} | "
            f"{r['reset_successes']}/{r['episodes']} | {r['seconds']} |"
        )
    # Merge by name: measuring some datasets keeps the rows of the others.
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    measured = {r["name"] for r in rows}
    old = json.loads(RESULTS.read_text()) if RESULTS.exists() else []
    merged = sorted([r for r in old if r["name"] not in measured] + rows, key=lambda r: r["name"])
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(json.dumps(merged, indent=2) + "\n")
    tmp.replace(RESULTS)


def _record(name: str, scores: dict) -> None:
    path = recipes.recipe_file(name)
    raw = json.loads(path.read_text())
    old = raw.get("reference_scores") or {}
    raw["reference_scores"] = {
        "random": scores["random"],
        "random_se": round(scores["random_se"], 4),
        "expert": scores["expert"],
        "expert_se": round(scores["expert_se"], 4),
        "random_return": scores["random_return"],
        "expert_return": scores["expert_return"],
        "episodes": scores["episodes"],
        "reset_successes": scores["reset_successes"],
        "bc_mean": old.get("bc_mean"),
        "bc_se": old.get("bc_se"),
        "protocol": scores["protocol"],
        "measured_by": "python benchmarks/reference_scores.py --write (2-core dev machine, "
        "pinned versions)",
    }
    recipes.write_recipe_file(path, raw)


if __name__ == "__main__":
    main()
