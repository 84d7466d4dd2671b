"""Sawyer envs (``laeo_data.envs.sawyer``): contract, reproducibility, experts, bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env

import laeo_data  # noqa: F401  (registers the LAEO ids)
from laeo_data.envs import scripted_expert
from laeo_data.envs.sawyer import (
    MULTITASK_TASKS,
    X_SPLITS,
    DrawerExpert,
    DrawerTask,
    SawyerDrawerMultitaskEnv,
    SawyerDrawerRandomXEnv,
    SuccessOn,
    XChoices,
    XRange,
    parse_x_positions,
)

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


WINDOW = "LAEO/SawyerWindowOpen-v0"
CLOSE = "LAEO/SawyerDrawerClose-v0"
RANDOM_X = "LAEO/SawyerDrawerRandomX-v0"
MULTI = "LAEO/SawyerDrawerMultitask-v0"

#: (id, kwargs, observation dim) for every variant the tests cover.
VARIANTS: list[tuple[str, dict, int]] = [
    (WINDOW, {}, 4),
    (CLOSE, {}, 4),
    (RANDOM_X, {}, 5),
    (RANDOM_X, {"x_positions": [0.25, -0.35]}, 5),
    (RANDOM_X, {"x_positions": {"low": -0.5, "high": 0.5}}, 5),
    *[(MULTI, {"task": t}, 5) for t in MULTITASK_TASKS],
    (MULTI, {"task": "open", "x": -0.2}, 5),
]
VARIANT_IDS = [f"{i.split('/')[1]}-{kw}" for i, kw, _ in VARIANTS]


def _make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **kwargs)


# --------------------------------------------------------------------------------------------
# Gymnasium contract
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "kwargs", "dim"), VARIANTS, ids=VARIANT_IDS)
def test_check_env_and_spaces(env_id: str, kwargs: dict, dim: int) -> None:
    env = _make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (dim,)
    assert env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert env.unwrapped.state_dim == dim
    assert env.spec.max_episode_steps == 150
    env.close()


@pytest.mark.parametrize(("env_id", "kwargs", "dim"), VARIANTS, ids=VARIANT_IDS)
def test_passive_checker_episode_contract(env_id: str, kwargs: dict, dim: int) -> None:
    """Plain gym.make (passive checker on) with random actions: no warnings, same info keys,
    reward = success, never terminated, truncated exactly at 150 (metaworld never raises)."""
    env = _make(env_id, **kwargs)
    env.action_space.seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, info = env.reset(seed=0)
        keys = set(info)
        assert "is_success" in keys and isinstance(info["is_success"], bool)
        for t in range(150):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert set(info) == keys
            assert isinstance(info["is_success"], bool)
            assert reward == float(info["is_success"])
            assert terminated is False
            assert truncated is (t == 149)
            assert obs.dtype == np.float32 and env.observation_space.contains(obs)
            np.testing.assert_array_equal(obs, env.unwrapped.state())
    env.close()


@pytest.mark.parametrize(("env_id", "kwargs", "dim"), VARIANTS, ids=VARIANT_IDS)
def test_spec_round_trip_rebuilds_the_same_env(env_id: str, kwargs: dict, dim: int) -> None:
    env = _make(env_id, **kwargs)
    rebuilt = [gym.make(env.spec), gym.make(EnvSpec.from_json(env.spec.to_json()))]
    obs0, info0 = env.reset(seed=5)
    actions = np.random.default_rng(0).uniform(-1, 1, (10, 4)).astype(np.float32)
    ref = [env.step(a)[0] for a in actions]
    for other in rebuilt:
        assert type(other.unwrapped) is type(env.unwrapped)
        assert other.spec.kwargs == env.spec.kwargs
        obs, info = other.reset(seed=5)
        np.testing.assert_array_equal(obs, obs0)
        assert info == info0
        np.testing.assert_array_equal([other.step(a)[0] for a in actions], ref)
        other.close()
    env.close()


def test_spec_kwargs_survive_json() -> None:
    for kw in ({"x_positions": [0.25, -0.35]}, {"x_positions": {"low": -0.1, "high": 0.2}}):
        spec = EnvSpec.from_json(_make(RANDOM_X, **kw).spec.to_json())
        assert spec.kwargs == kw
        assert gym.make(spec).unwrapped.x_positions == kw["x_positions"]
    spec = EnvSpec.from_json(_make(MULTI, task="reach_far", x=-0.1).spec.to_json())
    env = gym.make(spec).unwrapped
    assert (env.task.name, env.reset(seed=0)[1]["x_position"]) == ("reach_far", -0.1)


# --------------------------------------------------------------------------------------------
# Reproducibility and simulator state
# --------------------------------------------------------------------------------------------


def _rollout(env: gym.Env, seed: int, actions: np.ndarray) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    return np.array([obs, *[env.step(a)[0] for a in actions]])


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [(WINDOW, {}), (CLOSE, {}), (RANDOM_X, {"x_positions": "all"}), (MULTI, {"task": "open"})],
)
def test_same_seed_same_actions_same_observations(env_id: str, kwargs: dict) -> None:
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 4)).astype(np.float32)
    a, b = _make(env_id, **kwargs), _make(env_id, **kwargs)
    first = _rollout(a, 7, actions)
    # Interleave other episodes (another drawer X, other random draws) before repeating.
    for s in (1, 2, 3):
        _rollout(b, s, actions[:5])
    np.testing.assert_array_equal(_rollout(b, 7, actions), first)
    np.testing.assert_array_equal(_rollout(a, 7, actions), first)
    starts = {tuple(_rollout(a, s, actions[:0])[0]) for s in range(5)}
    assert len(starts) > 1, "different seeds should give different starts"


def test_sim_state_restores_observation_and_continuation() -> None:
    env = _make(RANDOM_X, x_positions="all").unwrapped
    env.reset(seed=3)
    actions = np.random.default_rng(2).uniform(-1, 1, (30, 4)).astype(np.float32)
    for a in actions[:15]:
        env.step(a)
    qpos, qvel = env.sim_state()
    obs_then, x_then = env.state(), env.x_position
    later = [env.step(a)[0] for a in actions[15:]]

    other = _make(RANDOM_X, x_positions="all").unwrapped
    other.reset(options={"x": -0.5 if x_then > 0 else 0.5})  # a different drawer X
    other.set_sim_state(qpos, qvel, x_position=x_then)
    np.testing.assert_allclose(other.state(), obs_then, atol=1e-6)
    # The mocap is put on the restored hand, so the continuation tracks the original closely
    # (not bit-exactly: the original mocap target led the hand by the weld's lag).
    replay = [other.step(a)[0] for a in actions[15:]]
    np.testing.assert_allclose(replay, later, atol=0.02)
    # Without the mocap fix the old mocap (other side of the table) would drag the arm away.
    assert np.abs(np.array(replay)[:, 0] - np.array(later)[:, 0]).max() < 0.02

    with pytest.raises(ValueError, match="qpos of shape"):
        other.set_sim_state(qpos[:-1], qvel)


# --------------------------------------------------------------------------------------------
# Task set-up (the constants of docs/environments.md)
# --------------------------------------------------------------------------------------------


def test_window_reset_distribution() -> None:
    env = _make(WINDOW).unwrapped
    slides = []
    for s in range(30):
        obs, info = env.reset(seed=s)
        np.testing.assert_allclose(env.model.body("window").pos, [0.0, 0.8, 0.16])
        slide = env.data.joint("window_slide").qpos[0]
        slides.append(slide)
        # handleOpenStart sits 0.04 m left of the window body's x on the slide.
        assert obs[3] == pytest.approx(slide - 0.04, abs=1e-6)
        assert info["is_success"] == (abs(obs[3] - 0.2) < 0.05)
    assert 0.0 <= min(slides) and max(slides) <= 0.2 and np.ptp(slides) > 0.1


@pytest.mark.parametrize(
    ("env_id", "kwargs", "qpos_range"),
    [
        (CLOSE, {}, (-0.15, 0.0)),
        (RANDOM_X, {}, (-0.15, -0.1)),
        *[(MULTI, {"task": t.name}, t.qpos_range) for t in MULTITASK_TASKS.values()],
    ],
)
def test_drawer_reset_distribution(env_id: str, kwargs: dict, qpos_range: tuple) -> None:
    env = _make(env_id, **kwargs).unwrapped
    for s in range(10):
        obs, info = env.reset(seed=s)
        q = env.data.joint("goal_slidey").qpos[0]
        assert qpos_range[0] - 1e-12 <= q <= qpos_range[1] + 1e-12
        drawer = env.data.body("drawer_link").xpos + np.array([0.0, -0.16, 0.0])
        np.testing.assert_allclose(drawer[0], info["x_position"], atol=1e-9)
        # drawer y = 0.73 + qpos (closed at 0.73, so "close" needs it pressed past the stop)
        assert obs[-1] == pytest.approx(0.73 + q, abs=1e-5)
        assert obs[-1] == pytest.approx(drawer[1], abs=1e-6)
    if env_id == MULTI:
        assert info["x_position"] == 0.3 and info["x_split"] == "train"


def test_multitask_success_rules() -> None:
    env = _make(MULTI, task="half_closed").unwrapped
    env.reset(seed=0)
    qpos, qvel = env.sim_state()
    qpos[env._joint_adr] = -0.10  # drawer y 0.63: on the half_closed target
    env.set_sim_state(qpos, qvel)
    np.testing.assert_allclose(env.drawer_position, [0.3, 0.63, 0.09], atol=1e-6)
    assert env._info()["is_success"]
    qpos[env._joint_adr] = -0.125  # 0.025 away
    env.set_sim_state(qpos, qvel)
    assert not env._info()["is_success"]
    reach = _make(MULTI, task="reach_medium").unwrapped
    reach.reset(seed=0)
    np.testing.assert_allclose(reach.target_position, [0.1, 0.5, 0.3])
    assert reach._info()["distance"] == pytest.approx(
        np.linalg.norm(reach.tcp_position - [0.1, 0.5, 0.3])
    )


def test_random_x_pins_and_reports_split() -> None:
    env = _make(RANDOM_X, x_positions="all")
    for x, split in [(-0.3, "interpolation"), (0.5, "extrapolation"), (0.2, "train")]:
        obs, info = env.reset(seed=0, options={"x": x})
        assert (info["x_position"], info["x_split"]) == (x, split)
        assert obs[3] == pytest.approx(x, abs=1e-6)
        np.testing.assert_allclose(env.unwrapped.target_position, [x, 0.74, 0.09])
        obs, *_, info = env.step(np.zeros(4, np.float32))
        assert (info["x_position"], info["x_split"]) == (x, split)
    obs, info = env.reset(seed=0, options={"x": 0.123})
    assert info["x_split"] == "other"


@pytest.mark.parametrize("split", [*X_SPLITS, "all"])
def test_random_x_draws_only_its_split(split: str) -> None:
    env = _make(RANDOM_X, x_positions=split)
    expected = set(X_SPLITS[split]) if split != "all" else {x for v in X_SPLITS.values() for x in v}
    seen = {env.reset(seed=s)[1]["x_position"] for s in range(60)}
    assert seen == expected


def test_random_x_uniform_range() -> None:
    env = _make(RANDOM_X, x_positions={"low": -0.2, "high": 0.1})
    xs = [env.reset(seed=s)[1]["x_position"] for s in range(40)]
    assert -0.2 <= min(xs) and max(xs) <= 0.1 and np.ptp(xs) > 0.15


# --------------------------------------------------------------------------------------------
# Scripted experts
# --------------------------------------------------------------------------------------------

EXPERT_CASES = [
    (WINDOW, {}),
    (CLOSE, {}),
    *[(RANDOM_X, {"x_positions": s}) for s in X_SPLITS],
    *[(MULTI, {"task": t}) for t in MULTITASK_TASKS],
]


@pytest.mark.parametrize(("env_id", "kwargs"), EXPERT_CASES, ids=[str(c) for c in EXPERT_CASES])
def test_expert_success_rate(env_id: str, kwargs: dict) -> None:
    """>= 90% of 20 seeded episodes reach success (any step counts, so stop at success)."""
    env = _make(env_id, **kwargs)
    expert = scripted_expert(env)
    successes = 0
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        expert.reset()
        done = info["is_success"]
        while not done:
            action = expert(obs, info)
            assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)
            obs, _, _, truncated, info = env.step(action)
            done = info["is_success"] or truncated
        successes += info["is_success"]
    assert successes >= 18, f"{env_id} {kwargs}: {successes}/20"


def test_metaworld_close_policy_reaches_tight_threshold() -> None:
    """docs/environments.md: the 0.01 DrawerClose threshold is reached by pressing slightly past the stop."""
    env = _make(CLOSE)
    expert = scripted_expert(env)
    obs, info = env.reset(seed=0)
    expert.reset()
    for _ in range(150):
        obs, _, _, _, info = env.step(expert(obs, info))
    q = env.unwrapped.data.joint("goal_slidey").qpos[0]
    assert 0.0 < q < 0.01  # past nominal closed (range [-0.16, 0])
    assert info["distance"] < 0.01 and info["is_success"]


@pytest.mark.parametrize("task", ["half_closed", "open"])
def test_expert_holds_intermediate_targets(task: str) -> None:
    """The push/pull expert stops the drawer on the target instead of sweeping through it."""
    env = _make(MULTI, task=task)
    expert = scripted_expert(env)
    obs, info = env.reset(seed=1)
    expert.reset()
    for _ in range(150):
        obs, _, _, _, info = env.step(expert(obs, info))
    assert info["is_success"]


# --------------------------------------------------------------------------------------------
# Typed task fields
# --------------------------------------------------------------------------------------------


def test_x_positions_parse_to_typed_distributions() -> None:
    assert parse_x_positions("train") == XChoices(X_SPLITS["train"])
    assert parse_x_positions([0.25, -0.35]) == XChoices((0.25, -0.35))
    assert parse_x_positions({"low": -0.2, "high": 0.1}) == XRange(-0.2, 0.1)
    rng = np.random.default_rng(0)
    assert all(-0.2 <= XRange(-0.2, 0.1).sample(rng) <= 0.1 for _ in range(50))
    assert {XChoices((0.25, -0.35)).sample(rng) for _ in range(50)} == {0.25, -0.35}


def test_task_fields_pick_the_expert_and_the_measured_point() -> None:
    experts = {name: t.expert for name, t in MULTITASK_TASKS.items()}
    assert experts["open"] is DrawerExpert.PULL
    assert {experts["close"], experts["half_closed"]} == {DrawerExpert.PUSH}
    reach = [n for n, t in MULTITASK_TASKS.items() if t.success_on is SuccessOn.TCP]
    assert reach == ["reach_near", "reach_medium", "reach_far"]
    assert all(MULTITASK_TASKS[n].expert is DrawerExpert.REACH for n in reach)
    assert gym.make(CLOSE).unwrapped.task.expert is DrawerExpert.METAWORLD_CLOSE


def test_a_task_whose_expert_cannot_reach_its_target_is_refused() -> None:
    with pytest.raises(ValueError, match=r"SuccessOn.TCP tasks need DrawerExpert.REACH"):
        DrawerTask("bad", (0.0, 0.0), SuccessOn.TCP, (0.0, 0.5, 0.3), 0.05, DrawerExpert.PUSH)
    with pytest.raises(ValueError, match="drawer expert"):
        DrawerTask("bad", (0.0, 0.0), SuccessOn.DRAWER, (0.0, 0.6, 0.09), 0.02, DrawerExpert.REACH)


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------


def test_unknown_task_lists_choices() -> None:
    with pytest.raises(ValueError, match=r"unknown task 'push'.*half_closed"):
        SawyerDrawerMultitaskEnv(task="push")


@pytest.mark.parametrize(
    ("x_positions", "match"),
    [
        ("test", "unknown x_positions 'test'.*interpolation"),
        ([], "x_positions is empty"),
        (["a", 0.1], r"x_positions\[0\] must be a finite number"),
        ([0.1, float("nan")], r"x_positions\[1\] must be a finite number"),
        ([True], "must be a finite number"),
        ([0.9], "out of reach"),
        ({"low": 0.2}, "exactly 'low' and 'high'"),
        ({"low": 0.3, "high": 0.1}, "low > high"),
        (0.3, "not understood"),
    ],
)
def test_bad_x_positions(x_positions: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SawyerDrawerRandomXEnv(x_positions=x_positions)  # type: ignore[arg-type]


@pytest.mark.parametrize("env_id", [WINDOW, CLOSE, RANDOM_X, MULTI])
def test_bad_actions(env_id: str) -> None:
    env = _make(env_id).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(4,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))


def test_bad_reset_options_and_x() -> None:
    with pytest.raises(ValueError, match=r"unknown reset option.*\['x'\]"):
        _make(RANDOM_X).reset(options={"y": 0.1})
    with pytest.raises(ValueError, match="unknown reset option"):
        _make(CLOSE).reset(options={"x": 0.1})
    with pytest.raises(ValueError, match="accepts none"):
        _make(WINDOW).reset(options={"slide": 0.1})
    with pytest.raises(ValueError, match="out of reach"):
        _make(RANDOM_X).reset(options={"x": 2.0})
    with pytest.raises(ValueError, match="finite number"):
        _make(MULTI).reset(options={"x": "left"})
    with pytest.raises(ValueError, match="out of reach"):
        SawyerDrawerMultitaskEnv(x=-0.7)
    with pytest.raises(ValueError, match="render_mode"):
        SawyerDrawerMultitaskEnv(render_mode="human")
