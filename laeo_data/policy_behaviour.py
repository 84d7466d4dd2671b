"""The v3 behaviour model: rollouts of saved checkpoints of a real online agent.

The paper's data were the evaluator episodes of an online goal-conditioned contrastive RL agent,
recorded over its training. A ``policy`` behaviour names such a run (a folder of npz actors, as
``laeo online`` writes them, or one shipped under ``datasets/agents/``) and the checkpoints to
roll out with their shares; each episode picks one checkpoint and runs its deterministic (mode)
action ``tanh(mean)`` (:mod:`laeo_data.policy_npz`) on the task's goal: the file's fixed goal,
or, for an actor of goal mode ``per_reset``, the episode's own goal (the scripted expert's final
state from the episode's reset, :mod:`laeo_data.goals`, the rule the trainer's actors and
evaluator use). Optional zero-mean noise
(``gaussian_std``, ``random_action_prob``, ``noise_correlation``, as in v1/v2) is added on top,
from the episode's own stream.

A recipe declares it as::

    "behaviour": {
      "kind": "policy",
      "run": "fetch_push/normal",            # datasets/agents/<task>/<run>, or a folder path
      "window": [20000, 60000],              # every checkpoint in [lo, hi] env steps, equal shares
      "checkpoints": [{"env_steps": 80000, "share": 2.0}],   # and/or explicit ones
      "gaussian_std": [0.0, 0.0]
    }

Every episode records ``policy_params``: its noise levels, the checkpoint's index and its env
steps. The forward pass runs in float64 and the action is rounded to float32, so builds on
machines whose BLAS sums in another order give the same actions (a float32 forward can differ
in the last bit, and one bit is enough to move a trajectory).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data import paths
from laeo_data.behaviour import NOISE_PARAMS, CheckpointMixture, parse_noise_ranges
from laeo_data.policy_npz import NpzPolicy, PolicyFileError

#: Actor files of a run: ``actors/env<steps, 9 digits>.npz`` (the online trainer's names).
_ACTOR_FILE = re.compile(r"^env(\d{9})\.npz$")
#: Where shipped runs live, relative to the recipe folder (``datasets/``).
AGENTS_DIR = "agents"


def agents_dir() -> Path:
    """The shipped agent runs: ``datasets/agents`` (or its packaged copy in a wheel)."""
    return paths.recipe_dir() / AGENTS_DIR


def resolve_run(run: str) -> Path:
    """A run folder: an existing path, else a shipped run ``<task>/<run>`` under
    :func:`agents_dir`."""
    path = Path(run).expanduser()
    if path.is_dir():
        return path
    shipped = agents_dir() / run
    if shipped.is_dir():
        return shipped
    known = sorted(
        str(p.parent.relative_to(agents_dir())) for p in agents_dir().glob("*/*/curve.json")
    )
    raise ValueError(
        f"policy behaviour run {run!r} is neither a folder nor a shipped run; shipped runs: "
        f"{', '.join(known) or 'none'} (under {agents_dir()})"
    )


def run_checkpoints(run_dir: Path) -> dict[int, Path]:
    """``env steps -> npz file`` of every actor a run folder holds (``actors/env*.npz``,
    or npz files directly in the folder)."""
    folder = run_dir / "actors" if (run_dir / "actors").is_dir() else run_dir
    out = {}
    for path in sorted(folder.glob("env*.npz")):
        m = _ACTOR_FILE.match(path.name)
        if m:
            out[int(m.group(1))] = path
    return out


@dataclass(frozen=True)
class PolicyCheckpoint:
    """One checkpoint of a policy behaviour: its actor file and its share of the episodes."""

    path: str
    share: float
    env_steps: int = -1  # -1: a file not named by the trainer (a user's own actor)


@dataclass(frozen=True)
class PolicyBehaviour(CheckpointMixture):
    """Rollouts of saved npz actors (recipes v3); see the module docstring."""

    checkpoints: tuple[PolicyCheckpoint, ...]
    run: str = ""
    gaussian_std: tuple[float, float] = (0.0, 0.0)
    random_action_prob: tuple[float, float] = (0.0, 0.0)
    noise_correlation: tuple[float, float] = (0.0, 0.0)
    # Options of every episode's env.reset: the online agent's evaluator reset FetchReach with
    # its start offset (the env's ``evaluation_reset_options``); without it, the mode policy of
    # one checkpoint would run one and the same FetchReach episode every time.
    reset_options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, spec: dict[str, Any]) -> PolicyBehaviour:
        """Validate a recipe's ``behaviour`` section of kind ``policy``."""
        known = {
            "kind",
            "run",
            "window",
            "checkpoints",
            "files",
            "reset_options",
            "$comment",
            *NOISE_PARAMS,
        }
        unknown = set(spec) - known
        if unknown:
            raise ValueError(
                f"unknown policy behaviour keys {sorted(unknown)}; known: {sorted(known)}"
            )
        checkpoints: list[PolicyCheckpoint] = []
        for path in spec.get("files", ()):  # a user's own actors (laeo-data collect --policy)
            file = Path(path).expanduser()
            if not file.is_file():
                raise ValueError(f"policy behaviour: no actor file {str(file)!r}")
            checkpoints.append(PolicyCheckpoint(str(file.resolve()), 1.0))
        run = str(spec.get("run", ""))
        if spec.get("window") is not None or spec.get("checkpoints"):
            if not run:
                raise ValueError("policy behaviour: 'window' and 'checkpoints' need a 'run'")
            checkpoints += _run_checkpoints(run, spec)
        elif run:
            raise ValueError(
                f"policy behaviour: run {run!r} needs a 'window' [lo, hi] of env steps or a "
                "list of 'checkpoints' ({'env_steps': N, 'share': w})"
            )
        if not checkpoints:
            raise ValueError("policy behaviour needs actor 'files' or a 'run' with a 'window'")
        if len(checkpoints) > 256:
            raise ValueError(f"policy behaviour: {len(checkpoints)} checkpoints, at most 256")
        ranges = parse_noise_ranges(spec, "policy behaviour")
        options = spec.get("reset_options", {})
        if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
            raise ValueError(f"policy behaviour reset_options must be a dict, got {options!r}")
        return cls(checkpoints=tuple(checkpoints), run=run, reset_options=dict(options), **ranges)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the ``policy_params`` columns an episode records."""
        return (*NOISE_PARAMS, "checkpoint", "checkpoint_env_steps")

    #: ``policy_params`` columns that name a mixture component (the checkpoint): the stream
    #: fingerprint rolls out one episode of each drawn in its scan (laeo_data.fingerprint).
    component_columns = (len(NOISE_PARAMS), len(NOISE_PARAMS) + 1)

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's ``policy_params``: its noise levels, its checkpoint and env steps."""
        which, noise = self.draw_checkpoint_and_noise(rng)
        return np.array([*noise, which, self.checkpoints[which].env_steps], dtype=np.float64)

    def episode(
        self, rng: np.random.Generator, action_dim: int
    ) -> tuple[np.ndarray, np.ndarray, None]:
        """One episode's ``policy_params``, constant offset (none) and action transform (none:
        the actor itself decides, :meth:`actor`)."""
        return self.draw(rng), np.zeros(action_dim), None

    def actor(self, params: np.ndarray, goal: np.ndarray | None = None) -> Any:
        """The mode policy ``obs -> action`` of the episode's checkpoint; ``goal``: the
        episode's goal (needed when :meth:`needs_goal`)."""
        policy = self._policy(int(params[len(NOISE_PARAMS)]))
        if goal is None and not policy.policy.per_reset:
            return policy.act_float64
        return partial(policy.act_float64, goal=policy.policy.episode_goal(goal))

    def needs_goal(self, params: np.ndarray) -> bool:
        """Whether the episode's checkpoint acts on a goal of its own reset (``per_reset``)."""
        return self._policy(int(params[len(NOISE_PARAMS)])).policy.per_reset

    @property
    def any_per_reset(self) -> bool:
        """Whether some checkpoint acts on per-reset goals."""
        return any(self._policy(i).policy.per_reset for i in range(len(self.checkpoints)))

    def _policy(self, index: int) -> _Float64Policy:
        cache = self.__dict__.setdefault("_loaded", {})  # per process: workers load lazily
        if index not in cache:
            cache[index] = _Float64Policy(NpzPolicy.load(self.checkpoints[index].path))
        return cache[index]

    def check_env(self, obs_dim: int, action_dim: int, goal_per_reset: bool = False) -> None:
        """Raise if a checkpoint's actor does not fit the env's observations and actions, or
        has a fixed goal where the env's goal varies per reset (``goal_per_reset``)."""
        for i in range(len(self.checkpoints)):
            p = self._policy(i).policy
            if (p.obs_dim, p.action_dim) != (obs_dim, action_dim):
                raise ValueError(
                    f"policy behaviour: {self.checkpoints[i].path} takes states of {p.obs_dim} "
                    f"and gives {p.action_dim} actions; the env has {obs_dim} and {action_dim}"
                )
            if goal_per_reset and not p.per_reset:
                raise ValueError(
                    f"policy behaviour: {self.checkpoints[i].path} acts on one fixed goal, but "
                    "the env's goal varies per reset; roll out an actor trained with "
                    "goal=per_reset"
                )

    def __getstate__(self) -> dict[str, Any]:  # ship to workers without loaded actors
        state = dict(self.__dict__)
        state.pop("_loaded", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


def _run_checkpoints(run: str, spec: dict[str, Any]) -> list[PolicyCheckpoint]:
    run_dir = resolve_run(run)
    available = run_checkpoints(run_dir)
    if not available:
        raise ValueError(f"policy behaviour run {run!r}: no actors/env*.npz in {run_dir}")
    chosen: dict[int, float] = {}
    window = spec.get("window")
    if window is not None:
        lo, hi = (int(v) for v in window)
        inside = [s for s in available if lo <= s <= hi]
        if not inside:
            raise ValueError(
                f"policy behaviour run {run!r}: no checkpoint in the window [{lo}, {hi}]; it "
                f"has env steps {min(available)} to {max(available)}"
            )
        chosen.update({s: 1.0 for s in inside})
    for i, entry in enumerate(spec.get("checkpoints", ())):
        unknown = set(entry) - {"env_steps", "share"}
        if unknown or "env_steps" not in entry:
            raise ValueError(
                f"policy behaviour checkpoints[{i}]: needs 'env_steps' (and optional 'share'), "
                f"got {sorted(entry)}"
            )
        steps, share = int(entry["env_steps"]), float(entry.get("share", 1.0))
        if steps not in available:
            raise ValueError(
                f"policy behaviour run {run!r} has no checkpoint at {steps} env steps; it has "
                f"{', '.join(map(str, sorted(available)))}"
            )
        if not (math.isfinite(share) and share > 0):
            raise ValueError(f"policy behaviour checkpoints[{i}]: share must be > 0")
        chosen[steps] = share
    return [PolicyCheckpoint(str(available[s]), w, s) for s, w in sorted(chosen.items())]


class _Float64Policy:
    """An npz actor's mode action computed in float64, rounded to float32 (see the module
    docstring: the result does not depend on the BLAS's summation order)."""

    def __init__(self, policy: NpzPolicy) -> None:
        self.policy = policy
        self.kernels = [np.asarray(k, np.float64) for k in policy.kernels]
        self.biases = [np.asarray(b, np.float64) for b in policy.biases]
        self.mean = np.asarray(policy.obs_mean, np.float64)
        self.inv_std = 1.0 / np.asarray(policy.obs_std, np.float64)
        self.goal = (np.asarray(policy.goal, np.float64) - self.mean) * self.inv_std

    def act_float64(self, obs: np.ndarray, goal: np.ndarray | None = None) -> np.ndarray:
        """The mode action on the file's goal, or on ``goal`` (raw, float32 as the trainer
        stores states) when given."""
        s = (np.asarray(obs, np.float64) - self.mean) * self.inv_std
        g = self.goal
        if goal is not None:
            g = (np.asarray(goal, np.float32).astype(np.float64) - self.mean) * self.inv_std
        h = np.concatenate([s, np.broadcast_to(g, s.shape)], axis=-1)
        last = len(self.kernels) - 1
        for i, (k, b) in enumerate(zip(self.kernels, self.biases, strict=True)):
            h = h @ k + b
            if i < last:
                h = np.maximum(h, 0.0)
        return np.tanh(h[..., : self.policy.action_dim]).astype(np.float32)


__all__ = [
    "AGENTS_DIR",
    "PolicyBehaviour",
    "PolicyCheckpoint",
    "PolicyFileError",
    "agents_dir",
    "resolve_run",
    "run_checkpoints",
]
