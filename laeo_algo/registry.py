"""The one registry of methods: method name -> agent class, and the typed configs it implies.

A method is one file ``laeo_algo/agents/<method>.py`` whose agent class names the method
(``name``) and carries its config class and presets (``config_class``, ``presets``); adding a
method is that file plus one line in :data:`_AGENT_CLASSES`. Everything else here is derived.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from laeo_algo.agents.base import AgentBase, ConfigMixin, config_to_dict
from laeo_algo.agents.bc import BCAgent, BCSuccessAgent
from laeo_algo.agents.gcrl import GCRLAgent
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.agents.oril import ORILAgent
from laeo_algo.agents.purl import PURLAgent
from laeo_algo.agents.td3bc import TD3BCOracleAgent
from laeo_data.paths import did_you_mean

_AGENT_CLASSES: tuple[type[AgentBase], ...] = (
    LAEOAgent,
    GCRLAgent,
    BCAgent,
    TD3BCOracleAgent,
    ORILAgent,
    PURLAgent,
    BCSuccessAgent,
)

#: method name -> agent class (its ``config_class`` and ``presets`` travel with it).
AGENTS: dict[str, type[AgentBase]] = {cls.name: cls for cls in _AGENT_CLASSES}
#: The selectable methods, in a stable order.
METHODS: tuple[str, ...] = tuple(AGENTS)
#: method name -> its config class.
CONFIG_CLASSES: dict[str, type[Any]] = {m: cls.config_class for m, cls in AGENTS.items()}
#: method -> preset name -> config.
METHOD_PRESETS: dict[str, dict[str, Any]] = {m: cls.presets for m, cls in AGENTS.items()}
#: LAEO's presets (kept as the historical name).
PRESETS: dict[str, Any] = METHOD_PRESETS[LAEOAgent.name]


def agent_class(method: str) -> type[AgentBase]:
    """The agent class of ``method``; an unknown name is a ``KeyError`` listing the known ones."""
    if method not in AGENTS:
        raise KeyError(
            f"unknown method {method!r}{did_you_mean(method, AGENTS)}; known: {sorted(AGENTS)}"
        )
    return AGENTS[method]


def get_config(preset: Any = None, method: str | None = None, **overrides: Any) -> Any:
    """Resolve a preset name (or a config, or ``None`` = ``paper``) of ``method`` and apply overrides.

    ``method`` defaults to ``"laeo"``, or to the method of ``preset`` when that is a config
    instance. A config of another method's class is an error.
    """
    if isinstance(preset, ConfigMixin):
        inferred = next(m for m, c in CONFIG_CLASSES.items() if type(preset) is c)
        method = method or inferred
        if CONFIG_CLASSES.get(method) is not type(preset):
            raise TypeError(
                f"method {method!r} needs a {CONFIG_CLASSES[method].__name__}, got {type(preset).__name__}"
            )
        cfg = preset
    else:
        presets = agent_class(method or LAEOAgent.name).presets
        name = "paper" if preset is None else preset
        if name not in presets:
            raise KeyError(
                f"unknown preset {name!r}{did_you_mean(str(name), presets)}; known: "
                f"{sorted(presets)}"
            )
        cfg = presets[name]
    return cfg.replace(**overrides) if overrides else cfg


def config_from_meta(method: str, config: dict[str, Any]) -> Any:
    """Rebuild the config a checkpoint stored with :func:`config_to_dict`.

    A stored config without ``compute_dtype`` predates mixed precision and was computed in
    float32: it is rebuilt so (not as the class default ``"auto"``, which could differ here).
    """
    cls = agent_class(method).config_class
    if "compute_dtype" not in config and any(
        f.name == "compute_dtype" for f in dataclasses.fields(cls)
    ):
        config = {**config, "compute_dtype": "float32"}
    return cls(**config)


__all__ = [
    "AGENTS",
    "CONFIG_CLASSES",
    "METHODS",
    "METHOD_PRESETS",
    "PRESETS",
    "agent_class",
    "config_to_dict",
    "get_config",
]
