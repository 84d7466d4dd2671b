"""Wall time of building every ``_small`` dataset (every recipe version) once, one after another.

The test suite builds each of them once (its stored-hash tests assert every one's content
sha256), so this sum is a floor under the suite's run time on the same machine.

    python benchmarks/bench_small_builds.py   # prints a table, writes results/small_builds.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from machine import machine_record

from laeo_data import build as builder
from laeo_data import recipes

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=RESULTS / "small_builds.json")
    args = p.parse_args(argv)
    load_at_start = os.getloadavg()
    root = tempfile.mkdtemp(prefix="small-builds-")
    rows = []
    for recipe in recipes.all_recipes():
        if not recipe.name.endswith(recipes.SMALL_SUFFIX):
            continue
        started = time.perf_counter()
        builder.build(f"{recipe.name}-v{recipe.version}", root=root, progress=False)
        rows.append(
            {
                "name": f"{recipe.name}-v{recipe.version}",
                "kind": recipe.kind,
                "episodes": recipe.total_episodes,
                "seconds": round(time.perf_counter() - started, 2),
            }
        )
        print(f"{rows[-1]['name']:<48} {recipe.kind:<8} {rows[-1]['seconds']:7.1f} s", flush=True)
    total = sum(r["seconds"] for r in rows)
    render = sum(r["seconds"] for r in rows if r["kind"] == "render")
    print(f"total {total:.0f} s ({render:.0f} s of it image builds), {len(rows)} datasets")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "rows": rows,
                "total_s": round(total, 1),
                "render_s": round(render, 1),
                "cpu_count": os.cpu_count(),
                "load_average_at_start": load_at_start,
                "machine": machine_record(),
            },
            indent=1,
        )
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
