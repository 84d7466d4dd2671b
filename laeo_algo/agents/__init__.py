"""Registry of agents: name -> (agent class, config class).

A baseline adds a sibling module (``oril.py``, ``td3bc.py``, ...) with an :class:`AgentBase`
subclass and its config dataclass, and one line here.
"""

from __future__ import annotations

from typing import Any

from laeo_algo.agents.base import AgentBase, DataSpec, TrainState
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.config import LAEOConfig

AGENTS: dict[str, tuple[type[AgentBase], type[Any]]] = {
    "laeo": (LAEOAgent, LAEOConfig),
}

__all__ = ["AGENTS", "AgentBase", "DataSpec", "LAEOAgent", "TrainState"]
