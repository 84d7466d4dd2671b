"""``laeo train``'s everyday tools: the preset it picks, ``--set``/``--show-config``, the
streamed ``metrics.jsonl`` (killed and resumed), ``--tensorboard`` and ``laeo plot``."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_bad_input_cli import assert_one_line_error, run
from test_format import write

from laeo_algo import cli as algo_cli
from laeo_algo.metrics import MetricsStream, read_metrics

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


#: Tiny networks through --set, so CLI trainings take seconds.
TINY = [
    *("--set", "critic_hidden=32,32", "--set", "actor_hidden=32,32"),
    *("--set", "repr_dim=16", "--set", "batch_size=32", "--set", "steps_per_call=10"),
]


@pytest.fixture
def toy(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setenv("LAEO_DATA_DIR", str(data))
    path, *_ = write(data / "toy-v1.h5")
    return path


class _Stop(Exception):
    """Raised by the fake fit: the test has seen what it needs, nothing trains."""


def _fake_fit(seen):
    def fit(dataset, cfg, **kwargs):
        seen.update(cfg=cfg, **kwargs)
        raise _Stop

    return fit


def test_train_default_on_a_cpu_is_the_small_preset(toy, tmp_path, capsys, monkeypatch):
    import jax

    from laeo_algo import api
    from laeo_algo.registry import PRESETS

    assert jax.default_backend() == "cpu"
    status, out, _err = run(algo_cli.main, ["train", str(toy), "--show-config"], capsys)
    assert status == 0
    assert "preset small (the default: JAX runs on the CPU" in out
    assert re.search(r"^  critic_hidden +=  ?\(256, 256\)$", out, re.M), out
    # The run itself gets the small config and says why, before any training step.
    seen: dict = {}
    monkeypatch.setattr(api, "fit", _fake_fit(seen))
    with pytest.raises(_Stop):
        algo_cli.main(["train", str(toy), "--out", str(tmp_path / "r"), "--no-progress"])
    assert seen["cfg"] == PRESETS["small"]
    assert seen["announce"].startswith("laeo train: the small preset (the default: JAX runs")
    # --preset paper on a CPU goes on, with a warning (fit adds the expected time to it).
    monkeypatch.setattr(api, "fit", _fake_fit(seen))
    with pytest.raises(_Stop):
        algo_cli.main(["train", str(toy), "--preset", "paper", "--out", str(tmp_path / "r")])
    assert seen["cfg"] == PRESETS["paper"]
    assert "warning: the paper preset on a CPU is slow" in seen["announce"]


def test_train_default_on_an_accelerator_is_the_paper_preset(toy, capsys, monkeypatch):
    from laeo_algo import api

    monkeypatch.setattr(api, "default_preset", lambda: ("paper", "JAX runs on gpu"))
    status, out, _err = run(algo_cli.main, ["train", str(toy), "--show-config"], capsys)
    assert status == 0
    assert "preset paper (the default: JAX runs on gpu; --preset small to change it)" in out
    assert re.search(r"^  critic_hidden +=  ?\(1024, 1024\)$", out, re.M), out


@pytest.mark.slow
def test_fit_announce_prints_the_expected_time(capsys):
    from algo_helpers import point_dataset, tiny

    import laeo_algo

    agent = laeo_algo.fit(
        point_dataset(episodes=20), tiny("laeo"), steps=20, eval_every=0, progress=False,
        announce="laeo train: the small preset (the default)",
    )  # fmt: skip
    assert agent.step == 20
    line = capsys.readouterr().out.strip().splitlines()[0]
    assert line.startswith("laeo train: the small preset (the default); 20 steps, expected about")


def test_set_reaches_every_field_typed(toy, capsys):
    argv = ["train", str(toy), "--show-config", *TINY, "--set", "critic_lr=1e-4"]
    argv += ["--actor-variant", "logsumexp", "--set", "num_success_examples=none"]
    argv += ["--set", "normalize_obs=false", "--set", "discount=0.9"]
    status, out, _err = run(algo_cli.main, argv, capsys)
    assert status == 0, out
    fields = {
        line.split("=")[0].strip(): line.split("=", 1)[1].strip() for line in out.splitlines()[1:]
    }
    assert fields["critic_lr"] == "0.0001" and fields["actor_variant"] == "'logsumexp'"
    assert fields["critic_hidden"] == "(32, 32)" and fields["num_success_examples"] == "None"
    assert fields["normalize_obs"] == "False" and fields["discount"] == "0.9"


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--set", "critic_lrr=1e-4"], ["no field 'critic_lrr'", "did you mean 'critic_lr'?", "valid fields: ", "actor_hidden, "]),
        (["--set", "steps=many"], ["--set steps=many", "expected int", "--set steps=256"]),
        (["--set", "critic_lr=fast"], ["--set critic_lr=fast", "expected float"]),
        (["--set", "actor_variant=jensn"], ["expected one of 'jensen', 'logsumexp'"]),
        (["--set", "critic_hidden=a,b"], ["expected tuple of int"]),
        (["--set", "critic_lr"], ["is not FIELD=VALUE"]),
        (["--set", "bc_coef=2"], ["--set bc_coef=2.0", "bc_coef must be in [0, 1]"]),
        (["--method", "bc", "--set", "critic_lr=1e-4"], ["BCConfig has no field 'critic_lr'"]),
        (["--method", "orill"], ["--method 'orill'", "did you mean 'oril'?"]),
        (["--preset", "smal"], ["--preset 'smal'", "did you mean 'small'?"]),
    ],
)  # fmt: skip
def test_bad_set_and_names_are_one_usage_line(toy, tmp_path, capsys, extra, needles):
    out = tmp_path / "r"
    status, _out, err = run(algo_cli.main, ["train", str(toy), "--out", str(out), *extra], capsys)
    assert status == 2
    assert_one_line_error(err, *needles)
    assert not out.exists()


def test_python_names_get_a_did_you_mean_too():
    from laeo_algo.registry import agent_class, get_config

    with pytest.raises(KeyError, match="did you mean 'small'"):
        get_config("smal")
    with pytest.raises(KeyError, match="did you mean 'oril'"):
        agent_class("orill")


def test_tensorboard_without_tensorboardx_is_one_line_before_training(
    toy, tmp_path, capsys, monkeypatch
):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import -> ImportError
    out = tmp_path / "r"
    argv = ["train", str(toy), "--tensorboard", "--out", str(out), "--no-progress"]
    status, _out, err = run(algo_cli.main, argv, capsys)
    assert status == 1
    assert_one_line_error(
        err, "--tensorboard needs tensorboardX", "pip install 'laeo[tensorboard]'"
    )
    assert not (out / "metrics.jsonl").exists()


def test_stream_drops_lines_after_the_resume_step_and_a_cut_last_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    s = MetricsStream(path)
    for step in (10, 20, 30):
        s.write({"step": step, "loss": 1.0 / step, "nan": float("nan")})
    s.close()
    with path.open("a") as f:
        f.write('{"step": 40, "lo')  # a kill in the middle of a write
    assert [r["step"] for r in read_metrics(path)] == [10, 20, 30]
    assert read_metrics(path)[0]["nan"] is None  # JSON has no NaN
    s = MetricsStream(path, start_step=20)
    s.write({"step": 30, "loss": 0.5})
    s.close()
    records = read_metrics(tmp_path)
    assert [r["step"] for r in records] == [10, 20, 30] and records[-1]["loss"] == 0.5
    assert records[-1]["wall_time"] >= records[1]["wall_time"]  # continues, not from 0


def _train_cmd(toy: Path, out: Path, steps: int) -> list[str]:
    return [
        *(sys.executable, "-m", "laeo_algo.cli", "train", str(toy), *TINY),
        *("--steps", str(steps), "--log-every", "50", "--checkpoint-every", "500"),
        *("--eval-every", "0", "--no-progress", "--out", str(out)),
    ]


@pytest.mark.slow
def test_killed_run_keeps_its_metrics_and_resumes_without_gap_or_duplicate(toy, tmp_path):
    from laeo_algo.api import load_agent

    out = tmp_path / "run"
    metrics = out / "metrics.jsonl"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_train_cmd(toy, out, 10**7), env=env, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:  # until the run is past its second checkpoint
            lines = metrics.read_text().splitlines() if metrics.exists() else []
            if len(lines) >= 25:
                break
            assert proc.poll() is None, "training ended before it was killed"
            time.sleep(0.2)
        else:
            pytest.fail("training logged too little in 240 s")
        os.kill(proc.pid, signal.SIGKILL)  # midway, with no chance to clean up
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    on_disk = read_metrics(metrics)  # every line that made it is valid JSON
    steps = [r["step"] for r in on_disk]
    assert len(steps) >= 25 and steps == sorted(set(steps)) and steps[0] == 50
    assert all("critic_loss" in r and "wall_time" in r for r in on_disk)
    ckpt_step = load_agent(out).step
    assert ckpt_step % 500 == 0 and 500 <= ckpt_step <= steps[-1]
    final = steps[-1] + 300
    done = subprocess.run(_train_cmd(toy, out, final), env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    resumed = [r["step"] for r in read_metrics(metrics)]
    assert resumed == list(range(50, final + 1, 50))  # every logged step once, no gap
    log = json.loads((out / "train_log.json").read_text())
    assert [m["step"] for m in log["metrics"]] == resumed


@pytest.mark.slow
def test_tensorboard_events_and_plot_of_two_runs(toy, tmp_path, capsys):
    pytest.importorskip("tensorboardX")
    pytest.importorskip("matplotlib")
    runs = []
    for seed in (0, 1):
        out = tmp_path / f"run{seed}"
        argv = ["train", str(toy), *TINY, "--steps", "100", "--log-every", "20", "--seed"]
        argv += [str(seed), "--eval-every", "0", "--no-progress", "--out", str(out)]
        status, _out, err = run(algo_cli.main, [*argv, "--tensorboard"], capsys)
        assert status == 0, err
        assert list((out / "tensorboard").glob("events.out.tfevents.*"))
        runs.append(str(out))
    png = tmp_path / "curves.png"
    status, out_text, err = run(algo_cli.main, ["plot", *runs, "--out", str(png)], capsys)
    assert status == 0, err
    assert f"wrote {png} (2 runs)" in out_text
    from PIL import Image

    with Image.open(png) as im:
        assert im.format == "PNG" and im.size == (1000, 380)


def test_plot_draws_success_and_critic_accuracy(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    for name, acc in (("a", 0.3), ("b", 0.5)):
        s = MetricsStream(tmp_path / name / "metrics.jsonl")
        for step in range(100, 1001, 100):
            rec = {"step": step, "critic_acc": acc + step / 5000}
            if step % 500 == 0:
                rec.update(eval_success_rate=step / 2000, eval_stderr=0.05)
            s.write(rec)
        s.close()
    png = tmp_path / "out.png"
    argv = ["plot", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(png)]
    status, _out, err = run(algo_cli.main, argv, capsys)
    assert status == 0, err
    assert png.stat().st_size > 10_000


def test_plot_bad_invocations(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    empty = tmp_path / "empty_run"
    empty.mkdir()
    s = MetricsStream(tmp_path / "ok" / "metrics.jsonl")
    s.write({"step": 1, "critic_acc": 0.5})
    s.close()
    ok = str(tmp_path / "ok")
    cases = [
        (["plot", str(tmp_path / "missing")], 1, ["missing does not exist"]),
        (["plot", str(empty)], 1, [str(empty), "has no metrics.jsonl"]),
        (["plot", ok, "--out", str(tmp_path / "afile" / "c.png")], 2, ["--out", "afile"]),
        (["plot", ok, "--out", str(tmp_path / "c.jpg")], 2, ["--out", "end the file name in .png"]),
        (["plot"], 2, ["RUN_DIR"]),
    ]  # fmt: skip
    for argv, code, needles in cases:
        status, _out, err = run(algo_cli.main, argv, capsys)
        assert status == code, (argv, err)
        assert_one_line_error(err, *needles)
    assert (tmp_path / "afile").read_text() == "x"
