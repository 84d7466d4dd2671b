"""Observation standardisation: ``(obs - mean) / max(std, floor)`` with train-split statistics.

Fetch states mix positions around 1.3 m with velocities around 0.01 m/step; on raw inputs the
contrastive critic learns slowly (docs/algorithm.md, "Observation standardisation"). Every
method therefore standardises state observations by default (``normalize_obs=True`` in its
config): the statistics come from the train split, travel with the agent and its checkpoint,
and are applied wherever an observation enters a network. Training data and success examples
are standardised once, on the host, before they are uploaded; :class:`laeo_algo.Agent` and CEM
standardise the raw observations they are given. Image observations are never standardised
(the torsos divide by 255).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: Lower bound of the per-dimension std. Dimensions that barely move in the data (Fetch's
#: blocked fingers: std 0 to 7e-4) would otherwise be divided by ~0 and turn simulator jitter
#: into large inputs; 1e-2 leaves every velocity dimension of the Fetch data within 0.1x-1.1x
#: of unit scale.
STD_FLOOR = 1e-2


@dataclass(frozen=True, eq=False)
class ObsNormalizer:
    """Per-dimension mean and (floored) std of state observations, float32."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def from_observations(cls, observations: Any, floor: float = STD_FLOOR) -> ObsNormalizer:
        """Statistics of ``observations`` ``(N, d)``: every observation of the train split."""
        x = np.asarray(observations, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(
                f"need a non-empty (N, d) array of state observations, got shape {x.shape}"
            )
        if not np.all(np.isfinite(x)):
            raise ValueError("observations contain NaN/inf; cannot compute their statistics")
        mean = x.mean(axis=0)
        std = np.maximum(x.std(axis=0), floor)
        return cls(mean.astype(np.float32), std.astype(np.float32))

    def __call__(self, obs: Any) -> Any:
        """Standardise ``obs`` (numpy or JAX, any leading dims); float32 out.

        Computed as ``(obs - mean) * (1 / std)`` in both libraries: XLA turns a division by a
        constant into that product, so host-standardised training data and device-standardised
        inputs agree bit for bit.
        """
        inv = (np.float32(1.0) / self.std).astype(np.float32)
        if isinstance(obs, np.ndarray):
            return ((obs.astype(np.float32) - self.mean) * inv).astype(np.float32)
        return (obs - self.mean) * inv

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-able form (float32 values survive the round trip through JSON doubles)."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ObsNormalizer:
        return cls(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, ObsNormalizer)
            and np.array_equal(self.mean, other.mean)
            and np.array_equal(self.std, other.std)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable arrays inside: not hashable
