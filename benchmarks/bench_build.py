"""Dataset build throughput: episodes/s and frames/s, local and Ray backends, 1 and 2 workers.

    python benchmarks/bench_build.py [--episodes 40] [--frames 2000] [--no-ray]

All in one run, on this machine: the raw rate of the env (scripted expert in a loop, one
process) and of a bare ``mujoco.Renderer``; then full builds (collect + write) of a FetchPush
state recipe and an image render recipe with the local backend at 1 and 2 workers and the Ray
backend at 1 and 2 CPUs. Ends with a projection to N machines from the measured per-worker rate.
Prints a table and writes ``benchmarks/results/bench_build.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

# isort: off
import laeo_data  # first: it selects the headless GL backend before mujoco is imported

# isort: on
import gymnasium as gym
import mujoco

from laeo_data import collect, recipes
from laeo_data.envs.rendering import camera_preset

RESULTS = Path(__file__).parent / "results" / "bench_build.json"


def state_recipe(episodes: int) -> recipes.Recipe:
    return recipes.parse_recipe(
        {
            "name": "bench_push",
            "version": 1,
            "kind": "collect",
            "env_id": "LAEO/FetchPush-v0",
            "episodes": episodes,
            "seed": 0,
            "shard_episodes": max(1, episodes // 8),
            "noise": {"gaussian_std": [0, 0.6], "random_action_prob": [0, 0.2]},
        }
    )


def image_recipe(episodes: int) -> recipes.Recipe:
    return recipes.parse_recipe(
        {
            "name": "bench_push_image",
            "version": 1,
            "kind": "render",
            "env_id": "LAEO/FetchPushImage-v0",
            "render_from": state_recipe(episodes).to_json(),
            "episodes": episodes,
            "shard_episodes": max(1, episodes // 8),
        }
    )


def raw_rates(episodes: int, frames: int) -> dict[str, float]:
    env = gym.make("LAEO/FetchPush-v0")
    noise = collect.NoiseSchedule.from_dict({"gaussian_std": [0, 0.6]})
    start, steps = time.perf_counter(), 0
    for i in range(episodes):
        seed, rng = collect.episode_streams(0, i)
        steps += len(collect.rollout(env, seed, noise.draw(rng), rng)["actions"])
    expert_eps = episodes / (time.perf_counter() - start)
    base = env.unwrapped
    base.model.vis.quality.offsamples = 0  # as the dataset renderer: no multisampling
    renderer = mujoco.Renderer(base.model, 64, 64)
    cam = mujoco.MjvCamera()
    camera_preset("push").apply(cam)
    renderer.update_scene(base.data, camera=cam)
    renderer.render()
    start = time.perf_counter()
    for _ in range(frames):
        renderer.update_scene(base.data, camera=cam)
        renderer.render()
    fps = frames / (time.perf_counter() - start)
    renderer.close()
    env.close()
    return {"raw_rollout_episodes_per_s": expert_eps, "raw_renderer_frames_per_s": fps}


def timed_build(recipe, backend: str, workers: int) -> float:
    """Wall time of a whole build (Ray's own start-up excluded: a cluster is already up)."""
    with tempfile.TemporaryDirectory() as root:
        if backend == "ray":
            import ray

            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            try:
                start = time.perf_counter()
                recipes.build(recipe, root=root, progress=False, backend="ray", check_band=False)
                return time.perf_counter() - start
            finally:
                ray.shutdown()
        start = time.perf_counter()
        recipes.build(recipe, root=root, progress=False, workers=workers, check_band=False)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    raw = raw_rates(min(args.episodes, 20), 1000)
    frames = args.episodes * 51
    rows = []
    backends = ["local"] + ([] if args.no_ray else ["ray"])
    for backend in backends:
        for workers in (1, 2):
            t_state = timed_build(state_recipe(args.episodes), backend, workers)
            t_image = timed_build(image_recipe(args.episodes), backend, workers)
            render_s = max(t_image - t_state, 1e-9)  # the image build re-collects, then renders
            rows.append(
                {
                    "backend": backend,
                    "workers": workers,
                    "state_build_s": t_state,
                    "episodes_per_s": args.episodes / t_state,
                    "image_build_s": t_image,
                    "frames_per_s": frames / render_s,
                }
            )
    print(
        f"raw (1 process): rollouts {raw['raw_rollout_episodes_per_s']:.1f} episodes/s, "
        f"mujoco.Renderer {raw['raw_renderer_frames_per_s']:.0f} frames/s (64x64, no MSAA)"
    )
    print(
        f"{'backend':<8} {'workers':>7} {'episodes/s':>11} {'vs raw':>7} {'frames/s':>9} {'vs raw':>7}"
    )
    for r in rows:
        print(
            f"{r['backend']:<8} {r['workers']:>7} {r['episodes_per_s']:>11.1f} "
            f"{r['episodes_per_s'] / raw['raw_rollout_episodes_per_s']:>7.2f} "
            f"{r['frames_per_s']:>9.0f} {r['frames_per_s'] / raw['raw_renderer_frames_per_s']:>7.2f}"
        )
    per_worker = {r["backend"]: r["episodes_per_s"] for r in rows if r["workers"] == 1}
    paper_10x = 300_578
    print(
        "projection for fetch_push_image_10x (300,578 episodes, 15.3M frames), linear in workers:"
    )
    best = max(rows, key=lambda r: r["frames_per_s"] / r["workers"])
    fps_worker = best["frames_per_s"] / best["workers"]
    eps_worker = max(per_worker.values())
    for n_workers in (2, 16, 64, 256):
        hours = (
            paper_10x / (eps_worker * n_workers) + paper_10x * 51 / (fps_worker * n_workers)
        ) / 3600
        print(f"  {n_workers:>4} workers: {hours:7.2f} h")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(
        json.dumps(
            {
                "episodes": args.episodes,
                "cpus": os.cpu_count(),
                "raw": raw,
                "rows": rows,
                "laeo": laeo_data.__version__,
            },
            indent=2,
        )
    )
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
