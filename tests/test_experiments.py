"""The experiments pipeline: cell planning, statistics, a tiny end-to-end run, and the committed
results regenerating their committed tables and figures byte for byte."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from laeo_algo.experiments import EXPERIMENTS, SCALES, render, run_experiments, write_report
from laeo_algo.experiments import runner as runner_mod
from laeo_algo.experiments.plan import plan
from laeo_algo.experiments.records import record_key
from laeo_algo.experiments.report import cell_stats, experiment_table, readme_block
from laeo_algo.experiments.specs import experiment_cells, is_image_dataset

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def test_shared_runs_have_one_fit_key_and_distinct_records():
    cpu = SCALES["cpu"]
    cells = experiment_cells(list(EXPERIMENTS), cpu)

    def key(exp, group, method="laeo", seed=0):
        (c,) = [
            c
            for c in cells
            if (c.experiment, c.group, c.method, c.seed) == (exp, group, method, seed)
        ]
        return c.fit_key(cpu)

    # The benchmark's FetchPush-image run is the examples study's "all" and the size study's
    # 3,966-episode point (the cpu scale's FetchPush-image set is the paper's 0.1x).
    assert key("benchmark", "FetchPush-image") == key("success_examples", "all")
    assert key("benchmark", "FetchPush-image") == key("dataset_size", "3,966 episodes (0.1x)")
    assert key("success_examples", "1") != key("success_examples", "all")
    assert key("benchmark", "FetchPush") != key("benchmark", "FetchPush", seed=1)
    # The multitask study plans over RandomX LAEO critics: the RandomX study's runs (same fit,
    # other records), unless the scale trains the critics CEM plans over longer.
    longer = dataclasses.replace(cpu, cem_critic_steps=12_000)
    for scale, shared in ((cpu, True), (SCALES["paper"], True), (longer, False)):
        both = experiment_cells(["random_x", "multitask"], scale)
        rx = next(c for c in both if c.experiment == "random_x" and c.method == "laeo")
        mt = next(c for c in both if c.experiment == "multitask" and c.seed == rx.seed)
        assert (rx.fit_key(scale) == mt.fit_key(scale)) == shared
        assert mt.steps(scale) == (scale.cem_critic_steps or scale.state_steps)
    keys = {record_key(c.fit_key(cpu), t, cpu) for c in cells for t in c.evals}
    assert len(keys) == len({(c.fit_key(cpu), t) for c in cells for t in c.evals})
    # Image datasets train for the image budget.
    assert cpu.steps_for("fetch_push_image_medium_small") == cpu.image_steps
    assert cpu.steps_for("fetch_push_medium_small") == cpu.state_steps


def test_every_experiment_has_seeds_and_the_cpu_and_paper_scales_use_large_datasets():
    from laeo_data.recipes import get_recipe

    for scale in ("cpu", "paper"):
        sc = SCALES[scale]
        assert len(sc.seeds) >= 5
        for name, exp in EXPERIMENTS.items():
            cells = exp.cells(sc)
            assert cells, name
            assert {c.method for c in cells} <= {"laeo", "oril", "purl", "bc", "gcrl", "bc_success"}
            assert all(not c.variant or c.method == "laeo" for c in cells), name
            for c in cells:
                if name != "dataset_size":  # the size study spans sizes on purpose
                    assert get_recipe(c.dataset).total_episodes >= 3_966, c
                assert not c.dataset.endswith("_small") or name == "dataset_size", c
    # The cpu scale: state runs 5 seeds (data quality 3); image runs LAEO and ORIL, 3 seeds,
    # except the headline occluded-camera comparison (5 seeds).
    cpu = SCALES["cpu"]
    seeds_of: dict[tuple[str, str, str], set[int]] = {}
    for c in experiment_cells(list(EXPERIMENTS), cpu):
        seeds_of.setdefault((c.experiment, c.group, c.method), set()).add(c.seed)
        assert not is_image_dataset(c.dataset) or c.method in ("laeo", "oril"), c
    for (experiment, group, method), seeds in seeds_of.items():
        dataset = next(c.dataset for c in EXPERIMENTS[experiment].cells(cpu) if c.group == group)
        if experiment in ("partial_observability", "benchmark", "random_x") and not (
            is_image_dataset(dataset) and experiment == "benchmark"
        ):
            expected = 5
        elif experiment == "multitask":
            expected = len(cpu.multitask_seeds)
        else:
            expected = 3
        assert seeds == set(range(expected)), (experiment, group, method, seeds)
    occluded = EXPERIMENTS["partial_observability"].cells(cpu)
    assert {c.seed for c in occluded} == set(range(5))
    assert {c.dataset for c in occluded} == {"fetch_push_occluded_0.1x"}
    assert len(SCALES["paper"].multitask_seeds) == 8
    with pytest.raises(KeyError, match="unknown experiment"):
        experiment_cells(["nope"], SCALES["cpu"])


def test_cell_stats_are_mean_and_standard_error_over_seeds():
    recs = [{"success_rate": r} for r in (0.2, 0.4, 0.9)]
    mean, se, n = cell_stats(recs)
    assert n == 3
    assert mean == pytest.approx(0.5)
    assert se == pytest.approx(np.std([0.2, 0.4, 0.9], ddof=1) / np.sqrt(3))
    assert cell_stats([])[2] == 0


def _payload(records, planned=2):
    return {
        "experiment": "partial_observability",
        "number": 5,
        "title": "T",
        "claim": "C",
        "methods": ["laeo", "oril"],
        "rows": ["X"],
        "plot": "bars",
        "x_label": "",
        "x_values": {},
        "scale": SCALES["cpu"].to_dict() | {"seeds": [0]},
        "planned_records": planned,
        "records": records,
    }


def test_table_marks_missing_and_incomplete_cells():
    rec = {
        "row": "X",
        "method": "laeo",
        "success_rate": 0.3,
        "episodes": 10,
        "steps": 500,
        "dataset": "d",
        "fit_key": "k",
        "key": "k|e",
        "train_seconds": 60.0,
        "eval_seconds": 6.0,
    }
    text = experiment_table(_payload([rec]))
    assert "| X | 30.0 | — |" in text
    assert "Incomplete: 1 of 2" in text
    assert "compute 1.1 min" in text


def test_a_corrupt_results_file_gets_a_clear_error(tmp_path):
    (tmp_path / "cpu").mkdir()
    (tmp_path / "cpu" / "benchmark.json").write_text('{"records": [')
    with pytest.raises(ValueError, match=r"not valid JSON.*delete it"):
        run_experiments(["benchmark"], "cpu", tmp_path, progress=False)


@pytest.mark.slow
def test_every_experiment_runs_at_tiny_scale_and_resumes(built_root, tmp_path, monkeypatch):
    # Two worker processes (one per core; the runs are compile-bound and single-threaded); the
    # in-process path (jobs=1) runs below, on the resume and on the interrupted forced rerun.
    paths = run_experiments(None, "tiny", tmp_path, jobs=2, data_root=built_root, progress=False)
    assert set(paths) == set(EXPERIMENTS)
    for name, path in paths.items():
        payload = json.loads(path.read_text())
        assert payload["records"], name
        assert len(payload["records"]) == payload["planned_records"], name
        for rec in payload["records"]:
            assert rec["success_rate"] == pytest.approx(sum(rec["successes"]) / rec["episodes"])
            assert rec["episodes"] == len(rec["successes"]) >= 1
            assert len(rec["dataset_sha256"]) == 64, name
    mt = json.loads(paths["multitask"].read_text())
    assert {r["method"] for r in mt["records"]} == {"cem", "random"}
    assert len({r["row"] for r in mt["records"]}) == 6
    # Trained-policy records carry the learning curve; its last point is the end of training.
    bench = json.loads(paths["benchmark"].read_text())["records"]
    assert bench and all(len(r["curve"]) == SCALES["tiny"].curve_points for r in bench)
    for rec in bench:
        assert [p["steps"] for p in rec["curve"]] == [rec["steps"] // 2, rec["steps"]]
        assert all(0.0 <= p["success_rate"] <= 1.0 for p in rec["curve"])
    assert all("curve" not in r for r in mt["records"])  # planners: the end only
    # The plan sees every record measured on the builds in place: nothing left to train.
    text = plan(None, "tiny", tmp_path, data_root=built_root)
    assert text.count(": 0 training runs to do") == len(EXPERIMENTS), text
    # A second run finds every result on disk and trains nothing.
    monkeypatch.setattr(runner_mod, "run_fit", lambda *a, **k: pytest.fail("retrained"))
    run_experiments(None, "tiny", tmp_path, data_root=built_root, progress=False)
    # A forced rerun that dies keeps every record already on disk.
    before = {n: json.loads(p.read_text())["records"] for n, p in paths.items()}

    def crash(*args, **kwargs):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(runner_mod, "run_fit", crash)
    with pytest.raises(RuntimeError, match="interrupted"):
        run_experiments(None, "tiny", tmp_path, data_root=built_root, force=True, progress=False)
    assert {n: json.loads(p.read_text())["records"] for n, p in paths.items()} == before
    # A record measured on another build of its dataset is recomputed, not reused.
    payload = json.loads(paths["random_x"].read_text())
    payload["records"][0]["dataset_sha256"] = "0" * 64
    paths["random_x"].write_text(json.dumps(payload))
    with pytest.raises(RuntimeError, match="interrupted"):
        run_experiments(["random_x"], "tiny", tmp_path, data_root=built_root, progress=False)
    monkeypatch.setattr(runner_mod, "run_fit", lambda *a, **k: pytest.fail("retrained"))
    run_experiments(["benchmark"], "tiny", tmp_path, data_root=built_root, progress=False)
    payload["records"] = before["random_x"]  # the file as it was, for the report below
    paths["random_x"].write_text(json.dumps(payload))
    # The report renders every experiment, deterministically.
    (tmp_path / "README.md").write_text(
        "x\n<!-- results:tiny:begin -->\n<!-- results:tiny:end -->\n"
    )
    written = write_report(tmp_path, "tiny")
    figures = {p.name for p in written if p.suffix == ".png"}
    assert {f"{n}.png" for n in EXPERIMENTS} <= figures
    # A learning-curve figure for every experiment whose records carry curves: the trained
    # policy on its dataset's own env (not planners, not RandomX's evaluations elsewhere).
    with_curves = {n for n in EXPERIMENTS if n not in ("multitask", "v3_multitask", "random_x")}
    assert {f"{n}_curves.png" for n in with_curves} == figures - {f"{n}.png" for n in EXPERIMENTS}
    tables = (tmp_path / "tiny" / "tables.md").read_text()
    assert "### The claims, point by point" in tables and "LAEO (FetchReach)" in tables
    assert render(tmp_path, "tiny") == render(tmp_path, "tiny")
    block = readme_block((tmp_path / "README.md").read_text(), "tiny")
    assert block == (tmp_path / "tiny" / "tables.md").read_text().strip("\n")


def test_committed_cpu_results_regenerate_the_committed_tables_and_figures():
    from PIL import Image

    files = render(RESULTS, "cpu")
    tables = files.pop("cpu/tables.md")
    committed_tables = (RESULTS / "cpu" / "tables.md").read_text()
    assert committed_tables.encode().replace(b"\r\n", b"\n") == tables
    block = readme_block((RESULTS / "README.md").read_text(), "cpu")
    assert block == tables.decode().strip("\n")
    drawn_with = files.pop("cpu/figures.txt")
    same_matplotlib = (RESULTS / "cpu" / "figures.txt").read_bytes() == drawn_with
    for rel, content in files.items():
        committed = RESULTS / rel
        assert committed.exists(), f"{rel} is not committed; run `laeo reproduce-report`"
        if same_matplotlib:
            assert committed.read_bytes() == content, f"{rel} differs from what its JSON renders"
        else:  # another matplotlib draws text a little differently: same plot, near pixels
            a = np.asarray(Image.open(committed).convert("RGB"), dtype=np.float64)
            b = np.asarray(Image.open(io.BytesIO(content)).convert("RGB"), dtype=np.float64)
            assert a.shape == b.shape and np.abs(a - b).mean() < 8.0, rel


def test_plan_lists_runs_builds_and_expected_time_and_runs_nothing(tmp_path, capsys):
    from laeo_algo.cli import main

    text = plan(["benchmark", "multitask"], "cpu", tmp_path, data_root=tmp_path / "none")
    cells = EXPERIMENTS["benchmark"].cells(SCALES["cpu"])
    runs = len({c.fit_key(SCALES["cpu"]) for c in cells})
    assert f"benchmark: {runs} training runs to do" in text, text
    assert "build fetch_push_medium (4,000 episodes" in text
    assert (
        "multitask:" in text
        and "20,000 steps" in text
        and text.splitlines()[-1].startswith("total: about")
    )
    # One row of the benchmark: its 4 methods x 5 seeds, and only its dataset to build; with
    # --jobs 2 the plan divides the time by the measured speed-up.
    row = plan(["benchmark"], "cpu", tmp_path, data_root=tmp_path / "none", groups=["FetchPush"])
    assert "benchmark: 20 training runs to do" in row and row.count("    build ") == 1, row
    two = plan(["benchmark"], "cpu", tmp_path, groups=["FetchPush"], jobs=2)
    assert "2 run(s) at a time (--jobs 2" in two.splitlines()[-1], two
    with pytest.raises(KeyError, match=r"unknown row.*FetchPush-image"):
        plan(["benchmark"], "cpu", tmp_path, groups=["Fetch Push"])
    assert not (tmp_path / "none").exists() and not list(tmp_path.glob("cpu/*.json"))
    assert main(["reproduce", "random_x", "--scale", "tiny", "--plan", "--out", str(tmp_path)]) == 0
    assert "random_x:" in capsys.readouterr().out
    with pytest.raises(KeyError, match="unknown experiment"):
        plan(["nope"], "cpu", tmp_path)


def test_cli_reproduce_report_renders_existing_results(tmp_path, capsys):
    from laeo_algo.cli import build_parser, main

    args = build_parser().parse_args(["reproduce", "all", "--scale", "tiny", "--jobs", "2"])
    assert (args.experiments, args.scale, args.jobs) == (["all"], "tiny", 2)
    # no results yet: one error line naming the command to run, exit status 1
    assert main(["reproduce-report", "--scale", "tiny", "--out", str(tmp_path)]) == 1
    assert "laeo reproduce all --scale tiny" in capsys.readouterr().err


def test_specs_take_dataset_facts_from_the_recipes_and_reject_unknown_policies():
    from laeo_algo.experiments.specs import POLICY_KINDS, EvalTarget, is_image_dataset
    from laeo_data.recipes import get_recipe

    size = EXPERIMENTS["dataset_size"]
    assert list(size.x_values(SCALES["paper"])) == [
        "3,966 episodes (0.1x)",
        "31,271 episodes (1x)",
        "300,578 episodes (10x)",
    ]
    # Labelled by episode count; the paper's factor only where the count is the paper's.
    assert list(size.x_values(SCALES["cpu"])) == ["400 episodes", "3,966 episodes (0.1x)"]
    for scale in ("cpu", "paper"):
        xs = size.x_values(SCALES[scale])
        # Smallest first (the plot's x axis is monotone).
        assert list(xs.values()) == sorted(set(xs.values())), xs
        for cell in size.cells(SCALES[scale]):
            assert is_image_dataset(cell.dataset)
            assert cell.steps(SCALES[scale]) == SCALES[scale].image_steps
        pool = get_recipe("fetch_push_image_medium").success_examples.pool
        assert EXPERIMENTS["success_examples"].x_values(SCALES[scale])["all"] == pool
    assert not is_image_dataset("fetch_push_medium_small")
    assert set(POLICY_KINDS) == set(runner_mod.POLICY_BUILDERS)
    with pytest.raises(ValueError, match="unknown evaluation policy 'mpc'"):
        EvalTarget("x", policy="mpc")


def _recs(finals, curves=None):
    # Records of one cell: per-seed final success and, optionally, per-seed curves.
    return [
        {
            "success_rate": f,
            **({"curve": [{"steps": s, "success_rate": v} for s, v in c]} if c else {}),
        }
        for f, c in zip(finals, curves or [None] * len(finals), strict=True)
    ]


def test_claims_say_which_missing_side_the_scale_does_not_plan():
    from laeo_algo.experiments.report import claims_table

    rec = {"row": "FetchReach-image", "method": "laeo", "success_rate": 1.0, "dataset": "d"}
    payload = _payload([rec, {**rec, "success_rate": 0.9}]) | {
        "experiment": "benchmark",
        "number": 1,
        "rows": ["FetchReach-image"],
    }
    lines = claims_table([payload]).splitlines()

    def why(other: str) -> str:
        (line,) = [ln for ln in lines if f"above {other} (FetchReach-image)" in ln]
        return line.rsplit("**", 1)[1]

    # The cpu scale trains LAEO and ORIL on image rows: ORIL is due, BC is not part of it.
    assert why("ORIL") == " (not run yet) |"
    assert why("BC") == " (not in this scale's runs) |"


def test_verdicts_follow_the_rule_fixed_before_the_runs():
    from laeo_algo.experiments.report import curve_flat, verdict

    def same(v):  # three seeds whose curves sit at v from 75% of the steps on
        return [[(50, 0.0), (75, v), (100, v)]] * 3

    high = _recs([0.6, 0.6, 0.6], same(0.6))
    assert curve_flat(high) is True  # identical values count as flat, even with s.e. 0
    assert curve_flat(_recs([0.3] * 3, [[(75, 0.1), (100, 0.3)]] * 3)) is False
    rising = [[(50, 0.1), (75, 0.2), (100, 0.6)], [(50, 0.1), (75, 0.2), (100, 0.62)]]
    assert curve_flat(_recs([0.6, 0.62], rising)) is False
    assert curve_flat(_recs([0.6])) is None  # no curves: planners
    low = _recs([0.1, 0.12, 0.08], [[(75, v), (100, v)] for v in (0.1, 0.12, 0.08)])
    assert curve_flat(low) is True
    assert verdict(high, low) == ("holds", "")
    assert verdict(low, high) == ("fails", "")
    # Within 2 s.e. of the difference: not resolved, whichever sign.
    noisy = _recs([0.0, 0.9, 0.3], [[(75, v), (100, v)] for v in (0.0, 0.9, 0.3)])
    assert verdict(noisy, low) == ("not resolved", "difference within 2 s.e.")
    # A clear difference while one side still rises is not resolved either.
    assert verdict(_recs([0.6, 0.62], rising), low) == ("not resolved", "still moving: a")
    assert verdict(high, _recs([0.1])) == ("not resolved", "fewer than 2 seeds")
    assert verdict(high, []) == ("not resolved", "not run yet")


def test_low_quality_study_plans_every_variant_and_shares_the_baselines_runs():
    from laeo_algo.experiments.specs import STUDY_METHODS, VARIANTS, Cell

    cpu = SCALES["cpu"]
    cells = EXPERIMENTS["low_quality_data"].cells(cpu)
    rows = {c.group for c in cells}
    assert rows == {
        "FetchPush (hard)",
        "FetchReach (hard)",
        "FetchPush",
        "SawyerWindowOpen",
        "SawyerDrawerClose",
    }
    for label in STUDY_METHODS:
        mine = [c for c in cells if c.label == label]
        assert {(c.group, c.seed) for c in mine} == {(r, s) for r in rows for s in (0, 1, 2)}
    for c in cells:
        if c.variant:
            assert c.overrides == VARIANTS[c.variant][1] and c.overrides
        # The variants' runs and the paper's seed 0 on the FetchPush rows record the
        # diagnostics, nothing else does.
        fetch_push = c.method == "laeo" and c.group in ("FetchPush (hard)", "FetchPush")
        assert c.diagnose == (fetch_push and (bool(c.variant) or c.seed == 0))

    def key(exp, group, label):
        return next(
            c.fit_key(cpu)
            for c in EXPERIMENTS[exp].cells(cpu)
            if (c.group, c.label, c.seed) == (group, label, 0)
        )

    # ORIL and the undiagnosed paper LAEO are the data-quality / benchmark runs, trained once.
    assert key("low_quality_data", "FetchPush (hard)", "oril") == key(
        "data_quality", "FetchPush (hard)", "oril"
    )
    assert key("low_quality_data", "SawyerWindowOpen", "laeo") == key(
        "benchmark", "SawyerWindowOpen", "laeo"
    )
    # A diagnosed run and each variant are runs of their own.
    assert key("low_quality_data", "FetchPush", "laeo") != key("benchmark", "FetchPush", "laeo")
    seed1 = [c for c in cells if (c.group, c.label, c.seed) == ("FetchPush", "laeo", 1)]
    assert seed1[0].fit_key(cpu) in {c.fit_key(cpu) for c in EXPERIMENTS["benchmark"].cells(cpu)}
    assert len({key("low_quality_data", "FetchPush", m) for m in STUDY_METHODS}) == len(
        STUDY_METHODS
    )
    with pytest.raises(ValueError, match="not a variant"):
        Cell("x", "g", "fetch_push_hard", "oril", 0, variant="laeo_td")


def test_a_scale_pins_dataset_versions_without_renaming_its_rows(monkeypatch):
    """A v3 recipe must not move the v2 reproduction: the scale resolves a name to its newest
    version within the pin, and the cell keeps the plain name (record keys unchanged)."""
    import dataclasses

    from laeo_algo.experiments.scales import SCALES
    from laeo_data import recipes

    found = {"a": [1, 2, 3], "b": [1], "c": [2], "d": [3]}
    monkeypatch.setattr(recipes, "versions", lambda name: found[name])
    cpu = SCALES["cpu"]
    assert cpu.data_version == 2
    assert [cpu.dataset_ref(n) for n in "abc"] == ["a-v2", "b", "c"]
    with pytest.raises(ValueError, match="has only v3"):
        cpu.dataset_ref("d")
    assert dataclasses.replace(cpu, data_version=None).dataset_ref("a") == "a"
    assert dataclasses.replace(cpu, data_version=3).dataset_ref("a") == "a"


def test_the_v3_first_look_pins_v3_recipes_and_names_the_rows_it_waits_for(monkeypatch):
    from laeo_algo.experiments import specs
    from laeo_data import recipes

    cpu = SCALES["cpu"]
    cells = EXPERIMENTS["v3_first_look"].cells(cpu)
    # every cell pins its v3 recipe, so the cpu scale's v2 pin leaves it alone
    assert {cpu.dataset_ref(c.dataset) for c in cells} == {c.dataset for c in cells}
    assert all(recipes.get_recipe(c.dataset).version == 3 for c in cells)
    assert {c.method for c in cells} == {"laeo", "oril", "bc"}
    assert {c.seed for c in cells} == {0, 1, 2}
    # never the v2 reproduction's runs: no fit key in common with any other experiment
    others = {
        c.fit_key(cpu)
        for n in EXPERIMENTS
        if not n.startswith("v3_")
        for c in EXPERIMENTS[n].cells(cpu)
    }
    v3 = {
        c.fit_key(cpu) for n in ("v3_first_look", "v3_multitask") for c in EXPERIMENTS[n].cells(cpu)
    }
    assert not v3 & others
    (mt,) = {c.dataset for c in EXPERIMENTS["v3_multitask"].cells(cpu)}
    assert mt == "sawyer_drawer_random_x_medium-v3"
    # a row whose v3 recipe is missing is left out, and the plan says which and why
    real = recipes.versions
    monkeypatch.setattr(
        recipes,
        "versions",
        lambda n: [v for v in real(n) if not (n, v) == ("sawyer_window_open_medium", 3)],
    )
    assert {c.group for c in EXPERIMENTS["v3_first_look"].cells(cpu)} <= {"FetchPush (hard)"}
    waiting = specs.v3_rows_waiting(cpu)
    assert "SawyerWindowOpen (no sawyer_window_open_medium v3 yet)" in waiting


def test_the_v3_study_reruns_the_hard_rows_on_v3_recipes_and_waits_for_missing_ones(monkeypatch):
    from laeo_algo.experiments import specs
    from laeo_data import recipes

    cpu = SCALES["cpu"]
    cells = EXPERIMENTS["v3_low_quality_data"].cells(cpu)
    assert {c.group for c in cells} <= set(specs.STUDY_HARD_ROWS)
    assert all(recipes.get_recipe(c.dataset).version == 3 for c in cells)
    assert {cpu.dataset_ref(c.dataset) for c in cells} == {c.dataset for c in cells}
    for row in {c.group for c in cells}:
        mine = [c for c in cells if c.group == row]
        assert {(c.label, c.seed) for c in mine} == {
            (m, s) for m in specs.STUDY_METHODS for s in (0, 1, 2)
        }
    assert not any(c.diagnose for c in cells)
    # cheap runs first, the TD critic's last; never a v2 run's key
    assert [c.label == "laeo_td" for c in cells] == sorted(c.label == "laeo_td" for c in cells)
    v2 = {c.fit_key(cpu) for c in EXPERIMENTS["low_quality_data"].cells(cpu)}
    assert not {c.fit_key(cpu) for c in cells} & v2
    # with both v3 recipes the rows' paper LAEO and ORIL runs are the first look's, trained once
    real = recipes.versions
    monkeypatch.setattr(
        recipes, "versions", lambda n: sorted({*real(n), 3}) if n == "fetch_push_hard" else real(n)
    )
    from laeo_algo.experiments import cells, scales

    for module in (cells, specs, scales):  # the pretended recipe has no file to read its kind from
        monkeypatch.setattr(module, "is_image_dataset", lambda name: False)
    both = EXPERIMENTS["v3_low_quality_data"].cells(cpu)
    assert {c.group for c in both} == set(specs.STUDY_HARD_ROWS)
    assert specs.v3_study_rows_waiting(cpu) == []
    first_look = {c.fit_key(cpu) for c in EXPERIMENTS["v3_first_look"].cells(cpu)}
    shared = {c.label for c in both if c.fit_key(cpu) in first_look}
    assert shared == {"laeo", "oril"}
    # without any v3 hard recipe the experiment plans nothing and says why
    monkeypatch.setattr(recipes, "versions", lambda n: [v for v in real(n) if v != 3])
    assert EXPERIMENTS["v3_low_quality_data"].cells(cpu) == []
    assert specs.v3_study_rows_waiting(cpu) == [
        "FetchPush (hard) (no fetch_push_hard v3 yet)",
        "FetchReach (hard) (no fetch_reach_hard v3 yet)",
    ]
