"""Training loop: bit-for-bit resume, NaN guard, checkpoints, image path, evaluate, CLI."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from algo_helpers import GOAL, PointEnv, point_dataset

import laeo_algo
from laeo_algo.checkpoint import read_checkpoint
from laeo_algo.errors import RunError
from laeo_algo.train import NonFiniteLossError, train_loop

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


TINY = laeo_algo.get_config(
    "small",
    critic_hidden=(32, 32),
    repr_dim=16,
    actor_hidden=(32, 32),
    batch_size=32,
    image_batch_size=16,
    steps_per_call=10,
    conv_layers=((4, 4, 2),),
)


@pytest.fixture(scope="module")
def ds():
    return point_dataset(seed=1, episodes=60, horizon=20, n_examples=10)


def _leaves(agent):
    return jax.tree_util.tree_leaves(
        jax.device_get(
            (agent.state.params, agent.state.opt_state, agent.state.step, agent.state.rng)
        )
    )


@pytest.mark.slow
def test_resume_is_bit_for_bit(ds, tmp_path) -> None:
    full = laeo_algo.fit(
        ds,
        TINY,
        steps=40,
        seed=3,
        checkpoint_dir=tmp_path / "a",
        checkpoint_every=20,
        eval_every=0,
        progress=False,
    )
    laeo_algo.fit(
        ds,
        TINY,
        steps=20,
        seed=3,
        checkpoint_dir=tmp_path / "b",
        checkpoint_every=20,
        eval_every=0,
        progress=False,
    )
    assert read_checkpoint(tmp_path / "b")[1]["step"] == 20
    resumed = laeo_algo.fit(
        ds,
        TINY,
        steps=40,
        seed=3,
        checkpoint_dir=tmp_path / "b",
        checkpoint_every=20,
        eval_every=0,
        progress=False,
    )
    assert resumed.step == full.step == 40
    for a, b in zip(_leaves(full), _leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # A different config refuses to resume from that checkpoint.
    with pytest.raises(RunError, match="cannot resume"):
        laeo_algo.fit(
            ds,
            TINY.replace(bc_coef=0.3),
            steps=40,
            seed=3,
            checkpoint_dir=tmp_path / "b",
            eval_every=0,
            progress=False,
        )


@pytest.mark.slow
def test_load_agent_roundtrip(ds, tmp_path) -> None:
    agent = laeo_algo.fit(ds, TINY, steps=10, checkpoint_dir=tmp_path, eval_every=0, progress=False)
    loaded = laeo_algo.load_agent(tmp_path)
    obs = ds.train.observations[:5]
    np.testing.assert_array_equal(agent.act(obs), loaded.act(obs))
    assert agent.act(obs[0]).shape == (2,)
    ex = ds.success_examples.observations[:5]
    np.testing.assert_array_equal(
        agent.critic(obs, agent.act(obs), ex), loaded.critic(obs, loaded.act(obs), ex)
    )
    assert np.ndim(agent.critic(obs[0], agent.act(obs[0]), ex[0])) == 0


@pytest.mark.slow
def test_nan_guard_keeps_last_good_checkpoint(ds, tmp_path) -> None:
    agent = laeo_algo.fit(ds, TINY, steps=20, checkpoint_dir=tmp_path, eval_every=0, progress=False)
    before = (tmp_path / "checkpoint.msgpack").read_bytes()
    from laeo_algo.sampling import device_data

    data = device_data(ds.train, ds.success_examples, use_images=False)
    poisoned = data.replace(obs=jnp.full_like(data.obs, jnp.nan))
    with pytest.raises(NonFiniteLossError, match=r"(critic|actor)_loss became nan at step 21"):
        train_loop(
            agent.impl,
            agent.state,
            poisoned,
            steps=40,
            steps_per_call=10,
            checkpoint_path=tmp_path / "checkpoint.msgpack",
            checkpoint_every=10,
            progress=False,
        )
    assert (tmp_path / "checkpoint.msgpack").read_bytes() == before
    assert read_checkpoint(tmp_path)[1]["step"] == 20


@pytest.mark.slow
def test_image_dataset_trains_and_acts(tmp_path) -> None:
    ds = point_dataset(seed=2, episodes=30, horizon=10, images=True, n_examples=8)
    cfg = TINY.replace(actor_variant="logsumexp", conv_impl="im2col")
    agent = laeo_algo.fit(ds, cfg, steps=20, eval_every=0, progress=False, checkpoint_dir=tmp_path)
    assert agent.spec.is_image and agent.spec.obs_shape == (16, 16, 1)
    a = agent.act(ds.train.images[0])
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)
    assert np.isfinite(agent.log.metrics[-1]["critic_loss"])
    assert laeo_algo.load_agent(tmp_path).spec.is_image


@pytest.mark.slow
@pytest.mark.parametrize("method", ["laeo", "bc"])
def test_memory_mapped_frames_stay_on_the_host_and_train_identically(tmp_path, method) -> None:
    import laeo_data
    from laeo_algo.sampling import device_data, sample_batch, sample_transitions

    made = point_dataset(seed=2, episodes=30, horizon=10, images=True, n_examples=8)
    path = laeo_data.write_dataset(
        tmp_path / "frames.h5",
        train=made.train,
        val=made.val,
        success_examples=made.success_examples,
    )
    mapped = laeo_data.load(path, lazy="mmap", cache_dir=tmp_path / "cache")
    eager = laeo_data.load(path, lazy=False)
    assert isinstance(mapped.train.images, np.memmap)
    host = device_data(mapped.train, mapped.success_examples, use_images=True)
    dev = device_data(eager.train, eager.success_examples, use_images=True)
    # The frames stay in the map: nothing of the split's size is copied.
    assert host.host_frames is not None and host.obs.shape == (0, 16, 16, 1)
    assert dev.host_frames is None and dev.obs.shape[0] == len(eager.train.images)
    key = jax.random.PRNGKey(3)
    for a, b in [
        (sample_batch(key, host, 16, 0.99), sample_batch(key, dev, 16, 0.99)),
        (
            jax.jit(sample_transitions, static_argnums=2)(key, host, 16),
            sample_transitions(key, dev, 16),
        ),
    ]:
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    small = {"actor_hidden": (32, 32), "image_batch_size": 16, "steps_per_call": 10}
    cfg = TINY if method == "laeo" else laeo_algo.get_config("small", method="bc", **small)
    runs = [
        laeo_algo.fit(d, cfg, method=method, steps=20, eval_every=0, progress=False)
        for d in (mapped, eager)
    ]
    for x, y in zip(_leaves(runs[0]), _leaves(runs[1]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_num_success_examples_selectable(ds) -> None:
    agent = laeo_algo.fit(ds, TINY, steps=10, num_success_examples=1, eval_every=0, progress=False)
    assert agent.spec.num_examples == 1
    with pytest.raises(ValueError):
        laeo_algo.fit(ds, TINY, steps=10, num_success_examples=999, eval_every=0, progress=False)


@pytest.mark.slow
def test_periodic_eval_and_progress(ds) -> None:
    agent = laeo_algo.fit(
        ds, TINY, steps=20, eval_every=10, eval_env=PointEnv(10), eval_episodes=2, progress=True
    )
    assert [e["step"] for e in agent.log.evals] == [10, 20]
    # The last periodic evaluation is the trained agent's: the same protocol run again agrees.
    final = laeo_algo.evaluate(agent, PointEnv(10), 2, seed=10_000)
    assert agent.log.evals[-1]["success_rate"] == final.success_rate


def test_evaluate_any_step_success_and_seeds() -> None:
    def toward_goal(obs):
        d = GOAL - obs
        return d / max(np.linalg.norm(d), 1e-6)

    res = laeo_algo.evaluate(toward_goal, PointEnv(40), episodes=6, seed=5)
    assert res.success_rate == 1.0 and res.episodes == 6
    # Consecutive seeds from 5, minus any whose start is already inside the goal disc.
    used = sorted([*res.seeds, *res.skipped_seeds])
    assert used == list(range(5, 5 + 6 + res.skipped)) and res.successes.dtype == bool
    plain = laeo_algo.evaluate(toward_goal, PointEnv(40), episodes=6, seed=5, skip_solved=False)
    assert list(plain.seeds) == [5, 6, 7, 8, 9, 10]
    assert np.all(res.first_success_step >= 1) and np.all(res.lengths == 40)
    still = laeo_algo.evaluate(lambda o: np.zeros(2), PointEnv(5), episodes=3, seed=0)
    again = laeo_algo.evaluate(lambda o: np.zeros(2), PointEnv(5), episodes=3, seed=0)
    np.testing.assert_array_equal(still.successes, again.successes)
    assert set(res.summary()) >= {"success_rate", "seeds", "successes", "episodes"}


def test_presets() -> None:
    p = laeo_algo.PRESETS["paper"]
    assert (p.critic_hidden, p.repr_dim, p.actor_hidden, p.num_critics) == (
        (1024, 1024),
        256,
        (1024, 1024),
        2,
    )
    assert (
        p.batch_size,
        p.image_batch_size,
        p.bc_coef,
        p.actor_lr,
        p.critic_lr,
        p.adam_eps,
        p.discount,
    ) == (1024, 256, 0.5, 3e-4, 3e-4, 1e-7, 0.99)
    assert (p.min_std, p.log_prob_clip, p.actor_variant) == (0.1, 0.999, "jensen")
    assert laeo_algo.get_config("small").batch_size == 256
    with pytest.raises(KeyError):
        laeo_algo.get_config("nope")
    with pytest.raises(ValueError):
        laeo_algo.get_config("paper", actor_variant="mean")


def test_cli_eval(ds, tmp_path, capsys) -> None:
    from laeo_algo import cli

    laeo_algo.fit(ds, TINY, steps=10, checkpoint_dir=tmp_path, eval_every=0, progress=False)
    import gymnasium as gym

    if "LAEOTest/Point-v0" not in gym.registry:
        gym.register("LAEOTest/Point-v0", entry_point=PointEnv, max_episode_steps=10)
    cli.main(
        [
            "eval",
            str(tmp_path),
            "--env",
            "LAEOTest/Point-v0",
            "--episodes",
            "2",
            "--json",
            str(tmp_path / "r.json"),
        ]
    )
    out = capsys.readouterr().out
    assert "success_rate" in out and (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_fit_without_config_picks_the_preset_by_backend(ds, capsys, monkeypatch) -> None:
    from laeo_algo import api

    assert api.default_preset()[0] == "small"  # these tests run JAX on the CPU
    monkeypatch.setattr(api.jax, "default_backend", lambda: "gpu")
    assert api.default_preset() == ("paper", "JAX runs on gpu")
    monkeypatch.undo()
    agent = laeo_algo.fit(ds, steps=60, eval_every=0, progress=False)
    # The preset's compute_dtype "auto" resolves to f32 (conftest forces it for the suite).
    want = laeo_algo.get_config("small", compute_dtype="float32")
    assert agent.config == want and agent.step == 60
    line = capsys.readouterr().out
    assert "using the 'small' preset (JAX runs on the CPU)" in line
    assert "60 steps, expected about" in line and "config='paper' forces" in line
    # An explicit preset is taken as given, with no notice.
    laeo_algo.fit(ds, TINY, steps=10, eval_every=0, progress=False)
    assert "preset" not in capsys.readouterr().out


def test_paper_preset_uses_200_success_examples_small_the_whole_pool() -> None:
    for method in ("laeo", "gcrl", "oril", "purl", "td3bc_oracle"):
        assert laeo_algo.get_config("paper", method=method).num_success_examples == 200
        assert laeo_algo.get_config("small", method=method).num_success_examples is None
    assert laeo_algo.get_config("paper").normalize_obs is True
