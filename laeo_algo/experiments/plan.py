"""``laeo reproduce --plan``: what a reproduction would do and how long it would take, without
running or building anything.

The expected times come from the measured machine rates of :mod:`laeo_algo.experiments.rates`
(this project's 2-core CPU machine; a GPU machine is faster, and the plan says so).
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_algo.experiments.rates import MachineRates, load_machine_rates
from laeo_algo.experiments.records import load_records, missing, select_groups
from laeo_algo.experiments.specs import EXPERIMENTS, SCALES, Scale, policy_kind
from laeo_algo.parallel import effective_jobs
from laeo_data.format import content_hash

#: The cluster sizes (GPUs, or CPUs) a Ray plan gives the wall time for by default.
CLUSTER_SIZES = (1, 8, 32)


def plan(
    names: list[str] | None = None,
    scale: str = "cpu",
    out: str | os.PathLike[str] | None = None,
    *,
    data_root: str | os.PathLike[str] | None = None,
    groups: list[str] | None = None,
    jobs: int | None = None,
    rates: MachineRates | None = None,
    backend: str = "local",
    workers: Sequence[int] | None = None,
) -> str:
    """What :func:`~laeo_algo.experiments.runner.run_experiments` would do, without running or
    building anything: per experiment its training runs still to do (shared runs counted once,
    where first listed), the datasets to build, and the expected wall time from the measured
    ``rates`` (default :func:`~laeo_algo.experiments.rates.load_machine_rates`; with ``jobs`` 2
    or more, runs side by side at the rate of one of two workers). ``out``: the results folder
    whose records count as done (default ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``).
    ``groups``: only those rows, as in ``run_experiments``.

    ``backend="ray"`` adds the cluster-sized lines (:func:`ray_plan`): the tasks, the resources
    of each, the work in task-hours and the wall time on clusters of ``workers`` GPUs (CPUs
    for a scale whose runs take no GPU; default :data:`CLUSTER_SIZES`)."""
    from laeo_data import recipes
    from laeo_data.paths import data_dir as default_root
    from laeo_data.paths import results_dir

    if scale not in SCALES:
        raise KeyError(f"unknown scale {scale!r}; known: {list(SCALES)}")
    names = list(EXPERIMENTS) if not names else list(names)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise KeyError(f"unknown experiment(s) {unknown}; known: {list(EXPERIMENTS)}")
    r = rates if rates is not None else load_machine_rates()
    out = Path(out) if out is not None else results_dir()
    sc = SCALES[scale]
    cells_of = {n: EXPERIMENTS[n].cells(sc) for n in names}
    todo = set(select_groups(cells_of, groups))
    if backend not in ("local", "ray"):
        raise ValueError(f"unknown backend {backend!r}; known: local, ray")
    workers_here = effective_jobs(1 if jobs is None else jobs, 2)
    root = Path(data_root) if data_root is not None else default_root()
    known = load_records(out, scale)
    seen_fits: set[str] = set()
    seen_builds: set[str] = set()
    lines = [f"plan for scale {scale!r} ({sc.description}); results in {out}"]
    recipe_of: dict[str, Any] = {}
    sha_of: dict[str, str | None] = {}  # content sha256 of the build in place, None: not built
    slowest_eval = max(r.eval_s_per_episode.values())

    def facts(ds: str) -> tuple[Any, str | None]:
        if ds not in recipe_of:
            recipe_of[ds] = recipes.get_recipe(sc.dataset_ref(ds))
            path = root / recipe_of[ds].file_name
            sha_of[ds] = content_hash(path) if path.exists() else None
        return recipe_of[ds], sha_of[ds]

    total_s = build_s = 0.0
    # fit key -> seconds of its Ray task (training and every evaluation) at the 2-core rate.
    task_s: dict[str, float] = {}
    for name in names:
        runs, evals, seconds = 0, 0, 0.0
        builds: list[str] = []
        for cell in cells_of[name]:
            if cell not in todo:
                continue
            recipe, sha = facts(cell.dataset)
            image = recipe.kind == "render"
            left = missing(cell, sc, known, sha)
            for ds in {cell.dataset} | {t.example_dataset for t in left if t.example_dataset}:
                ds_recipe, ds_sha = facts(ds)
                if ds not in seen_builds and ds_sha is None:
                    seen_builds.add(ds)
                    episodes = ds_recipe.total_episodes
                    t = episodes / r.build_episodes_per_s[ds_recipe.kind == "render"]
                    builds.append(f"{ds} ({episodes:,} episodes, ~{_minutes(t)})")
                    seconds += t
                    build_s += t
            if not left:
                continue
            fk = cell.fit_key(sc)
            # Workers run side by side; a rate measured only on both cores runs one at a time.
            key = (sc.preset, image, sc.compute_dtype or "float32")
            side_by_side = workers_here if workers_here > 1 and key in r.worker_steps_per_s else 1
            if fk not in seen_fits:
                seen_fits.add(fk)
                runs += 1
                rate = (r.worker_steps_per_s if side_by_side > 1 else r.train_steps_per_s)[key]
                cost = r.method_cost.get(cell.label, r.method_cost.get(cell.method, 1.0))
                curve = 0.0
                if sc.curve_points > 1:  # the curve's evaluations along the run
                    per = r.eval_s_per_episode.get((False, image), slowest_eval)
                    curve = sc.curve_points * sc.eval_episodes * per
                seconds += (cost * cell.steps(sc) / rate + curve) / side_by_side
                # A Ray task: one run on a whole node, at the rate measured on both cores.
                task_s[fk] = cost * cell.steps(sc) / r.train_steps_per_s[key] + curve
            for t in left:
                kind = policy_kind(t.policy)
                per = r.eval_s_per_episode.get((kind.plans, image), slowest_eval)
                seconds += sc.episodes_for(t.policy) * per / side_by_side
                task_s[fk] += sc.episodes_for(t.policy) * per
                evals += 1
        total_s += seconds
        steps = sorted({c.steps(sc) for c in cells_of[name]})
        seeds = sorted({c.seed for c in cells_of[name]})
        lines.append(
            f"  {name}: {runs} training runs to do ({', '.join(f'{s:,}' for s in steps)} steps; "
            f"seeds {seeds}), {evals} evaluations, about {_minutes(seconds)}"
        )
        lines.extend(f"    build {b}" for b in builds)
        lines.extend(f"    left out: {w}" for w in EXPERIMENTS[name].waiting(sc))
    if backend == "ray":
        sizes = workers or CLUSTER_SIZES
        lines.extend(ray_plan(sc, list(task_s.values()), build_s, r, sizes, max_in_flight=jobs))
        return "\n".join(lines)
    lines.append(
        f"total: about {_minutes(total_s)} on a 2-core CPU at the measured rates, "
        f"{workers_here} run(s) at a time (--jobs {1 if jobs is None else jobs}; a GPU machine "
        "is faster)"
    )
    return "\n".join(lines)


def ray_plan(
    sc: Scale,
    task_seconds: list[float],
    build_seconds: float,
    rates: MachineRates,
    cluster_sizes: Sequence[int] = CLUSTER_SIZES,
    *,
    max_in_flight: int | None = None,
) -> list[str]:
    """The plan's lines for ``--backend ray``: one task per training run (``task_seconds``:
    each at the measured 2-core CPU rates, training and evaluations), the scale's resources
    per task, the work in task-hours, and the wall time on each cluster size (GPUs, or CPUs
    for a scale whose runs take none): the driver's dataset builds (``build_seconds``), then
    the tasks placed longest first on as many slots as the cluster holds tasks (at most
    ``max_in_flight``, ``--jobs``)."""
    gpu = sc.ray_num_gpus > 0
    unit, per_task = ("GPU", sc.ray_num_gpus) if gpu else ("CPU", sc.ray_num_cpus)
    work = sum(task_seconds)
    lines = [
        f"ray backend: {len(task_seconds)} tasks (one per training run), each asking for "
        f"{sc.ray_num_cpus:g} CPU and {sc.ray_num_gpus:g} GPU (scale {sc.name!r}: "
        "ray_num_cpus / ray_num_gpus)",
        f"  work: {work / 3600:,.1f} task-hours at the measured 2-core CPU rates "
        f"({rates.machine}; {2 * work / 3600:,.1f} CPU core-hours), the longest task "
        f"{_minutes(max(task_seconds, default=0.0))}; dataset builds on the driver first: "
        f"{_minutes(build_seconds)}",
    ]
    if gpu:
        lines.append(
            "  GPU rates are not measured yet (no GPU run has happened): the GPU-hours are "
            "unknown; a GPU runs these faster than the 2-core CPU hours above. Measure the "
            "rate on a GPU node first: bash benchmarks/device_check.sh --out DIR (or python "
            "benchmarks/bench_train.py --only paper-state paper-image-xla)"
        )
    for n in cluster_sizes:
        slots = int(n // per_task) if per_task > 0 else len(task_seconds)
        if max_in_flight is not None:
            slots = min(slots, max_in_flight)
        if slots < 1:
            lines.append(f"  {n} {unit}(s): too few for one task ({per_task:g} {unit} each)")
            continue
        wall = build_seconds + _makespan(task_seconds, slots)
        lines.append(
            f"  {n} {unit}(s), {min(slots, len(task_seconds))} task(s) at once: about "
            f"{_minutes(wall)} wall time if each runs at the 2-core CPU rate"
            + (" (not a GPU rate)" if gpu else "")
        )
    return lines


def _makespan(seconds: list[float], slots: int) -> float:
    """Wall time of tasks on ``slots`` parallel slots, each next task (longest first) on the
    slot that frees first: an estimate, and never below the longest task."""
    free = [0.0] * min(slots, max(len(seconds), 1))
    for s in sorted(seconds, reverse=True):
        heapq.heapreplace(free, free[0] + s)
    return max(free)


def _minutes(seconds: float) -> str:
    """A duration for the plan: seconds, minutes, hours or days, whichever reads best."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:,.0f} days"


__all__ = ["CLUSTER_SIZES", "plan", "ray_plan"]
