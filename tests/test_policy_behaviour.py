"""The ``policy`` behaviour kind (recipes v3): saved npz actors rolled out into a dataset."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from numerics import assert_within, npz_actor_tolerance

import laeo_data
from laeo_data import build as builder
from laeo_data import collect, recipes
from laeo_data.format import content_hash
from laeo_data.policy_behaviour import PolicyBehaviour, agents_dir, run_checkpoints
from laeo_data.policy_npz import NpzPolicy, save_policy

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


TASK = "LAEO/FetchReach-v0"


def _write_actor(path: Path, seed: int, obs_dim: int, action_dim: int, dtype="float32") -> Path:
    rng = np.random.default_rng(seed)
    sizes = [2 * obs_dim, 16, 2 * action_dim]
    kernels = [rng.normal(size=(a, b)) / np.sqrt(a) for a, b in itertools.pairwise(sizes)]
    biases = [rng.normal(size=b) * 0.1 for b in sizes[1:]]
    return save_policy(
        path,
        kernels,
        biases,
        obs_mean=rng.normal(size=obs_dim) * 0.1,
        obs_std=rng.uniform(0.5, 2.0, obs_dim),
        goal=rng.normal(size=obs_dim),
        meta={"task": TASK},
        dtype=dtype,
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A fake online run: three actors at 0, 1000 and 2000 env steps."""
    env = gym.make(TASK)
    d, a = env.observation_space.shape[0], env.action_space.shape[0]
    root = tmp_path_factory.mktemp("run")
    for i, steps in enumerate((0, 1000, 2000)):
        _write_actor(root / "actors" / f"env{steps:09d}.npz", i, d, a)
    (root / "curve.json").write_text("{}")
    return root


def _recipe(run_dir: Path, **behaviour) -> dict:
    return {
        "name": "policy_tiny",
        "version": 3,
        "kind": "collect",
        "env_id": TASK,
        "episodes": 6,
        "seed": 4,
        "val_every": 3,
        "shard_episodes": 3,
        "behaviour": {"kind": "policy", "run": str(run_dir), **behaviour},
        "success_examples": {"source": "expert", "pool": 4},
    }


def test_window_and_checkpoints_choose_actors_and_shares(run_dir):
    model = collect.policy_model({}, {"kind": "policy", "run": str(run_dir), "window": [500, 2000]})
    assert isinstance(model, PolicyBehaviour)
    assert [c.env_steps for c in model.checkpoints] == [1000, 2000]
    np.testing.assert_allclose(model.shares(), [0.5, 0.5])
    spec = {"window": [0, 1000], "checkpoints": [{"env_steps": 2000, "share": 2.0}]}
    model = collect.policy_model({}, {"kind": "policy", "run": str(run_dir), **spec})
    np.testing.assert_allclose(model.shares(), [0.25, 0.25, 0.5])
    assert model.param_names[-2:] == ("checkpoint", "checkpoint_env_steps")
    draws = np.array([model.draw(np.random.default_rng(s)) for s in range(400)])
    assert set(draws[:, 4]) == {0, 1000, 2000}  # env steps follow the checkpoint index
    assert abs(np.mean(draws[:, 3] == 2) - 0.5) < 0.1


@pytest.mark.parametrize(
    ("behaviour", "needle"),
    [
        ({"window": [5000, 9000]}, "no checkpoint in the window"),
        ({"checkpoints": [{"env_steps": 1500}]}, "no checkpoint at 1500 env steps"),
        ({}, "needs a 'window'"),
        ({"window": [0, 10], "bogus": 1}, "unknown policy behaviour keys"),
        ({"window": [0, 10], "gaussian_std": [0.2, 0.1]}, "0 <= low <= high"),
        ({"checkpoints": [{"env_steps": 0, "share": 0}]}, "share must be > 0"),
    ],
)
def test_bad_policy_behaviours_are_one_clear_error(run_dir, behaviour, needle):
    with pytest.raises(ValueError, match=needle):
        recipes.parse_recipe(_recipe(run_dir, **behaviour))


def test_unknown_run_names_the_shipped_runs():
    with pytest.raises(ValueError, match="neither a folder nor a shipped run"):
        collect.policy_model({}, {"kind": "policy", "run": "no_task/none", "window": [0, 1]})
    with pytest.raises(ValueError, match="behaviour kind must be"):
        collect.policy_model({}, {"kind": "weird"})


@pytest.mark.slow  # builds datasets
def test_build_rolls_out_each_episodes_checkpoint_exactly(run_dir, tmp_path):
    recipe = recipes.parse_recipe(_recipe(run_dir, window=[0, 2000]))
    path = builder.build(recipe, root=tmp_path, progress=False, workers=1, check_band=False)
    data = laeo_data.load(path, quiet=True)
    model = collect.policy_model({}, recipe.behaviour)
    assert data.train.policy_param_names[-2:] == ("checkpoint", "checkpoint_env_steps")
    for split in (data.train, data.val):
        for e in range(split.num_episodes):
            ep = split.episode(e)
            which = int(split.policy_params[e, 3])
            actor = NpzPolicy.load(model.checkpoints[which].path)
            # noise-free: every recorded action is the checkpoint's mode action (clipped)
            obs = ep["observations"][:-1]
            tolerance = npz_actor_tolerance(actor, obs)  # float64 vs float32 forward
            assert_within(ep["actions"], np.clip(actor.act(obs), -1, 1), tolerance, "actions")
    actors = data.metadata["behaviour_actors_sha256"]
    assert sorted(actors) == [f"env{s:09d}.npz" for s in (0, 1000, 2000)]
    again = builder.build(recipe, root=tmp_path / "again", progress=False, workers=2)
    assert content_hash(again) == content_hash(path)  # sharded differently, same bytes


def test_actor_forward_is_float32_rounding_of_float64(run_dir):
    model = collect.policy_model({}, {"kind": "policy", "run": str(run_dir), "window": [0, 0]})
    params = model.draw(np.random.default_rng(0))
    act = model.actor(params)
    obs = np.random.default_rng(1).normal(
        size=(32, NpzPolicy.load(model.checkpoints[0].path).obs_dim)
    )
    policy = NpzPolicy.load(model.checkpoints[0].path)
    assert_within(act(obs), policy.act(obs), npz_actor_tolerance(policy, obs), "float64 vs 32")
    assert act(obs).dtype == np.float32


@pytest.mark.slow  # builds datasets
def test_collect_cli_rolls_out_a_users_actor(run_dir, tmp_path, capsys):
    from laeo_data.cli import main

    actor = run_dir / "actors" / "env000001000.npz"
    argv = ["collect", "--policy", str(actor), "--env", TASK, "--episodes", "4"]
    argv += ["--out", str(tmp_path), "--name", "mine", "--success-examples", "expert"]
    argv += ["--pool", "3", "--gaussian-std", "0.1", "0.2", "--workers", "1"]
    assert main(argv) == 0
    path = Path(capsys.readouterr().out.strip().split(": ", 1)[1])
    data = laeo_data.load(path, quiet=True)
    assert data.metadata["dataset_name"] == "mine"
    assert data.train.num_episodes + data.val.num_episodes == 4
    std = data.train.policy_params[:, 0]
    assert ((std >= 0.1) & (std <= 0.2)).all()
    assert (
        main(["collect", "--policy", str(tmp_path / "none.npz"), "--env", TASK, "--out", "x"]) == 2
    )
    assert "no actor file" in capsys.readouterr().err
    assert main(["collect", "--policy", str(actor), "--env", "Nope-v0", "--out", "x"]) == 2


def test_shipped_runs_are_complete_and_small():
    """Every run under datasets/agents: its curve names every actor, each file's hash."""
    runs = sorted(p.parent for p in agents_dir().glob("*/*/curve.json"))
    total = sum(f.stat().st_size for f in agents_dir().rglob("*") if f.is_file())
    assert total <= 40e6, f"shipped agents take {total / 1e6:.1f} MB (budget 40 MB)"
    from laeo_data.fileio import sha256_file

    for run in runs:
        doc = json.loads((run / "curve.json").read_text())
        files = run_checkpoints(run)
        assert sorted(files) == sorted(p["env_steps"] for p in doc["points"]), run
        for point in doc["points"]:
            assert sha256_file(run / point["policy"]) == point["sha256"], point["policy"]
        assert doc["commands"], run


@pytest.mark.slow  # builds datasets
def test_reset_options_give_the_evaluators_varied_starts(run_dir, tmp_path):
    """FetchReach resets to one state unless reset with its start offset: a noise-free
    checkpoint then runs one episode over and over; the option makes the starts differ."""
    starts = {}
    for options in ({}, {"start_offset": 0.03}):
        raw = _recipe(run_dir, window=[0, 0], reset_options=options)
        raw["name"] = f"policy_tiny_{len(options)}"
        path = builder.build(
            recipes.parse_recipe(raw), root=tmp_path, progress=False, workers=1, check_band=False
        )
        split = laeo_data.load(path, quiet=True).train
        starts[bool(options)] = split.observations[split.obs_starts]
    assert np.ptp(starts[False], axis=0).max() == 0  # one start state
    assert np.ptp(starts[True][:, :3], axis=0).min() > 1e-3  # the gripper starts differ
    with pytest.raises(ValueError, match="reset_options must be a dict"):
        recipes.parse_recipe(_recipe(run_dir, window=[0, 0], reset_options=[1]))
