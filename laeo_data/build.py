"""Building a named dataset from its recipe (:mod:`laeo_data.recipes`).

:func:`build` collects a recipe's episodes in shards (worker processes or Ray tasks; finished
shards of an interrupted build are reused), draws its success examples, renders image recipes
from their state stream, checks the success rate against the recipe's band and the episodes
against its fingerprint (:mod:`laeo_data.fingerprint`), and writes the file atomically
(:func:`laeo_data.format.write_dataset`).
"""

from __future__ import annotations

import json
import os
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data import collect, paths, reuse
from laeo_data import fingerprint as fp
from laeo_data.assemble import val_episodes
from laeo_data.dataset import Split, SuccessExamples
from laeo_data.recipes import (
    _RECORDED_AFTER_BUILD,
    Recipe,
    SuccessExampleSpec,
    get_recipe,
    policy_model,
    recipe_file,
    render_source,
)
from laeo_data.rollout import EXPERT_SEED_OFFSET
from laeo_data.shards import FRAMES_PER_EPISODE, check_render_memory
from laeo_data.versions import __version__, gl_versions, package_versions


class BandMissWarning(UserWarning):
    """A build landed outside its recipe's acceptance band (the data were written anyway)."""


class StreamChangedWarning(UserWarning):
    """A build's episodes differ from the recipe's recorded fingerprint."""


data_root = paths.data_dir


def build(
    name: str | Recipe,
    *,
    workers: int | None = None,
    root: str | os.PathLike[str] | None = None,
    progress: bool = True,
    force: bool = False,
    check_band: bool = True,
    strict: bool = False,
    backend: str = "local",
    ray_address: str | None = None,
) -> Path:
    """Build the named dataset (if not already built) and return its path.

    ``backend="local"`` (default) runs ``workers`` processes on this machine; ``backend="ray"``
    runs each shard as a Ray task on the cluster at ``ray_address`` (or a local Ray instance).
    Finished shards of an interrupted build are reused; the final file appears atomically.

    The measured success rate is checked against the recipe's :attr:`Recipe.acceptance_band`
    and the collected episodes against its fingerprint. A miss warns (:class:`BandMissWarning`,
    :class:`StreamChangedWarning`) naming the rate, the band, the fingerprint result and the
    dependency versions that differ from the pins, and the data are written as usual;
    ``strict=True`` raises instead and writes nothing. ``check_band=False`` skips the rate check.
    """
    from laeo_data import format as fmt

    recipe = name if isinstance(name, Recipe) else get_recipe(name)
    root = Path(root) if root is not None else data_root()
    target = root / recipe.file_name
    # Serialise builds of one dataset version across processes (a second build waits, then
    # finds the file). A lock of its own: the writer takes file_lock(target) inside this one,
    # and two flock locks of one process on the same file would block each other.
    with paths.file_lock(root / ".locks" / recipe.file_name):
        if target.exists() and not force:
            return target
        started = time.time()
        runner = _Runner(
            root / ".shards" / recipe.file_name, workers, progress, backend, ray_address, root
        )
        _claim_shard_dir(runner.shard_dir, recipe)
        # One set of worker processes (and envs) for every round of shards of the build.
        with collect.session():
            if recipe.kind == "collect":
                train, val, examples, judged, streams = _build_collect(recipe, runner)
            else:
                train, val, examples, judged, streams = _build_render(recipe, runner)
        rate = _episode_success_rate(train, val)
        stream_check = fp.from_build(recipe, *streams)
        metadata = {
            "dataset_name": recipe.name,
            "dataset_version": recipe.version,
            "env_id": recipe.env_id,
            "env_kwargs": recipe.env_kwargs,
            "recipe": recipe.to_json(),
            "success_rate": rate,
            "success_examples_judged_by": judged,
            "build_seconds": round(time.time() - started, 3),
            "package_versions": package_versions(),
            "fingerprint": {
                "episodes": list(stream_check.episodes),
                "expert_rollouts": stream_check.expert_rollouts,
                "sha256": stream_check.actual,
            },
        }
        check = {
            "recorded": stream_check.expected,
            "matches": stream_check.matches if stream_check.recorded else None,
        }
        if recipe.version >= 2:  # the comparison depends on the recipe file: not hashed
            metadata["fingerprint_check"] = check
        else:  # v1's frozen layout
            metadata["fingerprint"].update(check)
        actors = reuse.actor_digests(recipe.stream)
        if actors is not None:
            metadata["behaviour_actors_sha256"] = actors
        if recipe.kind == "render":
            # Pixels depend on the OpenGL driver (e.g. Mesa's version): recorded with the
            # versions, which the content hash leaves out, as it does not cover the machine.
            metadata["package_versions"]["opengl"] = gl_versions()
        _check_build(recipe, rate, stream_check, check_band=check_band, strict=strict)
        fmt.write_dataset(
            target, train=train, val=val, success_examples=examples, metadata=metadata
        )
        _remove_tree(runner.shard_dir)
        return target


def _check_build(recipe: Recipe, rate: float, stream_check, *, check_band: bool, strict: bool):
    """Warn (or, strict, raise) when a build misses its band or its fingerprint."""
    band = recipe.acceptance_band if check_band else None
    missed = band is not None and not band[0] <= rate <= band[1]
    moved = stream_check.recorded and not stream_check.matches
    if not (missed or moved):
        return
    differ = fp.version_differences() or "none (installed versions match the pins)"
    frozen = (
        f" (frozen v{recipe.version} rate {recipe.frozen_success_rate:.3f})"
        if recipe.frozen_success_rate is not None
        else ""
    )
    band_text = f"[{band[0]:.3f}, {band[1]:.3f}]" if band else "none"
    facts = (
        f"measured success rate {rate:.3f}, band {band_text}{frozen}; {stream_check.describe()}; "
        f"dependency versions that differ from the pins: {differ}"
    )
    if strict:
        if moved:
            raise fp.FingerprintMismatchError(f"{stream_check.error()} ({facts})")
        raise RuntimeError(
            f"{recipe.name}: measured success rate {rate:.3f} is outside the recipe's band "
            f"{band_text} ({facts}); nothing was written. Install the pinned versions, or "
            f"recalibrate {recipe_file(recipe.name)} deliberately (new version)."
        )
    what = " and ".join(
        part
        for part, on in (("missed its band", missed), ("built a stream that moved", moved))
        if on
    )
    warnings.warn(
        f"{recipe.name} v{recipe.version} {what}: {facts}. The data were written as usual, but "
        "results on them may not compare with the recipe's frozen ones. Install the pinned "
        "versions (`pip install .`) and rebuild with --force to get the frozen data; "
        "`laeo-data build --strict` refuses such builds instead.",
        StreamChangedWarning if moved else BandMissWarning,
        stacklevel=3,
    )


@dataclass(frozen=True)
class _Runner:
    """How and where a build runs its shards."""

    shard_dir: Path
    workers: int | None
    progress: bool
    backend: str
    ray_address: str | None
    #: Where donor files (:mod:`laeo_data.reuse`) are looked for; the target is never one.
    root: Path | None = None
    #: Donor files this build has checksummed already (each is checked once per build).
    verified_donors: set[Path] = field(default_factory=set)

    def donor(self, recipe: Recipe, *, frames: bool = False) -> reuse.Donor | None:
        if self.root is None:
            return None
        return reuse.find_donor(
            recipe,
            self.root,
            frames=frames,
            exclude=self.shard_dir.name,
            verified=self.verified_donors,
        )

    def run(self, jobs, subdir: str, desc: str, unit: str = "episode"):
        return collect.run_shards(
            jobs,
            self.shard_dir / subdir,
            workers=self.workers,
            desc=desc,
            unit=unit,
            progress=self.progress,
            backend=self.backend,
            ray_address=self.ray_address,
        )


def _episode_success_rate(*splits: Split) -> float:
    flags = np.concatenate([s.episode_success() for s in splits])
    return float(flags.mean()) if len(flags) else 0.0


def _collect_jobs(
    recipe: Recipe, episodes: int, seed: int, start: int = 0
) -> list[collect.ShardJob]:
    """Shards of the stream's episodes ``start`` to ``episodes``."""
    noise = policy_model(recipe)
    return [
        collect.ShardJob(
            "collect", recipe.env_id, recipe.env_kwargs, seed, (lo + start, hi + start), noise
        )
        for lo, hi in collect.shard_ranges(episodes - start, recipe.shard_episodes)
    ]


def _collect_stream(recipe: Recipe, runner: _Runner) -> dict[str, np.ndarray]:
    """The recipe's episodes in stream order: those a donor file already holds, read back
    (:mod:`laeo_data.reuse`), and the rest collected."""
    donor = runner.donor(recipe)
    have = min(donor.episodes, recipe.episodes) if donor is not None else 0
    parts = [donor.stream(have)] if donor is not None and have else []
    if have < recipe.episodes:
        jobs = _collect_jobs(recipe, recipe.episodes, recipe.seed, start=have)
        parts += runner.run(jobs, "episodes", f"{recipe.name}: episodes")
    return collect.concat_shards(parts)


def _build_collect(recipe: Recipe, runner: _Runner):
    flat = _collect_stream(recipe, runner)
    names = policy_model(recipe).param_names
    train, val = collect.split_train_val(flat, recipe.val_every, param_names=names)
    spec = recipe.success_examples
    expert_flat = None
    rng = np.random.default_rng(np.random.SeedSequence([recipe.seed, 0x5EED]))
    if spec.source == "dataset":
        examples, _ = collect.success_pool_from_split(train, spec.pool, rng)
        judged = (
            "every successful observation of the train split (the env's oracle success rule), "
            "shuffled with the dataset seed"
        )
        if len(examples) == 0:
            raise RuntimeError(f"{recipe.name}: the train split holds no successful state")
    elif spec.source == "expert":
        examples, expert_flat = _expert_examples(recipe, spec, runner)
        judged = (
            "last successful state of noise-free scripted-expert rollouts "
            f"({spec.settle_steps} steps past the first success)"
        )
    else:
        raise ValueError(f"{recipe.name}: success_examples.source must be 'dataset' or 'expert'")
    return train, val, examples, judged, (flat, expert_flat)


def _expert_examples(recipe: Recipe, spec: SuccessExampleSpec, runner: _Runner):
    # A separate seed stream, so examples never coincide with dataset episodes.
    expert_recipe = replace(recipe, noise={}, behaviour={}, seed=recipe.seed + EXPERT_SEED_OFFSET)
    jobs = [
        replace(job, stop_after_success=spec.settle_steps)
        for job in _collect_jobs(expert_recipe, spec.pool, expert_recipe.seed)
    ]
    shards = runner.run(jobs, "expert", f"{recipe.name}: success examples")
    flat = collect.concat_shards(shards)
    lengths = flat["lengths"]
    obs_starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    rows = []
    for start, length in zip(obs_starts, lengths, strict=True):
        ok = np.flatnonzero(flat["success"][start : start + length + 1])
        if len(ok):
            rows.append(start + ok[-1])
    if len(rows) < spec.pool * 0.9:
        raise RuntimeError(
            f"{recipe.name}: the scripted expert succeeded in only {len(rows)}/{spec.pool} rollouts"
        )
    rows = np.asarray(rows)
    examples = SuccessExamples(
        observations=flat["observations"][rows],
        source_episode=np.full(len(rows), -1, dtype=np.int64),
        source_step=np.full(len(rows), -1, dtype=np.int64),
    )
    return examples, flat


def _build_render(recipe: Recipe, runner: _Runner):
    """Collect the source recipe's episodes (a prefix of the same seeded stream) and render them."""
    source = render_source(recipe)
    if source.kind != "collect":
        raise ValueError(f"{recipe.name}: render_from must name a 'collect' recipe")
    episodes = recipe.episodes or source.episodes
    check_render_memory(f"{recipe.name} v{recipe.version}", episodes)
    # Named after the image recipe for progress bars and messages; seeds come from the source.
    source = replace(
        source, name=recipe.name, episodes=episodes, shard_episodes=recipe.shard_episodes
    )
    train, val, examples, judged, streams = _build_collect(source, runner)
    donor = runner.donor(recipe, frames=True)
    stream_index = _stream_index(train.num_episodes + val.num_episodes, source.val_every)
    splits = {}
    for split_name, split in (("train", train), ("val", val)):
        episodes = stream_index[split_name]
        images = _render(recipe, split, runner, f"render-{split_name}", donor, episodes)
        splits[split_name] = replace(split, images=images)
    if source.success_examples.source != "dataset":
        raise ValueError(f"{recipe.name}: image recipes need success examples from the dataset")
    rows = train.obs_starts[examples.source_episode] + examples.source_step
    examples = replace(examples, images=splits["train"].images[rows])
    return splits["train"], splits["val"], examples, judged + "; images re-rendered", streams


def _stream_index(episodes: int, val_every: int) -> dict[str, np.ndarray]:
    """Each split's episodes as indices of the stream (the split of
    :func:`laeo_data.assemble.split_train_val`)."""
    is_val = val_episodes(episodes, val_every)
    return {"train": np.flatnonzero(~is_val), "val": np.flatnonzero(is_val)}


def _render(
    recipe: Recipe,
    split: Split,
    runner: _Runner,
    subdir: str,
    donor: reuse.Donor | None = None,
    stream_episodes: np.ndarray | None = None,
) -> np.ndarray:
    """The split's frames: those of episodes a donor file holds (the split's first episodes,
    as both are in stream order), read back; the rest rendered."""
    parts = []
    first_row = 0
    if donor is not None and stream_episodes is not None:
        shared = int(np.searchsorted(stream_episodes, donor.episodes))
        if shared:
            parts.append(donor.frames(stream_episodes[:shared]))
            done = shared == split.num_episodes
            first_row = len(split.observations) if done else int(split.obs_starts[shared])
    if first_row < len(split.observations):
        parts.append(_render_rows(recipe, split, runner, subdir, first_row))
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def _render_rows(
    recipe: Recipe, split: Split, runner: _Runner, subdir: str, first_row: int
) -> np.ndarray:
    frames_per_shard = recipe.shard_episodes * FRAMES_PER_EPISODE
    ranges = [
        (lo + first_row, hi + first_row)
        for lo, hi in collect.shard_ranges(len(split.observations) - first_row, frames_per_shard)
    ]
    jobs = [
        collect.ShardJob(
            "render",
            recipe.env_id,
            recipe.env_kwargs,
            recipe.seed,
            (lo, hi),
            qpos=split.qpos[lo:hi],
            qvel=split.qvel[lo:hi],
        )
        for lo, hi in ranges
    ]
    rendered = runner.run(jobs, subdir, f"{recipe.name}: rendering", unit="frame")
    return np.concatenate([s["images"] for s in rendered])


#: Recipe fields that record measurements, not how to build: editing them keeps shards.
_MEASUREMENT_FIELDS = ("raw", "reference_scores", *_RECORDED_AFTER_BUILD)


def _shard_fingerprint(recipe: Recipe) -> dict[str, Any]:
    """What finished shards depend on: the recipe, a render's source recipe, the package."""

    def fields(r: Recipe) -> dict[str, Any]:
        return {
            f: getattr(r, f) for f in Recipe.__dataclass_fields__ if f not in _MEASUREMENT_FIELDS
        }

    source = fields(render_source(recipe)) if recipe.kind == "render" else None
    return {
        "recipe": fields(recipe),
        "source": source,
        "actors": reuse.actor_digests(recipe.stream),
        "laeo_data": __version__,
    }


def _claim_shard_dir(shard_dir: Path, recipe: Recipe) -> None:
    """Reuse the shards of an interrupted build only if they came from this very recipe.

    A recipe edited since (recalibrated noise, more episodes) under the same name and version
    would otherwise resume from shards of its old content.
    """
    stamp = shard_dir / "recipe.json"
    want = json.dumps(_shard_fingerprint(recipe), sort_keys=True, default=repr)
    if shard_dir.exists() and (not stamp.exists() or stamp.read_text() != want):
        _remove_tree(shard_dir)
    shard_dir.mkdir(parents=True, exist_ok=True)
    stamp.write_text(want)


def _remove_tree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)
