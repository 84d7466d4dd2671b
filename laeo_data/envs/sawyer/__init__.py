"""Sawyer tasks of the LAEO benchmark (metaworld v3): window open and four drawer envs.

* :mod:`~laeo_data.envs.sawyer.tasks`: the task tables (:data:`MULTITASK_TASKS`, the random-X
  splits :data:`X_SPLITS`), typed task fields and every constant;
* :mod:`~laeo_data.envs.sawyer.env`: the Gymnasium envs (the registered entry points
  ``laeo_data.envs.sawyer:...``);
* :mod:`~laeo_data.envs.sawyer.experts`: their scripted experts.
"""

from laeo_data.envs.sawyer.env import (
    SawyerDrawerCloseEnv,
    SawyerDrawerMultitaskEnv,
    SawyerDrawerRandomXEnv,
    SawyerWindowOpenEnv,
)
from laeo_data.envs.sawyer.tasks import (
    DRAWER_CLOSE_TASK,
    MULTITASK_DEFAULT_X,
    MULTITASK_TASKS,
    RANDOM_X_TASK,
    X_SPLITS,
    X_SPLITS_ALL,
    DrawerExpert,
    DrawerTask,
    SuccessOn,
    XChoices,
    XRange,
    parse_x_positions,
    x_split,
)

__all__ = [
    "DRAWER_CLOSE_TASK",
    "MULTITASK_DEFAULT_X",
    "MULTITASK_TASKS",
    "RANDOM_X_TASK",
    "X_SPLITS",
    "X_SPLITS_ALL",
    "DrawerExpert",
    "DrawerTask",
    "SawyerDrawerCloseEnv",
    "SawyerDrawerMultitaskEnv",
    "SawyerDrawerRandomXEnv",
    "SawyerWindowOpenEnv",
    "SuccessOn",
    "XChoices",
    "XRange",
    "parse_x_positions",
    "x_split",
]
