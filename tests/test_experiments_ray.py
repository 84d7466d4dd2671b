"""``laeo reproduce --backend ray``: the Ray backend's records are the local backend's, a killed
worker's run is retried with the store left valid, an interrupted reproduction resumes with
only the missing run, a worker checks (or builds) its datasets by content hash; the command
line's usage errors and the cluster-sized plan (those need no Ray: the fast lane)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from laeo_algo.experiments import EXPERIMENTS, SCALES, run_experiments
from laeo_algo.experiments.plan import plan, ray_plan
from laeo_algo.experiments.rates import load_machine_rates

pytestmark = pytest.mark.fast  # lane: fast, except the Ray runs (marked slow)

#: At the tiny scale: 2 training runs (LAEO, ORIL), 3 evaluations each, a 100-episode dataset.
EXPERIMENT = "random_x"
#: A 10-episode dataset (the tiny multitask study's), for the worker's own build.
SMALLEST = "sawyer_drawer_multitask_reach_near_small"
#: Fields that differ between two runs of the same cell (timings).
TIMINGS = ("train_seconds", "eval_seconds", "steps_per_second")


@pytest.fixture(scope="module")
def local_ray() -> Any:
    ray = pytest.importorskip("ray", reason="the Ray backend is optional: pip install 'laeo[ray]'")
    # Loopback only, two CPUs, no dashboard: a private instance for this module.
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    yield ray
    ray.shutdown()


def _records(path: Path) -> dict[str, dict[str, Any]]:
    payload = json.loads(path.read_text())
    keys = [r["key"] for r in payload["records"]]
    assert len(keys) == len(set(keys)), f"duplicated records in {path}"
    assert len(keys) == payload["planned_records"], f"incomplete store {path}"
    return {r["key"]: r for r in payload["records"]}


@pytest.fixture(scope="module")
def local_records(built_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("local")
    paths = run_experiments([EXPERIMENT], "tiny", out, data_root=built_root, progress=False)
    return _records(paths[EXPERIMENT])


def _kill_first_run(stop: threading.Event, killed: list[int]) -> None:
    """SIGKILL the first Ray worker seen running a training run for a second (mid-run)."""
    import psutil

    seen: dict[int, float] = {}
    while not stop.is_set() and not killed:
        for proc in psutil.process_iter(["pid", "cmdline"]):
            cmd = " ".join(proc.info["cmdline"] or [])
            pid = proc.info["pid"]
            if "ray::run_fit_checked" not in cmd:
                continue
            if time.monotonic() - seen.setdefault(pid, time.monotonic()) > 1.0:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.05)


@pytest.fixture(scope="module")
def ray_run(
    local_ray: Any, built_root: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, list[int]]:
    """The experiment on the Ray backend while one worker is SIGKILLed mid-run (one run of
    the cluster serves the equality, retry and resume tests: Ray starts are slow here):
    the results folder and the killed pid."""
    out = tmp_path_factory.mktemp("ray")
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_run, args=(stop, killed), daemon=True)
    killer.start()
    try:
        run_experiments(
            [EXPERIMENT], "tiny", out, data_root=built_root, progress=False, backend="ray"
        )
    finally:
        stop.set()
        killer.join()
    return out, killed


def _assert_same_runs(got: dict[str, Any], want: dict[str, Any]) -> None:
    """The same runs measured twice: every field equal but the timings, the losses within
    float tolerance (another process may sum in another order)."""

    def exact(rec: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in rec.items() if k not in (*TIMINGS, "final_metrics", "curve")}

    def close(a: dict[str, Any], b: dict[str, Any]) -> None:
        assert a.keys() == b.keys()
        for name, value in a.items():
            if isinstance(value, float):
                assert value == pytest.approx(b[name], rel=1e-3, abs=1e-4), name
            else:
                assert value == b[name], name

    assert set(got) == set(want)
    for key, rec in got.items():
        ref = want[key]
        # success rate and successes, dataset_sha256, config, steps, seeds, evaluation...
        assert exact(rec) == exact(ref), key
        assert len(rec["dataset_sha256"]) == 64 and rec["final_metrics"]
        close(rec["final_metrics"], ref["final_metrics"])
        assert len(rec.get("curve", [])) == len(ref.get("curve", []))
        for point, ref_point in zip(rec.get("curve", []), ref.get("curve", []), strict=True):
            close(point, ref_point)


@pytest.mark.slow
def test_ray_records_equal_the_local_records(ray_run, local_records):
    # Both runs (the one killed and retried, and the other) give the local backend's records.
    out, _ = ray_run
    _assert_same_runs(_records(out / "tiny" / f"{EXPERIMENT}.json"), local_records)


@pytest.mark.slow
def test_an_interrupted_reproduction_resumes_with_only_the_missing_run(
    ray_run, built_root, tmp_path, capsys
):
    # As if the driver died before the last run came back: its record is not on file.
    shutil.copytree(ray_run[0], tmp_path, dirs_exist_ok=True)
    path = tmp_path / "tiny" / f"{EXPERIMENT}.json"
    payload = json.loads(path.read_text())
    before = {r["key"]: r for r in payload["records"]}
    lost = payload["records"].pop()
    path.write_text(json.dumps(payload))
    run_experiments([EXPERIMENT], "tiny", tmp_path, data_root=built_root, backend="ray")
    out = capsys.readouterr().out
    assert "tiny scale: 1 training runs to do" in out, out
    assert out.count("[1/1]") == 1 and "[2/" not in out, out
    after = _records(path)
    # The other runs' records are the ones on file (their timings too: not retrained); the
    # missing one is back, measured again.
    assert {k: v for k, v in after.items() if k != lost["key"]} == {
        k: v for k, v in before.items() if k != lost["key"]
    }
    _assert_same_runs({lost["key"]: after[lost["key"]]}, {lost["key"]: lost})


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_the_store_stays_valid(ray_run):
    import psutil

    out, killed = ray_run
    assert killed, "no Ray worker was seen running a training run (nothing was killed)"
    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == "zombie"
    # Valid JSON, every planned record once, none lost: Ray ran the killed run again (the
    # equality test checks it measured the same).
    payload = json.loads((out / "tiny" / f"{EXPERIMENT}.json").read_text())
    cells = EXPERIMENTS[EXPERIMENT].cells(SCALES["tiny"])
    assert len(_records(out / "tiny" / f"{EXPERIMENT}.json")) == sum(len(c.evals) for c in cells)
    assert {r["fit_key"] for r in payload["records"]} == {c.fit_key(SCALES["tiny"]) for c in cells}


@pytest.mark.slow
def test_a_worker_builds_a_missing_dataset_and_checks_its_hash(built_root, tmp_path):
    from laeo_algo.experiments.ray_backend import DatasetMismatchError, check_datasets
    from laeo_data import build as builder
    from laeo_data.format import content_hash
    from laeo_data.recipes import get_recipe

    ref = SCALES["tiny"].dataset_ref(SMALLEST)
    sha = content_hash(builder.build(ref, root=built_root, progress=False))
    # A node without the driver's file system: the dataset is built there, then checked.
    check_datasets({ref: sha}, str(tmp_path))
    assert content_hash(tmp_path / get_recipe(ref).file_name) == sha
    with pytest.raises(DatasetMismatchError, match=r"content sha256 .* but the driver built 0+"):
        check_datasets({ref: "0" * 64}, str(tmp_path))


@pytest.mark.slow
def test_a_dataset_mismatch_or_a_task_no_node_can_hold_is_one_clear_error(local_ray, built_root):
    from laeo_algo.errors import RunError
    from laeo_algo.experiments.ray_backend import DatasetMismatchError, imap_ray
    from laeo_algo.experiments.runner import run_fit_checked

    tiny = SCALES["tiny"]
    cell = EXPERIMENTS[EXPERIMENT].cells(tiny)[0]
    work = [(cell, cell.evals, "tiny", str(built_root), {tiny.dataset_ref(cell.dataset): "0"})]
    with pytest.raises(DatasetMismatchError, match="install the driver's laeo version") as err:
        list(imap_ray(run_fit_checked, work))
    assert type(err.value) is DatasetMismatchError  # the run's error, not Ray's wrapper
    # The paper scale's GPU on this CPU-only instance: an error, not a task waiting forever.
    with pytest.raises(RunError, match="asks Ray for 1 GPU, and the Ray cluster has 0 GPU"):
        list(imap_ray(run_fit_checked, work, num_gpus=1))


def test_reproduce_command_line_rejects_ray_options_without_the_ray_backend(
    tmp_path, capsys, monkeypatch
):
    from laeo_algo.cli import main

    base = ["reproduce", EXPERIMENT, "--scale", "tiny", "--out", str(tmp_path)]
    assert main([*base, "--address", "auto"]) == 2
    assert "--address is the Ray cluster's: use it with --backend ray" in capsys.readouterr().err
    assert main([*base, "--backend", "ray", "--workers", "4"]) == 2
    assert "--workers sizes the cluster of a plan" in capsys.readouterr().err
    # Ray missing: one line naming the install command, before any build.
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main([*base, "--backend", "ray"]) == 2
    assert "pip install 'laeo[ray]'" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="address 'auto' is for backend='ray'"):
        run_experiments([EXPERIMENT], "tiny", tmp_path, address="auto", progress=False)
    with pytest.raises(ValueError, match="unknown backend 'dask'"):
        run_experiments([EXPERIMENT], "tiny", tmp_path, backend="dask", progress=False)


def test_the_ray_plan_sizes_the_cluster_and_says_gpu_rates_are_unmeasured(tmp_path, capsys):
    from laeo_algo.cli import main

    paper = SCALES["paper"]
    assert (paper.ray_num_cpus, paper.ray_num_gpus) == (1, 1)  # the GPU scale
    args = ["reproduce", EXPERIMENT, "--scale", "paper", "--plan", "--backend", "ray"]
    none = str(tmp_path / "none")
    assert main([*args, "--out", str(tmp_path), "--data-dir", none, "--workers", "1", "8"]) == 0
    text = capsys.readouterr().out
    runs = len({c.fit_key(paper) for c in EXPERIMENTS[EXPERIMENT].cells(paper)})
    assert f"ray backend: {runs} tasks (one per training run), each asking for 1 CPU and 1 GPU" in (
        text
    )
    assert "GPU rates are not measured yet (no GPU run has happened)" in text
    assert "1 GPU(s), 1 task(s) at once" in text and "8 GPU(s), 8 task(s) at once" in text
    assert "32 GPU(s)" not in text and "total: about" not in text
    # Without --workers: the default sizes; the CPU scale counts CPUs and names no GPU.
    cpu = plan([EXPERIMENT], "cpu", tmp_path, data_root=none, backend="ray")
    assert "1 CPU(s)" in cpu and "32 CPU(s)" in cpu and "GPU rates" not in cpu
    assert not (tmp_path / "none").exists() and not list(tmp_path.glob("*/*.json"))


def test_ray_plan_wall_time_is_builds_then_the_tasks_longest_first():
    rates = load_machine_rates()
    tasks = [3600.0, 3600.0, 1800.0, 1800.0, 1800.0]
    lines = ray_plan(SCALES["paper"], tasks, 1800.0, rates, (1, 2, 64, 0))
    assert "5 tasks" in lines[0] and "3.5 task-hours" in lines[1]
    assert "7.0 CPU core-hours" in lines[1] and "longest task 60 min" in lines[1]
    # one slot: the builds then every task; two: longest first, 3,600 + 1,800 + 1,800 on one;
    # 64: the builds then the longest task (5 of them at once).
    assert "1 GPU(s), 1 task(s) at once: about 4.0 h" in lines[3]
    assert "2 GPU(s), 2 task(s) at once: about 2.5 h" in lines[4]
    assert "64 GPU(s), 5 task(s) at once: about 1.5 h" in lines[5]
    assert "0 GPU(s): too few for one task" in lines[6]
    capped = ray_plan(SCALES["paper"], tasks, 0.0, rates, (64,), max_in_flight=1)
    assert "64 GPU(s), 1 task(s) at once: about 3.5 h" in capped[-1]
