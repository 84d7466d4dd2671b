"""One training loop for every agent: scanned jitted updates, progress bar, periodic evaluation,
atomic checkpoints and a guard against non-finite losses."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import numpy as np
from tqdm.auto import tqdm

from laeo_algo.agents.base import AgentBase, TrainState, run_steps
from laeo_algo.checkpoint import save_checkpoint
from laeo_algo.sampling import DeviceData


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN/inf; training stopped without overwriting the last good checkpoint."""


@dataclass
class TrainLog:
    """What the loop recorded: mean metrics per logged chunk and evaluation results."""

    metrics: list[dict[str, float]] = field(default_factory=list)
    evals: list[dict[str, Any]] = field(default_factory=list)
    steps_per_second: float = float("nan")


def _crossed(prev: int, now: int, every: int) -> bool:
    return every > 0 and now // every > prev // every


def train_loop(
    agent: AgentBase,
    state: TrainState,
    data: DeviceData,
    *,
    steps: int,
    steps_per_call: int,
    eval_fn: Callable[[TrainState], dict[str, Any]] | None = None,
    eval_every: int = 0,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    checkpoint_meta: Callable[[TrainState], dict[str, Any]] | None = None,
    log_every: int = 100,
    progress: bool = True,
    log: TrainLog | None = None,
    on_log: Callable[[dict[str, Any]], Any] | None = None,
) -> tuple[TrainState, TrainLog]:
    """Train from ``state.step`` to ``steps`` total gradient steps.

    Chunks of ``steps_per_call`` steps start at multiples of ``steps_per_call`` from zero, so a
    resumed run executes exactly the same programs as an uninterrupted one. Losses are checked
    after every chunk; on a NaN/inf a :class:`NonFiniteLossError` is raised before anything is
    saved, so the last checkpoint on disk is the last good state.

    ``on_log`` (e.g. :meth:`laeo_algo.metrics.MetricsStream.write`) gets one record per logged
    step: ``step``, the mean metrics since the last record and, at an evaluation, its results
    as ``eval_<key>``. A step is handed over once, after its evaluation and before its
    checkpoint.
    """
    log = log or TrainLog()
    step = int(state.step)
    meta_fn = checkpoint_meta or (lambda s: {})

    def save(s: TrainState) -> None:
        if checkpoint_path is not None:
            save_checkpoint(checkpoint_path, s, meta_fn(s))

    bar = tqdm(
        total=steps,
        initial=step,
        unit="step",
        disable=not progress,
        dynamic_ncols=True,
        smoothing=0.1,
    )
    t_start, step_start, pending = None, step, []
    try:
        while step < steps:
            n = min(steps_per_call - step % steps_per_call, steps - step)
            state, metrics = run_steps(agent, state, data, n)
            host = jax.device_get(metrics)
            for name, values in host.items():
                bad = ~np.isfinite(values)
                if bad.any() and "loss" in name:
                    first = step + int(np.argmax(bad)) + 1
                    where = (
                        f"the last good checkpoint is {checkpoint_path}"
                        if checkpoint_path
                        else "no checkpoint was written"
                    )
                    raise NonFiniteLossError(
                        f"{name} became {values[bad][0]} at step {first}; training stopped ({where})"
                    )
            if t_start is None:  # exclude compilation from the throughput figure
                t_start, step_start = time.perf_counter(), step + n
            prev, step = step, step + n
            pending.append({k: float(np.mean(v)) for k, v in host.items()})
            bar.update(n)
            record: dict[str, Any] = {}
            if _crossed(prev, step, log_every) or step == steps:
                mean = {k: float(np.mean([p[k] for p in pending])) for k in pending[0]}
                pending = []
                log.metrics.append({"step": step, **mean})
                record.update(mean)
                bar.set_postfix(
                    {
                        k: f"{mean[k]:.3g}"
                        for k in mean
                        if k in ("critic_loss", "actor_loss", "critic_acc", "q")
                    }
                )
            if eval_fn is not None and (
                _crossed(prev, step, eval_every) or (eval_every > 0 and step == steps)
            ):
                result = {"step": step, **eval_fn(state)}
                log.evals.append(result)
                record.update({f"eval_{k}": v for k, v in result.items() if k != "step"})
                bar.write(
                    f"step {step}: "
                    + ", ".join(f"{k}={v:.3g}" for k, v in result.items() if isinstance(v, float))
                )
            if record and on_log is not None:
                on_log({"step": step, **record})
            if _crossed(prev, step, checkpoint_every) or step == steps:
                save(state)
    finally:
        bar.close()
    if t_start is not None and step > step_start:
        log.steps_per_second = (step - step_start) / max(time.perf_counter() - t_start, 1e-9)
    return state, log
