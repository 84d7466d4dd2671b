"""Online goal-conditioned contrastive RL (Eysenbach et al. 2022), the reference's data agent.

``train_online(task, seed=, out=, config=)`` runs, in one process:

* ``num_envs`` actors in lockstep on the task's own fixed goal (:func:`goal_state`) or, with
  ``goal = "per_reset"``, on each episode's own goal (the scripted expert's final state from
  that episode's reset: :mod:`laeo_data.goals`), sampling the current stochastic policy
  ``pi(.|s, g)`` (one batched jitted call per env step); every finished episode goes into the
  :class:`~laeo_algo.online.buffer.EpisodeBuffer`;
* the GCRL agent's update (:class:`laeo_algo.agents.gcrl.GCRLAgent`: LAEO's critic, NCE loss
  and hindsight sampler over the buffer, the (s, g) actor; the reference's ``random_goals``
  form of the actor loss; optionally its adaptive entropy,
  :class:`~laeo_algo.online.agent.OnlineGCRLAgent`) at ``grad_steps_per_env_step`` gradient
  steps per env step once the warm-up is stored;
* an evaluator every ``eval_every`` env steps: the actor is saved as an npz file
  (:mod:`laeo_data.policy_npz`), and that file's deterministic mode policy is evaluated with
  :func:`laeo_algo.evaluate.evaluate` (seeded resets from ``eval_seed``, pre-solved resets
  skipped), so the curve describes exactly the saved weights; then the success curve
  (``curve.json``) and a checkpoint (train state, buffer, counters, RNG) are written.

Everything happens in whole rounds (each actor runs one full episode), and a checkpoint is
written only between rounds, so a resumed run repeats an uninterrupted one bit for bit: the
reset seeds come from a numpy Generator whose state is saved, the policy's sampling keys are
``fold_in`` of the round and step counters, and the update's keys derive from its step.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from laeo_algo.agents.base import DataSpec, run_steps
from laeo_algo.checkpoint import read_checkpoint, restore_state, save_checkpoint
from laeo_algo.errors import RunError
from laeo_algo.evaluate import (
    EVAL_SEED,
    EVAL_SEED_SPAN,
    evaluate,
    evaluation_reset_options,
    make_env,
)
from laeo_algo.normalization import ObsNormalizer
from laeo_algo.online.agent import OnlineGCRLAgent, goal_mask
from laeo_algo.online.buffer import EpisodeBuffer
from laeo_algo.online.config import OnlineConfig, get_online_config
from laeo_algo.train import NonFiniteLossError
from laeo_data import fileio
from laeo_data.goals import ExpertGoals, expert_final_state, goal_conditioned, goal_varies_per_reset
from laeo_data.policy_npz import NpzPolicy, save_policy

KIND = "laeo_algo.online"
CURVE_NAME = "curve.json"
ACTORS_DIR = "actors"


# ----------------------------------------------------------------------------- the task
def check_task(env: gym.Env, task: str) -> tuple[int, int, int]:
    """``(horizon, obs_dim, action_dim)`` of a state task; a bad task raises ``RunError``."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise RunError(
            f"{task}: online training needs a state task (1-D Box observations), got "
            f"{obs_space}; image tasks are not supported"
        )
    if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
        raise RunError(f"{task}: online training needs 1-D Box actions, got {act_space}")
    horizon = env.spec.max_episode_steps if env.spec is not None else None
    if not horizon:
        raise RunError(f"{task}: the env has no time limit (max_episode_steps)")
    return int(horizon), int(obs_space.shape[0]), int(act_space.shape[0])


def goal_state(env: gym.Env, seed: int = 0, tries: int = 20) -> np.ndarray:
    """The task's fixed goal as a full state: the final state of a successful scripted-expert
    episode reset with ``seed`` (the next seeds if it fails; ``RunError`` after ``tries``).

    A state the dynamics reach with the task solved, so every dimension (velocities, fingers,
    block rotation) is in the range the critic sees in hindsight futures (docs/online.md).
    """
    for s in range(seed, seed + tries):
        obs, ok = expert_final_state(env, s)
        if ok:
            return obs
    raise RunError(f"the scripted expert did not end solved in {tries} resets from seed {seed}")


def actor_layers(actor_params: Any) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Kernels and biases of a state :class:`laeo_algo.networks.Actor`, input to output."""
    p = jax.device_get(actor_params)["params"]
    mlp = p["MLP_0"]
    names = sorted(mlp, key=lambda k: int(k.split("_")[1]))
    layers = [mlp[k] for k in names] + [p["Dense_0"]]
    return [np.asarray(x["kernel"]) for x in layers], [np.asarray(x["bias"]) for x in layers]


@partial(jax.jit, static_argnums=(0,))
def _sample_actions(
    agent: OnlineGCRLAgent,
    actor_params: Any,
    obs: jax.Array,
    goal: jax.Array,
    key: jax.Array,
    round_: jax.Array,
    t: jax.Array,
) -> jax.Array:
    """``a ~ pi(.|s, g)`` for the actors' ``obs (n, d)``; key = fold_in(fold_in(key, round), t)."""
    k = jax.random.fold_in(jax.random.fold_in(key, round_), t)
    x = jnp.concatenate([obs, jnp.broadcast_to(goal, obs.shape)], -1)
    return agent.actor.apply(actor_params, x).sample(k)


def _draw_seeds(rng: np.random.Generator, n: int) -> list[int]:
    """``n`` reset seeds for training episodes, none in the evaluation range."""
    out: list[int] = []
    while len(out) < n:
        s = int(rng.integers(0, 2**31 - 1))
        if not EVAL_SEED <= s < EVAL_SEED + EVAL_SEED_SPAN:
            out.append(s)
    return out


def collect_round(
    envs: list[gym.Env],
    policy: Any,
    seeds: list[int],
    options: dict[str, Any],
    horizon: int,
) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """One episode per env in lockstep; ``policy(obs (n, d), t) -> actions (n, a)``.

    Returns ``(obs (T+1, d), actions (T, a), any-step success)`` per env (an env that
    terminates early gives a shorter episode).
    """
    n = len(envs)
    first, _ = envs[0].reset(seed=seeds[0], options=options or None)
    d = first.shape[0]
    obs = np.zeros((n, horizon + 1, d), np.float32)
    obs[0, 0] = first
    for i in range(1, n):
        obs[i, 0] = envs[i].reset(seed=seeds[i], options=options or None)[0]
    space = envs[0].action_space
    acts = np.zeros((n, horizon, space.shape[0]), np.float32)
    lengths = np.full(n, horizon)
    success = np.zeros(n, bool)
    live = np.ones(n, bool)
    for t in range(horizon):
        a = np.clip(np.asarray(policy(obs[:, t], t), np.float32), space.low, space.high)
        for i in np.flatnonzero(live):
            o, _, term, trunc, info = envs[i].step(a[i])
            acts[i, t], obs[i, t + 1] = a[i], o
            success[i] |= bool(info.get("is_success", False))
            if term or (trunc and t + 1 < horizon):
                live[i], lengths[i] = False, t + 1
    return [(obs[i, : lengths[i] + 1], acts[i, : lengths[i]], bool(success[i])) for i in range(n)]


# ----------------------------------------------------------------------------- results
@dataclass
class OnlineResult:
    """What a run did: its folder, counters, evaluator curve and timings."""

    out: Path
    env_steps: int
    grad_steps: int
    curve: list[dict[str, Any]] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def final_success(self) -> float:
        """The evaluator's success rate at the last evaluation."""
        return float(self.curve[-1]["success_rate"]) if self.curve else float("nan")

    def costs(self) -> dict[str, float]:
        """Seconds per env step (actors, policy calls included) and per gradient step (NaN
        before the first; both include compilation)."""
        t = self.timing
        return {
            "s_per_env_step": t.get("actor_s", 0.0) / max(self.env_steps, 1),
            "s_per_grad_step": (
                t.get("train_s", 0.0) / self.grad_steps if self.grad_steps else float("nan")
            ),
            "eval_s": t.get("eval_s", 0.0),
            "wall_s": t.get("wall_s", 0.0),
        }


def _config_diff(mine: OnlineConfig, saved: dict[str, Any]) -> list[str]:
    """Fields in which a saved config differs from ``mine``, ignoring the run's length (which
    a resumed run may change); an unreadable saved config is one difference, ``config``."""
    try:
        theirs = OnlineConfig(**saved).to_dict()
    except (TypeError, ValueError):
        return ["config"]
    ours = mine.to_dict()
    flat = [(k, v, theirs.get(k)) for k, v in ours.items() if k not in ("agent", "env_steps")]
    flat += [(f"agent.{k}", v, theirs["agent"].get(k)) for k, v in ours["agent"].items()]
    return [k for k, a, b in flat if a != b]


# ----------------------------------------------------------------------------- the trainer
class _Run:
    """The state of one online run between rounds (see :func:`train_online`)."""

    def __init__(self, task: str, seed: int, out: Path, cfg: OnlineConfig) -> None:
        self.task, self.seed, self.out, self.cfg = task, int(seed), out, cfg
        self.envs = [make_env(task) for _ in range(cfg.num_envs)]
        self.eval_env = make_env(task)
        self.horizon, d, a = check_task(self.envs[0], task)
        self.options = evaluation_reset_options(self.eval_env)
        self.per_reset = cfg.goal == "per_reset"
        if not self.per_reset and goal_varies_per_reset(self.eval_env):
            raise RunError(
                f"{task}: its goal varies per reset (the env declares goal_per_reset); one fixed "
                "goal is wrong here: train with --set goal=per_reset"
            )
        # fixed: the actors' goal; per_reset: a reference goal (the buffer's success example,
        # the npz files' goal array), each episode acting on its own (laeo_data.goals).
        self.goal = goal_state(self.eval_env, cfg.goal_seed)
        self.goals = ExpertGoals(self.eval_env) if self.per_reset else None
        self.goal_unsolved = 0  # per_reset: training resets whose expert goal is not solved
        try:  # the dimensions a goal specifies (None: all of them)
            self.mask = goal_mask(cfg.agent.goal_dims, d)
        except ValueError as e:
            raise RunError(f"{task}: {e}") from None
        if self.mask is not None and self.per_reset:
            raise RunError(
                f"{task}: agent.goal_dims with goal=per_reset is not supported yet "
                "(the npz actor would have to mask each episode's goal); drop one of them"
            )
        self.spec = DataSpec((d,), a, False, 1)
        self.agent = OnlineGCRLAgent(cfg.agent, self.spec)
        self.buffer = EpisodeBuffer(cfg.capacity(self.horizon), self.horizon, d, a, self.goal[None])
        key = jax.random.PRNGKey(self.seed)
        k_init, self.actor_key = jax.random.split(key)
        self.state = self.agent.init(k_init)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 27]))
        self.normalizer: ObsNormalizer | None = None
        self.env_steps = self.grad_steps = self.rounds = 0
        self.train_start: int | None = None
        self.next_eval = 0
        self.curve: list[dict[str, Any]] = []
        self.last_metrics: dict[str, float] = {}
        self.commands: list[str] = []  # the command line of every session of the run
        self.timing = {"actor_s": 0.0, "train_s": 0.0, "eval_s": 0.0, "wall_s": 0.0}
        self._prepare()

    # --------------------------------------------------------------------- helpers
    def transform(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, np.float32) if self.normalizer is None else self.normalizer(x)

    def acting_goal(self) -> np.ndarray:
        """The goal the actors and the saved npz files act on: the fixed goal, or with
        ``agent.goal_dims`` the goal dimensions kept and the others at the standardisation
        mean (0 before the warm-up), so that standardised they are 0, as the agent's masked
        hindsight futures are."""
        if self.mask is None:
            return self.goal
        fill = self.normalizer.mean if self.normalizer is not None else np.zeros_like(self.goal)
        return np.where(self.mask > 0, self.goal, fill).astype(np.float32)

    def _prepare(self) -> None:
        """(Re)upload the buffer with the current transform; store the goal in the params."""
        self.buffer.set_transform(self.normalizer)
        self.state = self.agent.prepare(self.state, self.buffer.device_data())
        self.goal_in = jnp.asarray(self.transform(self.acting_goal()))

    def close(self) -> None:
        for env in [*self.envs, self.eval_env]:
            env.close()
        if self.goals is not None:
            self.goals.close()

    def actor_goals(self, seeds: list[int]) -> jax.Array:
        """The standardised goal of every actor's episode: the fixed goal, or (per_reset) the
        goal of each reset ``(seed, options)``, ``(num_envs, d)``."""
        if self.goals is None:
            return self.goal_in
        found = [self.goals.compute(s, self.options) for s in seeds]
        self.goal_unsolved += sum(not ok for _, ok in found)
        return jnp.asarray(self.transform(np.stack([g for g, _ in found])))

    # --------------------------------------------------------------------- one round
    def round(self) -> list[bool]:
        """Collect one episode per actor, store them, and take the gradient steps now owed."""
        t0 = time.perf_counter()
        params = self.state.params["actor"]
        r = jnp.int32(self.rounds)

        seeds = _draw_seeds(self.rng, self.cfg.num_envs)
        goal_in = self.actor_goals(seeds)

        def policy(obs: np.ndarray, t: int) -> np.ndarray:
            x = jnp.asarray(self.transform(obs))
            k = self.actor_key
            return np.asarray(_sample_actions(self.agent, params, x, goal_in, k, r, t))

        episodes = collect_round(self.envs, policy, seeds, self.options, self.horizon)
        for obs, acts, _ in episodes:
            self.buffer.add(obs, acts)
            self.env_steps += len(acts)
        self.rounds += 1
        t1 = time.perf_counter()
        self.timing["actor_s"] += t1 - t0
        if self.train_start is None and self.buffer.num_episodes >= self.cfg.warmup_episodes(
            self.horizon
        ):
            self.train_start = self.env_steps
            if self.cfg.agent.normalize_obs:  # frozen statistics of the warm-up episodes
                rows = np.concatenate(
                    [self.buffer.episode(i)[0] for i in range(self.buffer.num_episodes)]
                )
                self.normalizer = ObsNormalizer.from_observations(rows)
                self._prepare()
        self.train()
        self.timing["train_s"] += time.perf_counter() - t1
        return [ok for *_, ok in episodes]

    def train(self) -> None:
        """Run the gradient steps owed at this env step (whole jitted calls)."""
        if self.train_start is None:
            return
        spc = self.cfg.agent.steps_per_call
        owed = math.floor(self.cfg.grad_steps_per_env_step * (self.env_steps - self.train_start))
        data = self.buffer.device_data()
        while self.grad_steps + spc <= owed:
            self.state, metrics = run_steps(self.agent, self.state, data, spc)
            self.grad_steps += spc
            for k, v in metrics.items():
                if k.endswith("_loss") and not np.all(np.isfinite(np.asarray(v))):
                    raise NonFiniteLossError(
                        f"{k} became non-finite near gradient step {self.grad_steps} "
                        f"(env step {self.env_steps}); the last checkpoint in {self.out} is kept"
                    )
            self.last_metrics = {k: float(np.mean(np.asarray(v))) for k, v in metrics.items()}

    # --------------------------------------------------------------------- evaluation
    def policy_file(self) -> Path:
        return self.out / ACTORS_DIR / f"env{self.env_steps:09d}.npz"

    def evaluate_and_save(self) -> dict[str, Any]:
        """Save the actor, evaluate the saved file's mode policy, write curve and checkpoint."""
        t0 = time.perf_counter()
        kernels, biases = actor_layers(self.state.params["actor"])
        dt = self.cfg.weights_dtype
        mean, std = (
            (self.normalizer.mean, self.normalizer.std)
            if self.normalizer is not None
            else (np.zeros_like(self.goal), np.ones_like(self.goal))
        )
        policy = NpzPolicy(
            tuple(np.asarray(k, dt).astype(np.float32) for k in kernels),
            tuple(np.asarray(b, dt).astype(np.float32) for b in biases),
            mean,
            std,
            self.acting_goal(),
            goal_mode=self.cfg.goal,
        )
        act, env = goal_conditioned(policy, self.eval_env, self.goals)
        res = evaluate(act, env, self.cfg.eval_episodes, self.cfg.eval_seed)
        path = self.policy_file()
        point = {
            "env_steps": self.env_steps,
            "grad_steps": self.grad_steps,
            "success_rate": res.success_rate,
            "stderr": res.stderr,
            "episodes": res.episodes,
            "skipped": res.skipped,
            "wall_s": round(self.timing["wall_s"], 3),
            "policy": str(path.relative_to(self.out)),
        }
        if self.per_reset:  # evaluated episodes whose expert goal did not end solved
            point["goal_unsolved"] = env.unsolved
        meta = {"task": self.task, "seed": self.seed, "min_std": self.cfg.agent.min_std}
        meta.update({k: point[k] for k in ("env_steps", "grad_steps", "success_rate", "stderr")})
        save_policy(
            path,
            kernels,
            biases,
            obs_mean=mean,
            obs_std=std,
            goal=self.acting_goal(),
            meta=meta,
            dtype=dt,
            goal_mode=self.cfg.goal,
        )
        self.curve.append(point)
        self.next_eval = (self.env_steps // self.cfg.eval_every + 1) * self.cfg.eval_every
        self.timing["eval_s"] += time.perf_counter() - t0
        self.write_curve()
        self.save()
        return point

    def write_curve(self) -> None:
        doc = {
            "kind": KIND,
            "task": self.task,
            "seed": self.seed,
            "config": self.cfg.to_dict(),
            "goal": self.goal.tolist(),
            **({"goal_unsolved": self.goal_unsolved} if self.per_reset else {}),
            "eval_seed": self.cfg.eval_seed,
            "commands": self.commands,
            "points": self.curve,
            "timing": {k: round(v, 3) for k, v in self.timing.items()},
        }
        fileio.atomic_write(self.out / CURVE_NAME, json.dumps(doc, indent=1) + "\n")

    # --------------------------------------------------------------------- checkpoints
    def meta(self, buffer_name: str) -> dict[str, Any]:
        return {
            "kind": KIND,
            "agent": OnlineGCRLAgent.name,
            "task": self.task,
            "seed": self.seed,
            "config": self.cfg.to_dict(),
            "spec": self.spec.to_dict(),
            "env_steps": self.env_steps,
            "grad_steps": self.grad_steps,
            "rounds": self.rounds,
            "train_start": self.train_start,
            "next_eval": self.next_eval,
            "rng": self.rng.bit_generator.state,
            "obs_norm": None if self.normalizer is None else self.normalizer.to_dict(),
            "goal": self.goal.tolist(),
            "goal_unsolved": self.goal_unsolved,
            "buffer": buffer_name,
            "curve": self.curve,
            "timing": self.timing,
            "commands": self.commands,
        }

    def save(self) -> None:
        """Buffer file first (a new name), then the checkpoint naming it, then old buffers go."""
        name = f"buffer-{self.env_steps:09d}.npz"
        fileio.atomic_write(self.out / name, self.buffer.to_bytes())
        save_checkpoint(self.out, self.state, self.meta(name))
        for old in self.out.glob("buffer-*.npz"):
            if old.name != name:
                old.unlink(missing_ok=True)

    def restore(self) -> bool:
        """Continue from ``out``'s checkpoint if there is one; ``RunError`` if it is another run."""
        if not (self.out / "checkpoint.msgpack").exists():
            return False
        meta, raw = read_checkpoint(self.out)
        if meta.get("kind") != KIND:
            raise RunError(
                f"{self.out}: holds a checkpoint that is not an online run; use another --out"
            )
        diff = [k for k in ("task", "seed") if meta.get(k) != getattr(self, k)]
        diff += _config_diff(self.cfg, meta.get("config", {}))
        if diff:
            raise RunError(
                f"{self.out}: its checkpoint is of another run (different {', '.join(diff)}); "
                "use another --out or the same task, seed and config"
            )
        self.state = restore_state(self.state, raw)
        self.buffer.load_bytes((self.out / meta["buffer"]).read_bytes())
        self.rng.bit_generator.state = meta["rng"]
        for k in ("env_steps", "grad_steps", "rounds", "train_start", "next_eval"):
            setattr(self, k, meta[k])
        self.normalizer = (
            None if meta["obs_norm"] is None else ObsNormalizer.from_dict(meta["obs_norm"])
        )
        self.goal_unsolved = int(meta.get("goal_unsolved", 0))
        self.curve = list(meta["curve"])
        self.commands = list(meta.get("commands", []))
        self.timing = {k: float(v) for k, v in meta["timing"].items()}
        self._prepare()
        return True


def train_online(
    task: str,
    *,
    seed: int = 0,
    out: str | Path,
    config: str | OnlineConfig = "small",
    env_steps: int | None = None,
    resume: bool = True,
    progress: bool = True,
    command: str | None = None,
) -> OnlineResult:
    """Train online GCRL on ``task`` (a state ``LAEO/...`` or other gymnasium id) into ``out``.

    ``config``: a preset name (``small``, ``paper``) or an :class:`OnlineConfig`;
    ``env_steps`` overrides its length. With ``resume`` (default) an existing checkpoint of the
    same task, seed and config (the length may differ) is continued; otherwise an existing
    checkpoint is an error. ``command`` (the command line of this session) is appended to
    ``curve.json``'s ``commands``. Returns an :class:`OnlineResult`; ``out`` holds ``curve.json``,
    ``actors/env*.npz`` (one per evaluation), ``checkpoint.msgpack`` and ``buffer-*.npz``.
    """
    from tqdm.auto import tqdm

    cfg = get_online_config(config)
    if env_steps is not None:
        cfg = cfg.replace(env_steps=int(env_steps))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(task, seed, out, cfg)
    try:
        if (out / "checkpoint.msgpack").exists() and not resume:
            raise RunError(f"{out}: already holds a checkpoint; pass resume=True or another out")
        run.restore()
        if command is not None:
            run.commands.append(command)
        bar = tqdm(
            total=cfg.env_steps,
            initial=min(run.env_steps, cfg.env_steps),
            unit="env step",
            desc=task,
            disable=not progress,
            dynamic_ncols=True,
        )
        start = time.perf_counter() - run.timing["wall_s"]
        with bar:
            if run.env_steps == 0 and not run.curve:
                run.evaluate_and_save()
            while run.env_steps < cfg.env_steps:
                before = run.env_steps
                solved = run.round()
                run.timing["wall_s"] = time.perf_counter() - start
                if run.env_steps >= run.next_eval or run.env_steps >= cfg.env_steps:
                    run.evaluate_and_save()
                acc = run.last_metrics.get("critic_acc")
                postfix = {  # in this order (keyword arguments would be sorted)
                    "grad": run.grad_steps,
                    "eval": f"{run.curve[-1]['success_rate']:.0%}",
                    "actors": f"{np.mean(solved):.0%}",
                    "critic_acc": "-" if acc is None else f"{acc:.2f}",
                    "buffer": run.buffer.num_episodes,
                }
                bar.set_postfix(postfix, refresh=False)
                bar.update(min(run.env_steps, cfg.env_steps) - min(before, cfg.env_steps))
        return OnlineResult(out, run.env_steps, run.grad_steps, list(run.curve), dict(run.timing))
    finally:
        run.close()
