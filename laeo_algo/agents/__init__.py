"""Registry of agents: method name -> (agent class, config class).

Each method is a sibling module (``laeo.py``, ``gcrl.py``, ``bc.py``, ``td3bc.py``, ``oril.py``,
``purl.py``) with an :class:`AgentBase` subclass; its config class and presets live in
:mod:`laeo_algo.config` under the same name.
"""

from __future__ import annotations

from typing import Any

from laeo_algo.agents.base import AgentBase, DataSpec, TrainState
from laeo_algo.agents.bc import BCAgent
from laeo_algo.agents.gcrl import GCRLAgent
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.agents.oril import ORILAgent
from laeo_algo.agents.purl import PURLAgent
from laeo_algo.agents.td3bc import TD3BCAgent, TD3BCOracleAgent
from laeo_algo.config import CONFIG_CLASSES

_CLASSES: dict[str, type[AgentBase]] = {
    "laeo": LAEOAgent,
    "gcrl": GCRLAgent,
    "bc": BCAgent,
    "td3bc_oracle": TD3BCOracleAgent,
    "oril": ORILAgent,
    "purl": PURLAgent,
}

AGENTS: dict[str, tuple[type[AgentBase], type[Any]]] = {
    name: (cls, CONFIG_CLASSES[name]) for name, cls in _CLASSES.items()
}
#: The selectable methods, in a stable order.
METHODS: tuple[str, ...] = tuple(AGENTS)

__all__ = [
    "AGENTS",
    "METHODS",
    "AgentBase",
    "BCAgent",
    "DataSpec",
    "GCRLAgent",
    "LAEOAgent",
    "ORILAgent",
    "PURLAgent",
    "TD3BCAgent",
    "TD3BCOracleAgent",
    "TrainState",
]
