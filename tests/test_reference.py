"""Reference scores: recorded for every named dataset, re-measurable, shown by ``laeo-data info``."""

from __future__ import annotations

import pytest

import laeo_data
from laeo_algo.measure_reference import measure
from laeo_data import cli, recipes
from laeo_data.reference_scores import EVAL_SEED

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


NAMES = recipes.known_names()


@pytest.mark.parametrize("name", NAMES)
def test_every_named_dataset_has_measured_reference_scores(name):
    scores = laeo_data.reference_scores(name)
    stored = recipes.get_recipe(name).reference_scores
    assert stored["episodes"] >= 50
    assert f"reset seeds from {EVAL_SEED}" in scores.protocol.replace("seeds 1", "seeds from 1")
    assert 0.0 <= scores.random < scores.expert <= 1.0
    assert scores.data == recipes.get_recipe(name).frozen_success_rate
    assert laeo_data.normalized_score(name, scores.random) == pytest.approx(0.0)
    assert laeo_data.normalized_score(name, scores.expert) == pytest.approx(100.0)
    mid = (scores.random + scores.expert) / 2
    assert laeo_data.normalized_score(name, mid) == pytest.approx(50.0)


@pytest.mark.slow
def test_recorded_scores_are_what_the_protocol_measures():
    # Measured, never typed in: re-measure one env configuration and compare exactly.
    recipe = recipes.get_recipe("fetch_reach_medium")
    stored = recipe.reference_scores
    again = measure(recipe.env_id, recipe.env_kwargs, episodes=stored["episodes"])
    assert again["protocol"] == stored["protocol"], (
        "the evaluation protocol changed since the reference scores were measured; re-measure "
        "them: laeo reference scores --write"
    )
    assert again["random"] == stored["random"]
    assert again["expert"] == stored["expert"]


def test_unknown_scores_say_how_to_measure_them():
    raw = dict(recipes.get_recipe("fetch_reach_medium").raw)
    raw.pop("reference_scores")
    recipe = recipes.parse_recipe(raw | {"name": "no_scores"})
    assert recipe.reference_scores is None
    with pytest.raises(KeyError, match=r"no_scores: .*`laeo reference scores no_scores --write`"):
        laeo_data.reference_scores(recipe)
    with pytest.raises(KeyError, match="fetch_push_medium"):  # lists the known names
        laeo_data.reference_scores("fetch_psh_medium")


@pytest.mark.slow  # builds datasets
def test_info_prints_the_reference_scores(build_small, built_root, monkeypatch, capsys):
    build_small("fetch_reach_medium_small")
    monkeypatch.setenv("LAEO_DATA_DIR", str(built_root))
    assert cli.main(["info", "fetch_reach_medium_small"]) == 0
    out = capsys.readouterr().out
    scores = laeo_data.reference_scores("fetch_reach_medium_small")
    assert f"random {scores.random:.1%}, expert {scores.expert:.1%}" in out
    assert f"data {scores.data:.1%}" in out
    assert "protocol: laeo_algo.evaluate.evaluate" in out
