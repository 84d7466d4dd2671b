"""Online goal-conditioned contrastive RL: the reference's data agent (docs/online.md).

``train_online(task, seed=, out=, config=)`` trains it on a state task, saving the actor at
every evaluation (npz, read by :mod:`laeo_data.policy_npz` without JAX) and a success curve;
``laeo online TASK --seed S --out DIR`` is the command line.

Names load on first use (module ``__getattr__``), so ``laeo --help``, which builds the
``online`` subcommand's parser, imports no JAX.
"""

from __future__ import annotations

from typing import Any

#: Lazily loaded public name -> the module that defines it.
_LAZY: dict[str, str] = {
    "EpisodeBuffer": "laeo_algo.online.buffer",
    **dict.fromkeys(("OnlineAgentConfig", "OnlineGCRLAgent"), "laeo_algo.online.agent"),
    **dict.fromkeys(("PRESETS", "OnlineConfig", "get_online_config"), "laeo_algo.online.config"),
    **dict.fromkeys(("OnlineResult", "goal_state", "train_online"), "laeo_algo.online.trainer"),
}

__all__ = sorted(_LAZY)


def _load(module: str) -> Any:
    # Plain import statements (no importlib), so the import graph stays visible to tools.
    if module == "laeo_algo.online.agent":
        import laeo_algo.online.agent as m
    elif module == "laeo_algo.online.buffer":
        import laeo_algo.online.buffer as m
    elif module == "laeo_algo.online.config":
        import laeo_algo.online.config as m
    else:
        import laeo_algo.online.trainer as m
    return m


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'laeo_algo.online' has no attribute {name!r}")
    value = getattr(_load(_LAZY[name]), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
