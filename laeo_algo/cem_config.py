"""CEM's hyper-parameters (:class:`CEMConfig`), apart from the JAX code in :mod:`laeo_algo.cem`
so that the experiment specs and the ``laeo`` command read them without importing JAX."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from laeo_algo.dtype_choice import ComputeDtypeSetting, check_setting

CEMScoring = Literal["folded", "apply"]


@dataclass(frozen=True)
class CEMConfig:
    """CEM hyper-parameters (defaults: the paper's)."""

    iterations: int = 10
    population: int = 10_000
    elites: int = 2_000
    init_var: float = 2.0  # initial covariance init_var * I
    min_var: float = 1e-6  # eigenvalue floor of the sampling covariance
    # How the population is scored (module doc): "folded" for contrastive critics, "apply" the
    # generic critic call (what CEM did before; kept to measure against).
    scoring: CEMScoring = "folded"
    # Input precision of the folded path's hidden GEMMs (f32 accumulation either way); "auto":
    # the faster here at (population, critic hidden) shapes, resolved by CEMPolicy
    # (laeo_algo.dtype_choice). The default stays bf16, what the recorded CEM results used.
    compute_dtype: ComputeDtypeSetting = "bfloat16"

    def __post_init__(self) -> None:
        if not 0 < self.elites <= self.population:
            raise ValueError("need 0 < elites <= population")
        if self.iterations < 1 or self.init_var <= 0 or self.min_var <= 0:
            raise ValueError("iterations, init_var and min_var must be positive")
        if self.scoring not in ("folded", "apply"):
            raise ValueError(f"scoring must be 'folded' or 'apply', got {self.scoring!r}")
        check_setting(self.compute_dtype)


__all__ = ["CEMConfig", "CEMScoring"]
