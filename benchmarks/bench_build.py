"""Dataset build throughput against the simulator's and the renderer's own speed, in one run.

    python benchmarks/bench_build.py [--episodes 40] [--repeats 3] [--no-ray]

Measured side by side, repeats interleaved (medians reported):

* **bare rollout**: the same noisy scripted-expert policy in a plain loop (expert, noise draws,
  ``env.step``; nothing recorded), one process, env made beforehand. The ceiling of collection.
* ``collect.rollout``: the same episodes as a build records them (states, qpos/qvel, success).
* **bare renderer**: a ``mujoco.Renderer`` (64x64, no MSAA) redrawing one scene, one process.
* full builds (collect + render + write) of a FetchPush state recipe and of an image recipe
  re-rendering its episodes, local backend at 1 and 2 workers (and Ray at 1 and 2 CPUs unless
  ``--no-ray``).

Ratios: state build per worker / bare rollout; image build 2 workers / 1 worker; render rate /
bare renderer. Every row also records CPU seconds (this process and its worker processes), so
runs on a loaded machine can be read: wall-clock ratios there depend on the other load, CPU per
episode much less. Ends with an *estimate* of the 1x image set's build time from the measured
per-episode rate. Prints a table and writes ``benchmarks/results/bench_build.json`` (and, from
it, the planner's packaged rates ``laeo_algo/experiments/machine_rates.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

# isort: off
import laeo_data  # first: it selects the headless GL backend before mujoco is imported

# isort: on
import gymnasium as gym
import mujoco
import numpy as np
from machine import machine_record

from laeo_data import build as builder
from laeo_data import collect, recipes
from laeo_data.envs import scripted_expert
from laeo_data.envs.rendering import camera_preset

RESULTS = Path(__file__).parent / "results" / "bench_build.json"
NOISE = {"gaussian_std": [0, 0.6], "random_action_prob": [0, 0.2]}
#: Episodes of the 1x FetchPush image set (fetch_push_image_medium) and of the 10x set.
EPISODES_1X = 31_271
EPISODES_10X = 300_578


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
            "noise": NOISE,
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


def cpu_seconds() -> float:
    """User + system CPU of this process and of its finished (waited-for) children."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def bare_rollout(env, episodes: int) -> dict[str, float]:
    """The recipe's noisy expert in a plain loop: what collection would cost with no recording."""
    noise = collect.NoiseSchedule.from_dict(NOISE)
    low, high = env.action_space.low, env.action_space.high
    steps, wall, cpu = 0, time.perf_counter(), cpu_seconds()
    for i in range(episodes):
        seed, rng = collect.episode_streams(0, i)
        std, prob, _, _ = noise.draw(rng)
        expert = scripted_expert(env)
        obs, info = env.reset(seed=seed)
        expert.reset()
        done = False
        while not done:
            action = expert(obs, info) + std * rng.standard_normal(4)
            if rng.random() < prob:
                action = rng.uniform(low, high)
            obs, _, terminated, truncated, info = env.step(np.clip(action, low, high))
            steps += 1
            done = terminated or truncated
    return _rates(episodes, steps, time.perf_counter() - wall, cpu_seconds() - cpu)


def recorded_rollout(env, episodes: int) -> dict[str, float]:
    """``collect.rollout``, the function builds run, on the same episodes."""
    noise = collect.NoiseSchedule.from_dict(NOISE)
    steps, wall, cpu = 0, time.perf_counter(), cpu_seconds()
    for i in range(episodes):
        seed, rng = collect.episode_streams(0, i)
        steps += len(collect.rollout(env, seed, noise.draw(rng), rng)["actions"])
    return _rates(episodes, steps, time.perf_counter() - wall, cpu_seconds() - cpu)


def _rates(episodes: int, steps: int, wall: float, cpu: float) -> dict[str, float]:
    return {
        "episodes_per_s": episodes / wall,
        "steps_per_s": steps / wall,
        "cpu_s_per_episode": cpu / episodes,
    }


def bare_renderer(env, frames: int) -> dict[str, float]:
    base = env.unwrapped
    base.model.vis.quality.offsamples = 0  # as the dataset renderer: no multisampling
    renderer = mujoco.Renderer(base.model, 64, 64)
    cam = mujoco.MjvCamera()
    camera_preset("push").apply(cam)
    renderer.update_scene(base.data, camera=cam)
    renderer.render()
    wall, cpu = time.perf_counter(), cpu_seconds()
    for _ in range(frames):
        renderer.update_scene(base.data, camera=cam)
        renderer.render()
    wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
    renderer.close()
    return {"frames_per_s": frames / wall, "cpu_ms_per_frame": 1e3 * cpu / frames}


def timed_build(recipe, backend: str, workers: int) -> tuple[float, float]:
    """(wall s, CPU s) of a whole build (Ray's own start-up excluded: a cluster is up)."""
    with tempfile.TemporaryDirectory() as root:
        kwargs = {"root": root, "progress": False, "check_band": False}
        if backend == "ray":
            import ray

            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            try:
                wall, cpu = time.perf_counter(), cpu_seconds()
                builder.build(recipe, backend="ray", **kwargs)
                # Ray's workers are not this process's children: their CPU is not counted.
                return time.perf_counter() - wall, float("nan")
            finally:
                ray.shutdown()
        wall, cpu = time.perf_counter(), cpu_seconds()
        builder.build(recipe, workers=workers, **kwargs)
        return time.perf_counter() - wall, cpu_seconds() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40, help="episodes per build")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (medians)")
    parser.add_argument("--no-ray", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    n = args.episodes
    frames = n * 51
    env = gym.make("LAEO/FetchPush-v0")
    bare_eps = min(n, 20)
    configs = [("local", 1), ("local", 2)] + ([] if args.no_ray else [("ray", 1), ("ray", 2)])
    samples: dict[str, list] = {"bare": [], "recorded": [], "renderer": []}
    builds: dict[tuple[str, int], dict[str, list]] = {
        c: {"state": [], "image": []} for c in configs
    }
    load = []
    for _ in range(args.repeats):
        load.append(os.getloadavg()[0])
        samples["bare"].append(bare_rollout(env, bare_eps))
        samples["recorded"].append(recorded_rollout(env, bare_eps))
        samples["renderer"].append(bare_renderer(env, 1000))
        for config in configs:
            builds[config]["state"].append(timed_build(state_recipe(n), *config))
            builds[config]["image"].append(timed_build(image_recipe(n), *config))
    env.close()

    def med(rows: list[dict], key: str) -> float:
        return statistics.median(r[key] for r in rows)

    bare = {k: med(samples["bare"], k) for k in samples["bare"][0]}
    recorded = {k: med(samples["recorded"], k) for k in samples["recorded"][0]}
    renderer = {k: med(samples["renderer"], k) for k in samples["renderer"][0]}
    rows = []
    for (backend, workers), runs in builds.items():
        t_state = statistics.median(w for w, _ in runs["state"])
        t_image = statistics.median(w for w, _ in runs["image"])
        c_state = statistics.median(c for _, c in runs["state"])
        c_image = statistics.median(c for _, c in runs["image"])
        render_s = max(t_image - t_state, 1e-9)  # an image build re-collects, then renders
        rows.append(
            {
                "backend": backend,
                "workers": workers,
                "state_build_s": t_state,
                "state_build_all_s": [w for w, _ in runs["state"]],
                "episodes_per_s": n / t_state,
                "episodes_per_s_per_worker": n / t_state / workers,
                "state_vs_bare_per_worker": n / t_state / workers / bare["episodes_per_s"],
                "state_cpu_s_per_episode": c_state / n,
                "image_build_s": t_image,
                "image_build_all_s": [w for w, _ in runs["image"]],
                "image_episodes_per_s": n / t_image,
                "image_cpu_s_per_episode": c_image / n,
                "frames_per_s": frames / render_s,
                "render_vs_bare_renderer": frames / render_s / renderer["frames_per_s"],
            }
        )
    by = {(r["backend"], r["workers"]): r for r in rows}
    one, two = by[("local", 1)], by[("local", 2)]
    ratios = {
        "state_build_1_worker_vs_bare_rollout": one["state_vs_bare_per_worker"],
        "state_build_1_worker_vs_collect_rollout": one["episodes_per_s"]
        / recorded["episodes_per_s"],
        "collect_rollout_vs_bare_rollout": recorded["episodes_per_s"] / bare["episodes_per_s"],
        "image_build_2_vs_1_workers": one["image_build_s"] / two["image_build_s"],
        "state_build_2_vs_1_workers": one["state_build_s"] / two["state_build_s"],
        "render_1_worker_vs_bare_renderer": one["render_vs_bare_renderer"],
        "image_cpu_per_episode_2_vs_1_workers": two["image_cpu_s_per_episode"]
        / one["image_cpu_s_per_episode"],
    }
    best_rate = max(r["image_episodes_per_s"] for r in rows if r["backend"] == "local")
    estimate = {
        "what": "ESTIMATE, not a measured 1x build: episodes / (best measured image-build "
        f"episodes/s of {n}-episode builds on this machine, local backend)",
        "image_episodes_per_s": best_rate,
        "fetch_push_image_medium_1x_min": EPISODES_1X / best_rate / 60,
        "fetch_push_image_10x_h": EPISODES_10X / best_rate / 3600,
        # The other load takes cores from the builds; with both cores to itself a build could
        # at best spread its measured CPU time over them.
        "cpu_bound_what": "ESTIMATE: 1-worker image-build CPU seconds per episode x episodes / "
        f"{os.cpu_count()} cores (perfect scaling, no other load)",
        "cpu_bound_1x_min": one["image_cpu_s_per_episode"] * EPISODES_1X / os.cpu_count() / 60,
        "bare_cpu_bound_1x_min": (bare["cpu_s_per_episode"] + 51e-3 * renderer["cpu_ms_per_frame"])
        * EPISODES_1X
        / os.cpu_count()
        / 60,
    }
    print(
        f"load average at the repeats' starts: {', '.join(f'{x:.1f}' for x in load)} "
        f"({os.cpu_count()} CPUs; wall-clock ratios depend on the other load)"
    )
    print(
        f"bare rollout (1 process): {bare['episodes_per_s']:.1f} episodes/s "
        f"({bare['cpu_s_per_episode'] * 1e3:.0f} CPU ms/episode); collect.rollout "
        f"{recorded['episodes_per_s']:.1f} ({recorded['cpu_s_per_episode'] * 1e3:.0f}); "
        f"bare renderer {renderer['frames_per_s']:.0f} frames/s "
        f"({renderer['cpu_ms_per_frame']:.2f} CPU ms/frame)"
    )
    print(
        f"{'backend':<8}{'workers':>8}{'state ep/s':>11}{'/worker':>9}{'vs bare':>8}"
        f"{'CPU ms/ep':>10}{'image s':>9}{'image ep/s':>11}{'CPU ms/ep':>10}{'frames/s':>9}"
        f"{'vs bare':>8}"
    )
    for r in rows:
        print(
            f"{r['backend']:<8}{r['workers']:>8}{r['episodes_per_s']:>11.1f}"
            f"{r['episodes_per_s_per_worker']:>9.1f}{r['state_vs_bare_per_worker']:>8.2f}"
            f"{r['state_cpu_s_per_episode'] * 1e3:>10.0f}{r['image_build_s']:>9.1f}"
            f"{r['image_episodes_per_s']:>11.2f}{r['image_cpu_s_per_episode'] * 1e3:>10.0f}"
            f"{r['frames_per_s']:>9.0f}{r['render_vs_bare_renderer']:>8.2f}"
        )
    for key, value in ratios.items():
        print(f"  {key}: {value:.2f}")
    print(
        f"ESTIMATE from {best_rate:.2f} image episodes/s: 1x set ({EPISODES_1X:,} episodes) "
        f"{estimate['fetch_push_image_medium_1x_min']:.0f} min, 10x set "
        f"{estimate['fetch_push_image_10x_h']:.1f} h; CPU-bound on {os.cpu_count()} idle cores: "
        f"{estimate['cpu_bound_1x_min']:.0f} min (bare rollout + bare renderer alone: "
        f"{estimate['bare_cpu_bound_1x_min']:.0f} min)"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {
                "episodes": n,
                "repeats": args.repeats,
                "cpus": os.cpu_count(),
                "load_average_at_repeat_start": load,
                "bare_rollout": bare,
                "collect_rollout": recorded,
                "bare_renderer": renderer,
                "rows": rows,
                "ratios": ratios,
                "estimate": estimate,
                "laeo": laeo_data.__version__,
                "machine": machine_record(),
            },
            indent=2,
        )
    )
    print(f"wrote {args.out}")
    if args.out.resolve() == RESULTS.resolve():  # the planner's rates derive from this file
        from laeo_algo.experiments.rates import write_machine_rates

        print(f"wrote {write_machine_rates()}")


if __name__ == "__main__":
    main()
