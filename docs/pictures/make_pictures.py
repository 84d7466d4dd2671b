"""Make the pictures of docs/pictures.md: a filmstrip, an evaluation GIF and learning curves.

    LAEO_DATA_DIR=/tmp/data python docs/pictures/make_pictures.py RUN_DIR

RUN_DIR: a run of ``laeo train fetch_push_medium_small --steps 5000 --eval-every 250
--eval-episodes 10 --log-every 50`` (its checkpoint drives the GIF's second episode; its
metrics.jsonl the curves). The GIF's first episode is the scripted expert, so that the picture
shows both markings.
"""

from __future__ import annotations

import sys
from pathlib import Path

import laeo_data
from laeo_algo.api import load_agent
from laeo_algo.plot import plot_runs
from laeo_algo.video import make_render_env, record_evaluation
from laeo_data.pictures import filmstrip

HERE = Path(__file__).resolve().parent
NAME = "fetch_push_medium_small"


class ExpertThenAgent:
    """Even episodes: the env's scripted expert; odd ones: the trained agent."""

    def __init__(self, env, agent) -> None:
        self.expert = laeo_data.scripted_expert(env)
        self.agent = agent
        self.episode = -1

    def reset(self) -> None:
        self.episode += 1
        self.expert.reset()

    def act(self, obs):
        return self.expert(obs, {}) if self.episode % 2 == 0 else self.agent.act(obs)


def main(run_dir: str) -> None:
    ds = laeo_data.load(NAME, quiet=True)
    strip = filmstrip(ds, 0, HERE / "filmstrip.png", frames=8)
    print("filmstrip", strip["size"], strip["steps"])
    env = make_render_env(ds.env_id, ds.env_kwargs)
    try:
        policy = ExpertThenAgent(env, load_agent(run_dir))
        _, info = record_evaluation(
            policy, env, HERE / "eval.gif", episodes=2, seed=10_000, video_episodes=2,
            fps=12, min_size=128,
        )  # fmt: skip
    finally:
        env.close()
    print("gif", info["frames"], info["frame_shape"], info["episodes"])
    print("curves", plot_runs([run_dir], HERE / "curves.png", title=NAME))


if __name__ == "__main__":
    main(sys.argv[1])
