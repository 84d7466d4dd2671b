"""The online trainer's config: a frozen dataclass around the GCRL agent's config, and presets.

``paper``: the reference data agent's settings (docs/online.md, "Config and presets": contrastive_rl's
``ContrastiveConfig`` defaults, batch 256, lr 3e-4, representation 64, MLPs 256-256, discount
0.99, ``random_goals = 0.5``, 4 actors, 1M env steps), except where this code has no
counterpart (docs/online.md, "Deviations"). ``small``: the same agent, sized so that a run fits
this project's 2-core CPU machine (fewer env steps, fewer gradient steps per env step).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from laeo_algo.agents.gcrl import GCRLConfig
from laeo_algo.evaluate import EVAL_SEED
from laeo_algo.online.agent import OnlineAgentConfig
from laeo_data.policy_npz import GOAL_MODES

WeightsDtype = Literal["float32", "float16"]
#: Where the actors' goal comes from (laeo_data.policy_npz.GOAL_MODES; docs/online.md, "The goal").
GoalMode = Literal["fixed", "per_reset"]


def _reference_agent() -> OnlineAgentConfig:
    return OnlineAgentConfig(
        critic_hidden=(256, 256),
        actor_hidden=(256, 256),
        repr_dim=64,
        batch_size=256,
        image_batch_size=256,
        actor_lr=3e-4,
        critic_lr=3e-4,
        discount=0.99,
        # Online CRL has no BC term (contrastive_rl's bc_coef = 0); adaptive entropy with
        # target 0 and an actor min std of 1e-6, as the reference.
        bc_coef=0.0,
        min_std=1e-6,
        target_entropy=0.0,
        random_goals=0.5,
        compute_dtype="float32",
        steps_per_call=10,
        num_success_examples=1,
        # Standardise with the statistics of the warm-up episodes, frozen for the run (the
        # reference fed raw observations; on FetchReach raw inputs had learned nothing after
        # 2,200 gradient steps where standardised ones reached 100%: docs/online.md).
        normalize_obs=True,
    )


@dataclass(frozen=True)
class OnlineConfig:
    """Online goal-conditioned contrastive RL: the agent, the actors, the buffer, the evaluator.

    Gradient steps follow env steps at the fixed ratio ``grad_steps_per_env_step``, counted
    from the end of the warm-up (training starts once the buffer holds
    :meth:`warmup_episodes` episodes), in whole jitted calls of ``agent.steps_per_call``.
    """

    agent: OnlineAgentConfig = field(default_factory=_reference_agent)
    env_steps: int = 1_000_000  # total env steps of all actors
    grad_steps_per_env_step: float = 1.0
    num_envs: int = 4  # actors, stepped in lockstep in this process, one batched policy call
    buffer_transitions: int = 1_000_000  # capacity (whole episodes: // episode length)
    min_buffer_transitions: int = 10_000  # warm-up before the first gradient step
    eval_every: int = 20_000  # env steps between evaluations (and saved actor weights)
    eval_episodes: int = 10
    eval_seed: int = EVAL_SEED
    goal_seed: int = 0  # reset seed of the scripted-expert rollout whose final state is the goal
    weights_dtype: WeightsDtype = "float32"  # of the saved actor npz files
    # "fixed": one goal for the task (goal_seed's); "per_reset": each episode's own goal, the
    # scripted expert's final state from that episode's reset (laeo_data.goals).
    goal: GoalMode = "fixed"

    def __post_init__(self) -> None:
        if isinstance(self.agent, dict):  # from JSON
            object.__setattr__(self, "agent", OnlineAgentConfig(**self.agent))
        elif type(self.agent) is GCRLConfig:  # a plain GCRL config: no entropy term
            object.__setattr__(self, "agent", OnlineAgentConfig(**dataclasses.asdict(self.agent)))
        for name in ("env_steps", "num_envs", "buffer_transitions", "eval_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.min_buffer_transitions < 0 or self.eval_episodes < 1:
            raise ValueError("min_buffer_transitions must be >= 0 and eval_episodes >= 1")
        if not (math.isfinite(self.grad_steps_per_env_step) and self.grad_steps_per_env_step > 0):
            raise ValueError(
                f"grad_steps_per_env_step must be > 0, got {self.grad_steps_per_env_step}"
            )
        if self.agent.compute_dtype == "auto":  # online always computes in f32 (below)
            object.__setattr__(self, "agent", self.agent.replace(compute_dtype="float32"))
        if self.agent.compute_dtype != "float32":
            raise ValueError(
                "the online agent computes in float32 (agent.compute_dtype), so that the saved "
                f"actors' numpy forward matches it; got {self.agent.compute_dtype!r}"
            )
        if self.weights_dtype not in ("float32", "float16"):
            raise ValueError(
                f"weights_dtype must be float32 or float16, got {self.weights_dtype!r}"
            )
        if self.goal not in GOAL_MODES:
            raise ValueError(f"goal must be one of {', '.join(GOAL_MODES)}, got {self.goal!r}")

    def replace(self, **changes: Any) -> OnlineConfig:
        """A copy with some fields changed (validated); ``agent=`` may be a dict of changes."""
        if isinstance(changes.get("agent"), dict):
            changes["agent"] = self.agent.replace(**changes["agent"])
        return dataclasses.replace(self, **changes)

    def capacity(self, horizon: int) -> int:
        """Buffer capacity in episodes of ``horizon`` steps (at least the warm-up)."""
        return max(self.buffer_transitions // horizon, self.warmup_episodes(horizon), 1)

    def warmup_episodes(self, horizon: int) -> int:
        """Episodes stored before training starts: ``min_buffer_transitions`` worth, and at
        least one batch of distinct episodes when the sampler draws them distinct."""
        n = max(math.ceil(self.min_buffer_transitions / horizon), 1)
        if self.agent.distinct_episodes:
            n = max(n, self.agent.batch_size)
        return n

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (``OnlineConfig(**d)`` rebuilds it)."""
        return dataclasses.asdict(self)


#: Named presets; see the module doc and docs/online.md.
PRESETS: dict[str, OnlineConfig] = {
    "paper": OnlineConfig(),
    "small": OnlineConfig(
        # No entropy term, the actor's min std 0.1 as the exploration floor: it learned
        # FetchReach faster than the reference's adaptive entropy in docs/online.md's check.
        agent=_reference_agent().replace(target_entropy=None, min_std=0.1),
        env_steps=100_000,
        grad_steps_per_env_step=0.25,
        buffer_transitions=100_000,
        min_buffer_transitions=10_000,
        eval_every=5_000,
        eval_episodes=20,
    ),
}


def get_online_config(preset: str | OnlineConfig) -> OnlineConfig:
    """A preset by name (or a config, returned as is); unknown names raise ``ValueError``."""
    if isinstance(preset, OnlineConfig):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown online preset {preset!r}; known: {', '.join(PRESETS)}")
    return PRESETS[preset]
