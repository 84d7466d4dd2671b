"""LAEO vs BC with and without observation standardisation, over training seeds.

Every (dataset, method, normalize_obs, seed) is one run at the quickstart budget (``small``
preset, 5,000 gradient steps) evaluated with the standard protocol (50 episodes, reset seeds from
10,000, pre-solved resets skipped). Runs go one process per core; each finished run is appended
to ``benchmarks/results/normalization_runs.jsonl`` at once, and a rerun skips the runs already
there (so an interrupted measurement resumes). The table (mean ± s.e. over seeds, per-seed
values) is printed and written to ``benchmarks/results/normalization.json``.

    python benchmarks/compare_normalization.py            # 5 seeds, both datasets, 2 processes
    python benchmarks/compare_normalization.py --seeds 3 --datasets fetch_push_medium_small
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
#: The documented table was measured on the v1 data (before the v2 behaviour model).
DATASETS = ("fetch_push_medium_small-v1", "fetch_reach_biased_small")
METHODS = ("laeo", "bc")


def _key(r: dict[str, Any]) -> tuple[Any, ...]:
    return (r["dataset"], r["method"], r["seed"], r["steps"], r["episodes"], r["normalize_obs"])


def table(runs: list[dict[str, Any]]) -> tuple[str, list[dict[str, Any]]]:
    """Markdown table rows (mean ± s.e. over seeds) and their JSON form."""
    from laeo_algo.stats import SeedStats

    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["dataset"], r["method"], r["normalize_obs"]), []).append(r)
    lines = [
        "| dataset | method | inputs | success (mean ± s.e.) | per seed | seeds |",
        "|---|---|---|---|---|---|",
    ]
    rows = []
    for (ds, method, norm), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])
        s = SeedStats.of([r["success_rate"] for r in rs], [r["seed"] for r in rs])
        inputs = "standardised" if norm else "raw"
        per_seed = " / ".join(f"{v:.0%}" for v in s.values)
        lines.append(
            f"| `{ds}` | {method.upper()} | {inputs} | **{s.format()}** | {per_seed} | {len(rs)} |"
        )
        rows.append(
            {
                "dataset": ds,
                "method": method,
                "normalize_obs": norm,
                "mean": s.mean,
                "stderr": s.stderr_or_none(),
                "per_seed": dict(zip(s.seeds, s.values, strict=True)),
            }
        )
    return "\n".join(lines), rows


def main(argv: list[str] | None = None) -> None:
    from laeo_algo.parallel import imap_parallel
    from laeo_algo.quickstart import fit_and_evaluate

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--datasets", nargs="+", default=list(DATASETS))
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=5_000)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)

    import laeo_data

    for ds in args.datasets:  # build in the parent, once
        laeo_data.load(ds, quiet=True)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "normalization_runs.jsonl"
    runs = (
        [json.loads(x) for x in log.read_text().splitlines() if x.strip()] if log.exists() else []
    )
    done = {_key(r) for r in runs}
    # Headline first (standardised inputs, first dataset), so a cut-short run has it.
    tasks = [
        (ds, m, seed, args.steps, args.episodes, norm)
        for ds in args.datasets
        for norm in (True, False)
        for seed in range(args.seeds)
        for m in METHODS
    ]
    todo = [t for t in tasks if t not in done]  # a task tuple is its record's _key
    print(f"{len(tasks)} runs, {len(todo)} to do, {args.jobs} processes", flush=True)
    started = time.time()
    for i, (_, r) in enumerate(imap_parallel(fit_and_evaluate, todo, args.jobs), 1):
        with log.open("a") as f:
            f.write(json.dumps(r) + "\n")
        runs.append(r)
        print(
            f"[{i}/{len(todo)}] {r['dataset']} {r['method']} norm={r['normalize_obs']} "
            f"seed {r['seed']}: {r['success_rate']:.0%} ({r['seconds']:.0f} s)",
            flush=True,
        )
    wanted = set(tasks)
    selected = [r for r in runs if _key(r) in wanted]
    text, rows = table(selected)
    print(text)
    (args.out / "normalization.json").write_text(
        json.dumps(
            {
                "command": "python benchmarks/compare_normalization.py " + " ".join(argv or []),
                "protocol": "small preset, any-step success over "
                f"{args.episodes} episodes per run, reset seeds from 10000, pre-solved "
                "resets skipped; mean ± s.e. over training seeds",
                "machine": platform.processor() or platform.machine(),
                "wall_seconds_this_invocation": round(time.time() - started, 1),
                "rows": rows,
                "runs": selected,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
