"""Fingerprints of recipe streams: a few chosen episodes that pin a recipe's bytes.

A named dataset is only a benchmark if every machine builds the same bytes. Each recipe file
records the sha256 of a handful of its episodes (and of its first success-example rollouts when
those come from the expert). The episodes are chosen by construction from the recipe's first
:data:`SCAN_EPISODES` episode parameters, which cost nothing to draw: episode 0, and for every
per-episode policy parameter the episodes where it is smallest and largest (so both ends of
every noise range), or one episode per distinct value when a parameter takes only a few values
(a mixture component). Any change to an env, an expert, the noise or the collection code that
moves the stream then changes the fingerprint.

Image datasets fingerprint the state stream they re-render (``qpos``/``qvel``, observations,
actions), never pixels, which depend on the OpenGL driver.

``laeo-data fingerprint check [NAME ...]`` checks recipes; ``laeo-data fingerprint record NAME
...`` writes new fingerprints into recipe files, for a new recipe or a deliberate recalibration
that comes with a version bump. This module sits below :mod:`laeo_data.recipes`: it gets a
recipe's stream (:attr:`Recipe.stream`) and file (:attr:`Recipe.path`) from the recipe.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from laeo_data import collect
from laeo_data.rollout import EXPERT_SEED_OFFSET
from laeo_data.versions import package_versions

if TYPE_CHECKING:
    from laeo_data.recipes import Recipe

#: Episodes whose parameters are scanned to choose the fingerprinted ones. Every ``_small``
#: variant of the paper-size recipes has at least this many, so both share one fingerprint.
SCAN_EPISODES = 100
#: v2 recipes also hash the parameters this many episodes draw (no rollouts: cheap).
DRAW_EPISODES = 4000
#: A parameter with at most this many distinct values is treated as a mixture component.
MAX_COMPONENTS = 16
#: Success-example rollouts of the noise-free expert included when the pool comes from them
#: (the whole pool of a ``_small`` variant, the first ones of a paper-size pool).
EXPERT_ROLLOUTS = 20

#: The dependency versions the v1 fingerprints and measured success rates were recorded with
#: (pinned in ``pyproject.toml``; a test keeps the two equal).
FROZEN_VERSIONS: dict[str, str] = {
    "numpy": "2.4.6",
    "mujoco": "3.3.0",
    "gymnasium": "1.4.0",
    "gymnasium-robotics": "1.4.2",
    "metaworld": "3.1.1",
}

# Episode arrays in a fixed order and byte layout, so a digest means the same on any machine.
_LAYOUT: tuple[tuple[str, str], ...] = (
    ("observations", "<f4"),
    ("actions", "<f4"),
    ("success", "u1"),
    ("qpos", "<f8"),
    ("qvel", "<f8"),
    ("reset_seed", "<i8"),
    ("policy_params", "<f8"),
)


class FingerprintMismatchError(RuntimeError):
    """A recipe's seeded stream no longer gives the episodes its fingerprint records."""


@dataclass(frozen=True)
class FingerprintCheck:
    """The outcome of comparing a recipe's stream with its recorded fingerprint."""

    name: str
    expected: str | None  # None: the recipe records no fingerprint
    actual: str
    episodes: tuple[int, ...]
    expert_rollouts: int
    version: int = 1
    where: str = ""  # the recipe file

    @property
    def recorded(self) -> bool:
        return self.expected is not None

    @property
    def matches(self) -> bool:
        return self.expected == self.actual

    def describe(self) -> str:
        """One phrase for messages: match, mismatch or nothing recorded."""
        if not self.recorded:
            return "no fingerprint recorded"
        if self.matches:
            return f"fingerprint matches ({self.actual[:12]})"
        return f"fingerprint DIFFERS (recorded {self.expected[:12]}, built {self.actual[:12]})"

    def error(self) -> FingerprintMismatchError:
        """The error that says which recipe moved and what to do about it."""
        return FingerprintMismatchError(
            f"{self.name} v{self.version}: its seeded stream changed: episodes {list(self.episodes)}"
            + (f" and {self.expert_rollouts} expert rollouts" if self.expert_rollouts else "")
            + f" hash to {self.actual}, the recipe records {self.expected}. Something that "
            "decides the bytes (an env, a scripted expert, the noise model, the collection "
            "code, or a dependency version: "
            + (version_differences() or "versions match the pins")
            + ") moved a frozen stream. Do not just overwrite the fingerprint: restore the old "
            "behaviour, or recalibrate deliberately: bump 'version' in "
            f"{self.where}, rebuild and re-measure its success rate "
            "(`laeo-data build NAME --force`), then `laeo-data fingerprint record NAME`."
        )


def episode_digest(episode: dict[str, Any]) -> str:
    """sha256 of one episode's arrays (as returned by :func:`laeo_data.collect.rollout`)."""
    h = hashlib.sha256()
    for key, dtype in _LAYOUT:
        arr = np.ascontiguousarray(np.asarray(episode[key]).astype(dtype, copy=False))
        h.update(f"{key}:{dtype}:{arr.shape};".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def combine(indices: Sequence[int], episodes: Sequence[str], expert: Sequence[str]) -> str:
    """One sha256 over the chosen episodes' indices and digests and the expert rollouts'."""
    h = hashlib.sha256()
    for index, digest in zip(indices, episodes, strict=True):
        h.update(f"episode {index} {digest}\n".encode())
    for index, digest in enumerate(expert):
        h.update(f"expert {index} {digest}\n".encode())
    return h.hexdigest()


def choose_episodes(recipe: Recipe) -> tuple[int, ...]:
    """The fingerprinted episode indices, chosen from the recipe's drawn policy parameters."""
    stream = recipe.stream
    return _choose(
        stream.seed,
        json.dumps([stream.noise, stream.behaviour], sort_keys=True),
        min(stream.episodes, SCAN_EPISODES),
    )


@lru_cache(maxsize=256)
def _choose(seed: int, model_json: str, scan: int) -> tuple[int, ...]:
    model = collect.policy_model(*json.loads(model_json))
    params = np.stack([model.draw(collect.episode_streams(seed, i)[1]) for i in range(scan)])
    return select_from_params(params, getattr(model, "component_columns", ()))


def select_from_params(params: np.ndarray, components: Sequence[int] = ()) -> tuple[int, ...]:
    """Episode 0 and, per column of ``params`` (episodes x parameters), the episodes with its
    smallest and largest value, or the first episode of each value when it takes at most
    :data:`MAX_COMPONENTS` values (a mixture component) or is one of the model's declared
    ``components`` (a v3 run's checkpoints: every saved actor is rolled out, however many)."""
    chosen = {0}
    for index, column in enumerate(params.T):
        if np.ptp(column) == 0:
            continue
        values, first = np.unique(column, return_index=True)
        if len(values) <= MAX_COMPONENTS or index in components:
            chosen.update(int(i) for i in first)  # one episode of every component
        else:
            chosen.update((int(np.argmin(column)), int(np.argmax(column))))
    return tuple(sorted(chosen))


def expert_rollouts(recipe: Recipe) -> int:
    """How many success-example rollouts the fingerprint includes (0: pool from the data)."""
    spec = recipe.stream.success_examples
    return min(spec.pool, EXPERT_ROLLOUTS) if spec.source == "expert" else 0


def split_flat(flat: dict[str, np.ndarray], indices: Iterable[int]) -> list[dict[str, Any]]:
    """Per-episode arrays of episodes ``indices`` (positions in ``flat``) of collected shards."""
    lengths = flat["lengths"]
    act_starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    obs_starts = act_starts + np.arange(len(lengths))
    out = []
    for i in indices:
        t, o, a = int(lengths[i]), int(obs_starts[i]), int(act_starts[i])
        out.append(
            {
                "observations": flat["observations"][o : o + t + 1],
                "actions": flat["actions"][a : a + t],
                "success": flat["success"][o : o + t + 1],
                "qpos": flat["qpos"][o : o + t + 1],
                "qvel": flat["qvel"][o : o + t + 1],
                "reset_seed": flat["reset_seeds"][i],
                "policy_params": flat["policy_params"][i],
            }
        )
    return out


def from_build(
    recipe: Recipe, flat: dict[str, np.ndarray], expert_flat: dict[str, np.ndarray] | None
) -> FingerprintCheck:
    """Check a build's collected episodes (every episode of the stream, in order)."""
    indices = choose_episodes(recipe)
    n_expert = expert_rollouts(recipe)
    digests = [episode_digest(ep) for ep in split_flat(flat, indices)]
    expert = (
        [episode_digest(ep) for ep in split_flat(expert_flat, range(n_expert))]
        if n_expert and expert_flat is not None
        else []
    )
    return _check(recipe, indices, n_expert, combine(indices, digests, expert))


def rebuild(recipe: Recipe) -> FingerprintCheck:
    """Collect only the fingerprinted episodes of ``recipe`` (one process) and check them."""
    indices = choose_episodes(recipe)
    n_expert = expert_rollouts(recipe)
    stream = recipe.stream
    settle = stream.success_examples.settle_steps if n_expert else None
    key = json.dumps(
        [
            stream.env_id,
            stream.env_kwargs,
            stream.seed,
            [stream.noise, stream.behaviour],
            indices,
            n_expert,
            settle,
        ],
        sort_keys=True,
    )
    return _check(recipe, indices, n_expert, _rebuild_digest(key))


@lru_cache(maxsize=64)
def _rebuild_digest(key: str) -> str:
    # Recipes sharing a stream (a render recipe and its source, a _small variant) share this.
    env_id, env_kwargs, seed, noise, indices, n_expert, settle = json.loads(key)
    env = collect.make_env(env_id, env_kwargs)
    try:
        schedule = collect.policy_model(*noise)
        episodes = collect.collect_episodes(env, seed, indices, schedule)
        expert = collect.collect_episodes(
            env,
            seed + EXPERT_SEED_OFFSET,
            range(n_expert),
            collect.NoiseSchedule(),
            stop_after_success=settle,
        )
    finally:
        env.close()
    return combine(
        indices, [episode_digest(e) for e in episodes], [episode_digest(e) for e in expert]
    )


def clear_cache() -> None:
    """Forget rebuilt digests (tests that patch an expert need a fresh rollout)."""
    _rebuild_digest.cache_clear()


def draws_digest(recipe: Recipe) -> str | None:
    """sha256 of the policy parameters the first :data:`DRAW_EPISODES` episodes draw, for a
    v2 (behaviour model) recipe; ``None`` for v1, whose frozen fingerprints predate it.

    A checkpoint's share decides which checkpoint an episode rolls out; a small change of a
    share moves a few episodes only, maybe none of the fingerprinted ones. Drawing the
    parameters costs no rollout, so the fingerprint covers all those episodes' draws."""
    stream = recipe.stream
    if not stream.behaviour:
        return None
    return _draws_digest(
        json.dumps([stream.noise, stream.behaviour], sort_keys=True),
        stream.seed,
        min(stream.episodes, DRAW_EPISODES),
    )


@lru_cache(maxsize=64)
def _draws_digest(model_json: str, seed: int, scan: int) -> str:
    model = collect.policy_model(*json.loads(model_json))
    draws = [model.draw(collect.episode_streams(seed, i)[1]) for i in range(scan)]
    return hashlib.sha256(np.ascontiguousarray(draws, dtype="<f8").tobytes()).hexdigest()


def _check(recipe: Recipe, indices: tuple[int, ...], n_expert: int, actual: str):
    draws = draws_digest(recipe)
    if draws is not None:
        actual = hashlib.sha256(f"{actual}\ndraws {draws}\n".encode()).hexdigest()
    expected = (recipe.fingerprint or {}).get("sha256")
    return FingerprintCheck(
        recipe.name, expected, actual, indices, n_expert, recipe.version, str(recipe.path)
    )


def installed_versions() -> dict[str, str]:
    """Installed versions of the packages in :data:`FROZEN_VERSIONS`."""
    return package_versions(FROZEN_VERSIONS)


def version_differences() -> str:
    """``"mujoco 3.3.1 (pinned 3.3.0), ..."`` for every installed version that differs; ``""``."""
    have = installed_versions()
    return ", ".join(
        f"{dist} {have.get(dist, 'missing')} (pinned {want})"
        for dist, want in FROZEN_VERSIONS.items()
        if have.get(dist) != want
    )
