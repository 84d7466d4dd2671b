"""Coverage figures of the dataset cards, on hand-made episodes whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from laeo_data import Dataset, Split, SuccessExamples
from laeo_data.coverage import BLOCK_MOVED_M, coverage
from laeo_data.envs.fetch.tasks import TASKS
from laeo_data.envs.sawyer.tasks import MULTITASK_TASKS

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _dataset(env_id: str, episodes: list[np.ndarray], success: list[np.ndarray]) -> Dataset:
    obs = np.concatenate(episodes).astype(np.float32)
    lengths = [len(e) - 1 for e in episodes]
    split = Split(
        observations=obs,
        actions=np.zeros((sum(lengths), 4), np.float32),
        success=np.concatenate(success),
        lengths=np.asarray(lengths),
    )
    examples = SuccessExamples(observations=obs[:1])
    return Dataset(split, split, examples, metadata={"env_id": env_id})


def test_drawer_outward_moves_and_closest_approach_per_multitask_target() -> None:
    # [tcp x, y, z, drawer y]: episode 0 pushes the drawer closed (y rises), episode 1 pulls
    # it out by 5 cm in one step, then holds it; the hand visits reach_near's target once.
    near = np.asarray(MULTITASK_TASKS["reach_near"].target)
    ep0 = np.array([[0, 0.5, 0.2, 0.60], [0, 0.5, 0.2, 0.65], [0, 0.5, 0.2, 0.74]])
    ep1 = np.array([[0, 0.5, 0.2, 0.70], [*near, 0.65], [0, 0.5, 0.2, 0.65]])
    ds = _dataset("LAEO/SawyerDrawerClose-v0", [ep0, ep1], [np.zeros(3, bool)] * 2)
    c = coverage(ds)
    assert c["transitions"] == 4
    assert c["drawer_outward_fraction"] == pytest.approx(1 / 4)  # only ep1's first step
    targets = c["multitask_targets"]
    assert set(targets) == set(MULTITASK_TASKS)
    assert targets["close"]["closest_m"] == pytest.approx(0.0, abs=1e-6)  # y = 0.74 reached
    assert targets["open"]["closest_m"] == pytest.approx(0.0, abs=1e-6)  # y = 0.60 at the start
    assert targets["reach_near"]["closest_m"] == pytest.approx(0.0, abs=1e-6)
    assert targets["reach_near"]["reached_fraction"] == pytest.approx(1 / 6, abs=1e-5)
    far = np.asarray(MULTITASK_TASKS["reach_far"].target)
    expect = np.linalg.norm(np.stack([ep0[:, :3], ep1[:, :3]]).reshape(-1, 3) - far, axis=1)
    assert targets["reach_far"]["closest_m"] == pytest.approx(expect.min(), abs=1e-4)


def test_fetch_push_near_misses_and_unmoved_blocks_among_failing_episodes() -> None:
    goal = np.asarray(TASKS["push"].goal)

    def episode(block_path: list[np.ndarray]) -> np.ndarray:
        obs = np.zeros((len(block_path), 25))
        obs[:, 3:6] = block_path
        return obs

    def at(dx: float) -> np.ndarray:  # dx metres from the goal along x
        return goal + np.array([dx, 0.0, 0.0])

    far = at(0.3)
    success_ep = episode([far, at(0.01)])  # enters the radius: a success
    near_miss = episode([far, at(0.08), at(0.2)])  # 8 cm at best
    still = episode([far, at(0.3 + BLOCK_MOVED_M / 2)])  # never moved
    flags = [np.array([False, True]), np.zeros(3, bool), np.zeros(2, bool)]
    c = coverage(_dataset("LAEO/FetchPush-v0", [success_ep, near_miss, still], flags))
    assert c["episodes"] == 3 and c["failing_episodes"] == 2
    assert c["failing_near_miss_fraction"] == pytest.approx(0.5)
    assert c["failing_block_never_moved_fraction"] == pytest.approx(0.5)
    assert c["failing_closest_median_m"] == pytest.approx((0.08 + 0.3) / 2, abs=1e-4)


def test_an_env_without_figures_is_one_clear_error() -> None:
    ds = _dataset("LAEO/FetchReach-v0", [np.zeros((2, 10))], [np.zeros(2, bool)])
    with pytest.raises(ValueError, match="no coverage figures for env 'LAEO/FetchReach-v0'"):
        coverage(ds)
    with pytest.raises(ValueError, match="split must be"):
        coverage(_dataset("LAEO/FetchPush-v0", [np.zeros((2, 25))], [np.zeros(2, bool)]), "x")
