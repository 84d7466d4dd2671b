"""Run experiments cell by cell, resumably, and write one JSON file per experiment.

Results live in ``OUT/SCALE/EXPERIMENT.json``. Every finished training run (and its
evaluations) is written at once (atomically), so an interrupted run resumes where it stopped;
records already on disk are reused, also across experiments that share a training run.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from laeo_algo.checkpoint import write_atomic
from laeo_algo.experiments.report import read_payloads
from laeo_algo.experiments.specs import (
    EXPERIMENTS,
    SCALES,
    Cell,
    EvalTarget,
    Scale,
    policy_kind,
)
from laeo_algo.parallel import effective_jobs, imap_parallel
from laeo_data.format import content_hash

FORMAT_VERSION = 1


def record_key(fit_key: str, target: EvalTarget, scale: Scale) -> str:
    """Identifies one evaluation of one training run."""
    episodes = scale.episodes_for(target.policy)
    return f"{fit_key}|{target.label}|{target.policy}|e{episodes}@{scale.eval_seed}|m{scale.max_eval_steps}"


class RandomPolicy:
    """Uniform random actions (the multitask study's floor), reproducible per episode."""

    def __init__(self, action_space: Any, seed: int) -> None:
        self.low, self.high = action_space.low, action_space.high
        self.seed, self._episode = seed, 0
        self.rng = np.random.default_rng([seed, 0])

    def reset(self) -> None:
        self._episode += 1
        self.rng = np.random.default_rng([self.seed, self._episode])

    def act(self, obs: Any) -> np.ndarray:
        return self.rng.uniform(self.low, self.high).astype(np.float32)


def _dataset_path(name: str, data_root: str | None, progress: bool = False) -> Path:
    from laeo_data import build as builder

    return builder.build(name, root=data_root, progress=progress)


def _agent_policy(
    agent: Any, env: Any, target: EvalTarget, cell: Cell, scale: Scale, data_root: str | None
) -> Any:
    return agent


def _cem_policy(
    agent: Any, env: Any, target: EvalTarget, cell: Cell, scale: Scale, data_root: str | None
) -> Any:
    import laeo_data
    from laeo_algo.cem import CEMPolicy

    examples = laeo_data.load(
        _dataset_path(scale.dataset_ref(target.example_dataset or ""), data_root), quiet=True
    ).success_examples.observations
    example = examples[cell.seed % len(examples)]
    return CEMPolicy.from_agent(agent, example, scale.cem, seed=cell.seed)


def _random_policy(
    agent: Any, env: Any, target: EvalTarget, cell: Cell, scale: Scale, data_root: str | None
) -> Any:
    return RandomPolicy(env.action_space, cell.seed)


#: How the runner builds the policy of each ``specs.POLICY_KINDS`` kind.
POLICY_BUILDERS = {"agent": _agent_policy, "cem": _cem_policy, "random": _random_policy}


def run_fit(
    cell: Cell, targets: tuple[EvalTarget, ...], scale_name: str, data_root: str | None
) -> list[dict[str, Any]]:
    """Train ``cell`` once and evaluate it on every target; one record per target."""
    import jax

    import laeo_data
    from laeo_algo.api import fit
    from laeo_algo.evaluate import evaluate, make_env
    from laeo_algo.registry import config_to_dict, get_config

    scale = SCALES[scale_name]
    dataset = laeo_data.load(_dataset_path(scale.dataset_ref(cell.dataset), data_root), quiet=True)
    # The cell's example count (None: the whole pool) overrides the preset's default.
    dtype = {"compute_dtype": scale.compute_dtype} if scale.compute_dtype else {}
    cfg = get_config(
        scale.preset,
        method=cell.method,
        num_success_examples=cell.num_success_examples,
        **dtype,
        **cell.overrides,
    )
    steps = cell.steps(scale)
    # The learning curve: the trained policy on the dataset's own env at evenly spaced steps,
    # with the scale's evaluation protocol (the last point is the end of training).
    wants_curve = any(policy_kind(t.policy).is_trained_agent and t.env_id is None for t in targets)
    every = steps // scale.curve_points if scale.curve_points > 1 and wants_curve else 0
    if every and (every * scale.curve_points != steps or every % cfg.steps_per_call):
        raise ValueError(
            f"scale {scale.name!r}: {steps} steps in {scale.curve_points} curve points of "
            f"whole jitted calls ({cfg.steps_per_call} steps) is impossible; change the steps"
        )
    on_eval = None
    if cell.diagnose:
        from laeo_algo.diagnostics import critic_diagnostics

        def on_eval(now: Any) -> dict[str, Any]:
            return {"diagnostics": critic_diagnostics(now, dataset, rng=cell.seed)}

    started = time.perf_counter()
    agent = fit(
        dataset,
        cfg,
        method=cell.method,
        steps=steps,
        seed=cell.seed,
        eval_every=every,
        eval_episodes=scale.eval_episodes,
        eval_seed=scale.eval_seed,
        on_eval=on_eval,
        progress=False,
    )
    train_seconds = time.perf_counter() - started  # includes the curve's evaluations
    curve = learning_curve(agent.log) if every else None
    fit_key = cell.fit_key(scale)
    records = []
    for target in targets:
        started = time.perf_counter()
        if target.env_id is None:
            env = dataset.recover_env()
            env_id, env_kwargs = dataset.env_id, dict(dataset.env_kwargs)
        else:
            env_id, env_kwargs = target.env_id, dict(target.env_kwargs)
            env = make_env(env_id, **env_kwargs)
        kind = policy_kind(target.policy)
        policy = POLICY_BUILDERS[target.policy](agent, env, target, cell, scale, data_root)
        try:
            result = evaluate(
                policy,
                env,
                scale.episodes_for(target.policy),
                scale.eval_seed,
                max_steps=scale.max_eval_steps,
            )
        finally:
            env.close()
        on_curve = curve is not None and kind.is_trained_agent and target.env_id is None
        records.append(
            {
                "key": record_key(fit_key, target, scale),
                "fit_key": fit_key,
                "dataset": cell.dataset,
                # Which build of the dataset: a rebuild by other code gives another hash.
                "dataset_sha256": dataset.metadata.get("content_sha256"),
                "trained_method": cell.method,
                "method": cell.label if kind.is_trained_agent else target.policy,
                **({"variant": cell.variant} if cell.variant else {}),
                "seed": cell.seed,
                "num_success_examples": cell.num_success_examples,
                "eval": target.label,
                "env_id": env_id,
                "env_kwargs": env_kwargs,
                "success_rate": result.success_rate,
                "successes": [bool(s) for s in result.successes],
                "episodes": result.episodes,
                "eval_seed": scale.eval_seed,
                "skipped_seeds": [int(s) for s in result.skipped_seeds],
                "reset_options": result.reset_options,
                "steps": steps,
                "preset": scale.preset,
                "train_seconds": round(train_seconds, 2),
                "eval_seconds": round(time.perf_counter() - started, 2),
                "steps_per_second": _finite_or_none(agent.log.steps_per_second),
                "final_metrics": {
                    k: _finite_or_none(v, 5) for k, v in (agent.log.metrics or [{}])[-1].items()
                },
                "config": config_to_dict(cfg),
                "device": jax.devices()[0].platform,
                **({"curve": curve} if on_curve else {}),
            }
        )
    return records


def learning_curve(log: Any) -> list[dict[str, Any]]:
    """The periodic evaluations of a run, each with the training metrics logged nearest to its
    step (the critic's in-batch accuracy tells whether a contrastive critic still learns)."""
    points = []
    for ev in log.evals:
        near = min(log.metrics, key=lambda m: abs(m["step"] - ev["step"]), default={})
        points.append(
            {
                "steps": int(ev["step"]),
                "success_rate": float(ev["success_rate"]),
                "stderr": _finite_or_none(ev.get("stderr"), 4),
                **{
                    k: _finite_or_none(near[k], 5)
                    for k in ("critic_acc", "critic_loss", "actor_loss")
                    if k in near
                },
                **({"diagnostics": ev["diagnostics"]} if "diagnostics" in ev else {}),
            }
        )
    return points


def _finite_or_none(x: float | None, digits: int = 2) -> float | None:
    # JSON has no NaN; a run of one jitted call has no throughput figure.
    return round(float(x), digits) if x is not None and np.isfinite(x) else None


def _environment() -> dict[str, Any]:
    import jax

    import laeo_data

    return {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "laeo_data": laeo_data.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "device": jax.devices()[0].device_kind,
    }


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    write_atomic(path, (json.dumps(payload, indent=1) + "\n").encode())


def results_path(out: str | os.PathLike[str], scale: str, experiment: str) -> Path:
    return Path(out) / scale / f"{experiment}.json"


def _load_records(out: Path, scale: str) -> dict[str, dict[str, Any]]:
    known: dict[str, dict[str, Any]] = {}
    for payload in read_payloads(out, scale).values():
        for rec in payload.get("records", []):
            known.setdefault(rec["key"], rec)
    return known


def _missing(
    cell: Cell, scale: Scale, known: dict[str, dict[str, Any]], sha: str | None
) -> list[EvalTarget]:
    """The evaluations of ``cell`` with no record measured on the dataset build in place
    (content sha256 ``sha``; ``None``: not built, so no record counts). A record from another
    build of the dataset is recomputed, not reused."""
    fk = cell.fit_key(scale)
    return [
        t
        for t in cell.evals
        if sha is None
        or (rec := known.get(record_key(fk, t, scale))) is None
        or rec.get("dataset_sha256") != sha
    ]


def _payload(name: str, scale: Scale, cells: list[Cell], known: dict[str, Any]) -> dict[str, Any]:
    exp = EXPERIMENTS[name]
    records: list[dict[str, Any]] = []
    rows: list[str] = []  # table rows in the experiment's order
    row_seeds: dict[str, set[int]] = {}  # the seeds planned for each row
    for cell in cells:
        for target in cell.evals:
            row = cell.group if target.label == "default" else target.label
            if row not in rows:
                rows.append(row)
            row_seeds.setdefault(row, set()).add(cell.seed)
            rec = known.get(record_key(cell.fit_key(scale), target, scale))
            if rec is not None:
                records.append({**rec, "experiment": name, "group": cell.group, "row": row})
    return {
        "format_version": FORMAT_VERSION,
        "experiment": name,
        "number": exp.number,
        "title": exp.title,
        "claim": exp.claim,
        "claim_label": exp.claim_label,
        "methods": list(exp.methods),
        "rows": rows,
        "row_seeds": {row: len(seeds) for row, seeds in row_seeds.items()},
        "plot": exp.plot,
        "x_label": exp.x_label,
        "x_values": exp.x_values(scale),
        "scale": scale.to_dict(),
        "planned_records": sum(len(c.evals) for c in cells),
        "records": records,
    }


def _select_groups(cells_of: dict[str, list[Cell] | None], groups: list[str] | None) -> list[Cell]:
    """The cells of the rows named in ``groups`` (all cells if None); an unknown row is a
    ``KeyError`` naming the rows there are."""
    cells = [c for cs in cells_of.values() for c in cs or []]
    if groups is None:
        return cells
    known = list(dict.fromkeys(c.group for c in cells))
    unknown = [g for g in groups if g not in known]
    if unknown:
        raise KeyError(f"unknown row(s) {unknown} of these experiments; known: {known}")
    return [c for c in cells if c.group in groups]


def run_experiments(
    names: list[str] | None = None,
    scale: str = "cpu",
    out: str | os.PathLike[str] = "docs/results",
    *,
    jobs: int = 1,
    force: bool = False,
    data_root: str | os.PathLike[str] | None = None,
    progress: bool = True,
    groups: list[str] | None = None,
) -> dict[str, Path]:
    """Run (or resume) experiments at a scale; returns the JSON path of each experiment.

    ``jobs`` > 1 trains that many cells at once in worker processes, at most one per core, each
    pinned to its core with one XLA thread (:func:`laeo_algo.parallel.run_parallel`).
    ``force`` reruns cells that already have results. ``data_root`` is where datasets are
    built/found (default ``$LAEO_DATA_DIR``). ``groups`` runs only those rows (table row
    labels such as ``"FetchPush"``), to split a long reproduction into chunks; the files keep
    every row's records.
    """
    if scale not in SCALES:
        raise KeyError(f"unknown scale {scale!r}; known: {list(SCALES)}")
    names = list(EXPERIMENTS) if not names else list(names)
    sc = SCALES[scale]
    out = Path(out)
    root = None if data_root is None else str(data_root)
    cells_of = {n: EXPERIMENTS[n].cells(sc) if n in EXPERIMENTS else None for n in names}
    unknown = [n for n, c in cells_of.items() if c is None]
    if unknown:
        raise KeyError(f"unknown experiment(s) {unknown}; known: {list(EXPERIMENTS)}")
    todo = _select_groups(cells_of, groups)
    # Records on disk stay in the files until a rerun replaces them, also with ``force``, so an
    # interrupted forced rerun loses nothing.
    known = _load_records(out, scale)
    # Build every dataset the runs use up front (so workers never build one twice), and reuse a
    # record only if it was measured on this very build of its dataset.
    datasets = sorted(
        {c.dataset for c in todo}
        | {t.example_dataset for c in todo for t in c.evals if t.example_dataset}
    )
    built = {
        name: content_hash(_dataset_path(sc.dataset_ref(name), root, progress=progress))
        for name in datasets
    }

    # One unit per distinct training run: its first cell and the union of evaluations needed.
    units: dict[str, tuple[Cell, list[EvalTarget]]] = {}
    for cell in todo:
        missing = list(cell.evals) if force else _missing(cell, sc, known, built[cell.dataset])
        if not missing:
            continue
        targets = units.setdefault(cell.fit_key(sc), (cell, []))[1]
        targets.extend(t for t in missing if t not in targets)
    env_info = _environment()

    def save() -> dict[str, Path]:
        paths = {}
        for n, cells in cells_of.items():
            payload = _payload(n, sc, cells or [], known)
            payload["environment"] = env_info
            paths[n] = results_path(out, scale, n)
            _write_json(paths[n], payload)
        return paths

    paths = save()
    total = len(units)
    if progress:
        print(f"{scale} scale: {total} training runs to do for {', '.join(names)}", flush=True)
    started = time.perf_counter()

    def finished(i: int, cell: Cell, records: list[dict[str, Any]]) -> None:
        for rec in records:
            known[rec["key"]] = rec
        save()
        if progress:
            rates = ", ".join(f"{r['eval']}:{r['method']}={r['success_rate']:.0%}" for r in records)
            print(
                f"[{i}/{total}] {cell.dataset} {cell.label} seed {cell.seed} "
                f"n={cell.num_success_examples or 'all'}: {rates} "
                f"(train {records[0]['train_seconds']:.0f} s; {time.perf_counter() - started:.0f} s elapsed)",
                flush=True,
            )

    work = [(cell, tuple(targets), scale, root) for cell, targets in units.values()]
    # jobs > 1: one spawned worker per core (never more), pinned, one XLA thread each; records
    # are saved as each run finishes. Ctrl-C / SIGTERM terminate the workers (laeo_algo.parallel).
    for i, (k, records) in enumerate(imap_parallel(run_fit, work, jobs), 1):
        finished(i, work[k][0], records)
    return paths if not units else save()


#: Rates measured on this project's 2-core CPU machine, which ``--plan`` turns into expected
#: wall times (a GPU machine runs faster; the plan says so): training steps/s of one run in
#: this process on both cores by (preset, images, compute dtype) (``benchmarks/bench_train.py``,
#: idle machine); seconds per evaluation episode by (planner, images) (the cpu-scale records);
#: dataset build episodes/s with 2 workers by images (``benchmarks/bench_build.py``).
PLAN_TRAIN_STEPS_PER_S = {
    ("small", False, "float32"): 118.0,
    ("small", False, "bfloat16"): 152.0,
    ("small", True, "float32"): 15.2,
    ("small", True, "bfloat16"): 16.9,
    ("paper", False, "float32"): 2.9,
    ("paper", False, "bfloat16"): 6.4,
    ("paper", True, "float32"): 1.2,
    ("paper", True, "bfloat16"): 1.6,
}
#: Steps/s of one ``--jobs 2`` worker (pinned to a core, one XLA thread) while the other core
#: runs another, curve evaluations included: small state bf16 from the cpu-scale records
#: (FetchReach, 20,000 steps in 213 s; ``bench_train.py --pinned`` gives 119 on synthetic data
#: without evaluations), the rest from ``--pinned`` (image: 9.0) and ``--jobs-only`` (f32 with
#: start-up: 76) on an idle machine. A (preset, images, dtype) not measured falls back to the
#: rate above, one run at a time.
PLAN_WORKER_STEPS_PER_S = {
    ("small", False, "float32"): 76.0,
    ("small", False, "bfloat16"): 94.0,
    ("small", True, "bfloat16"): 9.0,
}
#: A method's training time relative to LAEO's at the same steps (the cpu-scale records of
#: FetchReach and FetchPush, 20,000 steps, curve evaluations included; other methods: 1).
PLAN_METHOD_COST = {"laeo": 1.0, "oril": 0.73, "purl": 0.78, "bc": 0.17}
PLAN_EVAL_S_PER_EPISODE = {(False, False): 0.34, (False, True): 0.81, (True, False): 2.0}
PLAN_BUILD_EPISODES_PER_S = {False: 24.0, True: 7.3}


def plan(
    names: list[str] | None = None,
    scale: str = "cpu",
    out: str | os.PathLike[str] = "docs/results",
    *,
    data_root: str | os.PathLike[str] | None = None,
    groups: list[str] | None = None,
    jobs: int = 1,
) -> str:
    """What :func:`run_experiments` would do, without running or building anything: per
    experiment its training runs still to do (shared runs counted once, where first listed),
    the datasets to build, and the expected wall time from :data:`PLAN_TRAIN_STEPS_PER_S` and
    the other measured rates (with ``jobs`` 2 or more, runs side by side at
    :data:`PLAN_WORKER_STEPS_PER_S`). ``groups``: only those rows, as in
    :func:`run_experiments`."""
    from laeo_data import recipes
    from laeo_data.paths import data_dir as default_root

    if scale not in SCALES:
        raise KeyError(f"unknown scale {scale!r}; known: {list(SCALES)}")
    names = list(EXPERIMENTS) if not names else list(names)
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise KeyError(f"unknown experiment(s) {unknown}; known: {list(EXPERIMENTS)}")
    sc = SCALES[scale]
    cells_of = {n: EXPERIMENTS[n].cells(sc) for n in names}
    todo = set(_select_groups(cells_of, groups))
    workers = effective_jobs(jobs, 2)
    root = Path(data_root) if data_root is not None else default_root()
    known = _load_records(Path(out), scale)
    seen_fits: set[str] = set()
    seen_builds: set[str] = set()
    lines = [f"plan for scale {scale!r} ({sc.description}); results in {out}"]
    recipe_of: dict[str, Any] = {}
    sha_of: dict[str, str | None] = {}  # content sha256 of the build in place, None: not built

    def facts(ds: str) -> tuple[Any, str | None]:
        if ds not in recipe_of:
            recipe_of[ds] = recipes.get_recipe(sc.dataset_ref(ds))
            path = root / recipe_of[ds].file_name
            sha_of[ds] = content_hash(path) if path.exists() else None
        return recipe_of[ds], sha_of[ds]

    total_s = 0.0
    for name in names:
        runs, evals, seconds = 0, 0, 0.0
        builds: list[str] = []
        for cell in cells_of[name]:
            if cell not in todo:
                continue
            recipe, sha = facts(cell.dataset)
            image = recipe.kind == "render"
            missing = _missing(cell, sc, known, sha)
            for ds in {cell.dataset} | {t.example_dataset for t in missing if t.example_dataset}:
                ds_recipe, ds_sha = facts(ds)
                if ds not in seen_builds and ds_sha is None:
                    seen_builds.add(ds)
                    episodes = ds_recipe.total_episodes
                    t = episodes / PLAN_BUILD_EPISODES_PER_S[ds_recipe.kind == "render"]
                    builds.append(f"{ds} ({episodes:,} episodes, ~{_minutes(t)})")
                    seconds += t
            if not missing:
                continue
            fk = cell.fit_key(sc)
            # Workers run side by side; a rate measured only on both cores runs one at a time.
            key = (sc.preset, image, sc.compute_dtype or "float32")
            side_by_side = workers if workers > 1 and key in PLAN_WORKER_STEPS_PER_S else 1
            if fk not in seen_fits:
                seen_fits.add(fk)
                runs += 1
                rate = (PLAN_WORKER_STEPS_PER_S if side_by_side > 1 else PLAN_TRAIN_STEPS_PER_S)[
                    key
                ]
                cost = PLAN_METHOD_COST.get(cell.label, PLAN_METHOD_COST.get(cell.method, 1.0))
                seconds += cost * cell.steps(sc) / rate / side_by_side
                if sc.curve_points > 1:  # the curve's evaluations along the run
                    per = PLAN_EVAL_S_PER_EPISODE[(False, image)]
                    seconds += sc.curve_points * sc.eval_episodes * per / side_by_side
            for t in missing:
                kind = policy_kind(t.policy)
                per = PLAN_EVAL_S_PER_EPISODE.get((kind.plans, image), 2.0)
                seconds += sc.episodes_for(t.policy) * per / side_by_side
                evals += 1
        total_s += seconds
        steps = sorted({c.steps(sc) for c in cells_of[name]})
        seeds = sorted({c.seed for c in cells_of[name]})
        lines.append(
            f"  {name}: {runs} training runs to do ({', '.join(f'{s:,}' for s in steps)} steps; "
            f"seeds {seeds}), {evals} evaluations, about {_minutes(seconds)}"
        )
        lines.extend(f"    build {b}" for b in builds)
    lines.append(
        f"total: about {_minutes(total_s)} on a 2-core CPU at the measured rates, "
        f"{workers} run(s) at a time (--jobs {jobs}; a GPU machine is faster)"
    )
    return "\n".join(lines)


def _minutes(seconds: float) -> str:
    """A duration for the plan: seconds, minutes, hours or days, whichever reads best."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:,.0f} days"


__all__ = ["RandomPolicy", "plan", "results_path", "run_experiments", "run_fit"]
