"""The v2 behaviour model: emulated checkpoints with systematic, per-checkpoint errors."""

from __future__ import annotations

import numpy as np
import pytest

from laeo_data import build as builder
from laeo_data import collect, recipes
from laeo_data.behaviour import BehaviourModel
from laeo_data.policy_behaviour import PolicyBehaviour

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


SPEC = {
    "checkpoints": [
        {"share": 0.5, "bias": 1.0, "gain": 0.5},
        {"share": 0.3, "detour": 0.8, "detour_steps": 3, "stop_step": 5},
        {"share": 0.2, "bias": 0.2, "gain": 1.5},
    ],
    "motion_dims": [0, 1, 2],
    "checkpoint_seed": 3,
    "direction_persistence": 0.7,
    "error_scale": 2.0,
    "gaussian_std": [0.0, 0.3],
    "random_action_prob": [0.0, 0.1],
    "noise_correlation": [0.5, 0.9],
}


def model(**changes) -> BehaviourModel:
    return BehaviourModel.from_dict({**SPEC, **changes})


def test_param_names_match_the_drawn_parameters():
    m = model()
    params = m.draw(np.random.default_rng(0))
    assert len(params) == len(m.param_names)
    assert m.param_names[:4] == (
        "gaussian_std",
        "random_action_prob",
        "noise_correlation",
        "checkpoint",
    )


def test_checkpoints_are_drawn_with_their_shares_and_keep_fixed_errors():
    m = model()
    rng = np.random.default_rng(1)
    draws = np.stack([m.draw(rng) for _ in range(4000)])
    which = draws[:, 3].astype(int)
    freq = np.bincount(which, minlength=3) / len(which)
    np.testing.assert_allclose(freq, [0.5, 0.3, 0.2], atol=0.03)
    for k in range(3):
        fixed = draws[which == k, 3:]
        assert np.ptp(fixed, axis=0).max() == 0.0  # systematic: the same in every episode
    # zero-mean noise levels still vary per episode, inside their ranges
    assert 0.0 <= draws[:, 0].min() < 0.02 and 0.28 < draws[:, 0].max() <= 0.3


def test_error_scale_multiplies_offsets_and_powers_gains():
    fixed1 = model(error_scale=1.0).checkpoint_params()
    fixed2 = model(error_scale=2.0).checkpoint_params()
    n = 3
    np.testing.assert_allclose(fixed2[:, 4 : 4 + 2 * n], 2.0 * fixed1[:, 4 : 4 + 2 * n])
    np.testing.assert_allclose(fixed2[:, 1], fixed1[:, 1] ** 2)
    np.testing.assert_allclose(np.linalg.norm(fixed1[0, 4:7]), 1.0)  # bias 1.0 at scale 1
    assert (model(error_scale=0.0).checkpoint_params()[:, 1] == 1.0).all()  # the expert's gain


def test_bias_directions_share_their_common_part():
    same = model(direction_persistence=1.0).directions()[0]
    np.testing.assert_allclose(same, np.broadcast_to(same[0], same.shape))
    independent = model(direction_persistence=0.0).directions()[0]
    assert np.abs(independent @ independent.T - np.eye(3)).max() > 0.05
    np.testing.assert_allclose(np.linalg.norm(independent, axis=1), 1.0)


def test_transform_applies_gain_bias_detour_and_early_stop():
    m = model()
    rng = np.random.default_rng(2)
    seen = {}
    while len(seen) < 3:
        params, bias, transform = m.episode(rng, action_dim=4)
        seen.setdefault(int(params[3]), (params, transform))
    assert not bias.any()
    expert = np.array([0.2, -0.1, 0.3, 0.7])
    params, transform = seen[0]  # gain 0.5**2, bias
    out = transform(expert, 0)
    np.testing.assert_allclose(out[:3], 0.25 * expert[:3] + params[7:10])
    assert out[3] == expert[3]  # the gripper command is the expert's
    params, transform = seen[1]  # detour for 3 steps, stops after 5
    np.testing.assert_allclose(transform(expert, 2)[:3], expert[:3] + params[10:13])
    np.testing.assert_allclose(transform(expert, 3)[:3], expert[:3])
    np.testing.assert_array_equal(transform(expert, 5), [0.0, 0.0, 0.0, 0.7])


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"wobble": 1}, "unknown behaviour keys"),
        ({"checkpoints": [{"share": 0.0}]}, "share > 0"),
        ({"checkpoints": [{"share": 1, "speed": 2}]}, "unknown checkpoint keys"),
        ({"checkpoints": [{"share": 1, "stop_step": 0}]}, "stop_step"),
        ({"motion_dims": []}, "motion_dims"),
        ({"noise_correlation": [0.5, 1.0]}, "below 1"),
        ({"direction_persistence": 1.5}, "direction_persistence"),
    ],
)
def test_bad_behaviour_specs_say_what_is_wrong(changes, message):
    with pytest.raises(ValueError, match=message):
        model(**changes)


def test_a_recipe_declares_noise_or_behaviour_not_both():
    with pytest.raises(ValueError, match="not both"):
        collect.policy_model({"gaussian_std": [0, 1]}, SPEC)
    with pytest.raises(ValueError, match="exceed the env's 2 actions"):
        model().episode(np.random.default_rng(0), action_dim=2)


def test_collected_episodes_record_the_checkpoint_and_are_reproducible():
    import gymnasium as gym

    import laeo_data  # noqa: F401  (registers the envs)

    env = gym.make("LAEO/FetchReach-v0")
    try:
        m = model()
        first = collect.collect_episodes(env, 5, range(3), m)
        again = collect.collect_episodes(env, 5, [2], m)
    finally:
        env.close()
    np.testing.assert_array_equal(first[2]["actions"], again[0]["actions"])
    np.testing.assert_array_equal(first[2]["policy_params"], again[0]["policy_params"])
    assert all(len(ep["policy_params"]) == len(m.param_names) for ep in first)


def test_v2_recipes_use_the_behaviour_model_and_keep_v1_frozen():
    for name in ("fetch_push_medium", "fetch_reach_hard", "sawyer_drawer_close_medium"):
        assert recipes.versions(name)[:2] == [1, 2]
        v2, v1 = recipes.get_recipe(name, 2), recipes.get_recipe(name, 1)
        assert v2.behaviour and not v2.noise
        assert v1.noise and not v1.behaviour
        assert isinstance(recipes.policy_model(v2), BehaviourModel)
    for name in ("fetch_push_medium", "fetch_reach_hard", "sawyer_drawer_close_medium"):
        latest = recipes.get_recipe(name)  # v3: saved actors
        assert latest.version == 3 and latest.behaviour["kind"] == "policy"
        assert isinstance(recipes.policy_model(latest), PolicyBehaviour)
    # each image version renders its own state version's stream
    for version in (1, 2, 3):
        image = recipes.get_recipe("fetch_push_image_0.1x", version)
        assert recipes.render_source(image).version == version
    assert recipes.render_source(recipes.get_recipe("fetch_push_image_0.1x")).version == 3


def test_recording_measurements_keeps_a_v2_builds_content_hash(tmp_path):
    """A v2 file's metadata leaves out what is measured after the build (frozen rate,
    fingerprint, calibration notes), so recording them keeps the content hash."""
    import copy

    from laeo_data import format as fmt

    raw = copy.deepcopy(recipes.get_recipe("fetch_reach_medium_small", 2).raw)
    raw.update(episodes=4, success_band=None)
    first = builder.build(recipes.parse_recipe(raw), root=tmp_path / "a", progress=False, workers=1)
    raw.update(measured_success_rate=0.5, measured_by="a test", calibration="re-measured")
    raw["fingerprint"] = {"episodes": [0], "expert_rollouts": 0, "sha256": "0" * 64}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the made-up fingerprint and rate do not match
        second = builder.build(
            recipes.parse_recipe(raw), root=tmp_path / "b", progress=False, workers=1
        )
    assert fmt.content_hash(first) == fmt.content_hash(second)
    assert "measured_success_rate" not in fmt.read_metadata(second)["recipe"]
