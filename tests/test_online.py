"""The online GCRL trainer (laeo_algo.online): its episode buffer under the offline hindsight
sampler, its config, the GCRL ``random_goals`` actor loss, the numpy npz policy against the JAX
actor, a tiny end-to-end run that resumes bit for bit, and the CLI's bad inputs."""

from __future__ import annotations

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numerics import F16_UNIT_ROUNDOFF, assert_within, npz_actor_tolerance

from laeo_algo import cli as algo_cli
from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.gcrl import GCRLAgent, GCRLConfig
from laeo_algo.checkpoint import read_checkpoint
from laeo_algo.errors import RunError
from laeo_algo.normalization import ObsNormalizer
from laeo_algo.online.buffer import EpisodeBuffer
from laeo_algo.online.cli import PRESET_NAMES
from laeo_algo.online.config import PRESETS, OnlineConfig, get_online_config
from laeo_algo.online.trainer import actor_layers
from laeo_algo.sampling import Batch, sample_batch
from laeo_data.policy_npz import NpzPolicy, PolicyFileError, save_policy

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


D, A, H = 3, 2, 6  # state dim, action dim, horizon of the toy buffers


def episode(ep_id: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations that name their episode (dim 0) and step (dim 1); actions name both too."""
    t = np.arange(length + 1, dtype=np.float32)
    obs = np.stack([np.full_like(t, ep_id + 1), t, np.zeros_like(t)], axis=1)
    acts = np.stack([np.full(length, ep_id + 1.0), np.arange(length, dtype=np.float32)], 1)
    return obs, acts.astype(np.float32)


def toy_buffer(capacity: int = 8) -> EpisodeBuffer:
    return EpisodeBuffer(capacity, H, D, A, np.ones((1, D), np.float32))


# ----------------------------------------------------------------------------- buffer
def test_buffer_fills_then_overwrites_the_oldest_episode():
    buf = toy_buffer(capacity=4)
    buf.device_data()  # uploaded empty: later episodes go in through the in-place update
    for i in range(6):
        buf.add(*episode(i, length=H if i % 2 else H - 2))
    assert buf.num_episodes == 4 and buf.added == 6
    # episodes 4 and 5 wrapped around into slots 0 and 1; 2 and 3 are still in slots 2 and 3
    assert [int(buf.episode(s)[0][0, 0]) - 1 for s in range(4)] == [4, 5, 2, 3]
    assert list(buf.lengths) == [H - 2, H, H - 2, H]
    # the overwritten slot holds no leftovers of the longer episode it replaced
    obs, acts = buf.episode(0)
    assert obs.shape == (H - 1, D) and acts.shape == (H - 2, A)
    assert np.all(buf.obs[H - 1 : H + 1] == 0)
    # the device copy updated in place equals a fresh upload of the host copy
    dev = buf.device_data()
    buf.set_transform(None)
    fresh = buf.device_data()
    for name in ("obs", "actions", "lengths", "obs_starts", "act_starts", "examples"):
        np.testing.assert_array_equal(np.asarray(getattr(dev, name)), getattr(fresh, name))


def test_buffer_rejects_bad_episodes_and_round_trips_its_bytes():
    buf = toy_buffer()
    with pytest.raises(ValueError, match=r"1\.\.6 actions"):
        buf.add(*episode(0, length=H + 1))
    obs, acts = episode(0, 3)
    with pytest.raises(ValueError, match="one more observation"):
        buf.add(obs[:-1], acts)
    for i in range(3):
        buf.add(*episode(i, 3 + i))
    other = toy_buffer()
    other.load_bytes(buf.to_bytes())
    assert other.added == 3
    np.testing.assert_array_equal(other.obs, buf.obs)
    np.testing.assert_array_equal(other.lengths, buf.lengths)
    with pytest.raises(ValueError, match="capacity"):
        toy_buffer(capacity=5).load_bytes(buf.to_bytes())


def _filled(capacity: int, added: int) -> EpisodeBuffer:
    buf = toy_buffer(capacity)
    for i in range(added):
        buf.add(*episode(i, length=1 + i % H))
    return buf


@pytest.mark.parametrize("distinct, batch", [(True, 4), (False, 64)])
@pytest.mark.parametrize(
    "capacity, added, held",
    [
        (12, 9, [0, 1, 2, 3, 4, 5, 6, 7, 8]),  # slots 9..11 empty: length 0
        (8, 10, [8, 9, 2, 3, 4, 5, 6, 7]),  # wrapped: episodes 0 and 1 overwritten
    ],
)
def test_hindsight_batches_come_only_from_stored_episodes(distinct, batch, capacity, added, held):
    buf = _filled(capacity, added)
    data = buf.device_data()
    lengths = buf.lengths
    fn = jax.jit(lambda k: sample_batch(k, data, batch, 0.9, distinct))
    seen = set()
    for seed in range(40):
        b: Batch = fn(jax.random.PRNGKey(seed))
        obs, fut, ep = np.asarray(b.obs), np.asarray(b.future), np.asarray(b.episode)
        assert np.all(ep < len(held)) and np.all(lengths[ep] > 0), "an empty slot was sampled"
        ids = obs[:, 0].astype(int) - 1
        np.testing.assert_array_equal(ids, np.asarray(held)[ep])  # only episodes stored now
        np.testing.assert_array_equal(fut[:, 0], obs[:, 0])  # the future of the same episode
        t, tf = obs[:, 1], fut[:, 1]
        assert np.all(tf > t) and np.all(tf <= lengths[ep])  # and inside it
        np.testing.assert_array_equal(np.asarray(b.actions), np.stack([obs[:, 0], t], 1))
        if distinct:
            assert len(set(ep.tolist())) == batch
        seen.update(ids.tolist())
    assert seen == set(held)


def test_warmup_holds_a_batch_of_distinct_episodes():
    cfg = PRESETS["small"]
    assert cfg.warmup_episodes(50) >= cfg.agent.batch_size
    assert cfg.capacity(50) >= cfg.warmup_episodes(50)
    loose = cfg.replace(agent={"distinct_episodes": False}, min_buffer_transitions=100)
    assert loose.warmup_episodes(50) == 2


# ----------------------------------------------------------------------------- config
def test_presets_and_config_validation():
    assert set(PRESETS) == set(PRESET_NAMES)
    paper = PRESETS["paper"]
    assert paper.agent.random_goals == 0.5 and paper.agent.batch_size == 256
    assert paper.agent.target_entropy == 0.0 and paper.agent.min_std == 1e-6
    assert PRESETS["small"].agent.target_entropy is None
    assert paper.agent.repr_dim == 64 and paper.agent.critic_hidden == (256, 256)
    assert paper.num_envs == 4 and paper.agent.discount == 0.99
    small = get_online_config("small")
    assert OnlineConfig(**json.loads(json.dumps(small.to_dict()))) == small
    for bad in (
        {"env_steps": 0},
        {"grad_steps_per_env_step": 0.0},
        {"grad_steps_per_env_step": float("nan")},
        {"eval_episodes": 0},
        {"weights_dtype": "int8"},
        {"agent": {"compute_dtype": "bfloat16"}},
    ):
        with pytest.raises(ValueError):
            small.replace(**bad)
    with pytest.raises(ValueError, match="unknown online preset"):
        get_online_config("huge")
    with pytest.raises(ValueError, match="random_goals"):
        GCRLConfig(random_goals=0.3)


def test_random_goals_half_averages_hindsight_and_rolled_goal_losses():
    cfg = GCRLConfig(critic_hidden=(8,), actor_hidden=(8,), repr_dim=4, batch_size=6, bc_coef=1.0)
    spec = DataSpec((D,), A, False, 1)
    rng = np.random.default_rng(0)
    batch = Batch(
        obs=jnp.asarray(rng.normal(size=(6, D)), jnp.float32),
        actions=jnp.asarray(rng.uniform(-0.9, 0.9, size=(6, A)), jnp.float32),
        future=jnp.asarray(rng.normal(size=(6, D)), jnp.float32),
        episode=jnp.arange(6),
        offset=jnp.ones(6, jnp.int32),
    )
    losses = {}
    for rg in (0.0, 0.5, 1.0):
        agent = GCRLAgent(cfg.replace(random_goals=rg), spec)
        state = agent.init(jax.random.PRNGKey(1))
        p = state.params
        losses[rg] = float(
            agent.actor_loss(p["actor"], p["critic"], batch, None, jax.random.PRNGKey(2))[0]
        )
    # bc_coef = 1: the loss is the NLL of the data actions, so 0.5 is the mean of 0.0 and 1.0
    assert losses[0.0] != pytest.approx(losses[1.0])
    assert losses[0.5] == pytest.approx((losses[0.0] + losses[1.0]) / 2, rel=1e-5)


# ----------------------------------------------------------------------------- entropy
def test_tanh_gaussian_sample_log_density_matches_tanh_gaussian_log_prob():
    from laeo_algo.networks import TanhGaussian
    from laeo_algo.online.agent import tanh_gaussian_sample

    rng = np.random.default_rng(5)
    mean = jnp.asarray(rng.normal(size=(256, 3)) * 0.5, jnp.float32)
    std = jnp.asarray(rng.uniform(0.1, 0.6, size=(256, 3)), jnp.float32)
    a, logp = tanh_gaussian_sample(mean, std, jax.random.PRNGKey(0))
    inside = np.all(np.abs(np.asarray(a)) < 0.99, axis=-1)
    assert inside.mean() > 0.9
    want = TanhGaussian(mean, std).log_prob(a, clip=0.999)
    np.testing.assert_allclose(np.asarray(logp)[inside], np.asarray(want)[inside], atol=2e-3)


def _entropy_agent(target):
    from laeo_algo.online.agent import OnlineAgentConfig, OnlineGCRLAgent

    cfg = OnlineAgentConfig(
        critic_hidden=(8,),
        actor_hidden=(8,),
        repr_dim=4,
        batch_size=4,
        bc_coef=0.0,
        compute_dtype="float32",
        random_goals=0.5,
        target_entropy=target,
    )
    return OnlineGCRLAgent(cfg, DataSpec((D,), A, False, 1))


def test_no_target_entropy_is_the_gcrl_agent():
    agent = _entropy_agent(None)
    online_only = ("target_entropy", "goal_dims")  # OnlineAgentConfig's own fields
    gcrl = GCRLAgent(GCRLConfig(**{k: v for k, v in agent.config.__dict__.items()
                                   if k not in online_only}), agent.spec)  # fmt: skip
    s1, s2 = agent.init(jax.random.PRNGKey(0)), gcrl.init(jax.random.PRNGKey(0))
    assert jax.tree_util.tree_structure(s1) == jax.tree_util.tree_structure(s2)
    buf = _filled(8, 8)
    data = buf.device_data()
    for x, y in zip(
        jax.tree_util.tree_leaves(agent.update(s1, data)[0]),
        jax.tree_util.tree_leaves(gcrl.update(s2, data)[0]),
        strict=True,
    ):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("target, rises", [(50.0, True), (-50.0, False)])
def test_adaptive_entropy_moves_alpha_toward_the_target(target, rises):
    agent = _entropy_agent(target)
    state = agent.init(jax.random.PRNGKey(0))
    assert float(state.params["actor"]["entropy"]["log_alpha"]) == 0.0
    data = _filled(8, 8).device_data()
    for _ in range(3):
        state, metrics = agent.update(state, data)
    log_alpha = float(state.params["actor"]["entropy"]["log_alpha"])
    assert (log_alpha > 0) == rises and log_alpha != 0.0
    assert {"alpha", "entropy", "alpha_loss"} <= set(metrics)
    assert np.isfinite(float(metrics["actor_loss"]))


# ----------------------------------------------------------------------------- npz policy
def _saved_policy(tmp_path, dtype="float32", preset="small"):
    from laeo_algo.online.agent import OnlineGCRLAgent

    cfg = PRESETS[preset].agent.replace(critic_hidden=(8,), actor_hidden=(32, 16), repr_dim=4)
    d, a = 7, 4
    agent = OnlineGCRLAgent(cfg, DataSpec((d,), a, False, 1))
    state = agent.init(jax.random.PRNGKey(3))
    rng = np.random.default_rng(4)
    norm = ObsNormalizer(
        rng.normal(size=d).astype(np.float32), rng.uniform(0.05, 2.0, d).astype(np.float32)
    )
    goal = rng.normal(size=d).astype(np.float32)
    params = {**state.params, "goals": jnp.asarray(norm(goal[None]))}
    kernels, biases = actor_layers(params["actor"])
    path = save_policy(
        tmp_path / "p.npz",
        kernels,
        biases,
        obs_mean=norm.mean,
        obs_std=norm.std,
        goal=goal,
        meta={"task": "toy"},
        dtype=dtype,
    )
    return agent, params, norm, path, rng


@pytest.mark.parametrize("preset", ["small", "paper"])  # paper: with the entropy variable
def test_numpy_policy_matches_the_jax_actor(tmp_path, preset):
    agent, params, norm, path, rng = _saved_policy(tmp_path, preset=preset)
    policy = NpzPolicy.load(path)
    assert (policy.obs_dim, policy.action_dim) == (7, 4) and policy.meta["task"] == "toy"
    obs = (rng.normal(size=(64, 7)) * 3).astype(np.float32)
    want = np.asarray(agent.act(params, jnp.asarray(norm(obs))))
    got = policy.act(obs)
    assert got.dtype == np.float32 and got.shape == (64, 4)
    tolerance = npz_actor_tolerance(policy, obs)  # float32 rounding, any summation order
    assert_within(got, want, tolerance, "numpy vs JAX actor")
    assert_within(policy(obs[0]), want[0], tolerance[0], "one state")


def test_float16_policy_file_and_bad_files(tmp_path):
    agent, params, norm, path, rng = _saved_policy(tmp_path, dtype="float16")
    with np.load(path) as z:
        assert z["out_kernel"].dtype == np.float16 and z["obs_mean"].dtype == np.float32
    obs = rng.normal(size=(8, 7)).astype(np.float32)
    want = np.asarray(agent.act(params, jnp.asarray(norm(obs))))
    policy = NpzPolicy.load(path)  # its weights rounded to float16, the JAX actor's not
    tolerance = npz_actor_tolerance(policy, obs, weight_error=F16_UNIT_ROUNDOFF)
    assert_within(policy.act(obs), want, tolerance, "float16 file vs float32 JAX actor")
    with pytest.raises(PolicyFileError, match="no such policy file"):
        NpzPolicy.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="not an npz policy file"):
        NpzPolicy.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(PolicyFileError, match="no policy metadata"):
        NpzPolicy.load(tmp_path / "other.npz")


def test_numpy_policy_imports_no_jax():
    code = (
        "import sys; import laeo_data.policy_npz\n"
        "heavy = [m for m in sys.modules if m.split('.')[0] in ('jax', 'flax', 'laeo_algo')]\n"
        "print(heavy)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


# ----------------------------------------------------------------------------- the goal
@pytest.mark.parametrize("task, achieved", [("LAEO/FetchReach-v0", 0), ("LAEO/FetchPush-v0", 3)])
def test_goal_state_is_a_solved_full_state(task, achieved):
    from laeo_algo.evaluate import make_env
    from laeo_algo.online.trainer import goal_state

    env = make_env(task)
    try:
        goal = goal_state(env, seed=0)
        assert goal.shape == env.observation_space.shape and goal.dtype == np.float32
        # the gripper (Reach) or the block (Push) is within the success radius of the goal
        assert np.linalg.norm(goal[achieved : achieved + 3] - env.unwrapped.goal) < 0.05
        np.testing.assert_array_equal(goal_state(env, seed=0), goal)  # deterministic
    finally:
        env.close()


# ----------------------------------------------------------------------------- end to end
def tiny_config(env_steps: int = 400) -> OnlineConfig:
    return PRESETS["small"].replace(
        env_steps=env_steps,
        num_envs=2,
        buffer_transitions=300,
        min_buffer_transitions=0,
        eval_every=200,
        eval_episodes=2,
        grad_steps_per_env_step=0.5,
        agent={
            "batch_size": 2,
            "critic_hidden": (16, 16),
            "actor_hidden": (16, 16),
            "repr_dim": 8,
            "steps_per_call": 5,
            "normalize_obs": True,
        },
    )


def assert_resumed_run_equals(a, b, full, resumed) -> tuple[dict, dict]:
    """Run folder ``b`` (stopped and resumed) ended bit for bit as ``a`` (uninterrupted): the
    same RNG, standardisation, train state and curve (wall times aside); returns both
    checkpoints' metadata."""
    (meta_a, state_a), (meta_b, state_b) = (read_checkpoint(r) for r in (a, b))
    assert meta_a["rng"] == meta_b["rng"] and meta_a["obs_norm"] == meta_b["obs_norm"]
    for x, y in zip(
        jax.tree_util.tree_leaves(state_a), jax.tree_util.tree_leaves(state_b), strict=True
    ):
        np.testing.assert_array_equal(x, y)
    strip = [{k: v for k, v in p.items() if k != "wall_s"} for p in full.curve]
    assert strip == [{k: v for k, v in p.items() if k != "wall_s"} for p in resumed.curve]
    return meta_a, meta_b


@pytest.mark.slow
def test_tiny_online_run_writes_curve_and_actors_and_resumes_bit_for_bit(tmp_path):
    from laeo_algo.online.trainer import train_online

    task = "LAEO/FetchReach-v0"
    full = train_online(task, seed=0, out=tmp_path / "a", config=tiny_config(), progress=False)
    assert full.env_steps == 400 and full.grad_steps == 150  # 0.5 x (400 - 100) after warm-up
    curve = json.loads((tmp_path / "a" / "curve.json").read_text())
    assert [p["env_steps"] for p in curve["points"]] == [0, 200, 400]
    for p in curve["points"]:
        policy = NpzPolicy.load(tmp_path / "a" / p["policy"])
        assert policy.meta["env_steps"] == p["env_steps"]
        assert policy.meta["success_rate"] == p["success_rate"]
        np.testing.assert_array_equal(policy.goal, np.asarray(curve["goal"], np.float32))
    # standardised with the warm-up's statistics from the first training round on
    assert np.all(NpzPolicy.load(tmp_path / "a/actors/env000000000.npz").obs_std == 1)
    assert not np.all(NpzPolicy.load(tmp_path / "a/actors/env000000400.npz").obs_std == 1)
    assert len(list((tmp_path / "a").glob("buffer-*.npz"))) == 1

    half = train_online(task, seed=0, out=tmp_path / "b", config=tiny_config(), env_steps=200,
                        progress=False)  # fmt: skip
    assert (half.env_steps, half.grad_steps) == (200, 50)
    resumed = train_online(task, seed=0, out=tmp_path / "b", config=tiny_config(), progress=False)
    assert (resumed.env_steps, resumed.grad_steps) == (400, 150)
    assert_resumed_run_equals(tmp_path / "a", tmp_path / "b", full, resumed)
    a_npz, b_npz = (NpzPolicy.load(tmp_path / r / "actors/env000000400.npz") for r in "ab")
    for x, y in zip(a_npz.kernels, b_npz.kernels, strict=True):
        np.testing.assert_array_equal(x, y)

    with pytest.raises(RunError, match="different seed"):
        train_online(task, seed=1, out=tmp_path / "a", config=tiny_config(), progress=False)
    with pytest.raises(RunError, match="already holds a checkpoint"):
        train_online(task, seed=0, out=tmp_path / "a", config=tiny_config(), resume=False,
                     progress=False)  # fmt: skip

    # Shipping: float16 actors, each evaluated again; the trainer's curve kept beside it.
    from laeo_algo.online.ship import ship_run
    from laeo_data.fileio import sha256_file

    doc = ship_run(tmp_path / "a", tmp_path / "ship" / "reach" / "tiny", progress=False)
    shipped = tmp_path / "ship" / "reach" / "tiny"
    assert sorted(f.name for f in shipped.iterdir()) == ["actors", "curve.json", "curve.png"]
    assert [p["env_steps"] for p in doc["points"]] == [0, 200, 400]
    assert doc["trainer_points"] == curve["points"] and doc["commands"] == curve["commands"]
    for p in doc["points"]:
        with np.load(shipped / p["policy"]) as z:
            assert z["out_kernel"].dtype == np.float16
        assert sha256_file(shipped / p["policy"]) == p["sha256"]
        assert p["episodes"] == tiny_config().eval_episodes
    assert json.loads((shipped / "curve.json").read_text())["weights_dtype"] == "float16"
    ship_run(tmp_path / "a", shipped, progress=False, picture=False)  # replaced, not nested
    assert sorted(f.name for f in shipped.iterdir()) == ["actors", "curve.json"]
    part = ship_run(tmp_path / "a", tmp_path / "part", progress=False, picture=False, until=200)
    assert [p["env_steps"] for p in part["points"]] == [0, 200]
    assert part["run_env_steps"] == 400 and len(part["trainer_points"]) == 3
    late = ship_run(tmp_path / "a", tmp_path / "late", progress=False, picture=False, since=200)
    assert [p["env_steps"] for p in late["points"]] == [200, 400]
    assert late["env_steps"] == 400 and len(late["trainer_points"]) == 3
    # Adding a rerun's actors to a shipped run: the union, byte-identical where both hold one.
    grow = tmp_path / "grow"
    ship_run(tmp_path / "a", grow, progress=False, picture=False, until=200)
    grown = ship_run(tmp_path / "a", grow, progress=False, picture=False, since=200, add=True)
    assert [p["env_steps"] for p in grown["points"]] == [0, 200, 400]
    assert [p["sha256"] for p in grown["points"]] == [p["sha256"] for p in doc["points"]]
    assert all(sha256_file(grow / p["policy"]) == p["sha256"] for p in grown["points"])
    assert grown["added"][0]["env_steps"] == [200, 400] and grown["env_steps"] == 400
    with pytest.raises(ValueError, match="no shipped run to add to"):
        ship_run(tmp_path / "a", tmp_path / "fresh", progress=False, add=True)
    tampered = json.loads((grow / "curve.json").read_text())
    tampered["points"][1]["sha256"] = "0" * 64
    (grow / "curve.json").write_text(json.dumps(tampered))
    with pytest.raises(ValueError, match="differs from the one shipped"):
        ship_run(tmp_path / "a", grow, progress=False, picture=False, since=200, add=True)
    tampered["seed"] = 5
    (grow / "curve.json").write_text(json.dumps(tampered))
    with pytest.raises(ValueError, match="shipped from another run"):
        ship_run(tmp_path / "a", grow, progress=False, picture=False, add=True)
    with pytest.raises(ValueError, match="no evaluation point from 300 up to 350 env steps"):
        ship_run(tmp_path / "a", tmp_path / "none", progress=False, since=300, until=350)
    with pytest.raises(ValueError, match="not an online run folder"):
        ship_run(tmp_path / "nothing", tmp_path / "x", progress=False)


# ----------------------------------------------------------------------------- CLI
def _run_cli(argv, capsys) -> tuple[int, str]:
    try:
        code = algo_cli.main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    _, err = capsys.readouterr()
    return int(code or 0), err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["online", "LAEO/Nope-v0", "--out", "{out}"], "not a registered gymnasium env"),
        (["online", "LAEO/FetchPushImage-v0", "--out", "{out}"], "needs a state task"),
        (["online", "LAEO/FetchReach-v0", "--out", "{out}", "--preset", "big"], "--preset"),
        (["online", "LAEO/FetchReach-v0", "--out", "{out}", "--env-steps", "0"], "--env-steps"),
        (["online", "LAEO/FetchReach-v0", "--out", "{file}"], "is a file"),
        (["online", "LAEO/FetchReach-v0"], "--out"),
        (["online", "LAEO/FetchReach-v0", "--out", "{out}", "--set", "nope=1"], "no such field"),
        (["online", "LAEO/FetchReach-v0", "--out", "{out}", "--set", "actor_lr=x"], "float"),
        (["online", "LAEO/FetchReach-v0", "--out", "{out}", "--set", "num_envs=0"], "num_envs"),
    ],
)
def test_cli_bad_inputs_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    (tmp_path / "f").write_text("x")
    argv = [a.format(out=tmp_path / "run", file=tmp_path / "f") for a in argv]
    code, err = _run_cli(argv, capsys)
    assert code == 2
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if "error" in line.lower()]
    assert len(lines) == 1 and needle in lines[0], err
    assert not (tmp_path / "run" / "checkpoint.msgpack").exists()


@pytest.mark.slow
def test_cli_runs_a_short_online_run(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["online", "LAEO/FetchReach-v0", "--seed", "3", "--out", str(out)]
    code, _ = _run_cli([*argv, "--env-steps", "100", "--no-progress"], capsys)
    assert code == 0
    curve = json.loads((out / "curve.json").read_text())
    assert curve["commands"] == [
        f"laeo online LAEO/FetchReach-v0 --seed 3 --out {out} --preset small --env-steps 100"
    ]
    # one round of the small preset's 4 actors is 200 env steps; evaluations at 0 and the end
    assert [p["env_steps"] for p in curve["points"]] == [0, 200]
    assert sorted(p.name for p in (out / "actors").iterdir()) == [
        "env000000000.npz",
        "env000000200.npz",
    ]


def test_cli_set_reaches_the_online_config_and_its_agent():
    from laeo_algo.online.cli import resolve_config

    items = ["actor_lr=1e-5", "agent.critic_lr=1e-4", "min_std=0.1", "eval_every=1000"]
    cfg = resolve_config("paper", [*items, "target_entropy=none"], env_steps=5000)
    assert (cfg.env_steps, cfg.eval_every) == (5000, 1000)
    assert (cfg.agent.actor_lr, cfg.agent.critic_lr, cfg.agent.min_std) == (1e-5, 1e-4, 0.1)
    assert cfg.agent.target_entropy is None
    assert cfg.agent.batch_size == PRESETS["paper"].agent.batch_size  # the rest: the preset's


def test_online_help_imports_no_jax():
    code = (
        "import runpy, sys\n"
        "sys.argv = ['laeo', 'online', '--help']\n"
        "try:\n"
        "    runpy.run_module('laeo_algo.cli', run_name='__main__')\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'flax', 'optax')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "usage: laeo online" in done.stdout and done.stdout.strip().endswith("[]")


# ----------------------------------------------------------------------------- shipped runs
def _shipped_actors() -> list:
    from laeo_data.policy_behaviour import agents_dir, run_checkpoints

    return [
        path
        for run in sorted(p.parent for p in agents_dir().glob("*/*/curve.json"))
        for path in run_checkpoints(run).values()
    ]


_AGENTS: dict = {}  # one agent (and its compiled act) per actor shape


def _jax_params_from_npz(policy: NpzPolicy):
    """The online agent with the npz file's actor weights and goal (the trainer's layout)."""
    from laeo_algo.online.agent import OnlineGCRLAgent

    widths = tuple(int(k.shape[1]) for k in policy.kernels[:-1])
    shape = (widths, policy.obs_dim, policy.action_dim)
    if shape not in _AGENTS:
        cfg = PRESETS["small"].agent.replace(actor_hidden=widths, critic_hidden=(8,), repr_dim=4)
        agent = OnlineGCRLAgent(cfg, DataSpec((policy.obs_dim,), policy.action_dim, False, 1))
        _AGENTS[shape] = (agent, agent.init(jax.random.PRNGKey(0)).params)
    agent, params = _AGENTS[shape]
    actor = jax.device_get(params["actor"])
    mlp = actor["params"]["MLP_0"]
    names = sorted(mlp, key=lambda k: int(k.split("_")[1]))
    for name, k, b in zip(names, policy.kernels[:-1], policy.biases[:-1], strict=True):
        mlp[name] = {"kernel": jnp.asarray(k), "bias": jnp.asarray(b)}
    actor["params"]["Dense_0"] = {
        "kernel": jnp.asarray(policy.kernels[-1]),
        "bias": jnp.asarray(policy.biases[-1]),
    }
    norm = ObsNormalizer(policy.obs_mean, policy.obs_std)
    return agent, {**params, "actor": actor, "goals": jnp.asarray(norm(policy.goal[None]))}, norm


@pytest.mark.slow  # one JAX actor per shipped file
def test_every_shipped_actor_matches_the_jax_actor():
    """datasets/agents: the numpy forward of every shipped actor equals the JAX actor's mode
    action to 1e-5 on random inputs (the weights as stored, float16 ones cast to float32)."""
    actors = _shipped_actors()
    if not actors:  # the test of the checker itself runs on a made-up actor (above)
        pytest.skip("no shipped agent runs under datasets/agents yet")
    rng = np.random.default_rng(0)
    for path in actors:
        policy = NpzPolicy.load(path)
        agent, params, norm = _jax_params_from_npz(policy)
        obs = policy.obs_mean + policy.obs_std * rng.normal(size=(64, policy.obs_dim)) * 2
        obs = obs.astype(np.float32)
        want = np.asarray(agent.act(params, jnp.asarray(norm(obs))))
        # a per-reset actor acts on the goal it is given: here its file's reference goal
        got = policy.act(obs, goal=policy.goal) if policy.per_reset else policy.act(obs)
        assert_within(got, want, npz_actor_tolerance(policy, obs, policy.goal), str(path))
