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
# (``X as X``: an explicit re-export.)
from laeo_algo.errors import CheckpointError as CheckpointError
from laeo_algo.errors import LaeoAlgoError as LaeoAlgoError
from laeo_algo.errors import RunError as RunError
from laeo_algo.evaluate import EvalResult as EvalResult
from laeo_algo.evaluate import evaluate as evaluate
from laeo_algo.stats import SeedStats as SeedStats

_EAGER = ("CheckpointError", "EvalResult", "LaeoAlgoError", "RunError", "SeedStats", "evaluate")

# Lazily loaded public names, one tuple per defining module: each name and each module is
# written once (the if/elif in ``__getattr__`` is keyed by these tuples, with plain import
# statements so the import graph stays visible to tools).
_API = ("Agent", "fit", "load_agent")
_REGISTRY = ("AGENTS", "METHODS", "METHOD_PRESETS", "PRESETS", "get_config")
_BASE = ("AgentBase", "DataSpec", "TrainState")
_LAEO = ("LAEOAgent", "LAEOConfig")
_CEM = ("CEMConfig", "CEMPolicy")
_LAZY = (
    *_API,
    *_REGISTRY,
    *_BASE,
    *_LAEO,
    *_CEM,
    "GCRLConfig",
    "BCConfig",
    "TD3BCConfig",
    "ORILConfig",
    "PURLConfig",
    "NonFiniteLossError",
)


def _module_of(name: str) -> Any:
    if name in _API:
        import laeo_algo.api as m
    elif name in _REGISTRY:
        import laeo_algo.registry as m
    elif name in _BASE:
        import laeo_algo.agents.base as m
    elif name in _LAEO:
        import laeo_algo.agents.laeo as m
    elif name in _CEM:
        import laeo_algo.cem as m
    elif name == "GCRLConfig":
        import laeo_algo.agents.gcrl as m
    elif name == "BCConfig":
        import laeo_algo.agents.bc as m
    elif name == "TD3BCConfig":
        import laeo_algo.agents.td3bc as m
    elif name == "ORILConfig":
        import laeo_algo.agents.oril as m
    elif name == "PURLConfig":
        import laeo_algo.agents.purl as m
    else:  # NonFiniteLossError
        import laeo_algo.train as m
    return m


def __getattr__(name: str) -> Any:
    if name == "SeedSummary":  # renamed; the old name works for one release
        import warnings

        warnings.warn(
            "laeo_algo.SeedSummary is now laeo_algo.SeedStats (a single seed's stderr is nan, "
            "not 0); the old name goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return SeedStats
    if name not in _LAZY:
        raise AttributeError(f"module 'laeo_algo' has no attribute {name!r}")
    value = getattr(_module_of(name), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__all__ = sorted([*_EAGER, *_LAZY])
