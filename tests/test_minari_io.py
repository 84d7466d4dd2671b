"""Minari conversion: our dataset -> Minari -> our dataset is lossless."""

from __future__ import annotations

import numpy as np
import pytest

import laeo_data
from laeo_data.dataset import concat_episodes

minari = pytest.importorskip("minari")

from test_format import assert_split_equal, write  # noqa: E402

from laeo_data.minari_io import export_minari, import_minari  # noqa: E402

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.mark.parametrize("image", [None, (32, 32, 3)])
def test_minari_round_trip(tmp_path, minari_root, image):
    path, train, val, ex = write(tmp_path / "toy-v1.h5", image=image)
    ours = laeo_data.load(path, quiet=True)
    export_minari(ours, "laeo/toy-v0")
    # Minari's own loader reads it like any Minari dataset.
    mds = minari.load_dataset("laeo/toy-v0")
    assert mds.total_episodes == train.num_episodes + val.num_episodes
    assert mds.total_steps == train.num_transitions + val.num_transitions
    first = next(iter(mds.iterate_episodes([0])))
    expected_obs = (
        train.images[: train.lengths[0] + 1]
        if image
        else train.observations[: train.lengths[0] + 1]
    )
    np.testing.assert_array_equal(first.observations, expected_obs)  # lossless, no JPEG
    np.testing.assert_array_equal(first.rewards, train.success[1 : train.lengths[0] + 1])
    assert first.truncations[-1] and not first.terminations.any()

    back = import_minari("laeo/toy-v0", tmp_path / "back-v1.h5")
    assert_split_equal(back.train, train)
    assert_split_equal(back.val, val)
    np.testing.assert_array_equal(back.success_examples.observations, ex.observations)
    np.testing.assert_array_equal(back.success_examples.source_step, ex.source_step)
    if image:
        np.testing.assert_array_equal(back.success_examples.images, ex.images)
    assert back.env_id == ours.env_id and back.metadata["recipe"] == ours.metadata["recipe"]
    assert back.metadata["imported_from"] == {"minari_dataset_id": "laeo/toy-v0"}
    # provenance is outside the hashed fields: the round trip keeps the content hash
    assert back.metadata["content_sha256"] == ours.metadata["content_sha256"]
    assert laeo_data.verify(back.path)["content_sha256"] == ours.metadata["content_sha256"]


def test_import_foreign_minari_dataset(tmp_path, minari_root):
    """A Minari dataset not written by laeo: Dict observations, success from rewards."""
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    rng = np.random.default_rng(0)
    buffers = []
    for i in range(20):
        t = 6
        obs = {
            "observation": rng.normal(size=(t + 1, 3)).astype(np.float32),
            "desired_goal": rng.normal(size=(t + 1, 2)).astype(np.float32),
        }
        rewards = (rng.random(t) < 0.3).astype(np.float64)
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=rng.uniform(-1, 1, (t, 2)).astype(np.float32),
                rewards=rewards,
                terminations=np.zeros(t, bool),
                truncations=np.r_[np.zeros(t - 1, bool), True],
                infos={},
            )
        )
    obs_space = gym.spaces.Dict(
        {
            "observation": gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "desired_goal": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
        }
    )
    act_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    minari.create_dataset_from_buffers(
        "other/pm-v0", buffers, observation_space=obs_space, action_space=act_space
    )
    ds = import_minari("other/pm-v0", num_success_examples=5, seed=1)
    assert ds.train.num_episodes == 18 and ds.val.num_episodes == 2  # every 10th to val
    assert ds.train.observations.shape[1] == 5  # desired_goal (2) + observation (3), sorted
    np.testing.assert_array_equal(
        ds.train.observations[:7, 2:], buffers[0].observations["observation"]
    )
    assert len(ds.success_examples) == 5
    ex = ds.success_examples
    rows = ds.train.obs_starts[ex.source_episode] + ex.source_step
    assert ds.train.success[rows].all()
    assert ds.env_id is None
    # the imported dataset writes and loads like any other
    out = laeo_data.write_dataset(
        tmp_path / "pm-v1.h5", train=ds.train, val=ds.val, success_examples=ex, metadata=ds.metadata
    )
    assert laeo_data.load(out, quiet=True).train.num_episodes == 18


def test_split_helpers_survive_concat():
    from test_format import make_episodes

    train = concat_episodes(make_episodes(3))
    assert train.num_observations == len(train.observations)


def test_export_carries_the_dataset_cards_reference_returns(tmp_path, minari_root):
    """Minari normalises returns: a named dataset's export records the card's random and
    expert returns (in the exported reward's units) as ref_min_score / ref_max_score."""
    from laeo_data import recipes
    from laeo_data.minari_io import reference_returns

    meta = {
        "env_id": "LAEO/FetchReach-v0",
        "env_kwargs": {},
        "dataset_name": "fetch_reach_medium",
        "dataset_version": 2,
        "success_examples_judged_by": "info['is_success'] of the env",
    }
    path, *_ = write(tmp_path / "fetch_reach_medium-v2.h5", metadata=meta)
    ours = laeo_data.load(path, quiet=True)
    card = recipes.get_recipe("fetch_reach_medium").reference_scores
    assert reference_returns(ours) == (card["random_return"], card["expert_return"])
    out = export_minari(ours, "laeo/reach-v0")
    assert out.storage.metadata["ref_min_score"] == card["random_return"]
    assert out.storage.metadata["ref_max_score"] == card["expert_return"]
    # data without a recipe exports without reference scores
    plain, *_ = write(tmp_path / "toy-v1.h5")
    assert reference_returns(laeo_data.load(plain, quiet=True)) is None
    assert "ref_max_score" not in export_minari(laeo_data.load(plain, quiet=True)).storage.metadata
