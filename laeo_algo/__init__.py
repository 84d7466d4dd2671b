"""laeo_algo: LAEO (contrastive example-based control), its baselines and the shared machinery.

Entry points: :func:`fit` (train any method of :data:`METHODS` on a ``laeo_data`` Dataset),
:func:`evaluate` (any-step success rate in a gymnasium env), :func:`load_agent` (rebuild an agent
from a checkpoint), :class:`CEMPolicy` (act by CEM over a trained critic).

Names that need JAX load on first use (module ``__getattr__``), so ``import laeo_algo`` and the
``laeo`` command's ``--help`` do not import it.
"""

from __future__ import annotations

from typing import Any

# JAX-free, and eager: the function ``evaluate`` must shadow the submodule of the same name.
from laeo_algo.errors import CheckpointError, LaeoAlgoError, RunError
from laeo_algo.evaluate import EvalResult, SeedSummary, evaluate

_LAZY: dict[str, str] = {
    **dict.fromkeys(("Agent", "fit", "load_agent"), "api"),
    **dict.fromkeys(("AGENTS", "METHODS", "METHOD_PRESETS", "PRESETS", "get_config"), "registry"),
    **dict.fromkeys(("AgentBase", "DataSpec", "TrainState"), "base"),
    **dict.fromkeys(("LAEOAgent", "LAEOConfig"), "laeo"),
    "GCRLConfig": "gcrl",
    "BCConfig": "bc",
    "TD3BCConfig": "td3bc",
    "ORILConfig": "oril",
    "PURLConfig": "purl",
    **dict.fromkeys(("CEMConfig", "CEMPolicy"), "cem"),
    "NonFiniteLossError": "train",
}


def _module(key: str) -> Any:
    # Plain imports (no importlib), one per module, so the import graph stays visible.
    if key == "api":
        import laeo_algo.api as m
    elif key == "registry":
        import laeo_algo.registry as m
    elif key == "base":
        import laeo_algo.agents.base as m
    elif key == "laeo":
        import laeo_algo.agents.laeo as m
    elif key == "gcrl":
        import laeo_algo.agents.gcrl as m
    elif key == "bc":
        import laeo_algo.agents.bc as m
    elif key == "td3bc":
        import laeo_algo.agents.td3bc as m
    elif key == "oril":
        import laeo_algo.agents.oril as m
    elif key == "purl":
        import laeo_algo.agents.purl as m
    elif key == "cem":
        import laeo_algo.cem as m
    else:
        import laeo_algo.train as m
    return m


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'laeo_algo' has no attribute {name!r}")
    value = getattr(_module(_LAZY[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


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
