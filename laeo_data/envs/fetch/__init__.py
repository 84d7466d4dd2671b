"""Fetch tasks of the LAEO benchmark: ``LAEO/FetchReach*`` and ``LAEO/FetchPush*``.

* :mod:`~laeo_data.envs.fetch.tasks`: the task table (:data:`TASKS`) and every constant;
* :mod:`~laeo_data.envs.fetch.env`: the Gymnasium envs :class:`FetchReachEnv` and
  :class:`FetchPushEnv` (the registered entry points ``laeo_data.envs.fetch:...``);
* :mod:`~laeo_data.envs.fetch.experts`: their scripted experts and :data:`EXPERT`.
"""

from laeo_data.envs.fetch.env import FetchPushEnv, FetchReachEnv
from laeo_data.envs.fetch.experts import EXPERT, FetchPushExpert, FetchReachExpert
from laeo_data.envs.fetch.tasks import TASKS, FetchTask

__all__ = [
    "EXPERT",
    "TASKS",
    "FetchPushEnv",
    "FetchPushExpert",
    "FetchReachEnv",
    "FetchReachExpert",
    "FetchTask",
]
