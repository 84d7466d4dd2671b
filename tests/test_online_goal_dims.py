"""The online agent's ``goal_dims``: goals specify some state dimensions only (the reference's
``start_index:end_index``), so the hindsight futures keep those and the rest are zeroed."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from laeo_algo.agents.base import DataSpec
from laeo_algo.online.agent import OnlineAgentConfig, OnlineGCRLAgent, goal_mask
from laeo_algo.sampling import device_data

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _agent(goal_dims):
    from algo_helpers import point_dataset

    ds = point_dataset(episodes=12, horizon=6)
    d = ds.train.observations.shape[1]
    cfg = OnlineAgentConfig(
        critic_hidden=(8,),
        actor_hidden=(8,),
        repr_dim=4,
        batch_size=8,
        compute_dtype="float32",
        random_goals=0.5,
        goal_dims=goal_dims,
    )
    agent = OnlineGCRLAgent(cfg, DataSpec((d,), ds.train.actions.shape[1], False, 1))
    return agent, device_data(ds.train, ds.success_examples, use_images=False)


def test_futures_keep_only_the_goal_dims_and_the_rest_of_the_batch_is_unchanged():
    full, data = _agent(None)
    masked, _ = _agent((1,))
    key = jax.random.PRNGKey(3)
    a, b = full.draw_batch(key, data), masked.draw_batch(key, data)
    np.testing.assert_array_equal(np.asarray(b.future)[:, 0], 0.0)
    np.testing.assert_array_equal(np.asarray(b.future)[:, 1], np.asarray(a.future)[:, 1])
    for name in ("obs", "actions", "episode", "offset"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))


def test_a_masked_agent_trains_and_its_losses_differ_from_the_full_goal_agent():
    losses = {}
    for dims in (None, (0,)):
        agent, data = _agent(dims)
        state = agent.init(jax.random.PRNGKey(0))
        state, metrics = agent.update(state, data)
        losses[dims] = float(metrics["critic_loss"])
        assert np.isfinite(losses[dims])
    assert losses[None] != pytest.approx(losses[(0,)])


def test_goal_mask_and_its_errors():
    np.testing.assert_array_equal(goal_mask((3, 4, 5), 7), [0, 0, 0, 1, 1, 1, 0])
    assert goal_mask(None, 7) is None
    with pytest.raises(ValueError, match=r"goal_dims \[9\] out of range for a 7-dimensional"):
        goal_mask((1, 9), 7)
    for bad in ((), (1, 1), (-1,), (True,)):
        with pytest.raises(ValueError, match="goal_dims"):
            OnlineAgentConfig(goal_dims=bad)


# ----------------------------------------------------------------------------- the trainer
def _tiny(goal_dims, **top):
    from test_online import tiny_config

    cfg = tiny_config(env_steps=400)
    return cfg.replace(agent={"goal_dims": goal_dims}, **top)


@pytest.mark.slow
def test_a_goal_dims_run_saves_actors_acting_on_the_masked_goal(tmp_path):
    from laeo_algo.online.trainer import train_online
    from laeo_data.policy_npz import NpzPolicy

    result = train_online(
        "LAEO/FetchPush-v0", seed=0, out=tmp_path, config=_tiny((3, 4, 5)), progress=False
    )
    assert result.grad_steps > 0
    last = NpzPolicy.load(sorted((tmp_path / "actors").glob("*.npz"))[-1])
    curve = json.loads((tmp_path / "curve.json").read_text())
    full_goal = np.asarray(curve["goal"], np.float32)
    keep = np.zeros(25, bool)
    keep[3:6] = True
    np.testing.assert_array_equal(last.goal[keep], full_goal[keep])  # the block's goal position
    # the other dimensions sit at the standardisation mean: standardised, they are 0
    np.testing.assert_allclose(((last.goal - last.obs_mean) / last.obs_std)[~keep], 0, atol=1e-6)
    # the trainer's own check of the same rule: the run's checkpointed config has the dims
    assert curve["config"]["agent"]["goal_dims"] == [3, 4, 5]


def test_a_goal_dims_checkpoint_config_read_back_from_json_is_the_same_run():
    """The saved config holds ``goal_dims`` as a JSON list; the resume must not call the run
    that wrote it another run (it did, and a stopped goal-dims run could not continue)."""
    from laeo_algo.online.trainer import OnlineConfig, _config_diff

    cfg = _tiny((3, 4, 5))
    saved = json.loads(json.dumps(cfg.to_dict()))
    assert saved["agent"]["goal_dims"] == [3, 4, 5]
    assert OnlineConfig(**saved).agent.goal_dims == (3, 4, 5)
    assert _config_diff(cfg, saved) == []
    assert _config_diff(_tiny((3, 4)), saved) == ["agent.goal_dims"]


def test_goal_dims_out_of_range_or_with_per_reset_goals_are_refused(tmp_path):
    from laeo_algo.errors import RunError
    from laeo_algo.online.trainer import train_online

    with pytest.raises(RunError, match=r"goal_dims \[30\] out of range for a 25-dimensional"):
        train_online("LAEO/FetchPush-v0", seed=0, out=tmp_path / "a", config=_tiny((3, 30)))
    with pytest.raises(RunError, match="goal_dims with goal=per_reset is not supported"):
        train_online(
            "LAEO/SawyerDrawerRandomX-v0",
            seed=0,
            out=tmp_path / "b",
            config=_tiny((0, 1), goal="per_reset"),
        )
