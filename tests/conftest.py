"""Shared fixtures: one data root per test session, never the user's ~/.laeo.

Every named dataset a test needs is built once per session, into one shared folder
(:func:`build_small`), whichever test asks first; the tests that read it share that file.

``pytest -m "not slow"`` is the fast lane: it leaves out every test marked ``slow``, which
includes every test that asks for a built named dataset (marked here, see
:func:`pytest_collection_modifyitems`), end-to-end training runs and the experiments run.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: Fixtures that build named datasets: a test that requests one is slow (builds take seconds
#: to minutes), so the fast lane skips it.
BUILDING_FIXTURES = frozenset({"build_small", "built_root"})

#: Slow tests in files whose owners keep their decorators (``path::function``, every
#: parametrization): the ones over ~2 s in ``pytest -m "not slow" --durations=30`` on the shared
#: 2-core machine (compile-heavy JAX tests, fits, a strict rebuild). Move one to a
#: ``@pytest.mark.slow`` in its file at will; a renamed test drops out of this list silently.
SLOW_ELSEWHERE = frozenset(
    (
        "tests/test_algo_losses.py::test_actor_loss_formula",
        "tests/test_algo_losses.py::test_actor_loss_gives_no_critic_gradient",
        "tests/test_algo_losses.py::test_actor_min_std",
        "tests/test_algo_losses.py::test_critic_loss_known_value",
        "tests/test_algo_losses.py::test_critic_loss_matches_numpy",
        "tests/test_algo_losses.py::test_im2col_torso_equals_xla_conv",
        "tests/test_algo_losses.py::test_image_critic_shares_one_torso",
        "tests/test_algo_losses.py::test_jensen_variant_equals_definition",
        "tests/test_algo_losses.py::test_logsumexp_variant_equals_definition",
        "tests/test_algo_losses.py::test_update_critic_grads_equal_pure_critic_loss_grads",
        "tests/test_algo_mdp.py::test_critic_ranks_goal_direction_highest",
        "tests/test_algo_mdp.py::test_policy_beats_behaviour",
        "tests/test_algo_sampler.py::test_fewer_episodes_than_batch_falls_back_to_replacement",
        "tests/test_algo_sampler.py::test_rows_from_distinct_episodes",
        "tests/test_algo_sampler.py::test_start_index_uniform_over_transitions",
        "tests/test_algo_sampler.py::test_transition_next_state_is_the_next_step_of_the_same_episode",
        "tests/test_algo_train.py::test_fit_without_config_picks_the_preset_by_backend",
        "tests/test_algo_train.py::test_image_dataset_trains_and_acts",
        "tests/test_algo_train.py::test_load_agent_roundtrip",
        "tests/test_algo_train.py::test_memory_mapped_frames_stay_on_the_host_and_train_identically",
        "tests/test_algo_train.py::test_nan_guard_keeps_last_good_checkpoint",
        "tests/test_algo_train.py::test_periodic_eval_and_progress",
        "tests/test_algo_train.py::test_num_success_examples_selectable",
        "tests/test_algo_train.py::test_resume_is_bit_for_bit",
        "tests/test_bad_input_cli.py::test_console_scripts_exit_with_the_status",
        "tests/test_baselines.py::test_cli_train_method",
        "tests/test_baselines.py::test_every_method_trains_evaluates_resumes_and_loads",
        "tests/test_baselines.py::test_gcrl_actor_loss_on_a_fixed_batch",
        "tests/test_baselines.py::test_gcrl_averaged_policy_is_a_valid_action",
        "tests/test_baselines.py::test_image_datasets",
        "tests/test_baselines.py::test_learned_reward_ranks_success_above_failures",
        "tests/test_baselines.py::test_only_the_oracle_reads_success",
        "tests/test_baselines.py::test_oracle_requires_and_uses_success",
        "tests/test_baselines.py::test_policy_delay_and_targets",
        "tests/test_baselines.py::test_td3bc_actor_loss_on_a_fixed_batch",
        "tests/test_baselines.py::test_td_target_uses_learned_reward_not_the_oracle",
        "tests/test_cem.py::test_cem_paths_pick_nearby_actions",
        "tests/test_cem.py::test_cem_policy_in_evaluate",
        "tests/test_cem.py::test_folded_score_equals_apply_score",
        "tests/test_cem.py::test_population_score_matches_agent_critic",
        "tests/test_collect.py::test_a_session_keeps_one_worker_pool_for_all_its_rounds",
        "tests/test_collect.py::test_same_seed_same_arrays_whatever_the_sharding_and_workers",
        "tests/test_envs_fetch.py::test_expert_success_rate_from_images",
        "tests/test_envs_fetch.py::test_occluded_camera_hides_block_while_pushing",
        "tests/test_fingerprints.py::test_a_strict_build_of_a_moved_stream_fails_and_a_plain_one_warns",
        "tests/test_format.py::test_concurrent_writers_do_not_corrupt",
        "tests/test_mixed_precision.py::test_bf16_im2col_conv_close_to_f32",
        "tests/test_mixed_precision.py::test_bf16_logits_match_f32_on_a_fixed_batch",
        "tests/test_mixed_precision.py::test_bf16_matmul_forward_and_gradients_close_to_f32",
        "tests/test_mixed_precision.py::test_bf16_matmul_under_vmap_and_leading_dims",
        "tests/test_mixed_precision.py::test_cpu_im2col_torso_stays_f32_under_bf16",
        "tests/test_mixed_precision.py::test_float32_dense_is_flax_dense_exactly",
        "tests/test_normalization.py::test_critic_and_cem_see_standardised_observation_and_example",
        "tests/test_normalization.py::test_fit_stores_statistics_and_act_standardises_raw_observations",
        "tests/test_normalization.py::test_images_are_not_standardised",
        "tests/test_normalization.py::test_normalize_obs_false_trains_on_raw_inputs",
        "tests/test_normalization.py::test_wrong_observation_shape_is_a_clear_error",
        "tests/test_parallel.py::test_workers_run_jax",
        "tests/test_ray_backend.py::test_killed_task_is_retried_and_dataset_is_identical",
        "tests/test_ray_backend.py::test_ray_build_equals_local_build",
        "tests/test_reference.py::test_recorded_scores_are_what_the_protocol_measures",
    )
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark as ``slow`` every test that builds named datasets or is listed in SLOW_ELSEWHERE."""
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if fixtures & BUILDING_FIXTURES or item.nodeid.split("[")[0] in SLOW_ELSEWHERE:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def built_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the session builds named datasets (small variants), shared by all tests.

    ``LAEO_TEST_DATA_DIR`` keeps builds between runs (handy locally); otherwise a fresh folder.
    """
    root = os.environ.get("LAEO_TEST_DATA_DIR")
    return Path(root) if root else tmp_path_factory.mktemp("laeo-datasets")


@pytest.fixture(scope="session")
def build_small(built_root: Path):
    """``build(name)``: the path of the named dataset (``"name"``, latest recipe version, or
    ``"name-vN"``), built into the session root on first use and shared by every later test."""
    from laeo_data import build as builder

    def build(name: str) -> Path:
        return builder.build(name, root=built_root, progress=False)

    return build
