"""The experiments API for studies: one cell with changed settings (``run_cell``), the JSON-lines
record store that resumes (``RecordStore``), seed statistics of its records, ``laeo
investigate`` on top of them, the planner's measured machine rates, and where results go."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from laeo_algo.cli import main as laeo
from laeo_algo.experiments import runner
from laeo_algo.experiments.cli import INVESTIGATE_FILE, INVESTIGATE_KEY, investigation_table
from laeo_algo.experiments.plan import plan
from laeo_algo.experiments.rates import (
    BENCH_DIR,
    CPU_RESULTS_DIR,
    RATES_FILE,
    derive_machine_rates,
    load_machine_rates,
)
from laeo_algo.experiments.records import RecordStore, seed_stats
from laeo_algo.experiments.specs import SCALES, Cell, settings_label

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow

ROOT = Path(__file__).resolve().parents[1]


def _rec(seed, rate, sha="a" * 64, settings="as the scale", **kw):
    return {
        "dataset": "fetch_push_hard",
        "method": "laeo",
        "steps": 20_000,
        "seed": seed,
        "settings": settings,
        "dataset_sha256": sha,
        "success_rate": rate,
        "curve": [
            {"steps": 10_000, "success_rate": rate / 2},
            {"steps": 20_000, "success_rate": rate},
        ],
        **kw,
    }


def test_the_record_store_appends_atomically_and_keeps_old_lines_byte_for_byte(tmp_path):
    path = tmp_path / "runs.jsonl"
    old = '{"seed": 0,   "dataset": "d", "settings": "as the scale", "x": 1}\n'
    path.write_text(old)
    store = RecordStore(path, ("dataset", "seed", "settings"))
    assert store.has({"dataset": "d", "seed": 0, "settings": "as the scale"})
    assert not store.has({"dataset": "d", "seed": 1, "settings": "as the scale"})
    store.add({"dataset": "d", "seed": 1, "settings": "as the scale", "curve": [1, 2]})
    text = path.read_text()
    assert text.startswith(old) and text.count("\n") == 2
    assert json.loads(text.splitlines()[1]) == {
        "curve": [1, 2],
        "dataset": "d",
        "seed": 1,
        "settings": "as the scale",
    }
    assert [r["seed"] for r in store.records()] == [0, 1]
    assert not list(tmp_path.glob(".*.tmp"))  # no temp file left behind
    with pytest.raises(ValueError, match=r"lacks the key field\(s\) \['settings'\]"):
        store.add({"dataset": "d", "seed": 2})
    path.write_text(text + "{not json\n")
    with pytest.raises(ValueError, match=r"runs.jsonl line 3 is not a JSON record"):
        store.records()
    with pytest.raises(ValueError, match="at least one key field"):
        RecordStore(path, ())
    assert RecordStore(tmp_path / "none.jsonl", ("seed",)).records() == []


def test_seed_stats_group_records_and_follow_the_single_seed_convention():
    records = [_rec(0, 0.2), _rec(1, 0.4), _rec(0, 0.9, settings="repr_dim=32")]
    stats = seed_stats(records, ("dataset", "settings"))
    assert list(stats) == [("fetch_push_hard", "as the scale"), ("fetch_push_hard", "repr_dim=32")]
    two, one = stats.values()
    assert two.mean == pytest.approx(0.3) and two.stderr == pytest.approx(0.1)
    assert two.seeds == (0, 1)
    assert one.n == 1 and one.stderr_or_none() is None
    table = investigation_table(records)
    assert (
        "| fetch_push_hard | laeo | 20,000 | as the scale | 2 | 30.0 ± 10.0% | 15% → 30% |" in table
    )
    assert "| repr_dim=32 | 1 | 90.0 ± —% |" in table


def test_the_committed_investigation_records_read_and_summarise():
    store = RecordStore(ROOT / "benchmarks" / "results" / INVESTIGATE_FILE, INVESTIGATE_KEY)
    records = store.records()
    assert len(store.keys()) == len(records) > 0  # one record per key
    table = investigation_table(records)
    assert "| fetch_push_hard | laeo | 20,000 | actor_variant='logsumexp' | 3 |" in table


def test_settings_name_the_cell_and_leave_the_experiments_keys_alone():
    cpu = SCALES["cpu"]
    plain = Cell("x", "g", "fetch_push_hard", "laeo", 0)
    changed = Cell("x", "g", "fetch_push_hard", "laeo", 0, settings=(("repr_dim", 32),))
    assert plain.fit_key(cpu) == "fetch_push_hard|laeo|small|20000|s0|nall"
    assert changed.fit_key(cpu) == "fetch_push_hard|laeo|small|20000|s0|nall|repr_dim=32"
    assert changed.overrides == {"repr_dim": 32}
    variant = Cell("x", "g", "fetch_push_hard", "laeo", 0, variant="laeo_td", settings=(("a", 1),))
    assert variant.overrides == {"critic_variant": "td_infonce", "a": 1}
    assert settings_label({}) == "as the scale"
    assert settings_label({"b": "x", "a": 1.5}) == "a=1.5, b='x'"
    # A name that pins its own version keeps it; a plain name gets the scale's pin.
    assert cpu.dataset_ref("fetch_push_medium_small-v1") == "fetch_push_medium_small-v1"


def test_run_cell_runs_one_changed_cell_as_the_runner_does(monkeypatch):
    seen = {}

    def fake_run_fit(cell, targets, scale, data_root, after_fit=None):
        seen.update(cell=cell, targets=targets, scale=scale, root=data_root, after=after_fit)
        return [{"key": "k", "success_rate": 0.5, "method": cell.label}]

    monkeypatch.setattr(runner, "run_fit", fake_run_fit)
    rec = runner.run_cell(
        "fetch_push_hard",
        "laeo",
        seed=3,
        steps=8_000,
        points=8,
        episodes=20,
        settings={"repr_dim": 32, "actor_variant": "logsumexp"},
        data_root="/data",
    )
    assert rec["settings"] == "actor_variant='logsumexp', repr_dim=32" and rec["seconds"] >= 0
    cell, scale = seen["cell"], seen["scale"]
    assert (cell.dataset, cell.method, cell.seed, seen["root"]) == (
        "fetch_push_hard",
        "laeo",
        3,
        "/data",
    )
    assert cell.overrides == {"actor_variant": "logsumexp", "repr_dim": 32}
    assert (cell.steps(scale), scale.curve_points, scale.eval_episodes) == (8_000, 8, 20)
    assert (scale.preset, scale.compute_dtype) == ("small", "bfloat16")  # the cpu scale's
    assert [t.label for t in seen["targets"]] == ["default"]
    with pytest.raises(ValueError, match="curve_points must be at least 1"):
        runner.run_cell("fetch_push_hard", points=0)
    with pytest.raises(ValueError, match="not a variant of method 'bc'"):
        runner.run_cell("fetch_push_hard", "bc", variant="laeo_td")


def _fake_investigation(monkeypatch, tmp_path):
    import laeo_data.build
    import laeo_data.format

    calls = []

    def fake_run_cell(dataset, method, *, seed, steps, settings, **kw):
        calls.append(seed)
        return _rec(seed, 0.25 * (seed + 1), steps=steps, settings=settings_label(settings))

    monkeypatch.setattr(laeo_data.build, "build", lambda name, root=None: tmp_path / "d.h5")
    monkeypatch.setattr(laeo_data.format, "content_hash", lambda path: "a" * 64)
    monkeypatch.setattr(runner, "run_cell", fake_run_cell)
    return calls


def test_investigate_appends_each_run_and_skips_what_is_on_file(tmp_path, monkeypatch, capsys):
    calls = _fake_investigation(monkeypatch, tmp_path)
    monkeypatch.setenv("LAEO_RESULTS_DIR", str(tmp_path / "results"))
    args = ["investigate", "fetch_push_hard", "--seeds", "0", "1", "--set", "repr_dim=32"]
    assert laeo(args) == 0
    out = capsys.readouterr().out
    assert "fetch_push_hard laeo [repr_dim=32] seed 1: 25% -> 50%" in out
    assert "| repr_dim=32 | 2 | 37.5 ± 12.5% |" in out
    store = tmp_path / "results" / INVESTIGATE_FILE
    assert [json.loads(x)["seed"] for x in store.read_text().splitlines()] == [0, 1]
    assert laeo([*args, "--seeds", "1", "2"]) == 0  # seed 1 is on file: only seed 2 runs
    assert calls == [0, 1, 2]
    assert "seed 1: on file, skipped" in capsys.readouterr().out
    assert laeo(["investigate", "--summary", "--out", str(tmp_path / "empty")]) == 0
    assert "no records in" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fetch_push_hard", "--set", "repr_dims=32"], "did you mean 'repr_dim'"),
        (["fetch_push_hard", "--method", "bc", "--diagnose"], "--diagnose reads LAEO's critic"),
        (["fetch_push_hard", "--method", "bcc"], "did you mean 'bc'"),
        (["fetch_push_hard", "--method", "bc", "--variant", "laeo_td"], "variant of laeo"),
        (["fetch_psh_hard"], "did you mean 'fetch_push_hard'"),
        (["fetch_push_hard", "--seeds", "0", "0"], "each training seed once"),
        (["fetch_push_hard", "--steps", "1000", "--points", "3"], "whole jitted calls of 50"),
        (["fetch_push_hard-v9"], "has no version 9"),
        ([], "needs a dataset (or --summary)"),
    ],
)
def test_investigate_bad_input_is_one_line_before_any_work(
    args, message, tmp_path, monkeypatch, capsys
):
    _fake_investigation(monkeypatch, tmp_path)
    monkeypatch.setattr(runner, "run_cell", lambda *a, **k: pytest.fail("ran"))
    assert laeo(["investigate", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / INVESTIGATE_FILE).exists()


def test_the_packaged_machine_rates_are_the_committed_benchmarks():
    derived = derive_machine_rates(ROOT / BENCH_DIR, ROOT / CPU_RESULTS_DIR)
    packaged = json.loads(RATES_FILE.read_text())
    assert packaged == derived, (
        "laeo_algo/experiments/machine_rates.json differs from what benchmarks/results and "
        "docs/results/cpu give; rewrite it: python -m laeo_algo.experiments.rates"
    )
    rates = load_machine_rates()
    for scale in SCALES.values():  # every run the scales plan has a rate
        for images in (False, True):
            assert (
                scale.preset,
                images,
                scale.compute_dtype or "float32",
            ) in rates.train_steps_per_s
    assert rates.method_cost["laeo"] == 1.0 and 0 < rates.method_cost["bc"] < 1
    assert set(rates.eval_s_per_episode) == {(False, False), (False, True), (True, False)}
    assert rates.build_episodes_per_s[False] > rates.build_episodes_per_s[True] > 0


def test_a_bad_rates_file_is_one_clear_error(tmp_path):
    bad = tmp_path / "rates.json"
    bad.write_text('{"train_steps_per_s": []}')
    with pytest.raises(ValueError, match=r"rates.json is not a machine-rates file"):
        load_machine_rates(bad)
    bad.write_text("{")
    with pytest.raises(ValueError, match="is not valid JSON"):
        load_machine_rates(bad)


def test_experiments_write_outside_the_checkout_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LAEO_RESULTS_DIR", str(tmp_path / "mine"))
    text = plan(["random_x"], "tiny", data_root=tmp_path / "none")
    assert text.splitlines()[0].endswith(f"results in {tmp_path / 'mine'}")
    assert laeo(["reproduce", "random_x", "--scale", "tiny", "--plan"]) == 0
    assert f"results in {tmp_path / 'mine'}" in capsys.readouterr().out
    # The project's own tables: docs/results of this checkout, only when asked for.
    assert laeo(["reproduce", "random_x", "--scale", "tiny", "--plan", "--project-results"]) == 0
    assert f"results in {ROOT / 'docs' / 'results'}" in capsys.readouterr().out
    assert laeo(["reproduce-report", "--scale", "tiny"]) == 1  # nothing in the default folder
    assert f"no experiment results in {tmp_path / 'mine' / 'tiny'}" in capsys.readouterr().err
    assert not (tmp_path / "mine").exists()
    assert laeo(["reproduce", "benchmark", "--rows", "Fetch Push", "--plan"]) == 2
    assert "--rows: unknown row(s) ['Fetch Push']" in capsys.readouterr().err


@pytest.mark.slow  # builds a small dataset and trains
def test_run_cell_and_investigate_really_train_and_resume(build_small, built_root, tmp_path):
    rec = runner.run_cell(
        "fetch_reach_medium_small",
        "laeo",
        scale="tiny",
        points=2,
        settings={"repr_dim": 16},
        data_root=built_root,
    )
    assert rec["settings"] == "repr_dim=16" and rec["config"]["repr_dim"] == 16
    assert [p["steps"] for p in rec["curve"]] == [50, 100]
    assert len(rec["dataset_sha256"]) == 64 and rec["episodes"] == len(rec["successes"])
    args = ["investigate", "fetch_reach_medium_small", "--scale", "tiny", "--points", "2"]
    args += ["--diagnose", "--data-dir", str(built_root), "--out", str(tmp_path)]
    assert laeo(args) == 0
    (stored,) = RecordStore(tmp_path / INVESTIGATE_FILE, INVESTIGATE_KEY).records()
    assert set(stored["diagnosis"]) >= {"Q(data actions, succeeding episodes)"}
    assert laeo(args) == 0  # on file: nothing retrained
    assert len(RecordStore(tmp_path / INVESTIGATE_FILE, INVESTIGATE_KEY).records()) == 1
