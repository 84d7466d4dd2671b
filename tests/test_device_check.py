"""benchmarks/device_check.sh, the GPU device check, in its ``--dry-run``: the same steps at
tiny sizes on the CPU, ending in the summary JSON a GPU run writes (docs/gpu.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the whole script: tests, a benchmark, a build, 4 short runs

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "device_check.sh"
STEPS = ("install", "device", "tests", "bench", "build", "pilot")


def run_script(*args: str, out: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``bash device_check.sh ARGS --out OUT`` with this interpreter as its python."""
    env = {"PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin", "PYTHON": sys.executable}
    env |= {k: os.environ[k] for k in ("HOME", "TMPDIR", "LANG") if k in os.environ}
    return subprocess.run(
        ["bash", str(SCRIPT), *args, "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("device_check")
    return out, run_script("--dry-run", out=out)


def test_dry_run_passes_every_step(dry_run: tuple[Path, subprocess.CompletedProcess]) -> None:
    out, proc = dry_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "device_check.json").read_text())
    assert summary["mode"] == "dry-run" and summary["ok"] is True
    assert set(summary["steps"]) == set(STEPS)
    for name, step in summary["steps"].items():
        assert step["status"] in ("ok", "skipped"), (name, step)
        assert step["seconds"] >= 0
    assert summary["steps"]["tests"]["status"] == "ok"
    assert summary["wall_s"] <= summary["budget_s"]
    assert summary["device"]["backend"] == "cpu" and summary["device"]["jax"]


def test_dry_run_records_tests_bench_and_pilot(
    dry_run: tuple[Path, subprocess.CompletedProcess],
) -> None:
    out, _ = dry_run
    summary = json.loads((out / "device_check.json").read_text())
    assert " passed" in summary["tests"]["summary"] and "failed" not in summary["tests"]["summary"]
    rows = {row["dtype"]: row for row in summary["bench"]}
    assert set(rows) == {"float32", "bfloat16"}
    for row in rows.values():
        assert row["case"] == "small-state" and row["steps_per_s"] > 0 and row["loss_finite"]
    pilot = summary["pilot"]
    for method in ("laeo", "oril"):
        rates = pilot[method]["success_rates"]
        assert set(rates) == {"0", "1"}, rates
        assert all(0.0 <= r <= 1.0 for r in rates.values())
        assert pilot[method]["steps"] == pilot["plan"]["steps"] > 0
    # What a device run brings back: at most 8 files, none in a subfolder.
    files = list(out.iterdir())
    assert len(files) <= 8 and all(f.is_file() for f in files), files
    for name in ("install", "device", "tests", "bench", "pilot"):
        assert (out / f"{name}.log").is_file()


def test_bad_arguments_are_one_clear_error(tmp_path: Path) -> None:
    proc = run_script("--budget", "soon", out=tmp_path)
    assert proc.returncode == 2
    assert "--budget must be whole seconds" in proc.stderr
    proc = run_script("--frobnicate", out=tmp_path)
    assert proc.returncode == 2 and "unknown argument '--frobnicate'" in proc.stderr
    assert not (tmp_path / "device_check.json").exists()
