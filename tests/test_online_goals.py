"""Per-reset goals (issue 27): the online agent on the random-X drawer acts on the solved state
of each episode's own reset. The goal rule (laeo_data.goals), the npz actor's goal mode, the
``policy`` behaviour and the trainer sharing that rule, a tiny per-reset run that resumes bit
for bit, and the refusals of a fixed goal where the env's goal varies per reset."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numerics import assert_within, npz_actor_tolerance

import laeo_data
from laeo_algo.agents.base import DataSpec
from laeo_algo.errors import RunError
from laeo_algo.normalization import ObsNormalizer
from laeo_algo.online.config import PRESETS, OnlineConfig
from laeo_algo.online.trainer import actor_layers
from laeo_data import collect
from laeo_data.goals import (
    ExpertGoals,
    ResetGoals,
    expert_final_state,
    goal_conditioned,
    goal_varies_per_reset,
)
from laeo_data.policy_npz import NpzPolicy, PolicyFileError, save_policy

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow

TASK = "LAEO/SawyerDrawerRandomX-v0"
DRAWER_X = 3  # observation [tcp x, y, z, drawer x, drawer y]


@pytest.fixture(scope="module")
def env():
    e = gym.make(TASK)
    yield e
    e.close()


def _x_of(env, seed: int) -> float:
    return float(env.reset(seed=seed)[1]["x_position"])


# ----------------------------------------------------------------------------- the rule
@pytest.mark.parametrize(
    "task, varies",
    [
        (TASK, True),
        ("LAEO/SawyerDrawerClose-v0", False),
        ("LAEO/SawyerDrawerMultitask-v0", False),  # one fixed X per env
        ("LAEO/SawyerWindowOpen-v0", False),
        ("LAEO/FetchReach-v0", False),
    ],
)
def test_envs_declare_whether_their_goal_varies_per_reset(task, varies):
    e = gym.make(task)
    try:
        assert goal_varies_per_reset(e) is varies
    finally:
        e.close()


def test_per_reset_goals_follow_x_and_are_the_experts_final_state(env):
    goals = ExpertGoals(env, cache_size=0)
    seeds = range(8)
    found = {s: goals.compute(s) for s in seeds}
    xs = {s: _x_of(env, s) for s in seeds}
    assert len(set(xs.values())) >= 3, "the seeds should cover several X positions"
    fresh = gym.make(TASK)
    try:
        for s in seeds:
            goal, ok = found[s]
            assert ok and goal.dtype == np.float32 and goal.shape == (5,)
            assert goal[DRAWER_X] == pytest.approx(xs[s], abs=1e-6)  # the drawer at this X
            # the scripted expert's final state from the same reset, in a fresh env
            want, solved = expert_final_state(fresh, s)
            assert solved
            np.testing.assert_array_equal(goal, want)
    finally:
        fresh.close()
    for a, b in itertools.combinations(seeds, 2):
        if xs[a] != xs[b]:
            assert abs(found[a][0][DRAWER_X] - found[b][0][DRAWER_X]) > 0.05
    # history does not matter: a goal computed after others equals one computed first
    np.testing.assert_array_equal(ExpertGoals(env, cache_size=0)(5), goals(5))
    assert goals.unsolved == 0
    goals.close()


def test_goals_never_step_the_env_that_runs_the_episode(env):
    goals = ExpertGoals(env)
    env.reset(seed=7)
    goals(3)  # between this env's reset and its step
    after = env.step(np.zeros(4, np.float32))[0]
    env.reset(seed=7)
    again = env.step(np.zeros(4, np.float32))[0]
    np.testing.assert_array_equal(after, again)
    goals.close()


def test_reset_goals_wrapper_gives_the_goal_of_the_last_reset(env):
    goals = ExpertGoals(env)
    tracked = ResetGoals(env, goals)
    for s in (0, 1, 4):
        tracked.reset(seed=s)
        np.testing.assert_array_equal(tracked.goal, goals(s))
    assert tracked.unsolved == 0
    tracked.reset()
    with pytest.raises(ValueError, match="needs a seeded reset"):
        _ = tracked.goal
    goals.close()


# ----------------------------------------------------------------------------- npz actors
def _agent(d: int, a: int):
    from laeo_algo.online.agent import OnlineGCRLAgent

    cfg = PRESETS["small"].agent.replace(critic_hidden=(8,), actor_hidden=(32, 16), repr_dim=4)
    agent = OnlineGCRLAgent(cfg, DataSpec((d,), a, False, 1))
    return agent, agent.init(jax.random.PRNGKey(3)).params


def _write(path: Path, d: int = 5, a: int = 4, goal_mode: str = "per_reset", seed: int = 4):
    agent, params = _agent(d, a)
    rng = np.random.default_rng(seed)
    norm = ObsNormalizer(
        rng.normal(size=d).astype(np.float32) * 0.1, rng.uniform(0.05, 2.0, d).astype(np.float32)
    )
    kernels, biases = actor_layers(params["actor"])
    save_policy(
        path,
        kernels,
        biases,
        obs_mean=norm.mean,
        obs_std=norm.std,
        goal=rng.normal(size=d),
        meta={"task": TASK},
        goal_mode=goal_mode,
    )
    return agent, params, norm


def test_per_reset_npz_forward_matches_the_jax_actor_with_each_rows_goal(tmp_path):
    agent, params, norm = _write(tmp_path / "p.npz", d=7)
    policy = NpzPolicy.load(tmp_path / "p.npz")
    assert policy.per_reset and policy.meta["version"] == 2
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(32, 7)) * 2).astype(np.float32)
    goals = (rng.normal(size=(32, 7)) * 2).astype(np.float32)

    def one(o, g):
        return agent.act_with_goals(params, o[None], g[None])[0]

    want = np.asarray(jax.vmap(one)(jnp.asarray(norm(obs)), jnp.asarray(norm(goals))))
    tolerance = npz_actor_tolerance(policy, obs, goals)  # float32 rounding, any summation order
    assert_within(policy.act(obs, goals), want, tolerance, "numpy vs JAX actor")
    assert_within(policy.act(obs[3], goals[3]), want[3], tolerance[3], "one state")
    with pytest.raises(ValueError, match="goal is per reset: pass goal="):
        policy.act(obs)
    # the goal mode decides nothing else: the same weights on a fixed goal act as before
    _write(tmp_path / "f.npz", d=7, goal_mode="fixed")
    fixed = NpzPolicy.load(tmp_path / "f.npz")
    np.testing.assert_array_equal(fixed.act(obs, goals), policy.act(obs, goals))


def test_fixed_files_keep_layout_1_and_bad_goal_modes_are_refused(tmp_path):
    _write(tmp_path / "f.npz", goal_mode="fixed")
    with np.load(tmp_path / "f.npz") as z:
        meta = json.loads(str(z["meta"]))
    assert meta["version"] == 1 and "goal_mode" not in meta  # as every file before
    assert NpzPolicy.load(tmp_path / "f.npz").goal_mode == "fixed"
    with pytest.raises(ValueError, match="goal_mode must be one of"):
        _write(tmp_path / "x.npz", goal_mode="sometimes")
    _, params = _agent(5, 4)
    kernels, biases = actor_layers(params["actor"])
    args = {"obs_mean": np.zeros(5), "obs_std": np.ones(5), "goal": np.zeros(5)}
    with pytest.raises(ValueError, match="differs from goal_mode"):
        save_policy(tmp_path / "y.npz", kernels, biases, meta={"goal_mode": "per_reset"}, **args)
    for version, mode, needle in ((3, "fixed", "versions 1 and 2"), (2, "weird", "goal_mode")):
        with np.load(tmp_path / "f.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["meta"] = np.asarray(json.dumps({**meta, "version": version, "goal_mode": mode}))
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(PolicyFileError, match=needle):
            NpzPolicy.load(tmp_path / "bad.npz")


def test_goal_conditioned_binds_the_resets_goal(tmp_path, env):
    _write(tmp_path / "p.npz")
    policy = NpzPolicy.load(tmp_path / "p.npz")
    act, wrapped = goal_conditioned(policy, env)
    obs, _ = wrapped.reset(seed=2)
    np.testing.assert_array_equal(act(obs), policy.act(obs, ExpertGoals(env)(2)))
    _write(tmp_path / "f.npz", goal_mode="fixed")
    fixed = NpzPolicy.load(tmp_path / "f.npz")
    assert goal_conditioned(fixed, env)[1] is env


# ----------------------------------------------------------------------------- rollouts
def _behaviour(*files: Path) -> collect.PolicyModel:
    return collect.policy_model({}, {"kind": "policy", "files": [str(f) for f in files]})


def test_policy_behaviour_acts_on_each_episodes_expert_goal(tmp_path, env):
    _write(tmp_path / "p.npz")
    model = _behaviour(tmp_path / "p.npz")
    episodes = collect.collect_episodes(env, 3, range(5), model)
    policy = NpzPolicy.load(tmp_path / "p.npz")
    goals = ExpertGoals(env)
    seen_x = set()
    for ep in episodes:
        goal = goals(int(ep["reset_seed"]))
        seen_x.add(float(goal[DRAWER_X]))
        obs = ep["observations"][:-1]
        # noise-free: every action is the mode action on this episode's goal (float64 forward)
        want = model.actor(ep["policy_params"], goal)(obs)
        np.testing.assert_array_equal(ep["actions"], np.clip(want, -1, 1))
        tolerance = npz_actor_tolerance(policy, obs, goal)  # float64 vs float32 forward
        assert_within(ep["actions"], policy.act(obs, goal), tolerance, "recorded vs float32")
    assert len(seen_x) >= 2, "the episodes should cover several X positions"


def test_fixed_goal_actor_on_a_per_reset_env_is_refused(tmp_path, env):
    _write(tmp_path / "f.npz", goal_mode="fixed")
    with pytest.raises(ValueError, match="trained with goal=per_reset"):
        collect.collect_episodes(env, 3, range(1), _behaviour(tmp_path / "f.npz"))


@pytest.mark.slow  # builds a dataset
def test_build_from_a_per_reset_run_rolls_out_each_episodes_goal(tmp_path):
    from laeo_data import build as builder
    from laeo_data import recipes

    run = tmp_path / "run"
    for i, steps in enumerate((0, 300)):
        _write(run / "actors" / f"env{steps:09d}.npz", seed=i)
    raw = {
        "name": "policy_tiny_random_x",
        "version": 3,
        "kind": "collect",
        "env_id": TASK,
        "env_kwargs": {"x_positions": "train"},
        "episodes": 6,
        "seed": 4,
        "val_every": 3,
        "shard_episodes": 3,
        "behaviour": {"kind": "policy", "run": str(run), "window": [0, 300]},
        "success_examples": {"source": "expert", "pool": 2},
    }
    recipe = recipes.parse_recipe(raw)
    path = builder.build(recipe, root=tmp_path, progress=False, workers=1, check_band=False)
    data = laeo_data.load(path, quiet=True)
    model = collect.policy_model({}, recipe.behaviour)
    e = gym.make(TASK)
    goals = ExpertGoals(e)
    try:
        for split in (data.train, data.val):
            for i in range(split.num_episodes):
                ep = split.episode(i)
                goal = goals(int(split.reset_seeds[i]))
                params = split.policy_params[i]
                want = model.actor(params, goal)(ep["observations"][:-1])
                np.testing.assert_array_equal(ep["actions"], np.clip(want, -1, 1))
    finally:
        goals.close()
        e.close()


# ----------------------------------------------------------------------------- the trainer
def test_goal_mode_config_and_cli(tmp_path, capsys):
    from laeo_algo import cli as algo_cli
    from laeo_algo.online.cli import resolve_config

    assert PRESETS["small"].goal == PRESETS["paper"].goal == "fixed"
    assert resolve_config("small", ["goal=per_reset"]).goal == "per_reset"
    old = PRESETS["small"].to_dict()
    del old["goal"]  # a config written before the field existed
    assert OnlineConfig(**old).goal == "fixed"
    with pytest.raises(ValueError, match="goal must be one of"):
        PRESETS["small"].replace(goal="sometimes")
    # a checkpoint of the other goal mode is another run (the resume refuses it by this diff)
    from laeo_algo.online.trainer import _config_diff

    assert _config_diff(tiny_config(goal="fixed"), tiny_config().to_dict()) == ["goal"]
    assert _config_diff(PRESETS["small"].replace(goal="per_reset"), old) == ["goal"]
    assert _config_diff(PRESETS["small"], old) == []  # old fixed checkpoints still resume
    for argv, needle in (
        (["online", TASK, "--out", str(tmp_path / "r")], "--set goal=per_reset"),
        (["online", TASK, "--out", str(tmp_path / "r"), "--set", "goal=x"], "goal"),
    ):
        try:
            code = algo_cli.main(argv)
        except SystemExit as exc:
            code = exc.code
        err = capsys.readouterr().err
        lines = [line for line in err.strip().splitlines() if "error" in line.lower()]
        assert code == 2 and len(lines) == 1 and needle in lines[0], err
        assert "Traceback" not in err
    assert not (tmp_path / "r" / "checkpoint.msgpack").exists()


def tiny_config(env_steps: int = 900, goal: str = "per_reset") -> OnlineConfig:
    return PRESETS["small"].replace(
        env_steps=env_steps,
        num_envs=2,
        buffer_transitions=1500,
        min_buffer_transitions=0,
        eval_every=300,
        eval_episodes=2,
        grad_steps_per_env_step=0.5,
        goal=goal,
        agent={
            "batch_size": 2,
            "critic_hidden": (16, 16),
            "actor_hidden": (16, 16),
            "repr_dim": 8,
            "steps_per_call": 5,
        },
    )


@pytest.mark.slow
def test_tiny_per_reset_run_trains_saves_and_resumes_bit_for_bit(tmp_path):
    from test_online import assert_resumed_run_equals

    from laeo_algo.online.ship import ship_run
    from laeo_algo.online.trainer import train_online

    with pytest.raises(RunError, match="train with --set goal=per_reset"):
        train_online(TASK, out=tmp_path / "fixed", config=tiny_config(goal="fixed"))
    full = train_online(TASK, seed=0, out=tmp_path / "a", config=tiny_config(), progress=False)
    assert (full.env_steps, full.grad_steps) == (900, 300)  # 0.5 x (900 - 300) after warm-up
    curve = json.loads((tmp_path / "a" / "curve.json").read_text())
    assert curve["config"]["goal"] == "per_reset" and curve["goal_unsolved"] == 0
    assert [p["env_steps"] for p in curve["points"]] == [0, 300, 600, 900]
    for p in curve["points"]:
        policy = NpzPolicy.load(tmp_path / "a" / p["policy"])
        assert policy.per_reset and p["goal_unsolved"] == 0

    half = train_online(TASK, seed=0, out=tmp_path / "b", config=tiny_config(), env_steps=600,
                        progress=False)  # fmt: skip
    assert (half.env_steps, half.grad_steps) == (600, 150)
    resumed = train_online(TASK, seed=0, out=tmp_path / "b", config=tiny_config(), progress=False)
    assert (resumed.env_steps, resumed.grad_steps) == (900, 300)
    meta_a, meta_b = assert_resumed_run_equals(tmp_path / "a", tmp_path / "b", full, resumed)
    assert meta_a["buffer"] == meta_b["buffer"]
    bufs = [(tmp_path / r / meta_a["buffer"]).read_bytes() for r in "ab"]
    assert bufs[0] == bufs[1]  # the same episodes, on the same per-reset goals

    # shipping evaluates each per-reset actor again on its episodes' own goals
    doc = ship_run(tmp_path / "a", tmp_path / "ship", progress=False, picture=False)
    assert [p["episodes"] for p in doc["points"]] == [2] * 4
    for p in doc["points"]:
        assert NpzPolicy.load(tmp_path / "ship" / p["policy"]).per_reset
