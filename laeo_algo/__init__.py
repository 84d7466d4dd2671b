"""laeo_algo: LAEO (contrastive example-based control), its baselines and the shared machinery.

Entry points: :func:`fit` (train any method of :data:`METHODS` on a ``laeo_data`` Dataset),
:func:`evaluate` (any-step success rate in a gymnasium env), :func:`load_agent` (rebuild an agent
from a checkpoint), :class:`CEMPolicy` (act by CEM over a trained critic).
"""

from laeo_algo.agents import AGENTS, METHODS, AgentBase, DataSpec, LAEOAgent, TrainState
from laeo_algo.api import Agent, fit, load_agent
from laeo_algo.cem import CEMConfig, CEMPolicy
from laeo_algo.config import (
    METHOD_PRESETS,
    PRESETS,
    BCConfig,
    GCRLConfig,
    LAEOConfig,
    ORILConfig,
    PURLConfig,
    TD3BCConfig,
    get_config,
)
from laeo_algo.errors import CheckpointError, LaeoAlgoError, RunError
from laeo_algo.evaluate import EvalResult, SeedSummary, evaluate
from laeo_algo.train import NonFiniteLossError

__all__ = [
    "AGENTS",
    "METHODS",
    "METHOD_PRESETS",
    "PRESETS",
    "Agent",
    "AgentBase",
    "BCConfig",
    "CEMConfig",
    "CEMPolicy",
    "CheckpointError",
    "DataSpec",
    "EvalResult",
    "GCRLConfig",
    "LAEOAgent",
    "LAEOConfig",
    "LaeoAlgoError",
    "NonFiniteLossError",
    "ORILConfig",
    "PURLConfig",
    "RunError",
    "SeedSummary",
    "TD3BCConfig",
    "TrainState",
    "evaluate",
    "fit",
    "get_config",
    "load_agent",
]
