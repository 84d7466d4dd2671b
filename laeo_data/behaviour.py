"""The v2 behaviour model: rollouts of emulated checkpoints of a partially trained agent.

The paper's data came from rolling out many checkpoints of an online agent during its training.
Their mistakes are systematic: an early checkpoint misses the same way every time. Zero-mean
noise around a scripted expert (the v1 model, :class:`laeo_data.collect.NoiseSchedule`) leaves
the average action equal to the expert's, so behavioural cloning recovers the expert. Here each
episode is a rollout of one of a fixed set of *checkpoints*; a checkpoint transforms the
scripted expert's motion command with errors that are the same in every one of its episodes:

* ``bias``: a constant offset of the motion command (the arm drifts one way);
* ``gain``: the expert's motion command scaled (< 1 sluggish, > 1 overshooting);
* ``detour`` for ``detour_steps``: a wrong intermediate target (an offset for the first steps);
* ``stop_step``: the checkpoint stops moving after this many steps (stops early).

The directions of the offsets are drawn once, from ``checkpoint_seed``: the bias directions of
the checkpoints share a common component (``direction_persistence``: one training run tends to
err the same way as it improves), the detour directions are independent. ``error_scale``
multiplies every offset and raises every gain to its power (``gain ** error_scale`` stays
positive); it is the only quantity calibrated to a tier's band.
On top, each episode draws zero-mean noise levels as v1 does (``gaussian_std``,
``random_action_prob``, ``noise_correlation``), from the episode's own stream.

The model is declared as a recipe's ``behaviour`` (see ``datasets/README.md``, "Behaviour
model v2"); every episode records its checkpoint and parameters in ``policy_params``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

#: Per-episode noise parameters shared with v1 (first in ``policy_params``, in this order).
NOISE_PARAMS = ("gaussian_std", "random_action_prob", "noise_correlation")


@dataclass(frozen=True)
class Checkpoint:
    """One emulated checkpoint: its share of the episodes and its systematic errors."""

    share: float
    bias: float = 0.0
    gain: float = 1.0
    detour: float = 0.0
    detour_steps: int = 0
    stop_step: int | None = None

    @classmethod
    def from_dict(cls, spec: dict[str, Any], where: str) -> Checkpoint:
        unknown = set(spec) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(
                f"{where}: unknown checkpoint keys {sorted(unknown)}; known: "
                f"{sorted(cls.__dataclass_fields__)}"
            )
        c = cls(**spec)
        numbers = (c.share, c.bias, c.gain, c.detour)
        if not all(math.isfinite(float(x)) for x in numbers):
            raise ValueError(f"{where}: checkpoint values must be finite, got {spec}")
        if c.share <= 0 or c.bias < 0 or c.gain <= 0 or c.detour < 0 or c.detour_steps < 0:
            raise ValueError(
                f"{where}: a checkpoint needs share > 0, gain > 0, bias/detour/detour_steps >= 0"
            )
        if c.stop_step is not None and c.stop_step < 1:
            raise ValueError(f"{where}: stop_step must be >= 1 (or null: never stops)")
        return c


def parse_noise_ranges(spec: dict[str, Any], where: str) -> dict[str, tuple[float, float]]:
    """The per-episode noise ranges (:data:`NOISE_PARAMS`) of a behaviour section, validated;
    ``where`` starts each error message (``"behaviour"``, ``"policy behaviour"``)."""
    ranges = {}
    for key in NOISE_PARAMS:
        lo, hi = (float(v) for v in spec.get(key, (0.0, 0.0)))
        if not 0.0 <= lo <= hi:
            raise ValueError(f"{where} {key}={[lo, hi]} must satisfy 0 <= low <= high")
        ranges[key] = (lo, hi)
    if ranges["noise_correlation"][1] >= 1.0:
        raise ValueError(f"{where} noise_correlation must stay below 1")
    return ranges


class CheckpointMixture:
    """What the checkpoint behaviour models share (v2 emulated, v3 saved actors): each
    episode picks one of ``checkpoints`` by its ``share`` and draws its noise levels uniformly
    from the ranges ``gaussian_std``, ``random_action_prob``, ``noise_correlation``."""

    checkpoints: tuple[Any, ...]
    gaussian_std: tuple[float, float]
    random_action_prob: tuple[float, float]
    noise_correlation: tuple[float, float]

    def shares(self) -> np.ndarray:
        """Each checkpoint's probability of being an episode's."""
        return self._shares.copy()

    @cached_property
    def _shares(self) -> np.ndarray:
        weights = np.array([c.share for c in self.checkpoints], dtype=np.float64)
        return weights / weights.sum()

    def continuous_ranges(self) -> dict[int, tuple[float, float]]:
        """``policy_params`` column -> (low, high) of every per-episode noise range."""
        ranges = (self.gaussian_std, self.random_action_prob, self.noise_correlation)
        return {i: r for i, r in enumerate(ranges) if r[1] > r[0]}

    def draw_checkpoint_and_noise(self, rng: np.random.Generator) -> tuple[int, np.ndarray]:
        """One episode's checkpoint index, then its noise levels (in this order from ``rng``)."""
        which = int(np.searchsorted(np.cumsum(self._shares), rng.random(), side="right"))
        which = min(which, len(self.checkpoints) - 1)
        ranges = (self.gaussian_std, self.random_action_prob, self.noise_correlation)
        return which, np.array([rng.uniform(lo, hi) for lo, hi in ranges], dtype=np.float64)


@dataclass(frozen=True)
class BehaviourModel(CheckpointMixture):
    """Emulated checkpoints around a scripted expert (recipes v2); see the module docstring."""

    checkpoints: tuple[Checkpoint, ...]
    motion_dims: tuple[int, ...]
    checkpoint_seed: int
    direction_persistence: float = 0.0
    error_scale: float = 1.0
    gaussian_std: tuple[float, float] = (0.0, 0.0)
    random_action_prob: tuple[float, float] = (0.0, 0.0)
    noise_correlation: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_dict(cls, spec: dict[str, Any]) -> BehaviourModel:
        """Validate a recipe's ``behaviour`` section."""
        known = set(cls.__dataclass_fields__)
        unknown = set(spec) - known
        if unknown:
            raise ValueError(f"unknown behaviour keys {sorted(unknown)}; known: {sorted(known)}")
        for key in ("checkpoints", "motion_dims", "checkpoint_seed"):
            if key not in spec:
                raise ValueError(f"behaviour needs {key!r}")
        checkpoints = tuple(
            Checkpoint.from_dict(c, f"behaviour.checkpoints[{i}]")
            for i, c in enumerate(spec["checkpoints"])
        )
        if not 1 <= len(checkpoints) <= 16:
            raise ValueError("behaviour needs 1 to 16 checkpoints")
        dims = tuple(int(d) for d in spec["motion_dims"])
        if not dims or len(set(dims)) != len(dims) or min(dims) < 0:
            raise ValueError(f"behaviour motion_dims must be distinct action indices, got {dims}")
        ranges = parse_noise_ranges(spec, "behaviour")
        persistence = float(spec.get("direction_persistence", 0.0))
        scale = float(spec.get("error_scale", 1.0))
        if not 0.0 <= persistence <= 1.0 or not scale >= 0.0:
            raise ValueError("behaviour needs 0 <= direction_persistence <= 1, error_scale >= 0")
        return cls(
            checkpoints=checkpoints,
            motion_dims=dims,
            checkpoint_seed=int(spec["checkpoint_seed"]),
            direction_persistence=persistence,
            error_scale=scale,
            **ranges,
        )

    # ----------------------------------------------------------------------------------------
    # Fixed per-checkpoint quantities (drawn once from checkpoint_seed).

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the ``policy_params`` columns an episode records."""
        dims = [f"{d}" for d in self.motion_dims]
        return (
            *NOISE_PARAMS,
            "checkpoint",
            "gain",
            "stop_step",
            "detour_steps",
            *(f"bias_{d}" for d in dims),
            *(f"detour_{d}" for d in dims),
        )

    def directions(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit bias and detour directions, one row per checkpoint (motion dims only)."""
        rng = np.random.default_rng(np.random.SeedSequence([self.checkpoint_seed, 0xB1A5]))
        k, d = len(self.checkpoints), len(self.motion_dims)

        def unit(x: np.ndarray) -> np.ndarray:
            return x / np.linalg.norm(x, axis=-1, keepdims=True)

        common = unit(rng.standard_normal(d))
        own = unit(rng.standard_normal((k, d)))
        rho = self.direction_persistence
        bias = unit(rho * common + math.sqrt(1.0 - rho**2) * own)
        detour = unit(rng.standard_normal((k, d)))
        return bias, detour

    def checkpoint_params(self) -> np.ndarray:
        """(K, P - 3) the fixed columns of each checkpoint's ``policy_params``."""
        return self._checkpoint_params.copy()

    @cached_property
    def _checkpoint_params(self) -> np.ndarray:
        bias_dir, detour_dir = self.directions()
        rows = []
        for i, c in enumerate(self.checkpoints):
            gain = c.gain**self.error_scale  # stays positive, whatever the scale
            stop = -1.0 if c.stop_step is None else float(c.stop_step)
            rows.append(
                [
                    float(i),
                    gain,
                    stop,
                    float(c.detour_steps),
                    *(self.error_scale * c.bias * bias_dir[i]),
                    *(self.error_scale * c.detour * detour_dir[i]),
                ]
            )
        return np.asarray(rows, dtype=np.float64)

    # ----------------------------------------------------------------------------------------
    # Per-episode draws (the collection API shared with NoiseSchedule).

    def episode(
        self, rng: np.random.Generator, action_dim: int
    ) -> tuple[np.ndarray, np.ndarray, Callable[[np.ndarray, int], np.ndarray]]:
        """One episode's ``policy_params``, constant offset (none: it is in the transform) and
        the transform of the expert's action at step ``t``."""
        if max(self.motion_dims) >= action_dim:
            raise ValueError(
                f"behaviour motion_dims {self.motion_dims} exceed the env's {action_dim} actions"
            )
        params = self.draw(rng)
        return params, np.zeros(action_dim), _checkpoint_transform(self.motion_dims, params[3:])

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's ``policy_params`` (:attr:`param_names`): its noise levels, then its
        checkpoint's fixed parameters."""
        which, noise = self.draw_checkpoint_and_noise(rng)
        return np.concatenate([noise, self._checkpoint_params[which]])


def _checkpoint_transform(
    motion_dims: Sequence[int], fixed: np.ndarray
) -> Callable[[np.ndarray, int], np.ndarray]:
    dims = np.asarray(motion_dims)
    n = len(dims)
    gain, stop, detour_steps = float(fixed[1]), int(fixed[2]), int(fixed[3])
    bias = fixed[4 : 4 + n]
    detour = fixed[4 + n : 4 + 2 * n]

    def transform(action: np.ndarray, t: int) -> np.ndarray:
        out = np.array(action, dtype=np.float64)
        if 0 <= stop <= t:
            out[dims] = 0.0  # stopped early: no more motion (the gripper command is kept)
            return out
        motion = gain * out[dims] + bias
        if t < detour_steps:
            motion = motion + detour
        out[dims] = motion
        return out

    return transform
