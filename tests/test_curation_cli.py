"""The curation commands: ``laeo reference scores|bc`` (reference scores into the recipe files),
``laeo-data cards`` and ``laeo-data fresh-load`` (the dataset cards' facts), where they write
(``--out`` / ``--project-results``), their bad-input errors, and the deprecated module names.

The measurements themselves (hundreds of evaluation episodes, BC training) are replaced by
stand-ins; what they write, and where, is real, into a copy of the recipe folder."""

from __future__ import annotations

import argparse
import importlib
import json
import shutil
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from laeo_algo import measure_reference
from laeo_algo.cli import main as laeo
from laeo_data import cli_common, paths, recipes
from laeo_data.cli import main as laeo_data_main

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow

ROOT = Path(__file__).resolve().parents[1]
NAME = "fetch_push_hard"  # a v2 recipe: noise-free checkpoints, no shipped actors needed


@pytest.fixture
def recipe_copy(tmp_path, monkeypatch):
    """A writable copy of the recipe folder, used by every recipe lookup of the test."""
    src = paths.recipe_dir()
    dst = tmp_path / "datasets"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("agents", "*.md"))
    (dst / "agents").symlink_to(src / "agents")
    monkeypatch.setattr(recipes, "recipe_dir", lambda: dst)
    monkeypatch.setattr(paths, "recipe_dir", lambda: dst)
    return dst


@pytest.fixture
def results(tmp_path, monkeypatch):
    """The default results folder of the test ($LAEO_RESULTS_DIR)."""
    out = tmp_path / "results"
    monkeypatch.setenv("LAEO_RESULTS_DIR", str(out))
    return out


def _fake_scores(calls):
    def measure(env_id, env_kwargs=None, *, episodes, seed):
        calls.append((env_id, json.dumps(env_kwargs, sort_keys=True)))
        return {
            "random": 0.02,
            "random_se": 0.014,
            "expert": 0.97,
            "expert_se": 0.017,
            "random_return": 0.5,
            "expert_return": 30.0,
            "reset_successes": 1,
            "episodes": episodes,
            "seed": seed,
            "protocol": f"stand-in protocol in {env_id}",
        }

    return measure


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_reference_scores_write_the_recipe_and_merge_the_results(
    recipe_copy, results, monkeypatch, capsys
):
    calls = []
    monkeypatch.setattr(measure_reference, "measure", _fake_scores(calls))
    before = json.loads((recipe_copy / f"{NAME}.json").read_text())["reference_scores"]
    results.mkdir()
    (results / "reference_scores.json").write_text(json.dumps([{"name": "other", "x": 1}]))
    # The _small variant shares its base's env: measured once.
    assert laeo(["reference", "scores", NAME, f"{NAME}_small", "--write", "--episodes", "60"]) == 0
    assert len(calls) == 1
    out = capsys.readouterr().out
    assert f"| `{NAME}` |" in out and "2.0% ± 1.4%" in out and "97.0% ± 1.7%" in out
    rows = json.loads((results / "reference_scores.json").read_text())
    assert [r["name"] for r in rows] == sorted(["other", NAME, f"{NAME}_small"])
    stored = json.loads((recipe_copy / f"{NAME}.json").read_text())["reference_scores"]
    assert (stored["random"], stored["expert"], stored["episodes"]) == (0.02, 0.97, 60)
    assert (stored["bc_mean"], stored["bc_se"]) == (before["bc_mean"], before["bc_se"])
    assert stored["measured_by"].startswith("laeo reference scores --write")
    # The recipe reads back, and the repository's own file is untouched.
    assert recipes.get_recipe(NAME).reference_scores["expert"] == 0.97
    assert (
        json.loads((ROOT / "datasets" / f"{NAME}.json").read_text())["reference_scores"] == before
    )


def test_reference_scores_bad_input_is_one_line_before_any_measurement(
    recipe_copy, results, monkeypatch, capsys, tmp_path
):
    monkeypatch.setattr(measure_reference, "measure", lambda *a, **k: pytest.fail("measured"))
    with pytest.raises(SystemExit) as exc:
        laeo(["reference", "scores", NAME, "--episodes", "10"])
    assert exc.value.code == 2 and "at least 50" in capsys.readouterr().err
    assert laeo(["reference", "scores", "fetch_psh_hard"]) == 2
    assert "did you mean 'fetch_push_hard'" in _error(capsys)
    (tmp_path / "a_file").write_text("")
    assert laeo(["reference", "scores", NAME, "--out", str(tmp_path / "a_file")]) == 2
    assert "is a file, not a directory" in _error(capsys)
    with pytest.raises(SystemExit):  # one place at a time
        laeo(["reference", "scores", "--out", str(tmp_path), "--project-results"])
    assert not results.exists()


def _fake_bc(name, *, preset, steps, seeds, episodes):
    return {
        "name": name,
        "version": recipes.get_recipe(name).version,
        "dataset_sha256": "ab" * 32,
        "bc_rates": [0.1, 0.2, 0.3],
        "bc_mean": 0.2,
        "bc_se": 0.0577,
        "seconds": 1.0,
        "bc_protocol": f"stand-in, seeds {list(seeds)}",
    }


def test_reference_bc_writes_the_recipe_and_checks_write_before_training(
    recipe_copy, results, monkeypatch, capsys
):
    monkeypatch.setattr(measure_reference, "measure_bc", _fake_bc)
    assert laeo(["reference", "bc", NAME, "--write"]) == 0
    assert "| `fetch_push_hard` | 20.0% ± 5.8% | 10%, 20%, 30% |" in capsys.readouterr().out
    stored = json.loads((recipe_copy / f"{NAME}.json").read_text())["reference_scores"]
    assert (stored["bc_mean"], stored["bc_se"], stored["bc_rates"]) == (
        0.2,
        0.0577,
        [0.1, 0.2, 0.3],
    )
    assert stored["bc_protocol"].endswith("dataset content sha256 " + "ab" * 32)
    assert [r["name"] for r in json.loads((results / "reference_bc.json").read_text())] == [NAME]

    monkeypatch.setattr(measure_reference, "measure_bc", lambda *a, **k: pytest.fail("trained"))
    assert laeo(["reference", "bc", f"{NAME}_small", "--write"]) == 2
    assert "paper-size dataset, not a _small variant" in _error(capsys)
    raw = json.loads((recipe_copy / f"{NAME}.json").read_text())
    raw.pop("reference_scores")
    recipes.write_recipe_file(recipe_copy / f"{NAME}.json", raw)
    assert laeo(["reference", "bc", NAME, "--write"]) == 2
    assert f"laeo reference scores {NAME} --write" in _error(capsys)
    assert laeo(["reference", "bc", NAME, "--seeds", "0", "0"]) == 2
    assert "each training seed once" in _error(capsys)
    assert laeo(["reference", "bc", NAME, "--preset", "smal"]) == 2
    assert "did you mean 'small'" in _error(capsys)


def test_measure_bc_takes_mean_and_standard_error_over_seeds(monkeypatch):
    import laeo_algo.api
    import laeo_data

    rates = iter([0.2, 0.4, 0.5])

    class Env:
        def close(self):
            pass

    fake = SimpleNamespace(metadata={"content_sha256": "cd" * 32})
    monkeypatch.setattr(laeo_data, "load", lambda name, quiet: fake)
    monkeypatch.setattr(laeo_algo.api, "fit", lambda *a, **k: "agent")
    monkeypatch.setattr(measure_reference, "make_env", lambda *a, **k: Env())
    monkeypatch.setattr(
        measure_reference,
        "evaluate",
        lambda agent, env, episodes, seed: SimpleNamespace(success_rate=next(rates)),
    )
    two = measure_reference.measure_bc(NAME, seeds=[0, 1], episodes=5)
    assert two["bc_rates"] == [0.2, 0.4] and two["bc_mean"] == pytest.approx(0.3)
    assert two["bc_se"] == pytest.approx(0.1)
    assert "training seeds [0, 1]" in two["bc_protocol"] and "over 5 episodes" in two["bc_protocol"]
    one = measure_reference.measure_bc(NAME, seeds=[7], episodes=5)
    assert (one["bc_mean"], one["bc_se"]) == (0.5, None)  # one seed: no standard error


def test_results_go_outside_the_checkout_unless_the_project_is_asked_for(monkeypatch, tmp_path):
    def out(**kw):
        return cli_common.results_out(
            argparse.Namespace(**({"out": None, "project_results": None} | kw))
        )

    monkeypatch.delenv("LAEO_RESULTS_DIR", raising=False)
    assert out() == Path("~/.laeo/results").expanduser()
    monkeypatch.setenv("LAEO_RESULTS_DIR", str(tmp_path))
    assert out() == tmp_path
    assert out(out=str(tmp_path / "x")) == tmp_path / "x"
    assert out(project_results="benchmarks/results") == ROOT / "benchmarks" / "results"
    monkeypatch.setattr(paths, "checkout_dir", lambda: None)  # an installed wheel
    with pytest.raises(cli_common.UsageError, match="installed from a wheel; pass --out DIR"):
        out(project_results="docs/results")


def test_recipe_cards_need_no_build(recipe_copy, results, capsys):
    assert laeo_data_main(["cards", "--recipes"]) == 0
    out = capsys.readouterr().out
    rows = json.loads((results / "dataset_cards_recipes.json").read_text())
    paper = [r for r in recipes.all_recipes() if not r.name.endswith(recipes.SMALL_SUFFIX)]
    assert len(rows) == len(paper) and rows[0]["version"] == max(r.version for r in paper)
    assert {"name", "frozen_success_rate", "fingerprint", "random", "bc_mean"} <= set(rows[0])
    assert out.count("\n| `") == len(rows)
    assert laeo_data_main(["cards", "--recipes", NAME]) == 2
    assert "give it no names" in _error(capsys)


def test_recipe_cards_name_each_behaviour_model_by_its_version():
    from laeo_data.curation import behaviour_label, recipe_card

    assert recipe_card(recipes.get_recipe("fetch_push_medium", 1))["behaviour"] == "v1 noise"
    assert recipe_card(recipes.get_recipe("fetch_push_medium", 2))["behaviour"] == "v2 checkpoints"
    v3 = recipe_card(recipes.get_recipe("fetch_push_medium", 3))["behaviour"]
    assert v3 == "policy fetch_push/block, checkpoints 440,000-540,000"
    weighted = {"kind": "policy", "run": "r", "checkpoints": [{"env_steps": 5, "share": 2.0}]}
    assert behaviour_label(weighted) == "policy r, +1 weighted"
    assert (
        behaviour_label({"kind": "policy", "files": ["a.npz", "b.npz"]}) == "policy 2 actor files"
    )


class _Split:
    def __init__(self, episodes):
        self.num_episodes, self.num_transitions = episodes, 10 * episodes
        self.observations, self.actions = np.zeros((11 * episodes, 3)), np.zeros((10 * episodes, 2))
        self.success, self.qpos, self.qvel, self.images = None, None, None, None


def _fake_dataset(name):
    recipe = recipes.get_recipe(name)
    return SimpleNamespace(
        name=name,
        env_id=recipe.env_id,
        train=_Split(9),
        val=_Split(1),
        success_examples=[0] * 5,
        metadata={
            "success_rate": 0.1,
            "fingerprint": {"sha256": "ef" * 32, "matches": True},
            "fingerprint_check": {"matches": True},
            "build_seconds": 12.0,
            "dataset_version": recipe.version,
            "package_versions": {"numpy": "x"},
            "content_sha256": "01" * 32,
        },
    )


def test_cards_of_built_datasets(tmp_path, results, monkeypatch, capsys):
    import laeo_data.catalog

    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setenv("LAEO_DATA_DIR", str(data))
    assert laeo_data_main(["cards"]) == 2
    assert "no named dataset is built" in _error(capsys)
    assert laeo_data_main(["cards", NAME]) == 1
    assert f"{NAME} is not built in {data}" in _error(capsys)
    (data / recipes.get_recipe(NAME).file_name).write_bytes(b"x" * 1000)
    monkeypatch.setattr(laeo_data.catalog, "load", lambda path, quiet: _fake_dataset(NAME))
    assert laeo_data_main(["cards"]) == 0  # every built one
    assert (
        "| `fetch_push_hard` | `LAEO/FetchPush-v0` | 10 | 100 | 10.0% |" in capsys.readouterr().out
    )
    (row,) = json.loads((results / "dataset_cards.json").read_text())
    assert (row["episodes"], row["fingerprint_matches"], row["success_examples"]) == (10, True, 5)
    assert row["raw_mb"] == pytest.approx((110 * 3 + 100 * 2) * 8 / 1e6)


def test_fresh_load_records_the_warnings_of_a_fresh_build(tmp_path, results, monkeypatch, capsys):
    import laeo_data.catalog

    data = tmp_path / "data"
    monkeypatch.setenv("LAEO_DATA_DIR", str(data))

    def load(name):
        warnings.warn("a stand-in build warning", UserWarning, stacklevel=1)
        return _fake_dataset(name)

    monkeypatch.setattr(laeo_data.catalog, "load", load)
    results.mkdir()
    (results / "fresh_load.json").write_text(json.dumps({"earlier-v1": {"kept": True}}))
    assert laeo_data_main(["fresh-load", NAME]) == 0
    rows = json.loads((results / "fresh_load.json").read_text())
    key = f"{NAME}-v{recipes.get_recipe(NAME).version}"
    assert set(rows) == {"earlier-v1", key}
    assert rows[key]["warnings"] == ["UserWarning: a stand-in build warning"]
    assert rows[key]["episodes"] == 10 and rows[key]["content_sha256"] == "01" * 32
    assert key in capsys.readouterr().out
    data.mkdir()
    (data / recipes.get_recipe(NAME).file_name).write_bytes(b"")  # not fresh any more
    assert laeo_data_main(["fresh-load", NAME]) == 2
    err = _error(capsys)
    assert "already built" in err and "LAEO_DATA_DIR=$(mktemp -d)" in err
    assert laeo_data_main(["fresh-load", "no_such_set"]) == 2
    assert "not a named dataset" in _error(capsys)


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [
        ("laeo_data.reference", "laeo_data.reference_scores", ["normalized_score", "EVAL_SEED"]),
        ("laeo_algo.reference", "laeo_algo.measure_reference", ["measure"]),
    ],
)
def test_the_old_reference_modules_warn_and_re_export(old, new, names, monkeypatch):
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=f"{old} is now {new}"):
        module = importlib.import_module(old)
    target = importlib.import_module(new)
    for name in names:
        assert getattr(module, name) is getattr(target, name)
    # The package attribute is still the function: import names from the new module.
    import laeo_data

    assert callable(laeo_data.reference_scores)
