"""``compute_dtype="auto"`` (laeo_algo.dtype_choice): the margin rule, the cache, the forcing
environment variable, the one-line notice, and that runs record the concrete dtype."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from algo_helpers import point_dataset, tiny

import laeo_algo
from laeo_algo import dtype_choice as dc
from laeo_algo.agents.base import DataSpec
from laeo_algo.registry import agent_class, config_from_meta, config_to_dict, get_config

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


@pytest.fixture(autouse=True)
def auto_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Measure for real (conftest forces f32 for the rest of the suite), into a fresh cache,
    with this process's earlier choices forgotten and the machine counted as quiet."""
    monkeypatch.delenv(dc.COMPUTE_DTYPE_ENV, raising=False)
    cache = tmp_path / "cache"
    monkeypatch.setenv(dc.CACHE_DIR_ENV, str(cache))
    monkeypatch.setattr(dc, "_CHOSEN", {})
    monkeypatch.setattr(dc, "machine_busy", lambda: None)
    return cache


class FakeMeasure:
    """Stands in for :func:`dc.measure_ratio`: returns ``ratio`` and counts its calls."""

    def __init__(self, ratio: float) -> None:
        self.ratio, self.calls = ratio, 0

    def __call__(self, rows: int, width: int, **kw: Any) -> tuple[float, dict[str, float]]:
        self.calls += 1
        return self.ratio, {"float32_s": self.ratio * 1e-3, "bfloat16_s": 1e-3}


def fake(monkeypatch: pytest.MonkeyPatch, ratio: float) -> FakeMeasure:
    m = FakeMeasure(ratio)
    monkeypatch.setattr(dc, "measure_ratio", m)
    return m


def test_auto_measures_this_machine_and_resolves_to_a_concrete_dtype(auto_env: Path) -> None:
    choice = dc.choose_compute_dtype(16, 32, announce=False)
    assert choice.dtype in ("float32", "bfloat16") and choice.source == "measured"
    assert choice.ratio is not None and choice.ratio > 0
    assert choice.dtype == dc.choose(choice.ratio)  # the margin rule on the measured ratio
    doc = json.loads((auto_env / dc.CACHE_FILE).read_text())
    (entry,) = doc["entries"].values()
    assert entry["ratio"] == choice.ratio and entry["float32_s"] > 0 and entry["bfloat16_s"] > 0
    assert dc.resolve_compute_dtype("auto", rows=16, width=32) == choice.dtype
    assert dc.resolve_compute_dtype("bfloat16", rows=16, width=32) == "bfloat16"


def test_the_margin_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    assert dc.choose(1.1) == "float32" and dc.choose(2.0) == "bfloat16"
    assert dc.choose(dc.BF16_MARGIN) == "bfloat16" and dc.choose(float("nan")) == "float32"
    fake(monkeypatch, 1.1)
    assert dc.resolve_compute_dtype("auto", rows=8, width=8) == "float32"
    fake(monkeypatch, 2.0)
    assert dc.resolve_compute_dtype("auto", rows=8, width=16) == "bfloat16"  # another shape


def test_the_cache_is_written_once_and_reused(monkeypatch: pytest.MonkeyPatch, auto_env) -> None:
    m = fake(monkeypatch, 2.0)
    assert dc.choose_compute_dtype(64, 128).source == "measured"
    monkeypatch.setattr(dc, "_CHOSEN", {})  # as a new process: only the file remembers
    again = dc.choose_compute_dtype(64, 128)
    assert (again.source, again.dtype, again.ratio, m.calls) == ("cache", "bfloat16", 2.0, 1)
    doc = json.loads((auto_env / dc.CACHE_FILE).read_text())
    assert list(doc["entries"]) == [dc.machine_key(64, 128)]
    key = dc.machine_key(64, 128)
    assert dc.cpu_model() in key and "jax " in key and key.endswith("64x128x128")
    dc.choose_compute_dtype(64, 256)  # a new shape is measured and added beside the first
    assert m.calls == 2 and len(json.loads((auto_env / dc.CACHE_FILE).read_text())["entries"]) == 2


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        '{"format": "other"}',
        '{"format": "laeo.compute_dtype", "version": 1, "entries": {"KEY": {"ratio": "x"}}}',
    ],
)
def test_a_corrupt_cache_is_remeasured(monkeypatch, auto_env: Path, content: str) -> None:
    m = fake(monkeypatch, 1.0)
    path = auto_env / dc.CACHE_FILE
    path.parent.mkdir(parents=True)
    path.write_text(content.replace("KEY", dc.machine_key(32, 32)))
    choice = dc.choose_compute_dtype(32, 32)
    assert (choice.source, choice.dtype, m.calls) == ("measured", "float32", 1)
    assert json.loads(path.read_text())["entries"][dc.machine_key(32, 32)]["ratio"] == 1.0


def test_a_busy_machine_is_measured_but_not_cached(monkeypatch, auto_env, capsys) -> None:
    monkeypatch.setattr(dc, "machine_busy", lambda: "the machine was busy (load 7.0 on 2 cores)")
    fake(monkeypatch, 3.0)
    choice = dc.choose_compute_dtype(32, 64)
    assert choice.dtype == "bfloat16" and choice.cache is None
    assert not (auto_env / dc.CACHE_FILE).exists()
    assert "busy" in capsys.readouterr().err


def test_the_environment_variable_forces_the_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    m = fake(monkeypatch, 3.0)
    monkeypatch.setenv(dc.COMPUTE_DTYPE_ENV, "float32")
    assert dc.resolve_compute_dtype("auto", rows=8, width=8) == "float32"
    monkeypatch.setenv(dc.COMPUTE_DTYPE_ENV, "bfloat16")
    assert dc.choose_compute_dtype(8, 8).source == "env"
    assert m.calls == 0
    monkeypatch.setenv(dc.COMPUTE_DTYPE_ENV, "fp16")
    with pytest.raises(ValueError, match="LAEO_COMPUTE_DTYPE must be 'float32' or 'bfloat16'"):
        dc.resolve_compute_dtype("auto", rows=8, width=8)


def test_the_choice_is_printed_once_per_process(monkeypatch, capsys, auto_env: Path) -> None:
    fake(monkeypatch, 1.5)
    for _ in range(3):
        dc.resolve_compute_dtype("auto", rows=16, width=16)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    assert "-> bfloat16" in lines[0] and "1.50x" in lines[0] and str(auto_env) in lines[0]


def test_bad_values_name_the_allowed_ones() -> None:
    allowed = "must be one of 'auto', 'float32', 'bfloat16'"
    for make in (
        lambda: get_config("small", compute_dtype="fp16"),
        lambda: get_config("paper", method="oril", compute_dtype="half"),
        lambda: laeo_algo.CEMConfig(compute_dtype="float16"),
    ):
        with pytest.raises(ValueError, match=allowed):
            make()
    with pytest.raises(ValueError, match="'auto' is resolved where a run starts"):
        from laeo_algo.networks import matmul

        matmul(np.ones((2, 2), np.float32), np.ones((2, 2), np.float32), "auto")  # type: ignore[arg-type]


def test_set_compute_dtype_auto_on_the_command_line() -> None:
    from laeo_algo.config_cli import parse_overrides

    cls = agent_class("laeo").config_class
    assert parse_overrides(cls, ["compute_dtype=auto"]) == {"compute_dtype": "auto"}
    assert parse_overrides(cls, ["compute_dtype=float32"]) == {"compute_dtype": "float32"}


@pytest.mark.parametrize("method", ["laeo", "oril", "bc"])
def test_agents_resolve_auto_when_built(monkeypatch, method: str) -> None:
    m = fake(monkeypatch, 2.0)
    spec = DataSpec(obs_shape=(4,), action_dim=2, is_image=False, num_examples=3)
    cfg = tiny(method)
    assert cfg.compute_dtype == "auto"  # a config stays as written until a run starts
    agent = agent_class(method)(cfg, spec)
    assert agent.config == cfg.replace(compute_dtype="bfloat16") and m.calls == 1
    nets = [getattr(agent, n, None) for n in ("critic", "actor")]
    reward = getattr(agent, "reward_model", None)
    nets.append(getattr(reward, "net", None))
    assert {n.compute_dtype for n in nets if n is not None} == {"bfloat16"}
    # The measurement is at the config's batch x widest hidden layer.
    assert dc.workload_shape(cfg) == (cfg.batch_size, 32)


def test_a_stored_config_without_compute_dtype_was_float32() -> None:
    d = config_to_dict(tiny("laeo"))
    d.pop("compute_dtype")
    assert config_from_meta("laeo", d).compute_dtype == "float32"


def test_online_config_computes_auto_in_float32() -> None:
    from laeo_algo.online.config import PRESETS

    cfg = PRESETS["small"].replace(agent={"compute_dtype": "auto"})
    assert cfg.agent.compute_dtype == "float32"


def test_cem_policy_resolves_auto(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    from laeo_algo.cem import CEMPolicy

    m = fake(monkeypatch, 1.0)
    # CEMPolicy reads the agent's config (critic widths), spec and input normalisation only.
    agent = SimpleNamespace(
        config=tiny("laeo"), spec=SimpleNamespace(obs_shape=(4,)), normalize=np.asarray
    )
    cem = laeo_algo.CEMConfig(iterations=1, population=16, elites=4, compute_dtype="auto")
    policy = CEMPolicy(agent, np.zeros(4, np.float32), cem)
    assert (policy.config.compute_dtype, policy.config.population) == ("float32", 16)
    assert json.loads(dc.cache_path().read_text())["entries"].keys() == {dc.machine_key(16, 32)}
    assert m.calls == 1
    concrete = laeo_algo.CEMConfig(compute_dtype="bfloat16")
    assert CEMPolicy(agent, np.zeros(4, np.float32), concrete).config is concrete


@pytest.mark.slow  # two short fits (compilation)
def test_fit_records_the_concrete_dtype_and_checkpoints_keep_it(monkeypatch, tmp_path) -> None:
    ds = point_dataset(seed=0, episodes=12, horizon=10, n_examples=4)
    cfg = tiny("laeo", steps_per_call=5)
    fake(monkeypatch, 2.0)  # this machine: bf16 is faster
    agent = laeo_algo.fit(ds, cfg, steps=10, eval_every=0, progress=False, checkpoint_dir=tmp_path)
    assert agent.config.compute_dtype == "bfloat16"
    assert agent.meta["config"]["compute_dtype"] == "bfloat16"
    loaded = laeo_algo.load_agent(tmp_path)
    assert loaded.config == agent.config
    np.testing.assert_array_equal(
        loaded.act(ds.train.observations[:3]), agent.act(ds.train.observations[:3])
    )
    # On a machine where f32 wins, resuming the "auto" run keeps the checkpoint's bf16.
    monkeypatch.setattr(dc, "_CHOSEN", {})
    monkeypatch.setenv(dc.CACHE_DIR_ENV, str(tmp_path / "other-machine"))
    m = fake(monkeypatch, 1.0)
    resumed = laeo_algo.fit(
        ds, cfg, steps=20, eval_every=0, progress=False, checkpoint_dir=tmp_path
    )
    assert (resumed.step, resumed.config.compute_dtype, m.calls) == (20, "bfloat16", 0)
    assert laeo_algo.load_agent(tmp_path).config.compute_dtype == "bfloat16"
