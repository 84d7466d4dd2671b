"""Reproduce the paper's seven experiments: ``laeo reproduce EXPERIMENT|all --scale tiny|cpu|paper``;
run a study's cells: ``laeo investigate`` or :func:`run_cell` with a :class:`RecordStore`.

:mod:`~laeo_algo.experiments.specs` defines the experiments and scales,
:mod:`~laeo_algo.experiments.runner` runs them (resumably, JSON per experiment) and one cell
with changed settings (:func:`run_cell`), :mod:`~laeo_algo.experiments.records` keeps the
records (the runner's files and a study's :class:`RecordStore`; :func:`seed_stats` summarises
them), :mod:`~laeo_algo.experiments.plan` says what a run would do and how long it takes (from
the measured rates of :mod:`~laeo_algo.experiments.rates`), and
:mod:`~laeo_algo.experiments.report` renders the JSON into Markdown tables and PNG figures.
Results go to ``--out DIR`` (default ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``);
``--project-results`` regenerates the checkout's ``docs/results``.
The runner needs JAX and loads on first use of :func:`run_experiments` or :func:`run_cell`.
"""

from __future__ import annotations

from typing import Any

from laeo_algo.experiments.records import RecordStore, seed_stats
from laeo_algo.experiments.report import render, write_report
from laeo_algo.experiments.specs import EXPERIMENTS, SCALES, Cell, EvalTarget, Experiment, Scale


def __getattr__(name: str) -> Any:
    if name == "run_experiments":
        from laeo_algo.experiments.runner import run_experiments

        return run_experiments
    if name == "run_cell":
        from laeo_algo.experiments.runner import run_cell

        return run_cell
    if name == "plan":
        from laeo_algo.experiments.plan import plan

        return plan
    raise AttributeError(f"module 'laeo_algo.experiments' has no attribute {name!r}")


__all__ = [
    "EXPERIMENTS",
    "SCALES",
    "Cell",
    "EvalTarget",
    "Experiment",
    "RecordStore",
    "Scale",
    "plan",
    "render",
    "run_cell",
    "run_experiments",
    "seed_stats",
    "write_report",
]
