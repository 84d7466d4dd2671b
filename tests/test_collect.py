"""Collection: per-episode seeding, sharding over workers, resuming, splits, success pools."""

from __future__ import annotations

import numpy as np
import pytest

import laeo_data  # noqa: F401  registers the envs
from laeo_data import collect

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

    monkeypatch.setattr(collect, "run_job", flaky)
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
    monkeypatch.setattr(collect, "run_job", real)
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
