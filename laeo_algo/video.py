"""Evaluation videos (``laeo eval --video``), framed like dataset filmstrips
(``laeo-data show --filmstrip``).

A video holds the first ``video_episodes`` evaluation episodes, frame by frame from the env's
own camera (``render_mode="rgb_array"``), each frame with a coloured border (green: the episode
succeeded, red: it did not; :func:`laeo_data.pictures.mark`) and a caption (episode, step,
outcome). The episodes are those :func:`laeo_algo.evaluate` runs (pre-solved resets are
skipped there and so here). ``.mp4`` needs ``imageio-ffmpeg`` and ``.gif`` Pillow
(``pip install 'laeo[video]'``).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from laeo_algo.errors import RunError
from laeo_data.pictures import mark, to_rgb, write_frames

#: Video formats by suffix.
VIDEO_SUFFIXES = (".mp4", ".gif")


def check_video_path(path: str | os.PathLike[str], flag: str = "--video") -> Path:
    """The path as a :class:`Path` if its suffix is a video format; ``ValueError`` otherwise."""
    p = Path(path)
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(
            f"{flag} {p}: unknown video format {p.suffix or '(no suffix)'!r}; end the file name "
            "in .mp4 or .gif"
        )
    return p


class _Recorder(gym.Wrapper):
    """Keeps the rendered frames and success flags of the first ``limit`` real episodes."""

    def __init__(self, env: gym.Env, limit: int) -> None:
        super().__init__(env)
        self.limit = limit
        self.episodes: list[dict[str, Any]] = []
        self._current: dict[str, Any] | None = None

    def _frame(self) -> np.ndarray:
        return to_rgb(self.env.render())

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self._current = None
        solved = bool(info.get("is_success", False))  # evaluate skips it: no episode
        if len(self.episodes) < self.limit and not solved:
            self._current = {"seed": kwargs.get("seed"), "frames": [self._frame()], "ok": [False]}
            self.episodes.append(self._current)
        return obs, info

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._current is not None:
            self._current["frames"].append(self._frame())
            self._current["ok"].append(bool(info.get("is_success", False)))
        return obs, reward, terminated, truncated, info


def make_render_env(env_id: str, kwargs: dict[str, Any]) -> gym.Env:
    """The env with ``render_mode="rgb_array"``, checked to give frames; :class:`RunError` with
    the fix when it cannot render."""
    from laeo_algo.evaluate import make_env

    try:
        with warnings.catch_warnings():  # "render_mode not in render_modes": checked below
            warnings.simplefilter("ignore")
            env = make_env(env_id, **{**kwargs, "render_mode": "rgb_array"})
    except Exception as err:  # gymnasium raises many kinds; all mean "cannot build it"
        raise RunError(
            f"--video: cannot build the env {env_id!r} with render_mode='rgb_array' "
            f"({type(err).__name__}: {err}); drop --video, or pass an --env that renders"
        ) from None
    try:
        env.reset(seed=0)
        frame = env.render()
        ok = frame is not None and np.asarray(frame).ndim in (2, 3)
        problem = "render() gave no frame" if not ok else ""
    except Exception as err:  # no GL, no renderer: one clear line
        ok, problem = False, f"{type(err).__name__}: {str(err).splitlines()[0]}"
    if not ok:
        env.close()
        modes = env.metadata.get("render_modes", [])
        raise RunError(
            f"--video: the env {env_id!r} cannot render frames ({problem}; render modes "
            f"{modes}); drop --video, or pass an --env that renders"
        )
    return env


def record_evaluation(
    agent: Any,
    env: gym.Env,
    path: str | os.PathLike[str],
    *,
    episodes: int,
    seed: int,
    video_episodes: int = 5,
    fps: int | None = None,
    min_size: int = 256,
) -> tuple[Any, dict[str, Any]]:
    """Evaluate ``agent`` in ``env`` (built by :func:`make_render_env`) and write the first
    ``video_episodes`` episodes to ``path``.

    Returns ``(EvalResult, info)`` where ``info`` has ``path``, ``frames``, ``frame_shape`` and
    per recorded episode its reset seed, frame count and success.
    """
    from laeo_algo.evaluate import evaluate

    recorder = _Recorder(env, video_episodes)
    result = evaluate(agent, recorder, episodes, seed)
    frames: list[np.ndarray] = []
    shown = []
    for i, ep in enumerate(recorder.episodes):
        success = bool(any(ep["ok"][1:]))
        outcome = "success" if success else "failure"
        for t, frame in enumerate(ep["frames"]):
            frames.append(mark(frame, success, f"ep {i} t={t} {outcome}", min_size))
        first = next((t for t, ok in enumerate(ep["ok"]) if ok and t > 0), None)
        shown.append(
            {
                "seed": ep["seed"],
                "frames": len(ep["frames"]),
                "success": success,
                "first_success": first,
            }
        )
    rate = env.metadata.get("render_fps") or 25
    try:
        out = write_frames(Path(path), frames, int(fps or rate))
    except RuntimeError as err:  # no mp4 writer
        raise RunError(str(err)) from None
    info = {
        "path": str(out),
        "frames": len(frames),
        "frame_shape": list(frames[0].shape) if frames else [],
        "episodes": shown,
    }
    return result, info


__all__ = ["check_video_path", "make_render_env", "record_evaluation"]
