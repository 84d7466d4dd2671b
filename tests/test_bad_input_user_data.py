"""A user's own data: ``write_dataset`` with episode dicts, its errors, and the full round trip.

Bad episode dicts and metadata each give one ``DatasetError`` naming the problem; nothing is
written, and an existing file of that name is left as it was. The round trip writes a dataset
with every optional field from hand-made episodes and takes it through ``load`` (every lazy
mode), ``verify``, a Minari export and import, and gets the same content hash back.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_bad_input_files import snapshot
from test_format import assert_split_equal

import laeo_data
from laeo_data.dataset import DatasetError, SuccessExamples, concat_episodes

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def episodes(n: int = 6, *, seed: int = 0, image: bool = True, t: int = 5) -> list[dict]:
    """Hand-made point-mass episodes with every optional key."""
    rng = np.random.default_rng(seed)
    out = []
    for e in range(n):
        obs = np.cumsum(rng.normal(size=(t + 1, 3)), axis=0).astype(np.float32)
        ep = {
            "observations": obs,
            "actions": rng.uniform(-1, 1, size=(t, 2)).astype(np.float32),
            "success": np.arange(t + 1) >= t - 1 if e % 2 == 0 else np.zeros(t + 1, bool),
            "qpos": rng.normal(size=(t + 1, 4)),
            "qvel": rng.normal(size=(t + 1, 3)),
            "reset_seed": 100 + e,
            "policy_params": [0.1 * e, 1.0 - 0.1 * e],
        }
        if image:
            ep["images"] = rng.integers(0, 256, size=(t + 1, 6, 6, 3), dtype=np.uint8)
        out.append(ep)
    return out


def examples(n: int = 4, *, image: bool = True, label: str = "hand-made-examples"):
    rng = np.random.default_rng(7)
    return SuccessExamples(
        observations=rng.normal(size=(n, 3)).astype(np.float32),
        images=rng.integers(0, 256, size=(n, 6, 6, 3), dtype=np.uint8) if image else None,
        source_episode=np.full(n, -1),
        source_step=np.full(n, -1),
        source_split=np.array([label] * n),
    )


def expect_refused(tmp_path, pattern: str, *, train, val=None, ex=None, metadata=None, **kw):
    """The write raises DatasetError(pattern); no file appears and an existing one is kept."""
    target = tmp_path / "mine-v1.h5"
    good = laeo_data.write_dataset(
        target, train=episodes(2, image=False), success_examples=examples(image=False)
    )
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match=pattern) as err:
        laeo_data.write_dataset(
            good,
            train=train,
            val=val,
            success_examples=ex if ex is not None else examples(image=False),
            metadata=metadata,
            **kw,
        )
    assert type(err.value) is DatasetError
    assert snapshot(tmp_path) == before  # the good file is untouched, no temp file is left
    laeo_data.verify(good)
    return err.value


def no_image(eps: list[dict]) -> list[dict]:
    for ep in eps:
        ep.pop("images", None)
    return eps


# --------------------------------------------------------------------------------------------
# bad episode dicts and metadata


def test_missing_success_key(tmp_path):
    eps = no_image(episodes(3))
    del eps[1]["success"]
    err = expect_refused(tmp_path, "episode 1 has no 'success'", train=eps)
    assert "oracle success flag" in str(err)


@pytest.mark.parametrize("where", ["first", "later"])
def test_optional_key_in_some_episodes_only(tmp_path, where):
    eps = no_image(episodes(3))
    for i, ep in enumerate(eps):
        if (where == "first") != (i == 0):
            del ep["qpos"]
    having, missing = ("0", "1, 2") if where == "first" else ("1, 2", "0")
    expect_refused(
        tmp_path,
        f"'qpos' is in episodes {having} but missing from episodes {missing}",
        train=eps,
    )


def test_t_plus_one_mismatch(tmp_path):
    eps = no_image(episodes(3))
    eps[2]["observations"] = eps[2]["observations"][:-1]
    expect_refused(tmp_path, "episode 2 has 5 observations rows for 5 actions.*T\\+1", train=eps)
    eps = no_image(episodes(3))
    eps[0]["qvel"] = eps[0]["qvel"][:-1]
    expect_refused(tmp_path, "episode 0 has 5 qvel rows", train=eps)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_metadata(tmp_path, bad):
    err = expect_refused(
        tmp_path, "metadata must be strict JSON", train=no_image(episodes(2)), metadata={"x": bad}
    )
    assert "mine-v1.h5" in str(err)


def test_unserialisable_metadata(tmp_path):
    expect_refused(
        tmp_path,
        "metadata is not JSON serialisable",
        train=no_image(episodes(2)),
        metadata={"x": object()},
    )


def test_actions_outside_unit_range(tmp_path):
    eps = no_image(episodes(3))
    eps[1]["actions"][2, 1] = 2.5
    expect_refused(tmp_path, "actions has 1 values outside \\[-1, 1\\]", train=eps)


def test_unknown_key(tmp_path):
    eps = no_image(episodes(2))
    eps[0]["rewards"] = np.zeros(5)
    expect_refused(tmp_path, "episode 0 has unknown keys \\['rewards'\\]", train=eps)


def test_widths_differ_between_episodes(tmp_path):
    eps = no_image(episodes(2))
    eps[1]["observations"] = np.zeros((6, 4), np.float32)
    expect_refused(tmp_path, "episodes do not concatenate", train=eps)
    eps = no_image(episodes(2))
    eps[1]["policy_params"] = [1.0, 2.0, 3.0]
    expect_refused(tmp_path, "'policy_params' has different sizes", train=eps)


def test_empty_train(tmp_path):
    expect_refused(tmp_path, "the train split has no episodes", train=[])
    eps = [{"observations": np.zeros((1, 3), np.float32), "actions": np.zeros((0, 2), np.float32)}]
    eps[0]["success"] = np.zeros(1, bool)
    expect_refused(tmp_path, "the train split has no transitions", train=eps)


def test_policy_param_names_must_match(tmp_path):
    expect_refused(
        tmp_path,
        "policy_params has 2 columns but policy_param_names lists 3 names",
        train=no_image(episodes(2)),
        policy_param_names=("a", "b", "c"),
    )


def test_bad_success_examples(tmp_path):
    expect_refused(
        tmp_path,
        "success_examples must be a SuccessExamples",
        train=no_image(episodes(2)),
        ex=np.zeros((3, 3), np.float32),
    )
    expect_refused(
        tmp_path,
        "source_split labels must be ASCII",
        train=no_image(episodes(2)),
        ex=examples(image=False, label="handgemacht-ä"),
    )
    bad = examples(image=False)
    bad.observations[0, 0] = np.nan
    expect_refused(tmp_path, "success_examples/observations holds 1 NaN", train=episodes(2), ex=bad)


# --------------------------------------------------------------------------------------------
# what the writer keeps


def test_user_fields_are_kept(tmp_path):
    eps = no_image(episodes(4))
    for e, ep in enumerate(eps):
        ep["policy_params"] = 0.5 * e  # a scalar parameter counts as P = 1
    path = laeo_data.write_dataset(
        tmp_path / "mine-v1.h5",
        train=eps,
        success_examples=SuccessExamples(np.zeros((2, 3), np.float32)),
        policy_param_names=("noise",),
    )
    ds = laeo_data.load(path, quiet=True)
    np.testing.assert_array_equal(ds.train.policy_params[:, 0], [0.0, 0.5, 1.0, 1.5])
    assert ds.train.policy_param_names == ("noise",)
    # no provenance given: "unknown", not "scripted"
    assert list(ds.success_examples.source_split) == ["unknown", "unknown"]
    path = laeo_data.write_dataset(
        tmp_path / "mine-v2.h5", train=eps, success_examples=examples(image=False)
    )
    labels = laeo_data.load(path, quiet=True).success_examples.source_split
    assert list(labels) == ["hand-made-examples"] * 4  # not cut to 8 bytes


# --------------------------------------------------------------------------------------------
# the round trip


@pytest.mark.parametrize("image", [True, False])
def test_user_dataset_round_trip(tmp_path, monkeypatch, image):
    """Own episodes, every optional field -> write -> load -> verify -> Minari -> same hash."""
    minari = pytest.importorskip("minari")
    from laeo_data.minari_io import export_minari, import_minari, minari_dataset_id

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path / "data"))
    train_eps = episodes(6, seed=0, image=image)
    val_eps = episodes(2, seed=1, image=image)
    ex = examples(image=image)
    meta = {
        "env_id": None,  # an env laeo does not know
        "env_kwargs": None,
        "recipe": {"how": "hand-made point mass", "episodes": 8},
        "success_examples_judged_by": "a person looked at them",
        "collector": "me",
    }
    path = laeo_data.write_dataset(
        tmp_path / "data" / "hand.made-v1.h5",  # a '.' in the name
        train=train_eps,
        val=val_eps,
        success_examples=ex,
        metadata=meta,
        success_judged_by="a person looked at them",
        policy_param_names=("noise", "gain"),
    )
    digest = laeo_data.verify(path)["content_sha256"]
    train = concat_episodes(train_eps, policy_param_names=("noise", "gain"))
    for mode in ("eager", "chunked", "mmap"):
        ds = laeo_data.load("hand.made", lazy=mode, quiet=True)
        assert_split_equal(ds.train, train)
        assert ds.val.num_episodes == 2
        assert ds.metadata["content_sha256"] == digest
        assert ds.metadata["collector"] == "me"
    ds = laeo_data.load(path, quiet=True)
    assert list(ds.success_examples.source_split) == ["hand-made-examples"] * 4
    assert ds.success_examples.judged_by == "a person looked at them"

    dataset_id = minari_dataset_id(ds.name)
    assert dataset_id == "laeo/handpmade-v0"
    export_minari(ds)  # the default id is that one
    mds = minari.load_dataset(dataset_id)
    assert mds.total_episodes == 8

    back = import_minari(dataset_id, tmp_path / "back" / "hand.made-v1.h5")
    assert back.metadata["content_sha256"] == digest
    assert back.metadata["imported_from"] == {"minari_dataset_id": dataset_id}
    assert back.name == "hand.made"
    assert laeo_data.verify(back.path)["content_sha256"] == digest
    assert_split_equal(back.train, ds.train)
    assert_split_equal(back.val, ds.val)
    np.testing.assert_array_equal(back.success_examples.observations, ex.observations)
    assert list(back.success_examples.source_split) == ["hand-made-examples"] * 4


def test_minari_ids_for_every_name():
    from laeo_data.minari_io import check_dataset_id, minari_dataset_id

    for name in ("fetch_push_image_0.1x", "a.b.c", "x y", "plain-name", "ü"):
        dataset_id = minari_dataset_id(name)
        check_dataset_id(dataset_id)  # valid for Minari
    assert minari_dataset_id("fetch_push_image_0.1x") == "laeo/fetch_push_image_0p1x-v0"
    with pytest.raises(DatasetError, match="laeo/fetch_push_image_0p1x-v0"):
        check_dataset_id("laeo/fetch_push_image_0.1x-v0")


@pytest.mark.parametrize("env_id", ["LAEO/SawyerDrawerClose-v0", "LAEO/FetchReach-v0"])
def test_minari_export_declares_the_envs_spaces(tmp_path, monkeypatch, env_id):
    minari = pytest.importorskip("minari")
    import gymnasium as gym

    from laeo_data.minari_io import export_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    env = gym.make(env_id)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    rng = np.random.default_rng(0)
    obs_space.seed(0)
    eps = []
    for _ in range(3):
        eps.append(
            {
                "observations": np.stack([obs_space.sample() for _ in range(5)]),
                "actions": rng.uniform(-1, 1, (4, act_space.shape[0])).astype(np.float32),
                "success": np.array([0, 0, 0, 1, 1], bool),
            }
        )
    path = laeo_data.write_dataset(
        tmp_path / "env_data-v1.h5",
        train=eps,
        success_examples=SuccessExamples(eps[0]["observations"][3:]),
        metadata={"env_id": env_id, "env_kwargs": {}},
    )
    ds = laeo_data.load(path, quiet=True)
    export_minari(ds, "laeo/env_data-v0", env=env_id)
    mds = minari.load_dataset("laeo/env_data-v0")
    # bounded like the env's (the export used to declare (-inf, inf) boxes)
    assert mds.observation_space == obs_space
    assert mds.action_space == act_space
    recovered = mds.recover_environment()
    assert recovered.observation_space == mds.observation_space
    assert recovered.action_space == mds.action_space
    recovered.close()


def test_import_unknown_minari_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    from laeo_data.minari_io import import_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    for dataset_id in ("laeo/never_made-v0", "laeo/bad.id-v0"):
        with pytest.raises(DatasetError, match=f"cannot open Minari dataset '{dataset_id}'"):
            import_minari(dataset_id, tmp_path / "out-v1.h5")
    assert not (tmp_path / "out-v1.h5").exists()


def test_recover_env_without_env_id(tmp_path):
    path = laeo_data.write_dataset(
        tmp_path / "mine-v1.h5",
        train=no_image(episodes(2)),
        success_examples=examples(image=False),
    )
    with pytest.raises(DatasetError, match="records no env id"):
        laeo_data.load(path, quiet=True).recover_env()
