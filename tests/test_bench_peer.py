"""The plain-JAX LAEO peer (benchmarks/plain_jax_laeo.py) and its benchmark (bench_peer.py):
the peer learns a toy problem, samples the hindsight law, matches our parameter counts, and the
benchmark runs end to end at tiny shapes."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from types import ModuleType

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import import_benchmark

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.registry import get_config
from laeo_algo.sampling import DeviceData

pytestmark = pytest.mark.fast


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    """``bench_peer`` imported as its script sees its siblings (benchmarks/ on sys.path)."""
    return import_benchmark("bench_peer")


def walk_data(
    rng: np.random.Generator, episodes: int = 48, horizon: int = 20, obs_dim: int = 6
) -> DeviceData:
    """A toy problem: each episode is a slow random walk from its own random start (so a
    future is recognisable from its state) and the action is a fixed function of the state."""
    starts = rng.normal(0.0, 3.0, (episodes, 1, obs_dim))
    steps = rng.normal(0.0, 0.1, (episodes, horizon + 1, obs_dim))
    obs = (starts + np.cumsum(steps, axis=1)).astype(np.float32)
    actions = np.tanh(obs[:, :-1, :2] - 0.5 * obs[:, :-1, 2:4]).astype(np.float32)
    lengths = np.full(episodes, horizon, np.int32)
    act_starts = np.arange(episodes, dtype=np.int32) * horizon
    return DeviceData(
        obs=jnp.asarray(obs.reshape(-1, obs_dim)),
        actions=jnp.asarray(actions.reshape(-1, 2)),
        lengths=jnp.asarray(lengths),
        obs_starts=jnp.asarray(act_starts + np.arange(episodes, dtype=np.int32)),
        act_starts=jnp.asarray(act_starts),
        examples=jnp.asarray(obs[:10, -1]),
    )


def tiny_pair(bench: ModuleType, data: DeviceData, **changes: object) -> tuple:
    cfg = get_config("small", **{**bench.TINY, "compute_dtype": "float32", **changes})
    spec = DataSpec.from_data(data)
    return cfg, spec, bench.peer_config(cfg, spec)


@pytest.mark.slow
def test_plain_update_learns_a_toy_problem(bench: ModuleType) -> None:
    plain = bench.plain
    data = walk_data(np.random.default_rng(0))
    _, _, pcfg = tiny_pair(bench, data, steps_per_call=25)
    state = plain.init(pcfg, jax.random.PRNGKey(0))
    run = plain.make_run_steps(pcfg)
    history = []
    for _ in range(6):
        state, metrics = run(state, bench.plain_data(data))
        history.append({k: np.asarray(v) for k, v in metrics.items()})
    first, last = history[0], history[-1]
    assert all(np.isfinite(v).all() for h in history for v in h.values())
    assert last["critic_loss"].mean() < 0.8 * first["critic_loss"][0]
    # The critic tells each row's future from the other rows' above chance (1 / batch).
    assert last["critic_acc"].mean() > 3.0 / pcfg.batch_size
    assert last["bc_nll"].mean() < first["bc_nll"][0] - 0.5


def test_plain_sampler_draws_hindsight_futures(bench: ModuleType) -> None:
    plain = bench.plain
    episodes, horizon = 40, 12
    # obs value = 100 * episode + t, so a row names its episode and step.
    obs = (100 * np.arange(episodes)[:, None] + np.arange(horizon + 1)).astype(np.float32)
    data = plain.PlainData(
        obs=jnp.asarray(obs.reshape(-1, 1)),
        actions=jnp.asarray(obs[:, :-1].reshape(-1, 1)),
        lengths=jnp.full((episodes,), horizon, jnp.int32),
        obs_starts=jnp.arange(episodes, dtype=jnp.int32) * (horizon + 1),
        act_starts=jnp.arange(episodes, dtype=jnp.int32) * horizon,
        examples=jnp.zeros((3, 1)),
    )
    cfg = plain.PlainConfig(obs_dim=1, action_dim=1, batch_size=32, discount=0.7)
    draw = jax.jit(lambda k: plain.sample(k, data, cfg))
    hits, probs = [], []
    for i in range(50):
        s, a, f = (np.asarray(x)[:, 0] for x in draw(jax.random.PRNGKey(i)))
        ep, t = np.divmod(s, 100)
        assert len(np.unique(ep)) == cfg.batch_size  # distinct episodes (40 >= 32)
        np.testing.assert_array_equal(a, s)  # the action of the same step
        f_ep, f_t = np.divmod(f, 100)
        np.testing.assert_array_equal(f_ep, ep)
        assert np.all((f_t > t) & (f_t <= horizon))
        hits.append(f_t - t == 1)
        # P(k = 1) = (1 - g) / (1 - g^M) with M = horizon - t (the truncated geometric law).
        probs.append((1 - cfg.discount) / (1 - cfg.discount ** (horizon - t)))
    hit, p = np.concatenate(hits), np.concatenate(probs)
    assert abs(hit.mean() - p.mean()) < 4 * np.sqrt(np.sum(p * (1 - p))) / len(p)


def test_parameter_counts_equal_ours(bench: ModuleType) -> None:
    data = walk_data(np.random.default_rng(1))
    for changes in ({}, {"num_critics": 3, "critic_hidden": (24, 16, 8)}):
        cfg, spec, pcfg = tiny_pair(bench, data, **changes)
        # Shapes only (eval_shape): counting needs no parameter values.
        ours = jax.eval_shape(LAEOAgent(cfg, spec).init, jax.random.PRNGKey(0)).params
        peer = jax.eval_shape(partial(bench.plain.init, pcfg), jax.random.PRNGKey(0)).params
        for net in ("critic", "actor"):
            assert bench.plain.param_count(peer[net]) == bench.plain.param_count(ours[net]) > 0


def test_plain_bf16_dense_takes_bf16_inputs_and_returns_f32(bench: ModuleType) -> None:
    plain = bench.plain
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 16))
    layer32, layer16 = plain.dense(8, "float32"), plain.dense(8, "bfloat16")
    params = layer32.init(jax.random.PRNGKey(1), x)
    y32, y16 = layer32.apply(params, x), layer16.apply(params, x)
    assert y16.dtype == jnp.float32
    assert 0 < float(jnp.max(jnp.abs(y16 - y32))) < 0.05 * float(jnp.max(jnp.abs(y32)))
    jaxpr = str(jax.make_jaxpr(layer16.apply)(params, x))
    assert "bf16" in jaxpr and "preferred_element_type=float32" in jaxpr


def test_peer_config_refuses_what_the_peer_lacks(bench: ModuleType) -> None:
    data = walk_data(np.random.default_rng(2))
    with pytest.raises(ValueError, match="critic_variant='mc_nce' only"):
        tiny_pair(bench, data, critic_variant="td_infonce")
    image = DataSpec(obs_shape=(8, 8, 3), action_dim=2, is_image=True, num_examples=1)
    with pytest.raises(ValueError, match="no image torso"):
        bench.peer_config(get_config("small", compute_dtype="float32"), image)
    with pytest.raises(ValueError, match="compute_dtype must be one of"):
        bench.peer_config(get_config("small", compute_dtype="auto"), image)


@pytest.mark.slow
def test_bench_peer_runs_end_to_end(bench: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "peer.json"
    argv = ["--tiny", "--presets", "small", "--dtypes", "float32", "--seconds", "0.05"]
    bench.main([*argv, "--no-flops", "--no-machine", "--out", str(out)])
    report = json.loads(out.read_text())
    assert report["jax"] == jax.__version__ and report["cpu_model"]
    assert len(report["load_average"]) == 3 and "note" in report
    (row,) = report["rows"]
    assert (row["preset"], row["dtype"], row["batch"]) == ("small", "float32", 32)
    assert row["params"]["ours"] == row["params"]["plain"]
    assert row["rounds"] >= 3
    for name in ("ours", "plain"):
        assert np.isfinite(row[f"{name}_steps_per_s"]) and row[f"{name}_steps_per_s"] > 0
        assert row[f"{name}_loss_finite"]
        assert len(row[f"{name}_call_s"]) == row["rounds"]
    ratio = row["ours_steps_per_s"] / row["plain_steps_per_s"]
    assert 0.2 < row["ours_over_plain"] / ratio < 5  # the median round ratio, same order


def test_bench_peer_refuses_a_bad_duration(bench: ModuleType, capsys) -> None:
    with pytest.raises(SystemExit):
        bench.main(["--seconds", "0"])
    assert "--seconds must be > 0" in capsys.readouterr().err
