"""Reusing what a data root already holds when a recipe is built.

Every episode of a recipe's stream has its own seed stream (:mod:`laeo_data.rollout`), so
any file built from the same stream holds that stream's first episodes, whatever its name:
``fetch_push_medium`` holds the first 4,000 of the stream ``fetch_push_image_0.1x`` renders,
and the size study's nested image sets (``_0.1x`` within ``_medium`` within ``_10x``) share
their frames too. A build reads those episodes (and, for a render through the same camera,
their frames) back from such a *donor* file instead of collecting and rendering them again,
and collects or renders only the rest. The result is the same file, byte for byte: the
stored hashes of the ``_small`` sets are checked in CI with the donors a test session builds.

A file is a donor only when everything its episodes depend on is the same as now: the recipe
it was built from (as recorded in its metadata, less the fields recorded after a build), the
stream's env, kwargs, seed, behaviour model and saved-actor digests, ``laeo_data`` and the
simulation packages' versions, and, for frames, the image env, its kwargs and the OpenGL
driver. Its content checksum is verified before anything is read; a donor that fails any
check is skipped, never an error.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data import fileio
from laeo_data.assemble import val_episodes
from laeo_data.dataset import Split
from laeo_data.policy_behaviour import PolicyBehaviour
from laeo_data.recipes import _RECORDED_AFTER_BUILD, Recipe, all_recipes, policy_model
from laeo_data.versions import gl_versions, package_versions

#: Set ``LAEO_DATA_REUSE=0`` to build every episode and frame from scratch.
REUSE_ENV = "LAEO_DATA_REUSE"

#: The flat arrays a collect shard holds (:func:`laeo_data.rollout.flatten`), per step first.
_STEP_KEYS = ("observations", "actions", "success", "qpos", "qvel")
_EPISODE_KEYS = ("lengths", "reset_seeds", "policy_params")


def enabled() -> bool:
    """Whether builds look for donors (``LAEO_DATA_REUSE`` unset or not ``0``)."""
    return os.environ.get(REUSE_ENV, "1") != "0"


def stream_key(recipe: Recipe) -> str:
    """What a recipe's collected episodes depend on, as one comparable string."""
    stream = recipe.stream
    model = policy_model(stream)
    return json.dumps(
        {
            "env_id": stream.env_id,
            "env_kwargs": stream.env_kwargs,
            "seed": stream.seed,
            "noise": stream.noise,
            "behaviour": stream.behaviour,
            "model": type(model).__name__,
            "actors": actor_digests(stream),
        },
        sort_keys=True,
        default=repr,
    )


def actor_digests(recipe: Recipe) -> dict[str, str] | None:
    """sha256 of every saved actor a ``policy`` behaviour rolls out (file name -> digest), so
    an actor file replaced under the same name never resumes from old shards and is visible
    in the dataset's metadata; None for the other policy models."""
    model = policy_model(recipe)
    if not isinstance(model, PolicyBehaviour):
        return None
    return {
        Path(c.path).name if c.env_steps >= 0 else c.path: fileio.sha256_file(c.path)
        for c in model.checkpoints
    }


def _camera_key(recipe: Recipe) -> str | None:
    if recipe.kind != "render":
        return None
    return json.dumps({"env_id": recipe.env_id, "env_kwargs": recipe.env_kwargs}, sort_keys=True)


def _recorded_fields(raw: dict[str, Any]) -> dict[str, Any]:
    skip = {"reference_scores", *_RECORDED_AFTER_BUILD}
    return {k: v for k, v in raw.items() if k not in skip}


@dataclass
class Donor:
    """A built file whose first :attr:`episodes` stream episodes (and maybe frames) a build
    can take instead of collecting (rendering) them."""

    path: Path
    recipe: Recipe
    episodes: int

    @cached_property
    def _splits(self) -> tuple[Split, Split]:
        """The donor's splits, read once (images and sim states stay on disk until sliced)."""
        from laeo_data.format import load_dataset_file

        ds = load_dataset_file(self.path, lazy="chunked")
        return ds.train, ds.val

    def _order(self, train: Split, val: Split) -> tuple[np.ndarray, np.ndarray]:
        """Per stream episode: 0 (train) or 1 (val), and its index within that split
        (:func:`laeo_data.assemble.split_train_val` in reverse)."""
        every = self.recipe.stream.val_every
        is_val = val_episodes(train.num_episodes + val.num_episodes, every)
        if int(is_val.sum()) != val.num_episodes:
            raise ValueError(f"{self.path}: its splits do not follow val_every={every}")
        local = np.empty(len(is_val), np.int64)
        local[~is_val] = np.arange(train.num_episodes)
        local[is_val] = np.arange(val.num_episodes)
        return is_val.astype(np.int64), local

    def stream(self, episodes: int) -> dict[str, np.ndarray]:
        """The flat arrays of the stream's first ``episodes`` episodes, as collect shards
        give them (:func:`laeo_data.rollout.flatten`)."""
        splits = self._splits
        which, local = self._order(*splits)
        which, local = which[:episodes], local[:episodes]
        out: dict[str, np.ndarray] = {}
        for key in _STEP_KEYS:
            arrays = [np.asarray(getattr(s, key)) for s in splits]
            per_action = key == "actions"
            parts = []
            for w, i in zip(which, local, strict=True):
                s = splits[w]
                lo = s.act_starts[i] if per_action else s.obs_starts[i]
                parts.append(arrays[w][lo : lo + s.lengths[i] + (0 if per_action else 1)])
            out[key] = np.concatenate(parts)
        out["lengths"] = np.array(
            [splits[w].lengths[i] for w, i in zip(which, local, strict=True)], np.int64
        )
        for key in _EPISODE_KEYS[1:]:
            arrays = [np.asarray(getattr(s, key)) for s in splits]
            out[key] = np.stack([arrays[w][i] for w, i in zip(which, local, strict=True)])
        return out

    def frames(self, episodes: np.ndarray) -> np.ndarray:
        """Every frame of the given stream episodes (each < :attr:`episodes`), in order;
        runs of episodes stored next to each other are read as one slice."""
        splits = self._splits
        which, local = self._order(*splits)
        spans: list[list[int]] = []
        for e in episodes:
            w, s = int(which[e]), splits[which[e]]
            lo, size = int(s.obs_starts[local[e]]), int(s.lengths[local[e]]) + 1
            if spans and spans[-1][0] == w and spans[-1][1] + spans[-1][2] == lo:
                spans[-1][2] += size
            else:
                spans.append([w, lo, size])
        return np.concatenate([np.asarray(splits[w].images[lo : lo + n]) for w, lo, n in spans])


def find_donor(
    recipe: Recipe,
    root: Path,
    *,
    frames: bool = False,
    exclude: str | None = None,
    verified: set[Path] | None = None,
) -> Donor | None:
    """The valid donor in ``root`` holding the most of ``recipe``'s stream (with frames of
    ``recipe``'s camera when ``frames``), or None. ``exclude``: a file name never to use.
    ``verified``: files whose checksum one build has already checked (a render build asks for
    a state donor and a frames donor, often the same file: one checksum, not two)."""
    if not enabled():
        return None
    verified = set() if verified is None else verified
    key = stream_key(recipe)
    camera = _camera_key(recipe)
    candidates = []
    for other in all_recipes():
        path = root / other.file_name
        if other.file_name == exclude or not path.exists():
            continue
        if frames and _camera_key(other) != camera:
            continue
        try:
            if stream_key(other) != key:
                continue
        except (KeyError, ValueError, OSError):  # a recipe that cannot resolve its stream
            continue
        candidates.append((other.total_episodes, other, path))
    for episodes, other, path in sorted(candidates, key=lambda c: -c[0]):
        if _valid(other, path, frames=frames, verified=verified):
            return Donor(path, other, episodes)
    return None


def _valid(recipe: Recipe, path: Path, *, frames: bool, verified: set[Path]) -> bool:
    """The file was built from ``recipe`` as it is now, by these package versions (and this
    OpenGL driver, for frames), and its checksum verifies (or is in ``verified``: checked
    already by the caller's build; a file that verifies is added to it)."""
    from laeo_data.format import load_dataset_file, read_metadata, verify_file

    try:
        meta = read_metadata(path)
        recorded = meta.get("recipe") or {}
        if isinstance(recorded, str):
            recorded = json.loads(recorded)
        if _recorded_fields(recorded) != _recorded_fields(recipe.to_json()):
            return False
        versions = dict(meta.get("package_versions") or {})
        opengl = versions.pop("opengl", None)
        if versions != package_versions():  # laeo itself, numpy and the simulator
            return False
        if frames and opengl != gl_versions():
            return False
        if path not in verified:
            verify_file(path)
            verified.add(path)
        train = load_dataset_file(path, lazy="chunked").train
        needed = ("qpos", "qvel", "reset_seeds", "policy_params") + (("images",) if frames else ())
        if any(getattr(train, attr) is None for attr in needed):
            return False
    except (OSError, ValueError, KeyError, TypeError):  # unreadable or stale: not a donor
        return False
    return True


__all__ = ["REUSE_ENV", "Donor", "actor_digests", "enabled", "find_donor", "stream_key"]
