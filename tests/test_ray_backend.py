"""The Ray backend builds the same dataset as the local one, and survives a killed task."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

ray = pytest.importorskip("ray", reason="the Ray backend is optional: pip install 'laeo[ray]'")

from laeo_data import build as builder  # noqa: E402
from laeo_data import recipes  # noqa: E402
from laeo_data.format import content_hash  # noqa: E402

pytestmark = pytest.mark.slow  # the whole module: builds datasets on a Ray cluster


RECIPE = {
    "name": "tiny_push_ray",
    "version": 1,
    "kind": "collect",
    "env_id": "LAEO/FetchPush-v0",
    "episodes": 8,
    "seed": 11,
    "val_every": 4,
    "shard_episodes": 2,
    "noise": {"gaussian_std": [0, 0.6], "random_action_prob": [0, 0.2]},
    "success_examples": {"source": "dataset", "pool": 40},
}


@pytest.fixture(scope="module")
def local_ray():
    # Loopback only, two CPUs, no dashboard: a private instance for this module.
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_build(tmp_path_factory):
    root = tmp_path_factory.mktemp("local")
    return builder.build(recipes.parse_recipe(RECIPE), root=root, progress=False, workers=1)


def test_ray_build_equals_local_build(local_ray, local_build, tmp_path):
    path = builder.build(recipes.parse_recipe(RECIPE), root=tmp_path, progress=False, backend="ray")
    assert content_hash(path) == content_hash(local_build)


def _kill_first_shard_worker(stop: threading.Event, killed: list[int]) -> None:
    """Kill (SIGKILL) the first Ray worker seen running a shard task."""
    import psutil

    while not stop.is_set() and not killed:
        for proc in psutil.process_iter(["pid", "cmdline"]):
            cmd = " ".join(proc.info["cmdline"] or [])
            if "ray::run_job" in cmd:
                os.kill(proc.info["pid"], signal.SIGKILL)
                killed.append(proc.info["pid"])
                return
        time.sleep(0.05)


def test_killed_task_is_retried_and_dataset_is_identical(local_ray, local_build, tmp_path):
    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_first_shard_worker, args=(stop, killed), daemon=True)
    killer.start()
    try:
        path = builder.build(
            recipes.parse_recipe(RECIPE), root=tmp_path, progress=False, backend="ray"
        )
    finally:
        stop.set()
        killer.join()
    assert killed, "no Ray worker was seen running a shard (nothing was killed)"
    assert content_hash(path) == content_hash(local_build)
