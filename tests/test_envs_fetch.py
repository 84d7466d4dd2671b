"""Fetch environments, their cameras and scripted experts (docs/environments.md)."""

from __future__ import annotations

import warnings

import laeo_data  # first: picks the headless GL backend before mujoco loads

# isort: split
import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env
from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv

from laeo_data._gl import RenderingUnavailableError
from laeo_data.envs import rendering
from laeo_data.envs.fetch import TASKS, FetchPushEnv, FetchReachEnv
from laeo_data.envs.rendering import HIDDEN_GROUP, OffscreenRenderer

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


FETCH_IDS = [i for i in laeo_data.ENV_IDS if i.startswith("LAEO/Fetch")]
IMAGE_IDS = [i for i in FETCH_IDS if "Image" in i or "Occluded" in i]
GEOM, SITE = int(mujoco.mjtObj.mjOBJ_GEOM), int(mujoco.mjtObj.mjOBJ_SITE)


def rollout(env: gym.Env, seed: int, steps: int = 50, noise: float = 0.0):
    """Run the scripted expert (plus optional Gaussian action noise); return obs, infos, acts."""
    obs, info = env.reset(seed=seed)
    expert = laeo_data.scripted_expert(env)
    expert.reset()
    rng = np.random.default_rng(seed)
    observations, infos, actions = [obs], [info], []
    for _ in range(steps):
        action = expert(obs, info)
        if noise:
            action = np.clip(action + rng.normal(0.0, noise, 4), -1, 1).astype(np.float32)
        obs, reward, terminated, _, info = env.step(action)
        assert reward == float(info["is_success"]) and terminated is False
        observations.append(obs)
        infos.append(info)
        actions.append(action)
    return observations, infos, actions


def pixels(seg: np.ndarray, objtype: int, ids) -> int:
    """Number of pixels of a segmentation image that show one of ``ids`` of ``objtype``."""
    return int((np.isin(seg[..., 0], list(ids)) & (seg[..., 1] == objtype)).sum())


def block_geom(env: gym.Env) -> int:
    return mujoco.mj_name2id(env.unwrapped.model, mujoco.mjtObj.mjOBJ_GEOM, "object0")


# --- Gymnasium conformance -------------------------------------------------------------------


def test_all_fetch_ids_registered():
    assert FETCH_IDS == [
        "LAEO/FetchReach-v0",
        "LAEO/FetchPush-v0",
        "LAEO/FetchReachImage-v0",
        "LAEO/FetchPushImage-v0",
        "LAEO/FetchPushOccluded-v0",
    ]


@pytest.mark.parametrize("env_id", FETCH_IDS)
def test_check_env(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # The only accepted nag: state observations are unbounded (-inf, inf), as in
    # gymnasium-robotics; any finite bound could be left by a block falling off the table.
    other = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert other == []
    env.close()


@pytest.mark.parametrize("env_id", ["LAEO/FetchReach-v0", "LAEO/FetchPushImage-v0"])
def test_passive_checker_has_no_warnings(env_id):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(env_id)  # wrapped in PassiveEnvChecker and TimeLimit
        env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.parametrize("env_id", FETCH_IDS)
def test_spec_rebuilds_the_same_env(env_id):
    env = gym.make(env_id)
    spec = EnvSpec.from_json(env.spec.to_json())
    for rebuilt in (gym.make(env.spec), gym.make(spec)):
        assert rebuilt.spec.id == env_id
        assert rebuilt.spec.kwargs == env.spec.kwargs
        assert rebuilt.unwrapped.observation_kind == env.unwrapped.observation_kind
        assert rebuilt.unwrapped.camera == env.unwrapped.camera
        assert rebuilt.observation_space == env.observation_space
        np.testing.assert_array_equal(rebuilt.reset(seed=4)[0], env.reset(seed=4)[0])
        rebuilt.close()
    env.close()


def test_spaces_and_episode_contract():
    for env_id, shape, dtype in [
        ("LAEO/FetchReach-v0", (10,), np.float32),
        ("LAEO/FetchPush-v0", (25,), np.float32),
        ("LAEO/FetchPushOccluded-v0", (64, 64, 3), np.uint8),
    ]:
        env = gym.make(env_id)
        assert env.observation_space.shape == shape and env.observation_space.dtype == dtype
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        obs, info = env.reset(seed=0)
        keys = set(info)
        assert "is_success" in keys and isinstance(info["is_success"], bool)
        steps, truncated = 0, False
        while not truncated:
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
            assert set(info) == keys and terminated is False
            assert obs.shape == shape and obs.dtype == dtype
        assert steps == 50  # TimeLimit from the registration
        env.close()


# --- Task definition -------------------------------------------------------------------------


def test_observation_is_gym_fetch_observation_bitwise():
    """Our cached-id step and observation equal gymnasium-robotics' own, bit for bit."""
    env = gym.make("LAEO/FetchPush-v0")
    ours = env.unwrapped
    ref = MujocoFetchPushEnv()
    obs, info = env.reset(seed=1)
    # Same full integration state (warm start included: it changes the last bits).
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(ours.model, spec))
    mujoco.mj_getState(ours.model, ours.data, state, spec)
    mujoco.mj_setState(ref.model, ref.data, state, spec)
    mujoco.mj_forward(ref.model, ref.data)
    expert = ours.scripted_expert()
    expert.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = np.clip(expert(obs, info) + rng.normal(0, 0.3, 4), -1, 1)
        obs, _, _, _, info = env.step(action)
        ref._set_action(action.astype(np.float64))
        mujoco.mj_step(ref.model, ref.data, nstep=ref.n_substeps)
        ref._step_callback()
        np.testing.assert_array_equal(
            obs, ref._get_obs()["observation"].astype(np.float32), strict=True
        )
    env.close()


def test_fixed_goals_and_success_rule():
    reach, push = FetchReachEnv(), FetchPushEnv()
    np.testing.assert_array_equal(reach.goal, [1.3, 0.3, 0.9])
    np.testing.assert_array_equal(push.goal, [1.4, 0.9, 0.42469975])
    for env in (reach, push):
        env.reset(seed=0)
        qpos, qvel = env.sim_state()
        # Move the scored point (gripper / block) to ~0.04 and ~0.06 m below the goal.
        for offset, expected in ((0.04, True), (0.06, False)):
            target = env.goal - [0.0, 0.0, offset]
            if env is push:
                q = qpos.copy()
                q[env._obj_qadr : env._obj_qadr + 3] = target
                env.set_sim_state(q, qvel)
            else:
                env.reset(seed=0)
                for _ in range(40):  # fly the gripper there (the mocap weld sags ~5 mm)
                    env.step([*np.clip(20 * (target - env.gripper_pos()), -1, 1), 0.0])
            dist = np.linalg.norm(env.achieved() - env.goal)
            assert dist == pytest.approx(offset, abs=6e-3)
            assert env.is_success() is expected is bool(dist < 0.05)
        env.close()


def test_push_block_reset_distribution():
    env = FetchPushEnv()
    start = env.initial_gripper_pos[:2]
    xys = []
    for seed in range(200):
        env.reset(seed=seed)
        block = env.object_pos()
        assert block[2] == pytest.approx(TASKS["push"].goal[2], abs=1e-5)  # resting on the table
        xys.append(block[:2] - start)
    offsets = np.array(xys)
    assert np.all(np.abs(offsets) <= 0.15) and np.all(np.linalg.norm(offsets, axis=1) >= 0.1)
    assert offsets.min(axis=0) == pytest.approx([-0.15, -0.15], abs=0.02)  # covers the square
    assert offsets.max(axis=0) == pytest.approx([0.15, 0.15], abs=0.02)
    reach = FetchReachEnv()  # Reach resets deterministically
    np.testing.assert_array_equal(reach.reset(seed=1)[0], reach.reset(seed=2)[0])


@pytest.mark.parametrize("env_id", ["LAEO/FetchPush-v0", "LAEO/FetchPushImage-v0"])
def test_same_seed_same_actions_same_observations(env_id):
    first, _, actions = rollout(gym.make(env_id), seed=11, steps=25, noise=0.3)
    env = gym.make(env_id)
    obs, _ = env.reset(seed=11)
    again = [obs] + [env.step(a)[0] for a in actions]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    other, _ = env.reset(seed=12)
    assert not np.array_equal(other, first[0])  # the block moved
    env.close()


def test_image_info_state_and_hiding_do_not_change_physics():
    """An image env's info["state"] equals the state env's observation, step for step."""
    states, _, actions = rollout(gym.make("LAEO/FetchPush-v0"), seed=5, steps=30, noise=0.3)
    env = gym.make("LAEO/FetchPushOccluded-v0")
    obs, info = env.reset(seed=5)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    np.testing.assert_array_equal(info["state"], states[0])
    for action, state in zip(actions, states[1:], strict=True):
        obs, _, _, _, info = env.step(action)
        assert info["state"].dtype == np.float32
        np.testing.assert_array_equal(info["state"], state)
    env.close()


# --- Scripted experts ------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ["LAEO/FetchReach-v0", "LAEO/FetchPush-v0"])
def test_expert_success_rate(env_id):
    env = gym.make(env_id)
    successes = [any(i["is_success"] for i in rollout(env, seed)[1]) for seed in range(20)]
    assert np.mean(successes) >= 0.9, successes
    env.close()


@pytest.mark.slow
def test_expert_success_rate_from_images():
    env = gym.make("LAEO/FetchPushImage-v0")  # the expert reads the simulator, not pixels
    successes = [any(i["is_success"] for i in rollout(env, 100 + s)[1]) for s in range(20)]
    assert np.mean(successes) >= 0.9, successes
    env.close()


# --- Rendering and cameras -------------------------------------------------------------------


def test_target_site_at_goal_and_hidden_geoms_invisible():
    for env_id in IMAGE_IDS:
        env = gym.make(env_id)
        base = env.unwrapped
        site = base._hidden_sites[0]
        np.testing.assert_allclose(base.data.site_xpos[site], base.goal, atol=1e-12)
        assert len(base._hidden_geoms) == 4
        rollout(env, seed=2, steps=12)  # mocap now sits on the gripper, inside the view
        renderer = base.renderer
        hidden = renderer.segmentation(base.data)
        assert pixels(hidden, SITE, [site]) == 0
        assert pixels(hidden, GEOM, base._hidden_geoms) == 0
        # The same frame with the hidden group switched back on shows them (so they were in
        # view, and hiding is what removed them).
        renderer.option.geomgroup[HIDDEN_GROUP] = renderer.option.sitegroup[HIDDEN_GROUP] = 1
        shown = renderer.segmentation(base.data)
        assert pixels(shown, GEOM, base._hidden_geoms) > 0
        if env_id != "LAEO/FetchPushImage-v0":  # in the push view the arm covers the goal
            assert pixels(shown, SITE, [site]) > 0
        with_markers = renderer.render(base.data)
        renderer.option.geomgroup[HIDDEN_GROUP] = renderer.option.sitegroup[HIDDEN_GROUP] = 0
        assert not np.array_equal(with_markers, renderer.render(base.data))
        env.close()


def test_push_view_shows_goal_marker_when_unhidden_and_gripper_away():
    env = gym.make("LAEO/FetchPushImage-v0")
    base = env.unwrapped
    env.reset(seed=0)
    for _ in range(10):  # lift the arm out of the line of sight to the goal
        env.step([0.0, -1.0, 1.0, 0.0])
    renderer = base.renderer
    assert pixels(renderer.segmentation(base.data), SITE, base._hidden_sites) == 0
    renderer.option.sitegroup[HIDDEN_GROUP] = 1
    assert pixels(renderer.segmentation(base.data), SITE, base._hidden_sites) > 0
    env.close()


@pytest.mark.slow
def test_occluded_camera_hides_block_while_pushing():
    """At the end of an expert push the gripper is down at the block (on the goal), between it
    and the occluded camera; the push camera still sees the block, and so does the occluded
    camera once the arm is lifted away."""
    env = gym.make("LAEO/FetchPushOccluded-v0")
    base = env.unwrapped
    block = [block_geom(env)]
    counts = []  # (push view, occluded view, occluded view with the arm lifted away)
    for seed in range(8):
        _, infos, _ = rollout(env, seed)
        assert infos[-1]["is_success"]
        assert np.linalg.norm(base.gripper_pos()[:2] - base.object_pos()[:2]) < 0.08
        push = pixels(base.renderer.segmentation(base.data, "push"), GEOM, block)
        occluded = pixels(base.renderer.segmentation(base.data, "occluded"), GEOM, block)
        for _ in range(6):
            env.step([-1.0, -1.0, 1.0, 0.0])  # up and back toward the robot
        lifted = pixels(base.renderer.segmentation(base.data, "occluded"), GEOM, block)
        counts.append((push, occluded, lifted))
    push, occluded, lifted = np.array(counts).T
    assert np.all(lifted >= 30), counts  # the occluded camera does see the block...
    assert push.sum() >= 0.5 * lifted.sum(), counts  # ...the push camera still sees it...
    assert occluded.sum() <= 0.1 * push.sum(), counts  # ...the occluded one nearly never
    assert np.mean(occluded <= 0.1 * push) >= 0.75, counts
    env.close()


def test_render_state_rerenders_any_camera_without_disturbing_the_rollout():
    env = gym.make("LAEO/FetchPushImage-v0")
    base = env.unwrapped
    images, _, actions = rollout(env, seed=3, steps=20)
    obs, _ = env.reset(seed=3)
    states = [base.sim_state()]
    for a in actions[:10]:
        env.step(a)
        states.append(base.sim_state())
    # Re-rendering stored states (with another camera in between) reproduces the images and
    # leaves the episode in progress exactly where it was.
    for k, (qpos, qvel) in enumerate(states):
        base.render_state(qpos, qvel, camera="occluded")
        np.testing.assert_array_equal(base.render_state(qpos, qvel), images[k])
    for k, a in enumerate(actions[10:], start=11):
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(obs, images[k])
    occluded = base.render_state(*states[0], camera="occluded")
    assert occluded.shape == (64, 64, 3) and not np.array_equal(occluded, images[0])
    env.close()


def test_render_mode_rgb_array_on_state_env():
    env = gym.make("LAEO/FetchReach-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 10
    image_env = gym.make("LAEO/FetchReachImage-v0")
    np.testing.assert_array_equal(frame, image_env.reset(seed=0)[0])  # same camera, same scene
    env.close()
    image_env.close()


def test_renderer_disables_multisampling_and_reuses_context():
    env = FetchPushEnv(observation="image")
    env.reset(seed=0)
    renderer = env.renderer
    assert env.model.vis.quality.offsamples == 0
    context = renderer._renderer
    env.step(np.zeros(4))
    assert env.renderer is renderer and renderer._renderer is context  # one context, reused
    env.close()
    assert renderer._renderer is None


def test_gl_failure_raises_one_clear_error(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("eglInitialize failed")

    monkeypatch.setattr(rendering.mujoco, "Renderer", broken)
    env = FetchReachEnv()
    renderer = OffscreenRenderer(env.model, camera="reach")
    with pytest.raises(RenderingUnavailableError, match="How to fix"):
        renderer.render(env.data)
    with pytest.raises(RenderingUnavailableError, match="eglInitialize failed"):
        FetchReachEnv(observation="image").reset(seed=0)


# --- Bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((4, 1)), [0.0, np.nan, 0.0, 0.0]])
def test_bad_actions_raise_value_error(action):
    env = gym.make("LAEO/FetchPush-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step(action)
    env.close()


def test_bad_kwargs_list_the_valid_choices():
    with pytest.raises(ValueError, match=r"unknown camera 'top'.*'occluded'.*'push'.*'reach'"):
        gym.make("LAEO/FetchPush-v0", camera="top")
    with pytest.raises(ValueError, match=r"unknown observation 'pixels'.*'state', 'image'"):
        gym.make("LAEO/FetchReach-v0", observation="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        FetchReachEnv(render_mode="human")
    env = FetchPushEnv()
    with pytest.raises(ValueError, match="qpos"):
        env.set_sim_state(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="unknown camera"):
        env.render_state(*env.sim_state(), camera="nope")


def test_start_offset_option_perturbs_the_reach_start_reproducibly():
    env = gym.make("LAEO/FetchReach-v0")
    base, _ = env.reset(seed=0)
    plain, _ = env.reset(seed=5)
    np.testing.assert_array_equal(base, plain)  # the plain reset stays deterministic
    opts = env.unwrapped.evaluation_reset_options
    assert opts == {"start_offset": 0.03}
    starts = np.stack([env.reset(seed=s, options=opts)[0] for s in range(30)])
    again = np.stack([env.reset(seed=s, options=opts)[0] for s in range(30)])
    np.testing.assert_array_equal(starts, again)  # seeded
    moved = np.abs(starts[:, :3] - base[:3])
    assert len(np.unique(starts[:, :3].round(6), axis=0)) == 30  # N episodes, N trajectories
    assert moved.max() < 0.03 and moved.max() > 0.01  # a small offset, centimetres
    assert not any(env.reset(seed=s, options=opts)[1]["is_success"] for s in range(5))
    with pytest.raises(ValueError, match="start_offset must be in"):
        env.reset(seed=0, options={"start_offset": -1.0})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"offset": 0.01})
    env.close()


def test_start_offset_leaves_the_push_block_draw_unchanged():
    env = gym.make("LAEO/FetchPush-v0")
    assert getattr(env.unwrapped, "evaluation_reset_options", {}) == {}
    plain, _ = env.reset(seed=3)
    offset, _ = env.reset(seed=3, options={"start_offset": 0.03})
    # Block xy: the same draw (its height settles by ~0.1 mm during the two moving steps).
    np.testing.assert_array_equal(plain[3:5], offset[3:5])
    assert abs(plain[5] - offset[5]) < 1e-3
    assert not np.array_equal(plain[:3], offset[:3])  # gripper moved
    env.close()
