"""Pictures of episodes: framed, captioned frames, filmstrips of dataset episodes, videos.

:func:`filmstrip` draws one dataset episode as a row of frames (``laeo-data show NAME
--episode K --filmstrip out.png``): image datasets use their stored frames, state datasets
re-render the stored simulator states (``qpos``/``qvel``) in the dataset's own env. Each frame
has a coloured border: green where the state is a success (the stored oracle flag), red in an
episode that never succeeds, grey before the first success of one that does; its caption gives
the step. :func:`mark` and :func:`write_frames` are shared with ``laeo eval --video``.

Needs Pillow (captions, PNG/GIF) and, for ``.mp4``, ``imageio-ffmpeg``:
``pip install 'laeo[video]'``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data.dataset import Dataset, DatasetError

#: Border colours (RGB): a success, a failure, neither (yet).
SUCCESS_RGB = (40, 200, 60)
FAILURE_RGB = (220, 40, 40)
NEUTRAL_RGB = (128, 128, 128)
#: Border width and caption height in pixels (after upscaling).
BORDER = 6
CAPTION = 16


def upscale(frame: np.ndarray, min_size: int) -> np.ndarray:
    """Nearest-neighbour upscale by a whole factor until the frame's longer side is at least
    ``min_size``."""
    k = max(1, -(-min_size // max(frame.shape[0], frame.shape[1])))
    return np.repeat(np.repeat(frame, k, axis=0), k, axis=1) if k > 1 else frame


def to_rgb(frame: Any) -> np.ndarray:
    """An HxWx3 uint8 copy of a grey, RGB or RGBA frame."""
    f = np.asarray(frame)
    if f.ndim == 2:
        f = f[..., None]
    if f.shape[-1] == 1:
        f = np.repeat(f, 3, axis=-1)
    return np.ascontiguousarray(f[..., :3]).astype(np.uint8)


def caption_strip(text: str, width: int, height: int = CAPTION) -> np.ndarray:
    """A black ``height x width`` strip with white ``text``."""
    from PIL import Image, ImageDraw

    pic = Image.new("RGB", (width, height))
    ImageDraw.Draw(pic).text((BORDER, 2), text, fill=(255, 255, 255))
    return np.asarray(pic)


def mark(frame: Any, success: bool | None, caption: str = "", min_size: int = 0) -> np.ndarray:
    """``frame`` upscaled to ``min_size``, in a green (``True``), red (``False``) or grey
    (``None``) border, with ``caption`` in a strip below it."""
    img = upscale(to_rgb(frame), min_size)
    h, w = img.shape[:2]
    colour = NEUTRAL_RGB if success is None else (SUCCESS_RGB if success else FAILURE_RGB)
    out = np.empty((h + 2 * BORDER, w + 2 * BORDER, 3), np.uint8)
    out[:] = colour
    out[BORDER : BORDER + h, BORDER : BORDER + w] = img
    return np.concatenate([out, caption_strip(caption, out.shape[1])], axis=0)


def write_frames(path: str | os.PathLike[str], frames: list[np.ndarray], fps: int) -> Path:
    """Write frames as an ``.mp4`` or ``.gif`` (every frame kept, GIFs loop)."""
    import imageio.v3 as iio

    p = Path(path)
    if p.suffix.lower() == ".gif":
        iio.imwrite(p, np.stack(frames), extension=".gif", duration=1000 / fps, loop=0)
        return p
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise RuntimeError(
            f"{p}: writing .mp4 needs imageio-ffmpeg; pip install 'laeo[video]', or write a .gif"
        ) from None
    import imageio

    with imageio.get_writer(p, fps=fps, macro_block_size=1) as writer:
        for f in frames:
            writer.append_data(f)
    return p


def episode_frames(dataset: Dataset, episode: int, split: str = "train") -> np.ndarray:
    """Every frame of one episode: the stored images, or the stored simulator states rendered
    in the dataset's env (its ``render_state``, or ``set_sim_state`` then ``render()``)."""
    sp = getattr(dataset, split)
    ep = sp.episode(episode)
    if "images" in ep:
        return np.stack([to_rgb(f) for f in np.asarray(ep["images"])])
    if "qpos" not in ep or "qvel" not in ep:
        raise DatasetError(
            f"episode {episode} of the {split} split has no images and no simulator states",
            path=dataset.path,
            fix="load it with sim_state=True, or rebuild the dataset with its qpos/qvel",
        )
    try:
        env = dataset.recover_env(render_mode="rgb_array")
    except DatasetError:
        raise
    except Exception as err:  # gymnasium raises many kinds; all mean "cannot build it"
        raise DatasetError(
            f"cannot build its env {dataset.env_id!r} {dataset.env_kwargs or ''} to render the "
            f"stored states ({type(err).__name__}: {' '.join(str(err).split())})",
            path=dataset.path,
            fix="install what the env needs; image datasets draw their stored frames instead",
        ) from None
    try:
        seed = ep.get("reset_seed")
        env.reset(seed=None if seed is None else int(seed))
        base = env.unwrapped
        frames = []
        for qp, qv in zip(np.asarray(ep["qpos"]), np.asarray(ep["qvel"]), strict=True):
            if hasattr(base, "render_state"):
                frame = base.render_state(qp, qv)
            else:
                base.set_sim_state(qp, qv)
                frame = env.render()
            if frame is None:
                raise RuntimeError(
                    f"the env {dataset.env_id!r} gave no frame (render_mode='rgb_array'); "
                    "it cannot draw this dataset"
                )
            frames.append(to_rgb(frame))
        return np.stack(frames)
    finally:
        env.close()


def filmstrip(
    dataset: Dataset,
    episode: int,
    out: str | os.PathLike[str],
    *,
    split: str = "train",
    frames: int = 8,
    min_size: int = 96,
) -> dict[str, Any]:
    """Draw ``frames`` evenly spaced steps of one episode as one PNG row; returns what it drew
    (``path``, ``steps``, per-step ``success``, the episode's ``first_success``, ``size``)."""
    from PIL import Image

    sp = getattr(dataset, split)
    if not 0 <= episode < sp.num_episodes:
        raise IndexError(
            f"episode {episode} is not in the {split} split (episodes 0..{sp.num_episodes - 1})"
        )
    success = np.asarray(sp.episode(episode)["success"], dtype=bool)
    all_frames = episode_frames(dataset, episode, split)
    t_last = len(all_frames) - 1
    steps = sorted({int(x) for x in np.linspace(0, t_last, min(frames, t_last + 1)).round()})
    hits = np.flatnonzero(success)
    first = int(hits[0]) if hits.size else None
    tiles = []
    for t in steps:
        state = True if success[t] else (False if first is None else None)
        tiles.append(
            mark(all_frames[t], state, f"t={t}" + (" success" if success[t] else ""), min_size)
        )
    row = np.concatenate(tiles, axis=1)
    outcome = f"first success at step {first}" if first is not None else "no success"
    title = f"{dataset.name or dataset.path} {split} episode {episode}: {t_last} steps, {outcome}"
    picture = np.concatenate([caption_strip(title, row.shape[1], 2 * CAPTION), row], axis=0)
    path = Path(out)
    Image.fromarray(picture).save(path, format="PNG", optimize=True)
    return {
        "path": str(path),
        "steps": steps,
        "success": [bool(success[t]) for t in steps],
        "first_success": first,
        "size": (picture.shape[1], picture.shape[0]),
        "tile_size": (tiles[0].shape[1], tiles[0].shape[0]),
    }


__all__ = [
    "FAILURE_RGB",
    "SUCCESS_RGB",
    "episode_frames",
    "filmstrip",
    "mark",
    "upscale",
    "write_frames",
]
