"""Collection: per-episode seeding, sharding over workers, resuming, splits, success pools."""

from __future__ import annotations

import numpy as np
import pytest

import laeo_data  # noqa: F401  registers the envs
from laeo_data import collect
from laeo_data import shards as shard_module

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


NOISE = collect.NoiseSchedule.from_dict(
    {
        "gaussian_std": [0.0, 1.0],
        "random_action_prob": [0.0, 0.3],
        "noise_correlation": [0.5, 0.9],
        "action_bias": [0.0, 0.4],
        "bias_direction": [0.0, 2.0, 0.0, 0.0],
    }
)


def _jobs(episodes: int, shard: int, seed: int = 3) -> list[collect.ShardJob]:
    return [
        collect.ShardJob("collect", "LAEO/FetchReach-v0", {}, seed, span, NOISE)
        for span in collect.shard_ranges(episodes, shard)
    ]


@pytest.mark.slow
def test_same_seed_same_arrays_whatever_the_sharding_and_workers(tmp_path):
    one = collect.concat_shards(
        collect.run_shards(_jobs(6, 6), tmp_path / "a", workers=1, progress=False)
    )
    many = collect.concat_shards(
        collect.run_shards(_jobs(6, 2), tmp_path / "b", workers=2, progress=False)
    )
    assert one.keys() == many.keys()
    for key in one:
        np.testing.assert_array_equal(one[key], many[key], err_msg=key)
    other_seed = collect.concat_shards(
        collect.run_shards(_jobs(6, 6, seed=4), tmp_path / "c", workers=1, progress=False)
    )
    assert not np.array_equal(one["actions"], other_seed["actions"])


def test_episode_layout_and_recorded_parameters(tmp_path):
    flat = collect.concat_shards(
        collect.run_shards(_jobs(4, 2), tmp_path, workers=1, progress=False)
    )
    lengths = flat["lengths"]
    assert lengths.tolist() == [50] * 4  # the TimeLimit of FetchReach
    assert len(flat["actions"]) == lengths.sum()
    assert len(flat["observations"]) == len(flat["qpos"]) == lengths.sum() + len(lengths)
    assert flat["policy_params"].shape == (4, len(collect.POLICY_PARAM_NAMES))
    std, prob, rho, bias = flat["policy_params"].T
    assert np.all((std >= 0) & (std <= 1) & (prob <= 0.3) & (rho >= 0.5) & (rho <= 0.9))
    assert np.all((bias >= 0) & (bias <= 0.4))
    np.testing.assert_allclose(NOISE.bias_vector(0.4, 4), [0.0, 0.4, 0.0, 0.0])
    assert np.all(np.abs(flat["actions"]) <= 1.0)


def test_interrupted_build_resumes_from_finished_shards(tmp_path, monkeypatch):
    jobs = _jobs(6, 2)
    calls = []
    real = collect.run_job

    def flaky(job):
        calls.append(job.span)
        if job.span == (4, 6) and len(calls) == 3:
            raise KeyboardInterrupt  # the user pressed Ctrl-C during the last shard
        return real(job)

    monkeypatch.setattr(shard_module, "run_job", flaky)
    with pytest.raises(KeyboardInterrupt):
        collect.run_shards(jobs, tmp_path, workers=1, progress=False)
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == [
        "shard-00000000-00000002.npz",
        "shard-00000002-00000004.npz",
    ]
    assert not list(tmp_path.glob("*.tmp"))  # no half-written shard left behind
    calls.clear()
    resumed = collect.concat_shards(collect.run_shards(jobs, tmp_path, workers=1, progress=False))
    assert calls == [(4, 6)]  # finished shards were not recomputed
    monkeypatch.setattr(shard_module, "run_job", real)
    fresh = collect.concat_shards(
        collect.run_shards(jobs, tmp_path / "fresh", workers=1, progress=False)
    )
    for key in fresh:
        np.testing.assert_array_equal(resumed[key], fresh[key])


def test_corrupt_shard_is_recomputed(tmp_path):
    jobs = _jobs(2, 2)
    collect.run_shards(jobs, tmp_path, workers=1, progress=False)
    shard = next(tmp_path.glob("*.npz"))
    shard.write_bytes(shard.read_bytes()[:100])  # truncated by a crash of the machine
    assert collect.load_shard(shard) is None
    again = collect.run_shards(jobs, tmp_path, workers=1, progress=False)
    assert again[0]["lengths"].tolist() == [50, 50]


def test_train_val_split_interleaves_episodes_and_success_pool_is_deterministic(tmp_path):
    flat = collect.concat_shards(
        collect.run_shards(_jobs(10, 5), tmp_path, workers=1, progress=False)
    )
    train, val = collect.split_train_val(flat, val_every=5)
    assert (train.num_episodes, val.num_episodes) == (8, 2)
    assert val.reset_seeds.tolist() == flat["reset_seeds"][[4, 9]].tolist()
    assert len(train.observations) == train.num_transitions + train.num_episodes
    pools = [
        collect.success_pool_from_split(train, 7, np.random.default_rng(0))[0] for _ in range(2)
    ]
    np.testing.assert_array_equal(pools[0].observations, pools[1].observations)
    examples, rows = collect.success_pool_from_split(train, 7, np.random.default_rng(0))
    assert train.success[rows].all()
    np.testing.assert_array_equal(examples.observations, train.observations[rows])
    starts = train.obs_starts[examples.source_episode] + examples.source_step
    np.testing.assert_array_equal(starts, rows)


@pytest.mark.parametrize(
    "spec",
    [
        {"gaussian_std": [1.0, 0.5]},
        {"gaussian_std": [-1.0, 0.5]},
        {"noise_correlation": [0.0, 1.0]},
        {"temperature": [0.0, 1.0]},
        {"action_bias": [0.0, 1.0]},
        {"action_bias": [0.0, 1.0], "bias_direction": [0.0, 0.0]},
    ],
)
def test_bad_noise_schedules_are_rejected(spec):
    with pytest.raises(ValueError, match="noise"):
        collect.NoiseSchedule.from_dict(spec)


def test_script_without_main_guard_builds_with_worker_processes(tmp_path):
    """Spawned workers must not re-run the user's script (it would start builds and hang)."""
    import subprocess
    import sys

    script = tmp_path / "script.py"
    script.write_text(
        "from laeo_data import collect\n"
        f"jobs = [collect.ShardJob('collect', 'LAEO/FetchReach-v0', {{}}, 0, s, "
        "collect.NoiseSchedule()) for s in [(0, 1), (1, 2)]]\n"
        f"shards = collect.run_shards(jobs, __import__('pathlib').Path({str(tmp_path)!r}) / 's', "
        "workers=2, progress=False)\n"
        "print('episodes', sum(len(s['lengths']) for s in shards))\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "episodes 2"


def test_a_process_reuses_its_env_across_shards_and_the_data_do_not_change(tmp_path, monkeypatch):
    jobs = _jobs(6, 2)
    fresh = [collect.run_job(job) for job in jobs]  # outside a run: a new env per shard
    made = []
    real = shard_module.make_env

    def counting(env_id, env_kwargs):
        made.append(env_id)
        return real(env_id, env_kwargs)

    monkeypatch.setattr(shard_module, "make_env", counting)
    shards = collect.run_shards(jobs, tmp_path, workers=1, progress=False)
    assert made == ["LAEO/FetchReach-v0"]  # one env for the three shards
    assert shard_module._STATE.envs is None  # ... closed when the run ends
    for one, other in zip(fresh, shards, strict=True):
        for key in one:
            np.testing.assert_array_equal(one[key], other[key], err_msg=key)


@pytest.mark.slow
def test_a_session_keeps_one_worker_pool_for_all_its_rounds(tmp_path, monkeypatch):
    pools = []
    real = shard_module._new_pool

    def counting(workers):
        pools.append(workers)
        return real(workers)

    monkeypatch.setattr(shard_module, "_new_pool", counting)
    serial = collect.concat_shards(
        collect.run_shards(_jobs(4, 2), tmp_path / "serial", workers=1, progress=False)
    )
    with collect.session():
        first = collect.run_shards(_jobs(4, 2), tmp_path / "a", workers=2, progress=False)
        # One job only: it still goes to the session's warm workers, not to a new process.
        second = collect.run_shards(_jobs(2, 2, seed=9), tmp_path / "b", workers=2, progress=False)
    assert pools == [2]
    assert shard_module._STATE.session is None and shard_module._STATE.envs is None
    with collect.session():  # never more processes than a round has jobs
        collect.run_shards(_jobs(2, 2, seed=9), tmp_path / "c", workers=2, progress=False)
    assert pools == [2]  # one job and no pool yet: it ran in this process
    pooled = collect.concat_shards(first)
    for key in serial:
        np.testing.assert_array_equal(serial[key], pooled[key], err_msg=key)
    assert second[0]["lengths"].tolist() == [50, 50]


def test_observations_are_recorded_as_states_only_when_they_are_the_states():
    import gymnasium as gym

    env = gym.make("LAEO/FetchReach-v0")
    assert collect.observation_is_state(env)
    assert not collect.observation_is_state(gym.make("LAEO/FetchReachImage-v0"))
    # A wrapper that changes the observations: the rollout must still record state().
    shifted = gym.wrappers.TransformObservation(env, lambda obs: obs + 1.0, env.observation_space)
    assert not collect.observation_is_state(shifted)
    _, rng_a = collect.episode_streams(0, 0)
    _, rng_b = collect.episode_streams(0, 0)
    params = NOISE.draw(rng_a)
    NOISE.draw(rng_b)
    plain = collect.rollout(env, 5, params, rng_a)
    wrapped = collect.rollout(shifted, 5, params, rng_b)
    np.testing.assert_array_equal(plain["observations"], wrapped["observations"])
    np.testing.assert_array_equal(plain["actions"], wrapped["actions"])


def test_uniform_actions_are_generator_uniform_draws_bit_for_bit():
    # rollout draws its uniform actions as low + (high - low) * random(): numpy's own formula.
    low = np.array([-1.0, -1.0, -0.5, 0.0], dtype=np.float32)
    high = np.array([1.0, 0.25, 0.5, 1.0], dtype=np.float32)
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    lo = low.astype(np.float64)
    span = high.astype(np.float64) - lo
    for _ in range(2000):
        np.testing.assert_array_equal(a.uniform(low, high), lo + span * b.random(4))


def test_render_shards_give_the_frames_of_render_state_and_leave_the_env_as_it_was():
    import gymnasium as gym

    env = gym.make("LAEO/FetchPushImage-v0")
    base = env.unwrapped
    source = gym.make("LAEO/FetchPush-v0")
    _, rng = collect.episode_streams(0, 1)
    ep = collect.rollout(source, 11, NOISE.draw(rng), rng)
    qpos, qvel = ep["qpos"][::10], ep["qvel"][::10]
    env.reset(seed=0)
    one_by_one = np.stack([base.render_state(qp, qv) for qp, qv in zip(qpos, qvel, strict=True)])
    env.reset(seed=3)
    before = base.sim_state()
    frames = base._render_stored_states(qpos, qvel)
    np.testing.assert_array_equal(frames, one_by_one)
    after = base.sim_state()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(collect.render_states(env, qpos, qvel), one_by_one)
    assert len({f.tobytes() for f in frames}) > 1  # the states differ, and so do the frames
    env.close()
    source.close()


def test_builds_in_two_threads_never_share_an_env_or_a_session(tmp_path):
    import threading

    seen = {}

    def other_thread():
        seen["session"], seen["envs"] = shard_module._STATE.session, shard_module._STATE.envs
        shards = collect.run_shards(_jobs(2, 1), tmp_path / "thread", workers=1, progress=False)
        seen["lengths"] = [s["lengths"].tolist() for s in shards]

    with collect.session():
        env = shard_module._STATE.envs.get("LAEO/FetchReach-v0", {})
        thread = threading.Thread(target=other_thread)
        thread.start()
        thread.join()
        assert shard_module._STATE.envs.get("LAEO/FetchReach-v0", {}) is env  # still this thread's
    assert seen == {"session": None, "envs": None, "lengths": [[50], [50]]}


def test_collect_re_exports_no_private_names_and_every_listed_name_exists():
    assert [n for n in collect.__all__ if n.startswith("_")] == []
    assert all(hasattr(collect, n) for n in collect.__all__)
    assert collect.make_env is shard_module.make_env  # the fingerprint's env maker is public
