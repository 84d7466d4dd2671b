"""Environment throughput: env steps/s and rendered frames/s per id, next to raw MuJoCo.

    python benchmarks/bench_envs.py [--steps 500] [--ids LAEO/FetchPush-v0 ...]

For each id, in the same process and run: the wrapped env's steps/s with random actions; raw
``mujoco.mj_step`` on the same model, converted to env steps (an env step is ``dt / timestep``
physics steps); for image ids, frames/s of the env's renderer and of a bare ``mujoco.Renderer``
(same model, size and camera). The ratios are the figure of merit: wrapper overhead must stay
small. Prints a table and writes ``benchmarks/results/bench_envs.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

# isort: off
import laeo_data  # first: it selects the headless GL backend before mujoco is imported

# isort: on
import gymnasium as gym
import mujoco
import numpy as np
from machine import machine_record

from laeo_data.envs.rendering import camera_preset

RESULTS = Path(__file__).parent / "results" / "bench_envs.json"


def _rate(fn, n: int) -> float:
    fn()  # warm up (first render creates the GL context)
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - start)


def bench_id(env_id: str, steps: int) -> dict:
    env = gym.make(env_id)
    base = env.unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    count = 0

    def env_step() -> None:
        nonlocal count
        count += 1
        _, _, _, truncated, _ = env.step(rng.uniform(-1, 1, size=4).astype(np.float32))
        if truncated:
            env.reset(seed=count)

    env_rate = _rate(env_step, steps)
    model, data = base.model, base.data
    # Seconds per env step: Fetch exposes dt; metaworld envs step frame_skip physics steps.
    dt = getattr(base, "dt", None) or model.opt.timestep * base._mw.frame_skip
    substeps = max(1, round(dt / model.opt.timestep))
    raw_data = mujoco.MjData(model)
    raw_data.qpos[:] = data.qpos
    # One call per env step, as the envs do it (nstep avoids timing Python call overhead).
    raw_rate = _rate(lambda: mujoco.mj_step(model, raw_data, nstep=substeps), steps)
    row = {
        "id": env_id,
        "substeps": substeps,
        "env_steps_per_s": env_rate,
        "raw_mj_step_env_equiv_per_s": raw_rate,
        "env_over_raw": env_rate / raw_rate,
    }
    if (
        getattr(base, "observation_kind", None) == "image"
        or env.observation_space.dtype == np.uint8
    ):
        camera = camera_preset(base.camera)
        ours = _rate(lambda: base.renderer.render(data), steps)
        raw = mujoco.Renderer(model, 64, 64)
        cam = mujoco.MjvCamera()
        camera.apply(cam)

        def raw_render() -> None:
            raw.update_scene(data, camera=cam)
            raw.render()

        raw_fps = _rate(raw_render, steps)
        raw.close()
        row |= {
            "frames_per_s": ours,
            "raw_renderer_frames_per_s": raw_fps,
            "render_over_raw": ours / raw_fps,
        }
    env.close()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--ids", nargs="*", default=list(laeo_data.ENV_IDS))
    args = parser.parse_args()
    rows = [bench_id(env_id, args.steps) for env_id in args.ids]
    header = f"{'id':<32} {'env st/s':>9} {'raw st/s':>9} {'ratio':>6} {'fps':>7} {'raw fps':>8} {'ratio':>6}"
    print(header)
    print("-" * len(header))
    for r in rows:
        render = (
            f"{r['frames_per_s']:>7.0f} {r['raw_renderer_frames_per_s']:>8.0f} {r['render_over_raw']:>6.2f}"
            if "frames_per_s" in r
            else f"{'-':>7} {'-':>8} {'-':>6}"
        )
        print(
            f"{r['id']:<32} {r['env_steps_per_s']:>9.0f} {r['raw_mj_step_env_equiv_per_s']:>9.0f} "
            f"{r['env_over_raw']:>6.2f} {render}"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "machine": platform.processor() or platform.machine(),
        "steps": args.steps,
        "mujoco": mujoco.__version__,
        "gl": __import__("os").environ.get("MUJOCO_GL"),
    }
    doc = {"meta": meta, "rows": rows, "machine": machine_record()}
    RESULTS.write_text(json.dumps(doc, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
