"""Ship an online run: its actors (in a smaller dtype), config, curve and command, no checkpoint.

A run folder of :func:`laeo_algo.online.train_online` holds the whole train state and the replay
buffer (tens of MB); a shipped run under ``datasets/agents/<task>/<run>/`` keeps only what the
``policy`` behaviour of a recipe rolls out (``actors/env*.npz``) and what documents it
(``curve.json``: the config, the commands, the trainer's success curve, timings). Weights saved
in float32 by the trainer are written in ``dtype`` (float16 halves them) and **every shipped
actor is evaluated again** with the trainer's protocol (mode policy, ``eval_episodes`` from reset
seed ``eval_seed``), so the shipped curve describes the shipped files; the trainer's own curve
is kept beside it (``trainer_points``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from laeo_algo.evaluate import evaluate
from laeo_algo.online.trainer import ACTORS_DIR, CURVE_NAME, KIND
from laeo_data import fileio
from laeo_data.goals import ExpertGoals, goal_conditioned
from laeo_data.policy_npz import NpzPolicy, save_policy

SHIPPED_KIND = "laeo_algo.online.shipped"
CURVE_PICTURE = "curve.png"


def ship_run(
    run_dir: str | os.PathLike[str],
    dest: str | os.PathLike[str],
    *,
    dtype: str = "float16",
    progress: bool = True,
    picture: bool = True,
    until: int | None = None,
    since: int | None = None,
) -> dict[str, Any]:
    """Copy a finished (or partial) online run's actors and curve to ``dest`` (see the module
    docstring); returns the shipped ``curve.json`` document. ``picture`` also draws the curve
    to ``curve.png`` (needs matplotlib). ``until`` ships only the actors up to that many env
    steps and ``since`` only those from that many env steps on (the run's other points stay in
    ``trainer_points``). ``dest`` is replaced atomically
    (written beside it, then renamed)."""
    import gymnasium as gym

    import laeo_data  # noqa: F401  (registers the LAEO envs)

    run_dir, dest = Path(run_dir), Path(dest)
    doc = _read_curve(run_dir)
    if dtype not in ("float16", "float32"):
        raise ValueError(f"dtype must be float16 or float32, got {dtype!r}")
    cfg = doc["config"]
    env = gym.make(doc["task"])
    goals = ExpertGoals(env)  # per-reset goals, if an actor needs them (made on first use)
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / ACTORS_DIR).mkdir(parents=True)
    points = []
    chosen = [
        p
        for p in doc["points"]
        if (until is None or p["env_steps"] <= until) and (since is None or p["env_steps"] >= since)
    ]
    if not chosen:
        window = f"from {since} " if since is not None else ""
        window += f"up to {until} " if until is not None else ""
        raise ValueError(f"{run_dir}: no evaluation point {window}env steps")
    for point in tqdm(chosen, desc=f"ship {run_dir.name}", disable=not progress):
        # The reader's float32 copy of float32 or float16 weights is exact.
        source = NpzPolicy.load(run_dir / point["policy"])
        target = tmp / point["policy"]
        meta = {k: v for k, v in source.meta.items() if k not in ("format", "version")}
        save_policy(
            target,
            list(source.kernels),
            list(source.biases),
            obs_mean=source.obs_mean,
            obs_std=source.obs_std,
            goal=source.goal,
            meta={**meta, "shipped_dtype": dtype},
            dtype=dtype,
            goal_mode=source.goal_mode,
        )
        # A per-reset actor acts on each evaluation episode's own goal (laeo_data.goals).
        act, run_env = goal_conditioned(NpzPolicy.load(target), env, goals)
        res = evaluate(act, run_env, cfg["eval_episodes"], cfg["eval_seed"])
        points.append(
            {
                "env_steps": point["env_steps"],
                "grad_steps": point["grad_steps"],
                "success_rate": res.success_rate,
                "stderr": res.stderr,
                "episodes": res.episodes,
                "skipped": res.skipped,
                "policy": point["policy"],
                "sha256": fileio.sha256_file(target),
            }
        )
    env.close()
    goals.close()
    shipped = {
        "kind": SHIPPED_KIND,
        "task": doc["task"],
        "seed": doc["seed"],
        "config": cfg,
        "goal": doc["goal"],
        "eval_seed": doc["eval_seed"],
        "commands": doc["commands"],
        "weights_dtype": dtype,
        "points": points,
        "trainer_points": doc["points"],
        "timing": doc["timing"],
        "env_steps": chosen[-1]["env_steps"],
        "grad_steps": chosen[-1]["grad_steps"],
        "run_env_steps": doc["points"][-1]["env_steps"],
    }
    (tmp / CURVE_NAME).write_text(json.dumps(shipped, indent=1) + "\n")
    if picture:
        from laeo_algo.plot import plot_online_curve

        title = f"{doc['task']} seed {doc['seed']}: {dest.parent.name}/{dest.name}"
        plot_online_curve(shipped, tmp / CURVE_PICTURE, title)
    old = dest.with_name(dest.name + ".old")
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)
    return shipped


def _read_curve(run_dir: Path) -> dict[str, Any]:
    path = run_dir / CURVE_NAME
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{run_dir}: no {CURVE_NAME} (not an online run folder)") from None
    if doc.get("kind") != KIND or not doc.get("points"):
        raise ValueError(f"{path}: not an online run's curve with evaluation points")
    return doc
