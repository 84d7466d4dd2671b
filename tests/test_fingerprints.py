"""Byte-stable streams: every named recipe's fingerprinted episodes rebuild to the recorded
sha256, and a one-step change to a noise parameter or an expert gain is caught."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

import laeo_data
from laeo_data import build as builder
from laeo_data import collect, fingerprint, recipes
from laeo_data.envs import fetch

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


NAMES = recipes.known_names()
#: Every version of every recipe: frozen older versions must keep their bytes too.
ALL = {f"{r.name}-v{r.version}": r for r in recipes.all_recipes()}
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(ALL))
def test_every_named_recipe_rebuilds_its_fingerprint(name):
    recipe = ALL[name]
    where = recipes.recipe_file(recipe.name, recipe.version)
    assert recipe.fingerprint, f"{name}: no fingerprint recorded in {where}"
    check = fingerprint.rebuild(recipe)
    assert list(check.episodes) == recipe.fingerprint["episodes"]
    assert check.expert_rollouts == recipe.fingerprint["expert_rollouts"]
    if not check.matches:
        raise check.error()


@pytest.mark.parametrize("name", sorted(n for n, r in ALL.items() if r.kind == "collect"))
def test_fingerprinted_episodes_cover_both_ends_of_every_noise_range(name):
    recipe = ALL[name]
    chosen = fingerprint.choose_episodes(recipe)
    assert 0 in chosen
    # (episodes, parameters), drawn as the build draws them
    params = np.stack([recipe_noise_draw(recipe, i) for i in chosen])
    for column, (lo, hi) in recipes.policy_model(recipe).continuous_ranges().items():
        span = hi - lo
        assert params[:, column].min() - lo < 0.05 * span, (name, column)
        assert hi - params[:, column].max() < 0.05 * span, (name, column)
    model = recipes.policy_model(recipe)
    if "checkpoint" in model.param_names:  # one episode of every checkpoint the scan draws
        column = model.param_names.index("checkpoint")
        scan = min(recipe.stream.episodes, fingerprint.SCAN_EPISODES)
        drawn = {recipe_noise_draw(recipe, i)[column] for i in range(scan)}
        if len(model.checkpoints) <= fingerprint.MAX_COMPONENTS:
            assert drawn == set(range(len(model.checkpoints))), name  # v2: every one
        # v3 runs have more checkpoints than the scanned episodes may draw; each actor file's
        # sha256 is in the build's metadata (behaviour_actors_sha256) whether or not drawn
        assert set(params[:, column]) == drawn, name


def recipe_noise_draw(recipe: recipes.Recipe, index: int) -> np.ndarray:
    _, rng = collect.episode_streams(recipe.seed, index)
    return recipes.policy_model(recipe).draw(rng)


def test_a_mixture_component_parameter_gets_one_episode_per_component():
    rng = np.random.default_rng(0)
    component = rng.integers(0, 4, size=60).astype(float)  # e.g. which emulated checkpoint
    level = rng.uniform(0.2, 0.8, size=60)
    chosen = fingerprint.select_from_params(np.stack([component, level], axis=1))
    assert set(component[list(chosen)]) == {0.0, 1.0, 2.0, 3.0}
    assert int(np.argmin(level)) in chosen and int(np.argmax(level)) in chosen
    assert 0 in chosen and len(chosen) <= 1 + 4 + 2


def _altered(name: str, change) -> recipes.Recipe:
    raw = copy.deepcopy(recipes.get_recipe(name).raw)
    change(raw)
    return recipes.parse_recipe(raw)


def test_a_noise_parameter_moved_by_one_step_fails_the_fingerprint():
    original = recipes.get_recipe("fetch_push_medium", 1)
    assert fingerprint.rebuild(original).matches

    def one_step(raw):  # the recipe's ranges have two decimals: one step is 0.01
        raw["noise"]["gaussian_std"][1] = round(raw["noise"]["gaussian_std"][1] + 0.01, 2)

    altered = _altered("fetch_push_medium-v1", one_step)
    check = fingerprint.rebuild(altered)
    assert not check.matches
    message = str(check.error())
    assert "fetch_push_medium v1" in message
    assert "bump 'version'" in message and "v1/fetch_push_medium.json" in message


@pytest.mark.parametrize(
    "change",
    [
        lambda b: b.update(error_scale=round(b["error_scale"] + 0.01, 2)),
        lambda b: b["checkpoints"][2].update(share=round(b["checkpoints"][2]["share"] + 0.01, 2)),
        lambda b: b["checkpoints"][4].update(bias=round(b["checkpoints"][4]["bias"] + 0.01, 2)),
        lambda b: b.update(gaussian_std=[0, round(b["gaussian_std"][1] + 0.01, 2)]),
    ],
    ids=["error_scale", "checkpoint_share", "checkpoint_bias", "noise_range"],
)
def test_a_behaviour_parameter_moved_by_one_step_fails_the_fingerprint(change):
    # the v2 emulated-checkpoint behaviour (v3 is a policy window: its own test file)
    assert fingerprint.rebuild(recipes.get_recipe("fetch_push_medium", 2)).matches
    altered = _altered("fetch_push_medium-v2", lambda raw: change(raw["behaviour"]))
    check = fingerprint.rebuild(altered)
    assert not check.matches and "fetch_push_medium v2" in str(check.error())


@pytest.mark.parametrize(
    "change",
    [
        lambda b: b.update(window=[b["window"][0], b["window"][1] - 5000]),
        lambda b: b.update(checkpoints=[{"env_steps": b["window"][0], "share": 1.5}]),
    ],
    ids=["window_one_checkpoint_shorter", "one_checkpoint_share"],
)
def test_a_v3_policy_window_or_share_moved_fails_the_fingerprint(change):
    assert fingerprint.rebuild(recipes.get_recipe("fetch_push_medium", 3)).matches
    altered = _altered("fetch_push_medium-v3", lambda raw: change(raw["behaviour"]))
    check = fingerprint.rebuild(altered)
    assert not check.matches and "fetch_push_medium v3" in str(check.error())


def test_an_expert_gain_moved_by_one_step_fails_the_fingerprint(monkeypatch):
    # v2: the scripted expert drives every checkpoint (v3 rolls out trained actors instead)
    recipe = recipes.get_recipe("fetch_push_hard", 2)
    fingerprint.clear_cache()
    monkeypatch.setitem(fetch.EXPERT, "gain", fetch.EXPERT["gain"] + 1.0)
    try:
        check = fingerprint.rebuild(recipe)
    finally:
        fingerprint.clear_cache()  # later tests must not see the patched expert's digest
    assert not check.matches
    assert "fetch_push_hard v2: its seeded stream changed" in str(check.error())


@pytest.mark.slow
def test_a_strict_build_of_a_moved_stream_fails_and_a_plain_one_warns(tmp_path):
    def one_step(raw):
        raw["noise"]["random_action_prob"][0] = round(
            raw["noise"]["random_action_prob"][0] + 0.01, 2
        )
        raw["episodes"] = 100  # the fingerprint's episodes are among the first 100

    altered = _altered("fetch_reach_medium-v1", one_step)
    with pytest.raises(fingerprint.FingerprintMismatchError, match="fetch_reach_medium"):
        builder.build(altered, root=tmp_path / "strict", progress=False, workers=1, strict=True)
    assert not (tmp_path / "strict" / altered.file_name).exists()
    with pytest.warns(builder.StreamChangedWarning, match="fingerprint DIFFERS"):
        path = builder.build(altered, root=tmp_path / "plain", progress=False, workers=1)
    assert laeo_data.load(path).metadata["fingerprint"]["matches"] is False


def test_the_build_and_the_rebuild_hash_the_same_episodes(tmp_path):
    raw = copy.deepcopy(recipes.get_recipe("sawyer_drawer_multitask_reach_near_small").raw)
    recipe = recipes.parse_recipe(raw)
    path = builder.build(recipe, root=tmp_path, progress=False, workers=1, strict=True)
    meta = laeo_data.load(path).metadata["fingerprint"]
    assert meta["matches"] is True and meta["sha256"] == recipe.fingerprint["sha256"]
    assert meta["expert_rollouts"] == 20


def test_pins_in_pyproject_are_the_frozen_versions():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = {}
    for requirement in project["dependencies"]:
        if "==" in requirement:
            dist, version = requirement.split("==")
            pins[dist.strip()] = version.strip()
    # jax is pinned for its GPU plugin, not for the datasets (tests/test_accelerator_paths.py).
    pins.pop("jax", None)
    assert pins == fingerprint.FROZEN_VERSIONS


def test_installed_versions_are_the_pinned_ones():
    # The fingerprints above hold for these versions; a mismatch here explains a failure there.
    assert fingerprint.version_differences() == ""
