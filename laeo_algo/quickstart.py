"""``laeo quickstart``: the main job end to end on a small built-in default.

Builds (once) a small FetchPush dataset from its recipe, fits LAEO with the ``small`` preset,
evaluates it, and does the same for behavioural cloning with the same budget for comparison.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

DEFAULT_DATASET = "fetch_push_medium_small"


@dataclass(frozen=True)
class QuickstartResult:
    """Success rates of LAEO and BC, with the evaluation protocol used."""

    dataset: str
    steps: int
    episodes: int
    seed: int
    laeo_success: float
    laeo_stderr: float
    bc_success: float
    bc_stderr: float
    seconds: float


def run(
    dataset: str = DEFAULT_DATASET,
    *,
    steps: int = 5_000,
    episodes: int = 50,
    seed: int = 0,
    progress: bool = True,
) -> QuickstartResult:
    """Build ``dataset`` if needed, fit LAEO and BC for ``steps`` each, evaluate both."""
    import laeo_data
    from laeo_algo import evaluate, fit

    started = time.time()
    data = laeo_data.load(dataset, quiet=not progress)
    print(data.summary(), flush=True)
    env = data.recover_env()
    results = {}
    for method in ("laeo", "bc"):
        print(f"\nfitting {method.upper()} (small preset, {steps} steps, seed {seed})", flush=True)
        agent = fit(
            data, "small", method=method, steps=steps, seed=seed, progress=progress, eval_every=0
        )
        results[method] = evaluate(agent, env, episodes, seed=seed)
    env.close()
    return QuickstartResult(
        dataset=dataset,
        steps=steps,
        episodes=episodes,
        seed=seed,
        laeo_success=results["laeo"].success_rate,
        laeo_stderr=results["laeo"].stderr,
        bc_success=results["bc"].success_rate,
        bc_stderr=results["bc"].stderr,
        seconds=time.time() - started,
    )


def report(result: QuickstartResult) -> str:
    """The lines the quickstart prints at the end."""
    return (
        f"\n{result.dataset}: any-step success over {result.episodes} evaluation episodes "
        f"(reset seeds {result.seed}..{result.seed + result.episodes - 1}), "
        f"{result.steps} gradient steps each, training seed {result.seed}\n"
        f"  LAEO success rate: {result.laeo_success:.1%} ± {result.laeo_stderr:.1%} (s.e.)\n"
        f"  BC   success rate: {result.bc_success:.1%} ± {result.bc_stderr:.1%} (s.e.)\n"
        f"  total time {result.seconds / 60:.1f} min"
    )
