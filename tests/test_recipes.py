"""Named datasets: recipes parse, small variants build into their bands, builds are reproducible,
atomic and resumable, and concurrent builds of one name do not collide."""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import replace

import numpy as np
import pytest

import laeo_data
from laeo_data import build as builder
from laeo_data import collect, recipes, shards
from laeo_data.envs.sawyer import MULTITASK_TASKS
from laeo_data.format import content_hash

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


NAMES = recipes.known_names()
SMALL = [n for n in NAMES if n.endswith(recipes.SMALL_SUFFIX)]

TINY = {
    "name": "tiny_reach",
    "version": 1,
    "kind": "collect",
    "env_id": "LAEO/FetchReach-v0",
    "episodes": 6,
    "seed": 5,
    "val_every": 3,
    "shard_episodes": 2,
    "noise": {"gaussian_std": [0, 2.0], "random_action_prob": [0, 0.5]},
    "success_examples": {"source": "dataset", "pool": 30},
}


def test_every_recipe_file_parses_and_has_a_small_variant():
    files = sorted(recipes.recipe_dir().glob("*.json"))
    assert len(files) >= 19
    for path in files:
        raw = json.loads(path.read_text())
        assert raw["name"] == path.stem, f"{path.name}: name must match the file name"
        assert raw["name"] + recipes.SMALL_SUFFIX in NAMES
    expected = {
        "fetch_reach_medium",
        "fetch_reach_hard",
        "fetch_reach_biased",
        "fetch_push_medium",
        "fetch_push_hard",
        "fetch_reach_image_medium",
        "fetch_reach_image_hard",
        "fetch_push_image_medium",
        "fetch_push_image_0.1x",
        "fetch_push_image_10x",
        "fetch_push_occluded_medium",
        "sawyer_window_open_medium",
        "sawyer_drawer_close_medium",
        "sawyer_drawer_random_x_medium",
    } | {f"sawyer_drawer_multitask_{t}" for t in MULTITASK_TASKS}
    assert expected <= set(NAMES)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(KeyError, match="fetch_push_medium"):
        recipes.get_recipe("fetch_psh_medium")


@pytest.mark.slow  # builds datasets
@pytest.mark.parametrize("name", SMALL)
def test_small_recipe_builds_into_its_band(name, build_small):
    path = build_small(name)
    dataset = laeo_data.load(path)
    recipe = recipes.get_recipe(name)
    rate = dataset.metadata["success_rate"]
    band = recipe.acceptance_band or recipes.get_recipe(_state_source(recipe)).success_band
    assert band[0] <= rate <= band[1], f"{name}: success {rate:.3f} outside {band}"
    if recipe.frozen_success_rate is not None:
        # The frozen stream, rebuilt with the pinned versions, gives the frozen rate exactly.
        assert rate == pytest.approx(recipe.frozen_success_rate, abs=1e-9)
    meta = dataset.metadata
    assert meta.get("fingerprint_check", meta["fingerprint"])["matches"] is True
    assert dataset.train.num_episodes > 0 and len(dataset.success_examples) > 0
    assert dataset.env_id == recipe.env_id
    if dataset.is_image:
        # Pixels depend on the OpenGL driver: image builds record it (e.g. Mesa's version).
        assert dataset.metadata["package_versions"]["opengl"].get("GL_VERSION")
        assert dataset.train.images.shape[1:] == (64, 64, 3)
        assert dataset.success_examples.images.shape[0] == len(dataset.success_examples)


def _state_source(recipe: recipes.Recipe) -> str:
    return recipe.render_from if recipe.kind == "render" else recipe.name


@pytest.mark.slow  # builds datasets
def test_image_dataset_holds_the_same_episodes_as_its_state_dataset(build_small):
    image = laeo_data.load(build_small("fetch_push_image_medium_small"))
    occluded = laeo_data.load(build_small("fetch_push_occluded_medium_small"))
    state = laeo_data.load(build_small("fetch_push_medium_small"))
    for other in (image, occluded):
        np.testing.assert_array_equal(other.train.observations, state.train.observations)
        np.testing.assert_array_equal(other.train.actions, state.train.actions)
    assert not np.array_equal(image.train.images[:50], occluded.train.images[:50])
    # A stored state re-rendered by a fresh env gives the stored frame back.
    env = image.recover_env()
    env.reset(seed=0)
    row = 17
    frame = env.unwrapped.render_state(image.train.qpos[row], image.train.qvel[row])
    np.testing.assert_array_equal(frame, image.train.images[row])


@pytest.fixture(scope="module")
def tiny_build(tmp_path_factory):
    """TINY built once in one process (workers=1): the reference the other TINY builds equal."""
    root = tmp_path_factory.mktemp("tiny-reference")
    return builder.build(recipes.parse_recipe(TINY), root=root, progress=False, workers=1)


@pytest.mark.slow  # TINY builds (several seconds each)
def test_same_recipe_and_seed_give_identical_content(tmp_path, tiny_build):
    recipe = recipes.parse_recipe(TINY)
    a = tiny_build
    b = builder.build(recipe, root=tmp_path / "b", progress=False, workers=2)
    assert content_hash(a) == content_hash(b)
    other = builder.build(replace(recipe, seed=6), root=tmp_path / "c", progress=False)
    assert content_hash(other) != content_hash(a)


@pytest.mark.slow  # TINY builds (several seconds each)
def test_interrupted_build_leaves_no_dataset_and_resumes(tmp_path, monkeypatch, tiny_build):
    recipe = recipes.parse_recipe(TINY)
    real = collect.run_job
    calls = []
    interrupt = [True]

    def interrupted(job):
        calls.append(job.span)
        if job.span == (2, 4) and interrupt:
            interrupt.clear()
            raise KeyboardInterrupt  # Ctrl-C during the second shard of the first build
        return real(job)

    monkeypatch.setattr(shards, "run_job", interrupted)
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        builder.build(recipe, root=tmp_path, progress=False, workers=1)
    assert not (tmp_path / recipe.file_name).exists()
    with pytest.raises(laeo_data.DatasetError):
        laeo_data.load(recipe.name, build=False)  # nothing load would accept
    calls.clear()
    path = builder.build(recipe, root=tmp_path, progress=False, workers=1)
    assert calls == [(2, 4), (4, 6)]  # the finished shard was reused
    assert content_hash(path) == content_hash(tiny_build)  # equal to an uninterrupted build
    assert not (tmp_path / ".shards" / recipe.file_name).exists()  # cleaned up after success


def _build_in_process(args):
    raw, root = args
    return str(builder.build(recipes.parse_recipe(raw), root=root, progress=False, workers=1))


@pytest.mark.slow  # TINY builds (several seconds each)
def test_two_builds_of_one_name_at_once_do_not_collide(tmp_path, tiny_build):
    with mp.get_context("spawn").Pool(2) as pool:
        paths = pool.map(_build_in_process, [(TINY, str(tmp_path))] * 2)
    assert paths[0] == paths[1]
    laeo_data.verify(paths[0])
    assert content_hash(paths[0]) == content_hash(tiny_build)


def test_a_strict_build_outside_its_band_is_not_written(tmp_path):
    recipe = replace(recipes.parse_recipe(TINY), success_band=(0.99, 1.0))
    with pytest.raises(RuntimeError, match="outside the recipe's band"):
        builder.build(recipe, root=tmp_path, progress=False, workers=1, strict=True)
    assert not (tmp_path / recipe.file_name).exists()


def test_a_build_outside_its_band_is_written_with_a_warning(tmp_path):
    # A recipe frozen at a rate this stream cannot reproduce: as if built on other versions.
    recipe = replace(recipes.parse_recipe(TINY), measured_success_rate=0.0)
    with pytest.warns(builder.BandMissWarning) as caught:
        path = builder.build(recipe, root=tmp_path, progress=False, workers=1)
    message = str(caught[0].message)
    dataset = laeo_data.load(path)
    rate = dataset.metadata["success_rate"]
    assert rate > recipe.acceptance_band[1]
    assert f"measured success rate {rate:.3f}" in message
    assert "band [0.000, 0.010]" in message
    assert "no fingerprint recorded" in message
    assert "differ from the pins" in message
    assert dataset.train.num_episodes > 0


def test_shards_of_an_edited_recipe_are_not_reused(tmp_path):
    # A failed band check keeps the finished shards; recalibrating the recipe under the same
    # name and version must start over instead of resuming from the old noise's episodes.
    old = replace(recipes.parse_recipe(TINY), success_band=(0.99, 1.0))
    with pytest.raises(RuntimeError, match="outside the recipe's band"):
        builder.build(old, root=tmp_path, progress=False, workers=1, strict=True)
    assert any((tmp_path / ".shards" / old.file_name).rglob("*.npz"))
    new = replace(old, success_band=None, noise={"gaussian_std": [0, 0.1]})
    path = builder.build(new, root=tmp_path, progress=False, workers=1)
    clean = builder.build(new, root=tmp_path / "clean", progress=False, workers=1)
    assert content_hash(path) == content_hash(clean)


def test_load_builds_a_missing_named_dataset_or_says_how(tmp_path, monkeypatch):
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    with pytest.raises(laeo_data.DatasetError, match="laeo-data build fetch_reach_medium_small"):
        laeo_data.load("fetch_reach_medium_small", build=False)


def test_cli_build_is_strict_only_when_asked(monkeypatch, tmp_path):
    from laeo_data import cli

    calls = []

    def fake_build(name, **kwargs):
        calls.append(kwargs)
        return tmp_path / f"{name}.h5"

    monkeypatch.setattr(builder, "build", fake_build)
    assert cli.main(["build", "fetch_reach_medium_small"]) == 0
    assert cli.main(["build", "--strict", "fetch_reach_medium_small"]) == 0
    assert [c["strict"] for c in calls] == [False, True]
