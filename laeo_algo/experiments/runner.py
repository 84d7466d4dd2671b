"""Run experiments cell by cell, resumably, and write one JSON file per experiment; run one
cell with changed settings for a study (:func:`run_cell`).

Results live in ``OUT/SCALE/EXPERIMENT.json`` (:mod:`laeo_algo.experiments.records`; ``OUT``
defaults to ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``, outside the checkout). Every finished
training run (and its evaluations) is written at once (atomically), so an interrupted run
resumes where it stopped; records already on disk are reused, also across experiments that
share a training run. :mod:`laeo_algo.experiments.plan` says what a run would do.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from laeo_algo.experiments.records import (
    load_records,
    missing,
    payload,
    record_key,
    results_path,
    select_groups,
    write_json,
)
from laeo_algo.experiments.specs import (
    EXPERIMENTS,
    SCALES,
    Cell,
    EvalTarget,
    Scale,
    policy_kind,
    settings_label,
)
from laeo_algo.parallel import imap_parallel
from laeo_data.format import content_hash

#: Where :func:`run_experiments` trains: worker processes here, or Ray tasks on a cluster.
BACKENDS = ("local", "ray")

#: What a study runs after training: ``f(agent, dataset)`` -> fields added to the record.
AfterFit = Callable[[Any, Any], Mapping[str, Any]]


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
    cell: Cell,
    targets: tuple[EvalTarget, ...],
    scale_name: str | Scale,
    data_root: str | None,
    after_fit: AfterFit | None = None,
) -> list[dict[str, Any]]:
    """Train ``cell`` once and evaluate it on every target; one record per target.

    ``scale_name``: a key of ``SCALES`` or a :class:`Scale`. ``after_fit(agent, dataset)``:
    fields added to every record (a study's diagnosis of the trained agent)."""
    import jax

    import laeo_data
    from laeo_algo.api import fit
    from laeo_algo.evaluate import evaluate, make_env
    from laeo_algo.registry import config_to_dict, get_config

    scale = SCALES[scale_name] if isinstance(scale_name, str) else scale_name
    dataset = laeo_data.load(_dataset_path(scale.dataset_ref(cell.dataset), data_root), quiet=True)
    # The cell's example count (None: the whole pool) overrides the preset's default; the
    # cell's overrides (variant, settings) override the scale's compute dtype.
    dtype = {"compute_dtype": scale.compute_dtype} if scale.compute_dtype else {}
    cfg = get_config(
        scale.preset,
        method=cell.method,
        num_success_examples=cell.num_success_examples,
        **{**dtype, **cell.overrides},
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
    extra = dict(after_fit(agent, dataset)) if after_fit is not None else {}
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
                # The trained config: "auto" resolved to the dtype the run computed in.
                "config": config_to_dict(agent.config),
                "device": jax.devices()[0].platform,
                **({"curve": curve} if on_curve else {}),
                **extra,
            }
        )
    return records


def run_fit_checked(
    cell: Cell,
    targets: tuple[EvalTarget, ...],
    scale_name: str | Scale,
    data_root: str | None,
    expected: Mapping[str, str],
) -> list[dict[str, Any]]:
    """:func:`run_fit` after checking the run's datasets against the driver's builds
    (``expected``: dataset ref -> content sha256; a missing one is built here first:
    :func:`~laeo_algo.experiments.ray_backend.check_datasets`). The Ray backend's task."""
    from laeo_algo.experiments.ray_backend import check_datasets

    check_datasets(expected, data_root)
    return run_fit(cell, targets, scale_name, data_root)


def run_cell(
    dataset: str,
    method: str = "laeo",
    *,
    seed: int = 0,
    scale: str | Scale = "cpu",
    steps: int | None = None,
    points: int | None = None,
    episodes: int | None = None,
    settings: Mapping[str, Any] | None = None,
    variant: str = "",
    num_success_examples: int | None = None,
    curve_diagnostics: bool = False,
    after_fit: AfterFit | None = None,
    data_root: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Run one cell as ``laeo reproduce --scale SCALE`` does, with changes; returns its record.

    Trains ``method`` (or its named ``variant``) on the recipe ``dataset`` (the scale's pinned
    version unless the name pins one, ``name-vN``; built on first use in ``data_root``) with
    the scale's preset and compute dtype, config fields changed by ``settings``, for ``steps``
    gradient steps (default: the scale's), evaluated on the dataset's env at ``points`` evenly
    spaced steps (default: the scale's curve points; 1: the end only) and at the end, on
    ``episodes`` episodes each (default: the scale's protocol). ``curve_diagnostics``: the
    critic diagnostics at every curve point (LAEO); ``after_fit(agent, dataset)``: fields added
    to the record.

    The record is the runner's (the same fields as the records in ``OUT/SCALE/*.json``) plus
    ``settings`` (:func:`~laeo_algo.experiments.specs.settings_label`) and ``seconds``
    (training and evaluation); keep it in a :class:`~laeo_algo.experiments.records.RecordStore`
    keyed by the dataset's content sha256 and the settings to resume a study.
    """
    sc = SCALES[scale] if isinstance(scale, str) else scale
    changes: dict[str, Any] = {}
    if steps is not None:
        changes |= {"state_steps": steps, "image_steps": steps}
    if points is not None:
        changes["curve_points"] = points
    if episodes is not None:
        changes["eval_episodes"] = episodes
    for name, value in changes.items():
        if value < 1:
            raise ValueError(f"run_cell: {name} must be at least 1, got {value}")
    sc = dataclasses.replace(sc, **changes)
    fields = dict(settings or {})
    cell = Cell(
        experiment="cell",
        group=dataset,
        dataset=dataset,
        method=method,
        seed=seed,
        num_success_examples=num_success_examples,
        variant=variant,
        diagnose=curve_diagnostics,
        settings=tuple(sorted(fields.items())),
    )
    root = None if data_root is None else str(data_root)
    started = time.perf_counter()
    (record,) = run_fit(cell, (EvalTarget("default"),), sc, root, after_fit)
    return {
        **record,
        "settings": settings_label(fields),
        "seconds": round(time.perf_counter() - started, 1),
    }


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


def run_experiments(
    names: list[str] | None = None,
    scale: str = "cpu",
    out: str | os.PathLike[str] | None = None,
    *,
    jobs: int | None = None,
    force: bool = False,
    data_root: str | os.PathLike[str] | None = None,
    progress: bool = True,
    groups: list[str] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> dict[str, Path]:
    """Run (or resume) experiments at a scale; returns the JSON path of each experiment.

    ``out``: the results folder (default ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``; the
    project's own tables are ``docs/results`` of the checkout, ``laeo reproduce
    --project-results``). ``backend="local"``: ``jobs`` (default 1) > 1 trains that many cells
    at once in worker processes, at most one per core, each pinned to its core with one XLA
    thread (:func:`laeo_algo.parallel.run_parallel`). ``backend="ray"``: every training run is
    a Ray task (:mod:`laeo_algo.experiments.ray_backend`) with the scale's ``ray_num_cpus`` /
    ``ray_num_gpus``, on the cluster at ``address`` (``"auto"``, ``"ray://head:10001"``;
    ``None``: a local Ray instance); ``jobs`` then caps the tasks in flight (default: no cap).
    Either way the records are written here, by this process, as each run finishes.
    ``force`` reruns cells that already have results. ``data_root`` is where datasets are
    built/found (default ``$LAEO_DATA_DIR``). ``groups`` runs only those rows (table row
    labels such as ``"FetchPush"``), to split a long reproduction into chunks; the files keep
    every row's records.
    """
    if scale not in SCALES:
        raise KeyError(f"unknown scale {scale!r}; known: {list(SCALES)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ValueError(f"address {address!r} is for backend='ray' (got backend={backend!r})")
    if backend == "ray":
        from laeo_data.ray_backend import _require_ray

        _require_ray()  # before any build: Ray missing is one clear error
    names = list(EXPERIMENTS) if not names else list(names)
    from laeo_data.paths import results_dir

    sc = SCALES[scale]
    out = Path(out) if out is not None else results_dir()
    root = None if data_root is None else str(data_root)
    cells_of = {n: EXPERIMENTS[n].cells(sc) if n in EXPERIMENTS else None for n in names}
    unknown = [n for n, c in cells_of.items() if c is None]
    if unknown:
        raise KeyError(f"unknown experiment(s) {unknown}; known: {list(EXPERIMENTS)}")
    todo = select_groups(cells_of, groups)
    # Records on disk stay in the files until a rerun replaces them, also with ``force``, so an
    # interrupted forced rerun loses nothing.
    known = load_records(out, scale)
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
        left = list(cell.evals) if force else missing(cell, sc, known, built[cell.dataset])
        if not left:
            continue
        targets = units.setdefault(cell.fit_key(sc), (cell, []))[1]
        targets.extend(t for t in left if t not in targets)
    env_info = _environment()

    def save() -> dict[str, Path]:
        paths = {}
        for n, cells in cells_of.items():
            data = payload(n, sc, cells or [], known)
            data["environment"] = env_info
            paths[n] = results_path(out, scale, n)
            write_json(paths[n], data)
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
    if backend == "ray":
        from laeo_algo.experiments.ray_backend import imap_ray

        # Each task checks its datasets against the builds made above before it trains.
        def expected(cell: Cell, targets: tuple[EvalTarget, ...]) -> dict[str, str]:
            used = [cell.dataset, *(t.example_dataset for t in targets if t.example_dataset)]
            return {sc.dataset_ref(n): built[n] for n in used}

        done = imap_ray(
            run_fit_checked,
            [(*w, expected(w[0], w[1])) for w in work],
            num_cpus=sc.ray_num_cpus,
            num_gpus=sc.ray_num_gpus,
            address=address,
            max_in_flight=jobs,
        )
    else:
        # jobs > 1: one spawned worker per core (never more), pinned, one XLA thread each.
        # Ctrl-C / SIGTERM terminate the workers (laeo_algo.parallel).
        done = imap_parallel(run_fit, work, 1 if jobs is None else jobs)
    # Records are saved as each run finishes, whichever backend trains it.
    for i, (k, records) in enumerate(done, 1):
        finished(i, work[k][0], records)
    return paths if not units else save()


__all__ = [
    "BACKENDS",
    "POLICY_BUILDERS",
    "RandomPolicy",
    "learning_curve",
    "run_cell",
    "run_experiments",
    "run_fit",
    "run_fit_checked",
]
