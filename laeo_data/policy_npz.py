"""Goal-conditioned actors saved as npz, run in pure numpy (no JAX, no ``laeo_algo``).

The online trainer (``laeo_algo.online``) saves its actor at every evaluation as one npz file.
This module reproduces that actor's deterministic (mode) action, ``tanh(mean)``, from the file,
so datasets can be rolled out from shipped checkpoints by ``laeo_data`` alone.

File layout (:data:`FORMAT`, version :data:`VERSION`):

* ``hidden_kernel_{i}`` ``(in, out)``, ``hidden_bias_{i}`` ``(out,)``: the actor MLP's hidden
  layers, ReLU after each; ``out_kernel`` ``(h, 2a)``, ``out_bias`` ``(2a,)``: the Gaussian
  head, whose first ``a`` outputs are the pre-tanh mean (float32 or float16);
* ``obs_mean``, ``obs_std`` ``(d,)`` float32: the input standardisation
  ``(x - mean) * (1 / std)`` (mean 0 and std 1 when the run used raw observations);
* ``goal`` ``(d,)`` float32: the task's fixed goal state, raw (goal mode ``per_reset``: the
  reference goal of the run's ``goal_seed``, which the actor does not act on);
* ``meta``: a JSON string (format, version, task, env steps, gradient steps, the evaluator's
  success rate at that point, ...; version 2 adds ``goal_mode``).

The network input is ``[standardised state, standardised goal]``. The goal mode says where the
goal comes from (:data:`GOAL_MODES`):

* ``fixed`` (version 1 files, which have no ``goal_mode`` key): one goal for every episode, the
  file's ``goal``; :meth:`NpzPolicy.act` uses it. Fixed-goal files are still written as version
  1, byte for byte as before, so every reader of version 1 reads them.
* ``per_reset`` (version 2, ``goal_mode: "per_reset"``): each episode has its own goal, the final
  state of the scripted expert run from the episode's reset seed and reset options
  (:func:`laeo_data.goals.expert_final_state`); ``act(obs, goal=...)`` must be given it. A
  version 1 reader refuses these files instead of acting on the wrong goal.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data.fileio import atomic_write

FORMAT = "laeo.policy_npz"
#: The newest layout this module writes and reads (1: fixed goals only; 2: ``goal_mode``).
VERSION = 2
#: Where an actor's goal comes from: one per task, or one per episode (see the module doc).
GOAL_MODES = ("fixed", "per_reset")


class PolicyFileError(ValueError):
    """An npz file that is not a readable policy of this format."""


@dataclass(frozen=True, eq=False)
class NpzPolicy:
    """A goal-conditioned tanh-Gaussian actor's mode policy, in numpy float32."""

    kernels: tuple[np.ndarray, ...]  # hidden layers, then the output layer
    biases: tuple[np.ndarray, ...]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    goal: np.ndarray  # fixed mode: the goal; per_reset: the run's reference goal, unused
    meta: dict[str, Any] = field(default_factory=dict)
    goal_mode: str = "fixed"  # one of GOAL_MODES

    @property
    def obs_dim(self) -> int:
        """Dimension of one state (half the network input)."""
        return int(self.goal.shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.kernels[-1].shape[1] // 2)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NpzPolicy:
        """Read a policy file; a missing or malformed file raises :class:`PolicyFileError`."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise PolicyFileError(f"{p}: no such policy file") from None
        except (OSError, ValueError) as e:
            raise PolicyFileError(f"{p}: not an npz policy file ({e})") from None
        try:
            meta = json.loads(str(arrays["meta"]))
        except (KeyError, json.JSONDecodeError):
            raise PolicyFileError(f"{p}: no policy metadata (not a {FORMAT} file)") from None
        if meta.get("format") != FORMAT or meta.get("version") not in (1, 2):
            raise PolicyFileError(
                f"{p}: format {meta.get('format')!r} version {meta.get('version')!r}; "
                f"this reads {FORMAT!r} versions 1 and 2"
            )
        mode = meta.get("goal_mode", "fixed") if meta["version"] == 2 else "fixed"
        if mode not in GOAL_MODES:
            raise PolicyFileError(f"{p}: goal_mode {mode!r}; known: {', '.join(GOAL_MODES)}")
        n = sum(1 for k in arrays if k.startswith("hidden_kernel_"))
        try:
            names = [(f"hidden_kernel_{i}", f"hidden_bias_{i}") for i in range(n)]
            names.append(("out_kernel", "out_bias"))
            kernels = tuple(np.asarray(arrays[k], np.float32) for k, _ in names)
            biases = tuple(np.asarray(arrays[b], np.float32) for _, b in names)
            policy = cls(
                kernels,
                biases,
                np.asarray(arrays["obs_mean"], np.float32),
                np.asarray(arrays["obs_std"], np.float32),
                np.asarray(arrays["goal"], np.float32),
                meta,
                mode,
            )
        except KeyError as e:
            raise PolicyFileError(f"{p}: policy file lacks the array {e.args[0]!r}") from None
        policy.check()
        return policy

    def check(self) -> None:
        """Raise :class:`PolicyFileError` if the layer shapes do not chain."""
        width = 2 * self.obs_dim
        for i, (k, b) in enumerate(zip(self.kernels, self.biases, strict=True)):
            if k.ndim != 2 or k.shape[0] != width or b.shape != (k.shape[1],):
                raise PolicyFileError(
                    f"layer {i}: kernel {k.shape} and bias {b.shape} do not take inputs of "
                    f"width {width}"
                )
            width = k.shape[1]
        if width % 2 or not (self.obs_mean.shape == self.goal.shape == self.obs_std.shape):
            raise PolicyFileError("output width must be even and mean/std/goal one state each")
        if self.goal_mode not in GOAL_MODES:
            raise PolicyFileError(f"goal_mode {self.goal_mode!r}; known: {', '.join(GOAL_MODES)}")

    @property
    def per_reset(self) -> bool:
        """Whether every episode needs its own goal (goal mode ``per_reset``)."""
        return self.goal_mode == "per_reset"

    def episode_goal(self, goal: np.ndarray | None) -> np.ndarray:
        """The goal to act on: ``goal`` if given, else the file's fixed goal; a ``per_reset``
        actor without one raises ``ValueError``."""
        if goal is not None:
            return np.asarray(goal, np.float32)
        if self.per_reset:
            raise ValueError(
                "this actor's goal is per reset: pass goal= (the episode's goal, "
                "laeo_data.goals.ExpertGoals(env)(reset_seed, reset_options))"
            )
        return self.goal

    def standardise(self, x: np.ndarray) -> np.ndarray:
        """``(x - mean) * (1 / std)`` in float32 (as ``laeo_algo.normalization``)."""
        inv = (np.float32(1.0) / self.obs_std).astype(np.float32)
        return ((np.asarray(x, np.float32) - self.obs_mean) * inv).astype(np.float32)

    def mean(self, obs: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
        """Pre-tanh mean ``(..., a)`` of ``obs`` ``(..., d)`` conditioned on ``goal`` (one
        state, or one per row; default the fixed :attr:`goal`, see :meth:`episode_goal`)."""
        s = self.standardise(obs)
        g = np.broadcast_to(self.standardise(self.episode_goal(goal)), s.shape)
        h = np.concatenate([s, g], axis=-1)
        last = len(self.kernels) - 1
        for i, (k, b) in enumerate(zip(self.kernels, self.biases, strict=True)):
            h = h @ k + b
            if i < last:
                h = np.maximum(h, 0.0)
        return h[..., : self.action_dim]

    def act(self, obs: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
        """The mode action ``tanh(mean)``, float32, for one state or a batch; ``goal``: the
        episode's goal (needed in goal mode ``per_reset``)."""
        return np.tanh(self.mean(obs, goal)).astype(np.float32)

    __call__ = act


def save_policy(
    path: str | os.PathLike[str],
    kernels: list[np.ndarray],
    biases: list[np.ndarray],
    *,
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    goal: np.ndarray,
    meta: dict[str, Any],
    dtype: str = "float32",
    goal_mode: str = "fixed",
) -> Path:
    """Write a policy file atomically (weights in ``dtype``: float32 or float16).

    ``goal_mode`` ``fixed`` writes version 1 (no ``goal_mode`` key, as before), ``per_reset``
    version 2 with ``goal_mode`` in the metadata (see the module docstring)."""
    if goal_mode not in GOAL_MODES:
        raise ValueError(f"goal_mode must be one of {', '.join(GOAL_MODES)}, got {goal_mode!r}")
    arrays: dict[str, np.ndarray] = {}
    for i, (k, b) in enumerate(zip(kernels[:-1], biases[:-1], strict=True)):
        arrays[f"hidden_kernel_{i}"] = np.asarray(k, dtype)
        arrays[f"hidden_bias_{i}"] = np.asarray(b, dtype)
    arrays["out_kernel"] = np.asarray(kernels[-1], dtype)
    arrays["out_bias"] = np.asarray(biases[-1], dtype)
    arrays["obs_mean"] = np.asarray(obs_mean, np.float32)
    arrays["obs_std"] = np.asarray(obs_std, np.float32)
    arrays["goal"] = np.asarray(goal, np.float32)
    if meta.get("goal_mode", goal_mode) != goal_mode:
        raise ValueError(
            f"meta goal_mode {meta['goal_mode']!r} differs from goal_mode={goal_mode!r}"
        )
    meta = {k: v for k, v in meta.items() if k != "goal_mode"}
    if goal_mode == "fixed":
        full = {"format": FORMAT, "version": 1, **meta}
    else:
        full = {"format": FORMAT, "version": VERSION, **meta, "goal_mode": goal_mode}
    arrays["meta"] = np.asarray(json.dumps(full, sort_keys=True))
    return atomic_write(path, lambda f: np.savez(f, **arrays))
