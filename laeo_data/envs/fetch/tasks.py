"""The Fetch task table and constants (values in docs/environments.md, "Fetch environments").

One :class:`FetchTask` per task in :data:`TASKS`; the envs (:mod:`laeo_data.envs.fetch.env`)
and experts (:mod:`laeo_data.envs.fetch.experts`) read everything task-specific from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from laeo_data.envs.base import quiet_farama_notice, release_import_tracebacks

quiet_farama_notice()  # before gymnasium_robotics is imported

from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv  # noqa: E402
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv  # noqa: E402

release_import_tracebacks()  # gymnasium_robotics keeps the ImportError of mujoco_py


@dataclass(frozen=True)
class FetchTask:
    """The constants of one Fetch task."""

    inner: type  # gymnasium-robotics v4 env class that provides model, data and action mapping
    goal: tuple[float, float, float]  # fixed goal (docs/environments.md)
    state_dim: int  # length of Fetch's ``observation`` vector
    camera: str  # default camera preset
    has_object: bool


#: The one table of Fetch constants.
TASKS: dict[str, FetchTask] = {
    "reach": FetchTask(MujocoFetchReachEnv, (1.3, 0.3, 0.9), 10, "reach", has_object=False),
    # z = the block's resting height on the table (gym's ``height_offset``).
    "push": FetchTask(MujocoFetchPushEnv, (1.4, 0.9, 0.42469975), 25, "push", has_object=True),
}
SUCCESS_RADIUS = 0.05  # m, 3-D distance (gripper for Reach, block for Push)
MAX_START_OFFSET = 0.1  # m, largest reset option start_offset
START_MOVE_STEPS = 2  # env steps that carry the gripper to a start offset
#: FetchReach's evaluation start offset (m): its reset is deterministic, so without it N
#: evaluation episodes would be one trajectory. It moves the gripper up to 1.9 cm per axis;
#: measured over 200 such starts, the nearest fetch_reach_medium_small state is at most 1.1 cm
#: away and the nearest fetch_reach_biased_small state at most 2.5 cm (docs/environments.md).
REACH_EVAL_START_OFFSET = 0.03
OBJECT_RANGE = 0.15  # m, block xy offset ~ U(-range, range)^2 around the initial gripper xy
OBJECT_MIN_DIST = 0.1  # m, the block never starts closer than this to the gripper (xy)
OBSERVATION_KINDS = ("state", "image")
#: Hidden in every image: the goal marker and the mocap body's green box and 1 m "laser" lines.
HIDDEN_SITES = ("target0",)
HIDDEN_GEOM_BODIES = ("robot0:mocap",)
GRIP_SITE = "robot0:grip"
OBJECT_SITE = "object0"
OBJECT_JOINT = "object0:joint"
FINGER_JOINTS = ("robot0:r_gripper_finger_joint", "robot0:l_gripper_finger_joint")
ACTION_SCALE = 0.05  # m of mocap displacement per unit action (gym's "pos_ctrl *= 0.05")
#: gym adds this quaternion to the gripper's orientation every step (MuJoCo renormalises
#: mocap_quat), which holds the gripper pointing down.
GRIPPER_QUAT_DELTA = np.array([1.0, 0.0, 1.0, 0.0])


__all__ = [
    "ACTION_SCALE",
    "FINGER_JOINTS",
    "GRIPPER_QUAT_DELTA",
    "GRIP_SITE",
    "HIDDEN_GEOM_BODIES",
    "HIDDEN_SITES",
    "MAX_START_OFFSET",
    "OBJECT_JOINT",
    "OBJECT_MIN_DIST",
    "OBJECT_RANGE",
    "OBJECT_SITE",
    "OBSERVATION_KINDS",
    "REACH_EVAL_START_OFFSET",
    "START_MOVE_STEPS",
    "SUCCESS_RADIUS",
    "TASKS",
    "FetchTask",
]
