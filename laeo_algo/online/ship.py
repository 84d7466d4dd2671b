"""Ship an online run: its actors (in a smaller dtype), config, curve and command, no checkpoint.

A run folder of :func:`laeo_algo.online.train_online` holds the whole train state and the replay
buffer (tens of MB); a shipped run under ``datasets/agents/<task>/<run>/`` keeps only what the
``policy`` behaviour of a recipe rolls out (``actors/env*.npz``) and what documents it
(``curve.json``: the config, the commands, the trainer's success curve, timings). Weights saved
in float32 by the trainer are written in ``dtype`` (float16 halves them) and **every shipped
actor is evaluated again** with the trainer's protocol (mode policy, ``eval_episodes`` from reset
seed ``eval_seed``), so the shipped curve describes the shipped files; the trainer's own curve
is kept beside it (``trainer_points``).

``add=True`` adds a rerun's actors to an already shipped run (e.g. earlier checkpoints, shipped
later): the rerun must be the same run (task, seed, config, goal and every evaluator point the
two share, wall times aside), and each checkpoint both hold must come out byte-identical, so a
trainer that did not repeat the run is refused rather than mixed in.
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
    add: bool = False,
) -> dict[str, Any]:
    """Copy a finished (or partial) online run's actors and curve to ``dest`` (see the module
    docstring); returns the shipped ``curve.json`` document. ``picture`` also draws the curve
    to ``curve.png`` (needs matplotlib). ``until`` ships only the actors up to that many env
    steps and ``since`` only those from that many env steps on (the run's other points stay in
    ``trainer_points``). ``add`` keeps ``dest``'s shipped actors and adds these (see the module
    docstring). ``dest`` is replaced atomically (written beside it, then renamed)."""
    import gymnasium as gym

    import laeo_data  # noqa: F401  (registers the LAEO envs)

    run_dir, dest = Path(run_dir), Path(dest)
    doc = _read_curve(run_dir)
    if dtype not in ("float16", "float32"):
        raise ValueError(f"dtype must be float16 or float32, got {dtype!r}")
    cfg = doc["config"]
    existing = _shipped_to_add_to(dest, doc, dtype) if add else None
    shipped_at = {p["env_steps"]: p for p in existing["points"]} if existing else {}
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
        digest = fileio.sha256_file(target)
        before = shipped_at.get(point["env_steps"])
        if before is not None:
            if before["sha256"] != digest:
                shutil.rmtree(tmp, ignore_errors=True)
                raise ValueError(
                    f"{run_dir}: its actor at {point['env_steps']} env steps differs from the one "
                    f"shipped in {dest} (sha256 {digest[:12]} vs {before['sha256'][:12]}): the "
                    "rerun did not repeat the shipped run there, so its actors cannot be added"
                )
            points.append(before)  # the same file: the same evaluation
            continue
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
                "sha256": digest,
            }
        )
    env.close()
    goals.close()
    added = None
    if existing is not None:
        added = {"env_steps": [p["env_steps"] for p in chosen], "timing": doc["timing"]}
        mine = {p["env_steps"] for p in points}
        for p in existing["points"]:
            if p["env_steps"] not in mine:
                shutil.copy2(dest / p["policy"], tmp / p["policy"])
                points.append(p)
        points.sort(key=lambda p: p["env_steps"])
        if existing["run_env_steps"] >= doc["points"][-1]["env_steps"]:
            doc = {**doc, "points": existing["trainer_points"], "timing": existing["timing"]}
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
        "env_steps": points[-1]["env_steps"],
        "grad_steps": points[-1]["grad_steps"],
        "run_env_steps": doc["points"][-1]["env_steps"],
    }
    if existing is not None:
        # each addition: which checkpoints came from which (re)run, and its timing
        shipped["added"] = [*existing.get("added", []), added]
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


def _shipped_to_add_to(dest: Path, doc: dict[str, Any], dtype: str) -> dict[str, Any]:
    """``dest``'s shipped curve, checked to come from the same run as ``doc`` (the rerun)."""
    try:
        shipped = json.loads((dest / CURVE_NAME).read_text())
    except FileNotFoundError:
        raise ValueError(
            f"{dest}: no shipped run to add to (ship it first, without add / --add)"
        ) from None
    if shipped.get("kind") != SHIPPED_KIND:
        raise ValueError(f"{dest / CURVE_NAME}: not a shipped run's curve")
    for key in ("task", "seed", "config", "goal", "eval_seed"):
        if shipped.get(key) != doc.get(key):
            raise ValueError(
                f"{dest}: shipped from another run ({key} {shipped.get(key)!r} vs "
                f"{doc.get(key)!r}); add only a rerun of the same run"
            )
    if shipped.get("weights_dtype") != dtype:
        raise ValueError(f"{dest}: its actors are {shipped.get('weights_dtype')}, not {dtype}")

    def same(p: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in p.items() if k != "wall_s"}

    theirs = {p["env_steps"]: same(p) for p in shipped["trainer_points"]}
    for p in doc["points"]:
        if p["env_steps"] in theirs and theirs[p["env_steps"]] != same(p):
            raise ValueError(
                f"{dest}: the rerun's evaluation at {p['env_steps']} env steps differs from the "
                f"shipped run's ({same(p)} vs {theirs[p['env_steps']]}): not a repeat of it"
            )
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
