"""Statistics over training seeds: one type and one single-seed convention for the project.

:class:`SeedStats` is what evaluation (:func:`laeo_algo.api.fit` over seeds, the quickstart),
the experiment reports, the reference scores and the benchmarks report: the mean over seeds,
the standard error of that mean, and every per-seed value.

The single-seed convention, written down once: **one seed has no standard error**. ``stderr``
is ``nan`` in memory (so every "differs by more than 2 s.e." test is false, never a spurious
verdict), ``None`` in JSON (:meth:`SeedStats.to_json`) and ``—`` in tables
(:meth:`SeedStats.format`). Two or more seeds: the sample standard deviation (``ddof=1``)
divided by ``sqrt(n)``.

For comparisons of a few seeds over several tasks, :func:`iqm` and
:func:`stratified_bootstrap_ci` give the interquartile mean and its stratified-bootstrap
confidence interval (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice";
the ``rliable`` package's aggregates, which are not a dependency here: ``rliable`` pulls in
``arch``, ``pandas`` and ``seaborn``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


def standard_error(values: Iterable[float]) -> float:
    """Standard error of the mean over seeds: ``std(ddof=1) / sqrt(n)``; ``nan`` for one seed."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        raise ValueError("need at least one value to take a standard error")
    return float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else float("nan")


@dataclass(frozen=True)
class SeedStats:
    """A metric over training seeds: mean, standard error of the mean, and every value.

    ``stderr`` is ``nan`` for a single seed (module docstring: the single-seed convention).
    """

    mean: float
    stderr: float
    values: tuple[float, ...]
    seeds: tuple[int, ...]

    @classmethod
    def of(cls, values: Iterable[float], seeds: Iterable[int] | None = None) -> SeedStats:
        """Statistics of one value per training seed (``seeds`` default to 0, 1, ...)."""
        v = np.asarray(list(values), dtype=np.float64)
        if v.ndim != 1 or v.size == 0:
            raise ValueError("need one value per training seed (a non-empty 1-D sequence)")
        s = tuple(range(v.size)) if seeds is None else tuple(int(x) for x in seeds)
        if len(s) != v.size:
            raise ValueError(f"{v.size} values but {len(s)} seeds: give one seed per value")
        return cls(float(v.mean()), standard_error(v), tuple(float(x) for x in v), s)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SeedStats:
        """Inverse of :meth:`to_json`."""
        se = d.get("stderr")
        return cls(
            float(d["mean"]),
            float("nan") if se is None else float(se),
            tuple(float(x) for x in d["values"]),
            tuple(int(x) for x in d["seeds"]),
        )

    @property
    def n(self) -> int:
        """How many seeds."""
        return len(self.values)

    def stderr_or_none(self, digits: int | None = None) -> float | None:
        """The standard error for JSON: ``None`` for one seed, rounded to ``digits`` if given."""
        if math.isnan(self.stderr):
            return None
        return self.stderr if digits is None else round(self.stderr, digits)

    def to_json(self, digits: int | None = None) -> dict[str, Any]:
        """``{"mean", "stderr" (None for one seed), "values", "seeds", "n"}``."""
        rnd = (lambda x: x) if digits is None else (lambda x: round(x, digits))
        return {
            "mean": rnd(self.mean),
            "stderr": self.stderr_or_none(digits),
            "values": [rnd(x) for x in self.values],
            "seeds": list(self.seeds),
            "n": self.n,
        }

    def format(self, scale: float = 100.0, digits: int = 1, unit: str = "%") -> str:
        """``"52.7 ± 3.7%"``; ``"54.0 ± —%"`` for one seed (no standard error)."""
        se = "—" if math.isnan(self.stderr) else f"{scale * self.stderr:.{digits}f}"
        return f"{scale * self.mean:.{digits}f} ± {se}{unit}"

    def differs_from(self, other: SeedStats, k: float = 2.0) -> bool:
        """Whether the means differ by more than ``k`` standard errors of the difference
        (``sqrt(se_a² + se_b²)``); ``False`` whenever either side has a single seed."""
        return abs(self.mean - other.mean) > k * math.hypot(self.stderr, other.stderr)

    def __str__(self) -> str:
        return self.format()


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of the values (rliable's definition, a
    25%-trimmed mean; scores of all runs of all tasks pooled)."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if v.size == 0:
        raise ValueError("need at least one value for an interquartile mean")
    lo = int(np.floor(0.25 * v.size))
    hi = v.size - lo
    return float(v[lo:hi].mean())


def stratified_bootstrap_ci(
    scores: Mapping[str, Sequence[float]],
    statistic: Callable[[np.ndarray], float] = iqm,
    rng: np.random.Generator | None = None,
    reps: int = 2000,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """(point estimate, low, high): ``statistic`` of the pooled per-seed scores of every task
    (``scores[task]`` = one score per seed), with a percentile confidence interval from
    ``reps`` stratified bootstrap resamples (seeds resampled with replacement within each
    task, as rliable does). ``rng`` defaults to ``numpy.random.default_rng(0)``."""
    if not scores:
        raise ValueError("need scores of at least one task")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(0) if rng is None else rng
    tasks = [np.asarray(v, dtype=np.float64).ravel() for v in scores.values()]
    if any(t.size == 0 for t in tasks):
        raise ValueError("every task needs at least one score")
    point = statistic(np.concatenate(tasks))
    stats = np.empty(reps)
    for r in range(reps):
        stats[r] = statistic(np.concatenate([t[rng.integers(0, t.size, t.size)] for t in tasks]))
    alpha = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [alpha, 1.0 - alpha])
    return point, float(low), float(high)
