"""Registered Gymnasium environments of the LAEO benchmark (namespace ``LAEO``).

Every variant is a registered id, optionally with constructor kwargs, so ``gym.make(env.spec)``
and ``EnvSpec.from_json(env.spec.to_json())`` rebuild it exactly. Importing ``laeo_data``
registers them; ``gym.register_envs(laeo_data)`` and ``gym.make("laeo_data:LAEO/...")`` work too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from laeo_data.envs.base import LAEOEnv, ScriptedExpert, scripted_expert


@dataclass(frozen=True)
class EnvEntry:
    """One registered id: where its class lives, its kwargs and its episode length."""

    id: str
    entry_point: str
    max_episode_steps: int
    kwargs: dict[str, Any] = field(default_factory=dict)


_FETCH = "laeo_data.envs.fetch"
_SAWYER = "laeo_data.envs.sawyer"

#: The one table of registered ids.
ENV_TABLE: tuple[EnvEntry, ...] = (
    EnvEntry("LAEO/FetchReach-v0", f"{_FETCH}:FetchReachEnv", 50),
    EnvEntry("LAEO/FetchPush-v0", f"{_FETCH}:FetchPushEnv", 50),
    EnvEntry(
        "LAEO/FetchReachImage-v0",
        f"{_FETCH}:FetchReachEnv",
        50,
        {"observation": "image", "camera": "reach"},
    ),
    EnvEntry(
        "LAEO/FetchPushImage-v0",
        f"{_FETCH}:FetchPushEnv",
        50,
        {"observation": "image", "camera": "push"},
    ),
    EnvEntry(
        "LAEO/FetchPushOccluded-v0",
        f"{_FETCH}:FetchPushEnv",
        50,
        {"observation": "image", "camera": "occluded"},
    ),
    EnvEntry("LAEO/SawyerWindowOpen-v0", f"{_SAWYER}:SawyerWindowOpenEnv", 150),
    EnvEntry("LAEO/SawyerDrawerClose-v0", f"{_SAWYER}:SawyerDrawerCloseEnv", 150),
    EnvEntry(
        "LAEO/SawyerDrawerRandomX-v0",
        f"{_SAWYER}:SawyerDrawerRandomXEnv",
        150,
        {"x_positions": "train"},
    ),
    EnvEntry(
        "LAEO/SawyerDrawerMultitask-v0",
        f"{_SAWYER}:SawyerDrawerMultitaskEnv",
        150,
        {"task": "close"},
    ),
)

ENV_IDS: tuple[str, ...] = tuple(entry.id for entry in ENV_TABLE)


def register_envs() -> None:
    """Register every id in :data:`ENV_TABLE` (idempotent)."""
    for entry in ENV_TABLE:
        if entry.id in gym.registry:
            continue
        gym.register(
            id=entry.id,
            entry_point=entry.entry_point,
            max_episode_steps=entry.max_episode_steps,
            kwargs=dict(entry.kwargs),
        )


__all__ = [
    "ENV_IDS",
    "ENV_TABLE",
    "EnvEntry",
    "LAEOEnv",
    "ScriptedExpert",
    "register_envs",
    "scripted_expert",
]
