"""Reproduce the paper's seven experiments: ``laeo reproduce EXPERIMENT|all --scale tiny|cpu|paper``.

:mod:`~laeo_algo.experiments.specs` defines the experiments and scales,
:mod:`~laeo_algo.experiments.runner` runs them (resumably, JSON per experiment) and
:mod:`~laeo_algo.experiments.report` renders the JSON into Markdown tables and PNG figures.
The runner needs JAX and loads on first use of :func:`run_experiments`.
"""

from __future__ import annotations

from typing import Any

from laeo_algo.experiments.report import render, write_report
from laeo_algo.experiments.specs import EXPERIMENTS, SCALES, Cell, EvalTarget, Experiment, Scale


def __getattr__(name: str) -> Any:
    if name == "run_experiments":
        from laeo_algo.experiments.runner import run_experiments

        return run_experiments
    raise AttributeError(f"module 'laeo_algo.experiments' has no attribute {name!r}")


__all__ = [
    "EXPERIMENTS",
    "SCALES",
    "Cell",
    "EvalTarget",
    "Experiment",
    "Scale",
    "render",
    "run_experiments",
    "write_report",
]
