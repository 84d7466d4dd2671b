"""Evaluation protocol: pre-solved resets skipped, env-declared reset options, seed ranges."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest

import laeo_algo
from laeo_algo.evaluate import EVAL_SEED, EVAL_SEED_SPAN

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


class Toy(gym.Env):
    """One-dimensional toy: a reset seed divisible by 3 starts (and stays) solved; the policy's
    action 1.0 solves it after one step; reset options are recorded."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    evaluation_reset_options: ClassVar[dict[str, Any]] = {"nudge": 1}

    def __init__(self, always_solved: bool = False) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.always_solved = always_solved
        self.options_seen: list[Any] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.options_seen.append(options)
        self.solved = self.always_solved or seed % 3 == 0
        self.t = 0
        return np.zeros(1, np.float32), {"is_success": self.solved}

    def step(self, action):
        self.t += 1
        self.solved = self.solved or float(action[0]) > 0.5
        return np.zeros(1, np.float32), 0.0, False, self.t >= 3, {"is_success": self.solved}


def idle(obs):
    return np.zeros(1, np.float32)


def test_pre_solved_resets_are_skipped_and_reported() -> None:
    res = laeo_algo.evaluate(idle, Toy(), episodes=4, seed=0)
    assert list(res.seeds) == [1, 2, 4, 5] and list(res.skipped_seeds) == [0, 3]
    assert res.skipped == 2 and res.success_rate == 0.0
    assert res.summary()["skipped_seeds"] == [0, 3]
    # Without skipping, the pre-solved starts count as successes the policy did nothing for.
    floor = laeo_algo.evaluate(idle, Toy(), episodes=4, seed=0, skip_solved=False)
    assert list(floor.seeds) == [0, 1, 2, 3] and floor.success_rate == 0.5
    solve = laeo_algo.evaluate(lambda o: np.ones(1, np.float32), Toy(), episodes=4, seed=0)
    assert solve.success_rate == 1.0 and np.all(solve.first_success_step == 1)


def test_a_task_solved_at_every_reset_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="already satisfy the task"):
        laeo_algo.evaluate(idle, Toy(always_solved=True), episodes=2, seed=0)


def test_env_declared_reset_options_are_used_unless_overridden() -> None:
    env = Toy()
    res = laeo_algo.evaluate(idle, env, episodes=2, seed=1)
    assert env.options_seen == [{"nudge": 1}, {"nudge": 1}] and res.reset_options == {"nudge": 1}
    env.options_seen.clear()
    laeo_algo.evaluate(idle, env, episodes=1, seed=1, reset_options={})
    assert env.options_seen == [None]


@pytest.mark.parametrize("episodes", [0, -1, 1.5])
def test_episodes_must_be_a_positive_integer(episodes) -> None:
    with pytest.raises(ValueError, match="episodes must be a positive integer"):
        laeo_algo.evaluate(idle, Toy(), episodes=episodes)


@pytest.mark.slow
def test_evaluation_seeds_are_disjoint_from_every_dataset_reset_seed() -> None:
    """No named dataset (collected episodes or expert success-example rollouts, image sets
    through their source stream) resets an episode with a seed of the evaluation range."""
    from laeo_data import recipes
    from laeo_data.collect import episode_streams
    from laeo_data.rollout import EXPERT_SEED_OFFSET

    streams: dict[int, int] = {}  # recipe seed -> episodes drawn from its stream
    for name in recipes.known_names():
        r = recipes.get_recipe(name)
        if r.kind == "render":
            src = recipes.render_source(r)
            n = r.episodes or src.episodes
            streams[src.seed] = max(streams.get(src.seed, 0), n)
            continue
        streams[r.seed] = max(streams.get(r.seed, 0), r.episodes)
        if r.success_examples.source == "expert":
            k = r.seed + EXPERT_SEED_OFFSET
            streams[k] = max(streams.get(k, 0), r.success_examples.pool)
    lo, hi = EVAL_SEED, EVAL_SEED + EVAL_SEED_SPAN
    hits = [
        (seed, i, s)
        for seed, count in streams.items()
        for i in range(count)
        if lo <= (s := episode_streams(seed, i)[0]) < hi
    ]
    assert sum(streams.values()) > 300_000
    assert not hits, f"dataset reset seeds inside the evaluation range [{lo}, {hi}): {hits}"


def test_the_evaluation_protocol_has_one_home():
    """No package module but laeo_data/eval_protocol.py types the first evaluation seed or
    defines EVAL_SEED itself (docs/architecture.md: one home for the protocol)."""
    import ast
    import re
    from pathlib import Path

    from laeo_data import eval_protocol

    root = Path(__file__).resolve().parents[1]
    home = root / "laeo_data" / "eval_protocol.py"
    literal = re.compile(r"(?<![\w.])10_?000(?![\w.])")
    found = []
    for package in ("laeo_data", "laeo_algo"):
        for path in sorted((root / package).rglob("*.py")):
            if path == home:
                continue
            text = path.read_text()
            for no, line in enumerate(text.splitlines(), 1):
                code = line.split("#", 1)[0]
                if literal.search(code) and "seed" in code.lower():
                    found.append(f"{path.relative_to(root)}:{no}: {line.strip()}")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.Assign | ast.AnnAssign):
                    targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                    for t in targets:
                        value = node.value
                        typed = isinstance(value, ast.Constant)
                        if isinstance(t, ast.Name) and t.id == "EVAL_SEED" and typed:
                            found.append(f"{path.relative_to(root)}:{node.lineno}: EVAL_SEED =")
    assert not found, "evaluation seeds typed outside laeo_data/eval_protocol.py:\n" + "\n".join(
        found
    )
    assert EVAL_SEED == eval_protocol.EVAL_SEED and EVAL_SEED_SPAN == eval_protocol.EVAL_SEED_SPAN
