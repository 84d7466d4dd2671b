"""Episodes: the policy models (v1 noise, v2 behaviour, v3 saved actors) and their rollouts.

Every episode ``i`` of a recipe draws its reset seed, its policy parameters and its action noise
from ``SeedSequence([recipe_seed, i])`` (:func:`episode_streams`), so any subset of a stream can
be collected on its own: sharding (:mod:`laeo_data.shards`) and the fingerprint check rebuild
exactly the episodes a build records.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from laeo_data.behaviour import BehaviourModel
from laeo_data.format.schema import SPLIT_FIELDS
from laeo_data.goals import ExpertGoals, goal_varies_per_reset
from laeo_data.policy_behaviour import PolicyBehaviour

#: Success-example rollouts use the recipe seed plus this, so they never coincide with episodes.
EXPERT_SEED_OFFSET = 1_000_003

#: Per-episode policy parameters recorded in every dataset (in this order).
POLICY_PARAM_NAMES: tuple[str, ...] = (
    "gaussian_std",
    "random_action_prob",
    "noise_correlation",
    "action_bias",
)


@dataclass(frozen=True)
class NoiseSchedule:
    """Ranges from which each episode draws its noise level, uniformly and independently.

    One dataset so holds behaviour of many skill levels, as the paper's rolled-out training
    checkpoints did: ``gaussian_std`` is the std of noise added to the expert action,
    ``random_action_prob`` the chance that a step's action is uniform random instead, and
    ``noise_correlation`` the AR(1) coefficient of the Gaussian noise (correlated noise makes the
    arm drift away for several steps, as an undertrained policy does), and ``action_bias`` the
    size of a constant offset along the recipe's ``bias_direction``. Zero-mean noise leaves the
    data's average action equal to the expert's, so behavioural cloning would recover the expert;
    a systematic bias is what makes a partially trained policy worse than its best episodes.
    """

    gaussian_std: tuple[float, float] = (0.0, 0.0)
    random_action_prob: tuple[float, float] = (0.0, 0.0)
    noise_correlation: tuple[float, float] = (0.0, 0.0)
    action_bias: tuple[float, float] = (0.0, 0.0)
    bias_direction: tuple[float, ...] = ()

    @classmethod
    def from_dict(cls, spec: dict[str, Sequence[float]]) -> NoiseSchedule:
        known = (*POLICY_PARAM_NAMES, "bias_direction")
        unknown = set(spec) - set(known)
        if unknown:
            raise ValueError(f"unknown noise parameters {sorted(unknown)}; known: {list(known)}")
        ranges: dict[str, Any] = {}
        direction = np.asarray(spec.get("bias_direction", ()), dtype=np.float64)
        if direction.size:
            if not np.isfinite(direction).all() or np.linalg.norm(direction) == 0:
                raise ValueError("noise bias_direction must be a finite, non-zero vector")
            ranges["bias_direction"] = tuple(direction / np.linalg.norm(direction))
        for key, value in spec.items():
            if key == "bias_direction":
                continue
            lo, hi = (float(v) for v in value)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"noise range {key}={value} must satisfy 0 <= low <= high")
            ranges[key] = (lo, hi)
        if ranges.get("noise_correlation", (0, 0))[1] >= 1.0:
            raise ValueError("noise_correlation must stay below 1")
        if ranges.get("action_bias", (0, 0))[1] > 0 and "bias_direction" not in ranges:
            raise ValueError("noise action_bias needs a bias_direction")
        return cls(**ranges)

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One episode's parameters, ordered as :data:`POLICY_PARAM_NAMES`."""
        ranges = (
            self.gaussian_std,
            self.random_action_prob,
            self.noise_correlation,
            self.action_bias,
        )
        return np.array([rng.uniform(lo, hi) for lo, hi in ranges], dtype=np.float64)

    def bias_vector(self, magnitude: float, action_dim: int) -> np.ndarray:
        """The constant action offset of an episode with ``action_bias = magnitude``."""
        if not self.bias_direction:
            return np.zeros(action_dim)
        if len(self.bias_direction) != action_dim:
            raise ValueError(
                f"bias_direction has {len(self.bias_direction)} entries, the env's actions {action_dim}"
            )
        return magnitude * np.asarray(self.bias_direction)

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the ``policy_params`` columns an episode records."""
        return POLICY_PARAM_NAMES

    def continuous_ranges(self) -> dict[int, tuple[float, float]]:
        """``policy_params`` column -> (low, high) of every per-episode range."""
        ranges = (self.gaussian_std, self.random_action_prob, self.noise_correlation)
        return {i: r for i, r in enumerate((*ranges, self.action_bias)) if r[1] > r[0]}

    def episode(
        self, rng: np.random.Generator, action_dim: int
    ) -> tuple[np.ndarray, np.ndarray, None]:
        """One episode's ``policy_params``, constant action offset and (no) action transform."""
        params = self.draw(rng)
        return params, self.bias_vector(params[3], action_dim), None


#: What decides an episode's actions: v1 noise around the expert, v2 emulated checkpoints, or
#: v3 saved actors of an online agent.
PolicyModel = NoiseSchedule | BehaviourModel | PolicyBehaviour


def policy_model(noise: dict[str, Any], behaviour: dict[str, Any] | None = None) -> PolicyModel:
    """The policy model a recipe declares (``behaviour`` if it has one, else ``noise``); a
    behaviour of ``"kind": "policy"`` rolls out saved actors, any other emulated checkpoints."""
    if behaviour:
        if noise:
            raise ValueError(
                "a recipe declares either 'noise' (v1) or 'behaviour' (v2, v3), not both"
            )
        kind = behaviour.get("kind", "checkpoints")
        if kind == "policy":
            return PolicyBehaviour.from_dict(behaviour)
        if kind != "checkpoints":
            raise ValueError(
                f"behaviour kind must be 'checkpoints' (emulated, v2) or 'policy' (saved "
                f"actors, v3), got {kind!r}"
            )
        return BehaviourModel.from_dict({k: v for k, v in behaviour.items() if k != "kind"})
    return NoiseSchedule.from_dict(noise)


def episode_streams(seed: int, episode: int) -> tuple[int, np.random.Generator]:
    """The reset seed and the policy RNG of one episode of a recipe seeded ``seed``."""
    seq = np.random.SeedSequence([seed, episode])
    reset_seed = int(seq.generate_state(1, dtype=np.uint32)[0])
    return reset_seed, np.random.default_rng(seq.spawn(1)[0])


def rollout(
    env: Any,
    reset_seed: int,
    params: np.ndarray,
    rng: np.random.Generator,
    *,
    bias: np.ndarray | None = None,
    transform: Any = None,
    actor: Any = None,
    reset_options: dict[str, Any] | None = None,
    stop_after_success: int | None = None,
) -> dict[str, np.ndarray]:
    """Run one episode of the env's scripted expert (or of ``actor``) with the given noise.

    Returns per-episode arrays: ``observations`` (state vectors, T+1), ``actions`` (T),
    ``success`` (T+1), ``qpos``/``qvel`` (T+1). ``stop_after_success=k`` ends the episode k steps
    after the first success (used for success-example rollouts only). ``transform(action, t)``
    (a v2 checkpoint's systematic errors) maps the expert's action before noise is added.
    ``actor(obs)`` (a v3 saved policy) replaces the expert: its action gets the same noise.
    ``reset_options`` go to ``env.reset`` (v3: the online agent's evaluator's options).
    """
    from laeo_data.envs import scripted_expert

    base = env.unwrapped
    gaussian_std, random_prob, rho = (float(p) for p in params[:3])
    bias = np.zeros(env.action_space.shape) if bias is None else bias
    if actor is None:
        expert = scripted_expert(env)
    else:
        expert = _ActorAsExpert(actor)
    obs, info = env.reset(seed=reset_seed, options=reset_options)
    expert.reset()
    low, high = env.action_space.low, env.action_space.high
    # ``rng.uniform(low, high)`` with array bounds costs ~12 us a call (argument broadcasting);
    # it computes ``low + (high - low) * next_double`` in float64, which these reproduce bit for
    # bit from ``rng.random`` (the stream fingerprints check it), at ~1.5 us.
    uniform_low = np.asarray(low, dtype=np.float64)
    uniform_range = np.subtract(np.asarray(high, dtype=np.float64), uniform_low)
    uniform_shape = np.broadcast(uniform_low, uniform_range).shape
    # Grouped as the per-step expression ``rho * noise + sqrt(1 - rho**2) * std * gauss`` was.
    innovation = np.sqrt(1.0 - rho**2) * gaussian_std
    noise = np.zeros(env.action_space.shape)
    # The env's observation is its state vector: record it instead of computing it twice.
    obs_is_state = observation_is_state(env)
    states, actions, success, qposes, qvels = [], [], [], [], []

    def record(obs: Any, info: dict[str, Any]) -> None:
        states.append(obs if obs_is_state else base.state())
        success.append(bool(info["is_success"]))
        qpos, qvel = base.sim_state()
        qposes.append(qpos)
        qvels.append(qvel)

    record(obs, info)
    first_success = 0 if success[-1] else None
    while True:
        action = np.asarray(expert(obs, info), dtype=np.float64)
        if transform is not None:
            action = transform(action, len(actions))
        # Draw every random number every step, whatever the parameters, so episodes with
        # different noise levels consume their streams identically.
        gauss = rng.standard_normal(action.shape)
        uniform_action = uniform_low + uniform_range * rng.random(uniform_shape)
        take_random = rng.random() < random_prob
        noise = rho * noise + innovation * gauss
        action = uniform_action if take_random else action + noise + bias
        action = np.clip(action, low, high).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        record(obs, info)
        if first_success is None and success[-1]:
            first_success = len(actions)
        done_early = (
            stop_after_success is not None
            and first_success is not None
            and len(actions) >= first_success + stop_after_success
        )
        if terminated or truncated or done_early:
            break
    return {
        "observations": np.asarray(states, dtype=np.float32),
        "actions": np.asarray(actions, dtype=np.float32),
        "success": np.asarray(success, dtype=bool),
        "qpos": np.asarray(qposes, dtype=np.float64),
        "qvel": np.asarray(qvels, dtype=np.float64),
        "reset_seed": np.int64(reset_seed),
        "policy_params": np.asarray(params, dtype=np.float64),
    }


class _ActorAsExpert:
    """A saved policy behind the scripted expert's call signature ``(obs, info) -> action``."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor

    def reset(self) -> None:
        pass

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return self.actor(obs)


#: Wrappers that ``gym.make`` adds and that hand the env's observation through unchanged.
_PASS_THROUGH_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def observation_is_state(env: Any) -> bool:
    """Whether ``env``'s observations are exactly its ``state()`` vectors (the LAEO state envs
    declare it; any other wrapper in between may change them, so then they are not)."""
    while env is not env.unwrapped:
        if type(env).__name__ not in _PASS_THROUGH_WRAPPERS:
            return False
        env = env.env
    return bool(getattr(env, "_observation_is_state", False))


def collect_episodes(
    env: Any,
    seed: int,
    indices: Iterable[int],
    noise: PolicyModel,
    *,
    stop_after_success: int | None = None,
) -> list[dict[str, np.ndarray]]:
    """Episodes ``indices`` of the stream seeded ``seed``, each exactly as a build collects it.

    Any subset can be collected on its own (every episode has its own seed stream); the
    fingerprint check (:mod:`laeo_data.fingerprint`) uses this to rebuild a few episodes.
    """
    saved_actors = isinstance(noise, PolicyBehaviour)
    goals = None
    if saved_actors:  # once per call: every checkpoint's actor must fit the env
        shape = (env.observation_space.shape[0], env.action_space.shape[0])
        noise.check_env(*shape, goal_per_reset=goal_varies_per_reset(env))
        if noise.any_per_reset:  # the expert's final state of each reset, in a copy of env
            goals = ExpertGoals(env, cache_size=0)
    episodes = []
    try:
        for index in indices:
            reset_seed, rng = episode_streams(seed, index)
            params, bias, transform = noise.episode(rng, env.action_space.shape[0])
            actor, options = None, None
            if saved_actors:
                options = dict(noise.reset_options) or None
                goal = None
                if goals is not None and noise.needs_goal(params):
                    goal = goals(reset_seed, options)
                actor = noise.actor(params, goal)
            episodes.append(
                rollout(
                    env,
                    reset_seed,
                    params,
                    rng,
                    bias=bias,
                    transform=transform,
                    actor=actor,
                    reset_options=options,
                    stop_after_success=stop_after_success,
                )
            )
    finally:
        if goals is not None:
            goals.close()
    return episodes


def render_states(env: Any, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Images of stored states, as the image env would observe them."""
    base = env.unwrapped
    env.reset(seed=0)
    many = getattr(base, "_render_stored_states", None)
    if many is not None:  # one state save/restore for the whole shard, not one per frame
        return many(qpos, qvel)
    frames = [base.render_state(qp, qv) for qp, qv in zip(qpos, qvel, strict=True)]
    return np.asarray(frames, dtype=np.uint8)


def flatten(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Episode dicts (as :func:`rollout` returns them) as flat arrays, one key per Split field.

    Per-step arrays are concatenated, per-episode values stacked, and ``lengths`` counts each
    episode's actions; the fields and dtypes are the file format's (:mod:`laeo_data.format.schema`).
    """
    out: dict[str, np.ndarray] = {}
    # Per-step fields first, then per-episode ones (the order shard files have always had).
    for fld in sorted(SPLIT_FIELDS, key=lambda f: f.rows == "episode"):
        key = _EPISODE_KEYS.get(fld.attr or "", fld.attr)
        if fld.attr == "lengths":
            out["lengths"] = np.array([len(ep["actions"]) for ep in episodes], dtype=np.int64)
        elif key is not None and key in episodes[0]:
            values = [ep[key] for ep in episodes]
            if fld.rows == "episode":
                out[fld.attr] = np.asarray(np.stack(values), dtype=fld.dtype)
            else:
                out[fld.attr] = np.asarray(np.concatenate(values), dtype=fld.dtype)
    return out


#: Split attributes whose episode-dict key differs (one reset seed per episode).
_EPISODE_KEYS = {"reset_seeds": "reset_seed"}
