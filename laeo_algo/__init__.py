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

#: Lazily loaded public name -> the module that defines it.
_LAZY: dict[str, str] = {
    **dict.fromkeys(("Agent", "fit", "load_agent"), "laeo_algo.api"),
    **dict.fromkeys(
        ("AGENTS", "METHODS", "METHOD_PRESETS", "PRESETS", "get_config"), "laeo_algo.registry"
    ),
    **dict.fromkeys(("AgentBase", "DataSpec", "TrainState"), "laeo_algo.agents.base"),
    **dict.fromkeys(("LAEOAgent", "LAEOConfig"), "laeo_algo.agents.laeo"),
    "GCRLConfig": "laeo_algo.agents.gcrl",
    "BCConfig": "laeo_algo.agents.bc",
    "TD3BCConfig": "laeo_algo.agents.td3bc",
    "ORILConfig": "laeo_algo.agents.oril",
    "PURLConfig": "laeo_algo.agents.purl",
    **dict.fromkeys(("CEMConfig", "CEMPolicy"), "laeo_algo.cem"),
    "NonFiniteLossError": "laeo_algo.train",
}


def _load(module: str) -> Any:
    # Plain import statements (no importlib), so the import graph stays visible to tools.
    if module == "laeo_algo.api":
        import laeo_algo.api as m
    elif module == "laeo_algo.registry":
        import laeo_algo.registry as m
    elif module == "laeo_algo.agents.base":
        import laeo_algo.agents.base as m
    elif module == "laeo_algo.agents.laeo":
        import laeo_algo.agents.laeo as m
    elif module == "laeo_algo.agents.gcrl":
        import laeo_algo.agents.gcrl as m
    elif module == "laeo_algo.agents.bc":
        import laeo_algo.agents.bc as m
    elif module == "laeo_algo.agents.td3bc":
        import laeo_algo.agents.td3bc as m
    elif module == "laeo_algo.agents.oril":
        import laeo_algo.agents.oril as m
    elif module == "laeo_algo.agents.purl":
        import laeo_algo.agents.purl as m
    elif module == "laeo_algo.cem":
        import laeo_algo.cem as m
    else:
        import laeo_algo.train as m
    assert m.__name__ == module, (m.__name__, module)
    return m


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'laeo_algo' has no attribute {name!r}")
    value = getattr(_load(_LAZY[name]), name)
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
