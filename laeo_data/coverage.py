"""What a dataset's states cover: the coverage figures of the dataset cards.

A success rate says how often the behaviour solved its own task; these figures say whether the
data ever reach the states other tasks and other learners need:

* **drawer sets** (``LAEO/SawyerDrawerClose-v0``, ``LAEO/SawyerDrawerRandomX-v0``): the
  fraction of transitions in which the drawer moves *outward* (its handle's y falls by more
  than :data:`DRAWER_MOVE_M`: a close-only behaviour never pulls), and for each multitask
  target (:data:`laeo_data.envs.sawyer.tasks.MULTITASK_TASKS`) the closest approach of the
  data to it, measured the way that task judges success: the drawer handle's distance along
  its slide for the drawer tasks (its x and height are fixed by the case), the hand's 3-D
  distance for the reach tasks;
* **FetchPush** (``LAEO/FetchPush-v0``): among the failing episodes, the fraction whose block
  comes within :data:`NEAR_MISS_M` of the goal (5 cm beyond the 5 cm success radius: a near
  miss; an episode whose block ever enters the radius is a success, as success is any-step),
  and the fraction whose block never moves by more than :data:`BLOCK_MOVED_M` from its start.

Figures are over the train split (``split="train"``). ``coverage(dataset)`` picks the figures
by the dataset's env id from :data:`COVERAGE` (one table, exact ids) and raises a one-line
``ValueError`` for an env it has no figures for.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from laeo_data.dataset import Dataset, Split

DRAWER_MOVE_M = 1e-3  # an outward move: the handle's y falls by more than 1 mm in one step
NEAR_MISS_M = 0.10  # block within 10 cm of the goal (the success radius is 5 cm)
BLOCK_MOVED_M = 0.01  # a block that ends up farther than 1 cm from its start was moved


def _drawer(split: Split) -> dict[str, Any]:
    from laeo_data.envs.sawyer.tasks import MULTITASK_TASKS, SuccessOn

    obs = np.asarray(split.observations, dtype=np.float64)
    drawer_y, tcp = obs[:, -1], obs[:, :3]  # both drawer envs end with the handle's y
    before = split.transition_obs_index()
    step = drawer_y[before + 1] - drawer_y[before]
    closest = {}
    for name, task in MULTITASK_TASKS.items():
        target = np.asarray(task.target, dtype=np.float64)
        if task.success_on is SuccessOn.DRAWER:
            dist = np.abs(drawer_y - target[1])
        else:
            dist = np.linalg.norm(tcp - target, axis=1)
        closest[name] = {
            "closest_m": round(float(dist.min()), 4),
            "threshold_m": task.threshold,
            "reached_fraction": round(float(np.mean(dist < task.threshold)), 6),
        }
    return {
        "transitions": int(step.size),
        "drawer_outward_fraction": round(float(np.mean(step < -DRAWER_MOVE_M)), 6),
        "multitask_targets": closest,
    }


def _fetch_push(split: Split) -> dict[str, Any]:
    from laeo_data.envs.fetch.tasks import TASKS

    goal = np.asarray(TASKS["push"].goal, dtype=np.float64)
    block = np.asarray(split.observations, dtype=np.float64)[:, 3:6]  # object_pos
    success = split.episode_success()
    starts, lengths = split.obs_starts, split.lengths + 1
    closest = np.minimum.reduceat(np.linalg.norm(block - goal, axis=1), starts)
    ends = starts + lengths - 1
    moved = np.linalg.norm(block[ends] - block[starts], axis=1) > BLOCK_MOVED_M
    failing = ~success
    n_fail = int(failing.sum())

    def share(mask: np.ndarray) -> float | None:
        return round(float(mask[failing].mean()), 4) if n_fail else None

    return {
        "episodes": int(success.size),
        "failing_episodes": n_fail,
        "failing_near_miss_fraction": share(closest < NEAR_MISS_M),
        "failing_block_never_moved_fraction": share(~moved),
        "failing_closest_median_m": round(float(np.median(closest[failing])), 4)
        if n_fail
        else None,
    }


#: Env id -> its coverage figures (exact ids; the image sets share their state set's episodes).
COVERAGE: dict[str, Callable[[Split], dict[str, Any]]] = {
    "LAEO/SawyerDrawerClose-v0": _drawer,
    "LAEO/SawyerDrawerRandomX-v0": _drawer,
    "LAEO/FetchPush-v0": _fetch_push,
}


def coverage(dataset: Dataset, split: str = "train") -> dict[str, Any]:
    """The coverage figures of ``dataset``'s ``split`` (module docstring), by its env id."""
    env_id = dataset.env_id
    if env_id not in COVERAGE:
        raise ValueError(
            f"no coverage figures for env {env_id!r}; they exist for {sorted(COVERAGE)}"
        )
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    return {"env_id": env_id, "split": split, **COVERAGE[env_id](getattr(dataset, split))}
