"""``laeo quickstart``: the main job end to end on a small built-in default.

Builds (once) a small FetchPush dataset from its recipe, then fits LAEO and, for comparison,
behavioural cloning with the same budget over several training seeds, one training process per
CPU core (:mod:`laeo_algo.parallel`), evaluates every run with the standard protocol
(:func:`laeo_algo.evaluate`: pre-solved resets skipped, reset seeds from 10,000) and prints each
method's mean success rate ± its standard error across training seeds, with the per-seed values.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from laeo_algo.evaluate import EVAL_SEED
from laeo_algo.stats import SeedStats

DEFAULT_DATASET = "fetch_push_medium_small"
METHODS = ("laeo", "bc")


@dataclass(frozen=True)
class QuickstartResult:
    """Per-seed success rates of LAEO and BC, with the protocol they were measured on."""

    dataset: str
    steps: int
    episodes: int
    seeds: tuple[int, ...]
    success: dict[str, SeedStats]  # method -> success rate over training seeds
    skipped: dict[str, tuple[int, ...]]  # method -> pre-solved resets skipped, per seed
    jobs: int
    seconds: float

    @property
    def laeo_success(self) -> float:
        return self.success["laeo"].mean

    @property
    def bc_success(self) -> float:
        return self.success["bc"].mean


def fit_and_evaluate(
    dataset: str, method: str, seed: int, steps: int, episodes: int, normalize_obs: bool = True
) -> dict[str, Any]:
    """One run: fit ``method`` (``small`` preset) on ``dataset`` (a name or path) and evaluate it
    with the standard protocol; returns the run's JSON-able record.

    Top-level so that worker processes can run it; the dataset is already built by the parent.
    """
    import laeo_data
    from laeo_algo.api import fit
    from laeo_algo.evaluate import evaluate
    from laeo_algo.registry import get_config

    started = time.time()
    data = laeo_data.load(dataset, quiet=True)
    cfg = get_config("small", method=method, normalize_obs=normalize_obs)
    agent = fit(data, cfg, method=method, steps=steps, seed=seed, progress=False, eval_every=0)
    env = data.recover_env()
    try:
        res = evaluate(agent, env, episodes, seed=EVAL_SEED)
    finally:
        env.close()
    last = agent.log.metrics[-1] if agent.log.metrics else {}
    return {
        "dataset": dataset,
        "dataset_sha256": data.metadata.get("content_sha256"),
        "method": method,
        "normalize_obs": normalize_obs,
        "seed": seed,
        "steps": steps,
        "episodes": episodes,
        "success_rate": res.success_rate,
        "skipped_seeds": [int(s) for s in res.skipped_seeds],
        "reset_options": res.reset_options,
        "critic_acc": last.get("critic_acc"),
        "compute_dtype": agent.config.compute_dtype,  # as resolved ("auto" -> concrete)
        "seconds": round(time.time() - started, 1),
    }


def run(
    dataset: str = DEFAULT_DATASET,
    *,
    steps: int = 5_000,
    episodes: int = 50,
    seeds: int = 3,
    jobs: int | None = None,
    progress: bool = True,
) -> QuickstartResult:
    """Build ``dataset`` if needed; fit and evaluate LAEO and BC for training seeds
    ``0..seeds-1`` with ``jobs`` worker processes (default: one per available core)."""
    import laeo_data
    from laeo_algo.parallel import available_cores, effective_jobs, imap_parallel

    if seeds < 1 or steps < 1 or episodes < 1:
        raise ValueError("seeds, steps and episodes must be >= 1")
    started = time.time()
    data = laeo_data.load(dataset, quiet=not progress)
    print(data.summary(), flush=True)
    # LAEO runs take longer: queue them first so the cores stay busy to the end.
    tasks = [(dataset, m, s, steps, episodes) for m in METHODS for s in range(seeds)]
    n_jobs = effective_jobs(len(available_cores()) if jobs is None else jobs, len(tasks))
    print(
        f"\nfitting {' and '.join(m.upper() for m in METHODS)} (small preset, {steps} steps) for "
        f"training seeds 0..{seeds - 1}: {len(tasks)} runs, {n_jobs} at a time "
        "(one process per core)",
        flush=True,
    )
    runs: dict[tuple[str, int], dict[str, Any]] = {}
    for done, (_, out) in enumerate(imap_parallel(fit_and_evaluate, tasks, n_jobs), 1):
        runs[(out["method"], out["seed"])] = out
        print(
            f"  [{done}/{len(tasks)}] {out['method'].upper():4s} seed {out['seed']}: "
            f"{out['success_rate']:.1%} over {episodes} episodes "
            f"({len(out['skipped_seeds'])} pre-solved resets skipped), {out['seconds']:.0f} s",
            flush=True,
        )
    order = range(seeds)
    return QuickstartResult(
        dataset=dataset,
        steps=steps,
        episodes=episodes,
        seeds=tuple(order),
        success={
            m: SeedStats.of([runs[(m, s)]["success_rate"] for s in order], order) for m in METHODS
        },
        skipped={m: tuple(len(runs[(m, s)]["skipped_seeds"]) for s in order) for m in METHODS},
        jobs=n_jobs,
        seconds=time.time() - started,
    )


def report(result: QuickstartResult) -> str:
    """The lines the quickstart prints at the end."""
    n = len(result.seeds)
    seeds = f"{n} training seed{'s' if n != 1 else ''}"
    lines = [
        f"\n{result.dataset}: any-step success over {result.episodes} evaluation episodes per run "
        f"(reset seeds from {EVAL_SEED}, pre-solved resets skipped), {result.steps} gradient "
        f"steps per run, {seeds}",
    ]
    for method in METHODS:
        s = result.success[method]
        per_seed = ", ".join(f"{v:.0%}" for v in s.values)
        lines.append(
            f"  {method.upper():4s} success rate: {s.format()} "
            f"(mean ± s.e. over {n} seed{'s' if n != 1 else ''}; per seed {per_seed})"
        )
    plural = "process" if result.jobs == 1 else "processes"
    lines.append(f"  total time {result.seconds / 60:.1f} min with {result.jobs} {plural}")
    return "\n".join(lines)
