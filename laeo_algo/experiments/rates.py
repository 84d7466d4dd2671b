"""The machine rates that ``laeo reproduce --plan`` turns into expected wall times.

They are measurements, not constants typed in: :func:`derive_machine_rates` reads them from the
committed benchmark results of this project's 2-core CPU machine and the cpu-scale records
(every rate names its file and field under ``source``):

* training steps/s of one run in this process on both cores, by (preset, images, compute
  dtype): ``benchmarks/results/bench_train.json`` (``cases``, ``bench_train.py``, idle machine);
* steps/s of one ``--jobs 2`` worker (pinned to a core, one XLA thread) while the other core
  runs another: small state float32 from ``bench_train.json`` ``jobs`` (``--jobs-only``, two
  seeds in two workers, start-up included), small image from its ``pinned`` rows, small state
  bfloat16 from the cpu-scale records (LAEO's FetchReach and FetchPush runs, curve evaluations
  included: real runs rather than ``--pinned``'s synthetic data);
* a method's training time relative to LAEO's at the same steps: the same cpu-scale records;
* seconds per evaluation episode by (planner, images): the cpu-scale records of the benchmark
  (trained policies, state and image) and of the multitask study (CEM);
* dataset build episodes/s with 2 workers, by images: ``benchmarks/results/bench_build.json``.

Since ``benchmarks/`` is not installed, the derived rates ship as package data,
``laeo_algo/experiments/machine_rates.json``, which :func:`load_machine_rates` reads. The
benchmarks that measure them rewrite it when they finish (``bench_train.py``,
``bench_build.py``), and so does ``python -m laeo_algo.experiments.rates`` in a checkout;
``tests/test_experiments_api.py`` checks that the packaged file is what the committed results
give.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The packaged rates (written by :func:`write_machine_rates`).
RATES_FILE = Path(__file__).with_name("machine_rates.json")
#: Where the sources live, relative to a checkout.
BENCH_DIR = "benchmarks/results"
CPU_RESULTS_DIR = "docs/results/cpu"
#: The cpu-scale rows whose LAEO runs give the side-by-side state rate and the method costs.
COST_ROWS = ("FetchReach", "FetchPush")


@dataclass(frozen=True)
class MachineRates:
    """The measured rates, keyed as the planner asks for them."""

    #: (preset, images, compute dtype) -> training steps/s of one run on both cores.
    train_steps_per_s: dict[tuple[str, bool, str], float]
    #: (preset, images, compute dtype) -> steps/s of one of two side-by-side workers.
    worker_steps_per_s: dict[tuple[str, bool, str], float]
    #: method -> training time relative to LAEO's at the same steps (others: 1).
    method_cost: dict[str, float]
    #: (planner, images) -> seconds per evaluation episode.
    eval_s_per_episode: dict[tuple[bool, bool], float]
    #: images -> dataset build episodes/s with 2 workers.
    build_episodes_per_s: dict[bool, float]
    #: What machine the rates were measured on.
    machine: str


def _round(x: float) -> float:
    """Three significant digits: what the measurements support."""
    return float(f"{x:.3g}")


def _read(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: a source of the machine rates is missing") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None


def _mean(values: list[float], what: str) -> float:
    if not values:
        raise ValueError(f"no records for {what}: cannot derive that machine rate")
    return sum(values) / len(values)


def derive_machine_rates(bench_dir: Path, cpu_results: Path) -> dict[str, Any]:
    """The contents of ``machine_rates.json`` from the benchmark results in ``bench_dir`` and
    the cpu-scale results files in ``cpu_results`` (module docstring: which rate comes from
    where)."""
    from laeo_algo.experiments.specs import is_image_dataset

    train = _read(bench_dir / "bench_train.json")
    build = _read(bench_dir / "bench_build.json")
    bench = _read(cpu_results / "benchmark.json")["records"]
    multitask = _read(cpu_results / "multitask.json")["records"]
    src_train, src_build = f"{BENCH_DIR}/bench_train.json", f"{BENCH_DIR}/bench_build.json"
    src_bench = f"{CPU_RESULTS_DIR}/benchmark.json"

    train_rows = [
        {
            "preset": c["preset"],
            "images": bool(c["image"]),
            "dtype": c["dtype"],
            "steps_per_s": _round(c["steps_per_s"]),
            "source": f"{src_train} cases[{c['case']} {c['dtype']}].steps_per_s",
        }
        for c in train["cases"]
    ]
    jobs = train["jobs"]
    worker_rows = [
        {
            "preset": jobs["preset"],
            "images": False,
            "dtype": jobs.get("dtype", "float32"),
            "steps_per_s": _round(jobs["steps_per_seed"] / jobs["jobs2"]["wall_s"]),
            "source": f"{src_train} jobs: steps_per_seed / jobs2.wall_s (one seed per worker)",
        }
    ]
    cases = {c["case"]: c for c in train["cases"]}
    for row in train["pinned"]["rows"]:
        case = cases[row["case"]]
        if case["image"]:
            worker_rows.append(
                {
                    "preset": case["preset"],
                    "images": True,
                    "dtype": row["dtype"],
                    "steps_per_s": _round(
                        _mean(row["steps_per_s_per_worker"], f"pinned {row['case']}")
                    ),
                    "source": f"{src_train} pinned[{row['case']} {row['dtype']}], mean of workers",
                }
            )
    state = [r for r in bench if not is_image_dataset(r["dataset"])]
    cost_runs = [r for r in state if r["row"] in COST_ROWS]
    laeo = [r for r in cost_runs if r["method"] == "laeo"]
    laeo_s = _mean([r["train_seconds"] for r in laeo], "LAEO's cpu-scale runs")
    dtypes = {r["config"]["compute_dtype"] for r in laeo}
    worker_rows.append(
        {
            "preset": laeo[0]["preset"],
            "images": False,
            "dtype": dtypes.pop() if len(dtypes) == 1 else "mixed",
            "steps_per_s": _round(_mean([r["steps"] for r in laeo], "steps") / laeo_s),
            "source": f"{src_bench}: steps / mean train_seconds of the LAEO records of the "
            f"rows {', '.join(COST_ROWS)} (--jobs 2, curve evaluations included)",
        }
    )
    methods = sorted({r["method"] for r in cost_runs})
    cost = {
        m: _round(_mean([r["train_seconds"] for r in cost_runs if r["method"] == m], m) / laeo_s)
        for m in methods
    }

    def eval_rate(records: list[dict[str, Any]], what: str) -> float:
        episodes = sum(r["episodes"] for r in records)
        if not episodes:
            raise ValueError(f"no records for {what}: cannot derive that machine rate")
        return _round(sum(r["eval_seconds"] for r in records) / episodes)

    images = [r for r in bench if is_image_dataset(r["dataset"])]
    cem = [r for r in multitask if r["method"] == "cem"]
    eval_rows = [
        {"plans": False, "images": False, "seconds": eval_rate(state, "state evaluations"),
         "source": f"{src_bench}: eval_seconds / episodes of the state records"},
        {"plans": False, "images": True, "seconds": eval_rate(images, "image evaluations"),
         "source": f"{src_bench}: eval_seconds / episodes of the image records"},
        {"plans": True, "images": False, "seconds": eval_rate(cem, "CEM evaluations"),
         "source": f"{CPU_RESULTS_DIR}/multitask.json: eval_seconds / episodes of the CEM "
         "records"},
    ]  # fmt: skip
    two = [r for r in build["rows"] if r["workers"] == 2 and r.get("backend", "local") == "local"]
    if not two:
        raise ValueError(f"{src_build} has no 2-worker local build: cannot derive build rates")
    return {
        "about": "Rates of this project's 2-core CPU machine for `laeo reproduce --plan`, "
        "derived from the committed benchmark results by laeo_algo.experiments.rates (do not "
        "edit: rerun the benchmark, or python -m laeo_algo.experiments.rates).",
        "machine": f"{train.get('cpu_count', '?')}-core CPU, {train.get('platform', '?')}, "
        f"jax {train.get('jax', '?')}",
        "train_steps_per_s": train_rows,
        "worker_steps_per_s": worker_rows,
        "method_cost": {"source": f"{src_bench}: mean train_seconds of each method over the "
                        f"rows {', '.join(COST_ROWS)}, relative to LAEO's", "relative": cost},
        "eval_s_per_episode": eval_rows,
        "build_episodes_per_s": {
            "state": _round(two[0]["episodes_per_s"]),
            "image": _round(two[0]["image_episodes_per_s"]),
            "source": f"{src_build} rows[workers=2]: episodes_per_s, image_episodes_per_s",
        },
    }  # fmt: skip


def parse_machine_rates(raw: dict[str, Any]) -> MachineRates:
    """A :class:`MachineRates` from the JSON of :func:`derive_machine_rates`."""

    def by_run(rows: list[dict[str, Any]]) -> dict[tuple[str, bool, str], float]:
        return {(r["preset"], bool(r["images"]), r["dtype"]): float(r["steps_per_s"]) for r in rows}

    return MachineRates(
        train_steps_per_s=by_run(raw["train_steps_per_s"]),
        worker_steps_per_s=by_run(raw["worker_steps_per_s"]),
        method_cost={k: float(v) for k, v in raw["method_cost"]["relative"].items()},
        eval_s_per_episode={
            (bool(r["plans"]), bool(r["images"])): float(r["seconds"])
            for r in raw["eval_s_per_episode"]
        },
        build_episodes_per_s={
            False: float(raw["build_episodes_per_s"]["state"]),
            True: float(raw["build_episodes_per_s"]["image"]),
        },
        machine=str(raw.get("machine", "")),
    )


@functools.cache
def _load(path: str) -> MachineRates:
    try:
        return parse_machine_rates(_read(Path(path)))
    except (KeyError, TypeError) as err:
        raise ValueError(
            f"{path} is not a machine-rates file (missing {err}); rewrite it with "
            "python -m laeo_algo.experiments.rates"
        ) from None


def load_machine_rates(path: str | os.PathLike[str] | None = None) -> MachineRates:
    """The machine rates (default: the packaged ``machine_rates.json``)."""
    return _load(str(RATES_FILE if path is None else path))


def write_machine_rates(
    checkout: str | os.PathLike[str] | None = None, path: str | os.PathLike[str] = RATES_FILE
) -> Path:
    """Derive the rates from ``checkout``'s committed results (default: this checkout) and
    write them to ``path`` (default: the packaged file), atomically; returns ``path``."""
    from laeo_data.fileio import atomic_write
    from laeo_data.paths import checkout_dir

    root = Path(checkout) if checkout is not None else checkout_dir()
    if root is None:
        raise FileNotFoundError(
            "the machine rates are derived from a source checkout's benchmarks/results; "
            "this laeo is installed from a wheel"
        )
    rates = derive_machine_rates(root / BENCH_DIR, root / CPU_RESULTS_DIR)
    target = atomic_write(path, json.dumps(rates, indent=1) + "\n")
    _load.cache_clear()
    return target


def main(argv: list[str] | None = None) -> int:
    """``python -m laeo_algo.experiments.rates``: rewrite the packaged rates from this checkout."""
    if argv if argv is not None else sys.argv[1:]:
        print("usage: python -m laeo_algo.experiments.rates (no arguments)", file=sys.stderr)
        return 2
    print(f"wrote {write_machine_rates()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
