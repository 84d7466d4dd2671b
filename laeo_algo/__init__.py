"""laeo_algo: LAEO (contrastive example-based control) and the shared training machinery.

Entry points: :func:`fit` (train on a ``laeo_data`` Dataset), :func:`evaluate` (any-step success
rate in a gymnasium env), :func:`load_agent` (rebuild an agent from a checkpoint).
"""

from laeo_algo.agents import AGENTS, AgentBase, DataSpec, LAEOAgent, TrainState
from laeo_algo.api import Agent, fit, load_agent
from laeo_algo.config import PRESETS, LAEOConfig, get_config
from laeo_algo.evaluate import EvalResult, evaluate
from laeo_algo.train import NonFiniteLossError

__all__ = [
    "AGENTS",
    "PRESETS",
    "Agent",
    "AgentBase",
    "DataSpec",
    "EvalResult",
    "LAEOAgent",
    "LAEOConfig",
    "NonFiniteLossError",
    "TrainState",
    "evaluate",
    "fit",
    "get_config",
    "load_agent",
]
