"""Named datasets: declarative recipes in ``datasets/`` and reproducible builds.

A recipe file ``datasets/<name>.json`` defines one named dataset and, optionally, a ``small``
variant (``<name>_small``) used by the tests and the quickstart. Two kinds exist:

* ``collect``: roll out the task's scripted expert with per-episode noise from a schedule;
* ``render``: take the trajectories of another (state) recipe and re-render their stored
  simulator states with an image env's camera, so both hold the same episodes.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from laeo_data import collect, fileio, paths
from laeo_data.dataset import Split, SuccessExamples
from laeo_data.rollout import EXPERT_SEED_OFFSET
from laeo_data.shards import FRAMES_PER_EPISODE, check_render_memory
from laeo_data.versions import __version__, gl_versions, package_versions

SMALL_SUFFIX = "_small"
#: A build reproduces a recipe's frozen success rate if it lands within this many binomial
#: standard errors of it (and never closer than :data:`MIN_TOLERANCE`): an identical stream
#: gives the identical rate; the slack is for builds on other dependency versions.
TOLERANCE_SE = 3.0
MIN_TOLERANCE = 0.01


class BandMissWarning(UserWarning):
    """A build landed outside its recipe's acceptance band (the data were written anyway)."""


class StreamChangedWarning(UserWarning):
    """A build's episodes differ from the recipe's recorded fingerprint."""


def recipe_dir() -> Path:
    """Where the recipe files are: the repository's ``datasets/`` or the packaged copy."""
    checkout = Path(__file__).resolve().parents[1]
    if (checkout / "pyproject.toml").is_file() and (checkout / "datasets").is_dir():
        return checkout / "datasets"  # a source checkout (editable install)
    import importlib.resources

    # An installed wheel: the files ship as the data-only package ``laeo_data.recipe_files``,
    # which importlib exposes as a (multiplexed) traversable; any one file gives its folder.
    packaged = importlib.resources.files("laeo_data.recipe_files")
    for entry in packaged.iterdir():
        if entry.name.endswith(".json"):
            return Path(str(entry)).parent
    raise FileNotFoundError(f"no dataset recipes found in {packaged}; reinstall laeo")


@dataclass(frozen=True)
class SuccessExampleSpec:
    """Where a recipe's success examples come from."""

    source: str = "dataset"  # "dataset": successful states of the train split; "expert"
    pool: int = 500  # how many to keep (the paper's default use is 200)
    settle_steps: int = 5  # expert rollouts: steps run past the first success


@dataclass(frozen=True)
class Recipe:
    """One named dataset, as declared in ``datasets/<name>.json``."""

    name: str
    version: int
    kind: str  # "collect" | "render"
    env_id: str
    description: str = ""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    episodes: int = 0
    seed: int = 0
    val_every: int = 10
    noise: dict[str, list[float]] = field(default_factory=dict)
    behaviour: dict[str, Any] = field(default_factory=dict)  # v2: emulated checkpoints
    success_examples: SuccessExampleSpec = field(default_factory=SuccessExampleSpec)
    success_band: tuple[float, float] | None = None
    render_from: str | dict[str, Any] | None = (
        None  # kind "render": the state recipe (name or dict)
    )
    shard_episodes: int = 50
    calibration: str = ""
    # Frozen measurements (issue "named datasets a benchmark can stand on"): the success rate
    # of the recipe's stream as built with the pinned dependencies, where it was measured, the
    # fingerprint of its chosen episodes (laeo_data.fingerprint) and its reference scores.
    measured_success_rate: float | None = None
    measured_by: str = ""
    fingerprint: dict[str, Any] | None = None
    reference_scores: dict[str, Any] | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def file_name(self) -> str:
        return f"{self.name}-v{self.version}.h5"

    @property
    def stream(self) -> Recipe:
        """The collect recipe whose seeded stream this recipe holds: itself, or a render
        recipe's source truncated to the render recipe's episodes."""
        if self.kind != "render":
            return self
        source = render_source(self)
        return replace(source, episodes=self.episodes or source.episodes)

    @property
    def path(self) -> Path:
        """The recipe file that declares this recipe (and version)."""
        return recipe_file(self.name, self.version)

    @property
    def total_episodes(self) -> int:
        """Episodes a build holds (train + val); a render recipe's default is its source's."""
        if self.kind == "render" and not self.episodes:
            return render_source(self).episodes
        return self.episodes

    @property
    def frozen_success_rate(self) -> float | None:
        """The recorded rate of this recipe's stream (a render recipe holding all of its
        source's episodes has the source's)."""
        if self.measured_success_rate is not None or self.kind != "render":
            return self.measured_success_rate
        source = render_source(self)
        return source.measured_success_rate if self.total_episodes == source.episodes else None

    @property
    def acceptance_band(self) -> tuple[float, float] | None:
        """The success rates a build must land in.

        With a frozen ``measured_success_rate``: that rate plus or minus
        :data:`TOLERANCE_SE` binomial standard errors (at least :data:`MIN_TOLERANCE`), so a
        build that reproduces the frozen stream always passes. Without one: ``success_band``,
        the target the recipe was calibrated to.
        """
        p = self.frozen_success_rate
        if p is None:
            return self.success_band
        n = max(self.total_episodes, 1)
        tol = max(TOLERANCE_SE * math.sqrt(p * (1.0 - p) / n), MIN_TOLERANCE)
        return (round(max(0.0, p - tol), 4), round(min(1.0, p + tol), 4))

    def to_json(self) -> dict[str, Any]:
        """The recipe as recorded in the dataset's metadata, less what is measured after a
        build: its reference scores and, from v2 on, its frozen rate, fingerprint and
        calibration notes, so recording a measurement never changes the content hash of data
        built before it (v1 files keep their frozen layout and hashes)."""
        skip = {"reference_scores"} | (set(_RECORDED_AFTER_BUILD) if self.version >= 2 else set())
        raw = {k: v for k, v in self.raw.items() if k not in skip}
        return {**raw, "name": self.name, "version": self.version}


def parse_recipe(raw: dict[str, Any], source: str | Path = "<dict>") -> Recipe:
    """Validate a recipe given as a dict (the content of a ``datasets/*.json`` file)."""
    known = {f for f in Recipe.__dataclass_fields__ if f != "raw"} | {"small", "$comment"}
    unknown = set(raw) - known
    if unknown:
        raise ValueError(f"{source}: unknown recipe keys {sorted(unknown)}; known: {sorted(known)}")
    fields = {k: v for k, v in raw.items() if k in Recipe.__dataclass_fields__}
    fields["success_examples"] = SuccessExampleSpec(**raw.get("success_examples", {}))
    if raw.get("success_band") is not None:
        fields["success_band"] = tuple(raw["success_band"])
    recipe = Recipe(**fields, raw=raw)
    if recipe.kind not in ("collect", "render"):
        raise ValueError(f"{source}: kind must be 'collect' or 'render', got {recipe.kind!r}")
    if recipe.kind == "render" and not recipe.render_from:
        raise ValueError(f"{source}: a 'render' recipe needs 'render_from'")
    try:  # validate early
        collect.policy_model(recipe.noise, recipe.behaviour)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None
    return recipe


#: Older versions of a recipe live in ``datasets/v<N>/<name>.json``; ``datasets/<name>.json`` is
#: the latest. A version, once published, is frozen: a change that moves its data is a new one.
def _recipe_files() -> list[Path]:
    root = recipe_dir()
    return sorted(root.glob("*.json")) + sorted(root.glob("v[0-9]*/*.json"))


def _parse_file(path: Path) -> list[Recipe]:
    """The recipe a file declares and, if it has one, its ``_small`` variant."""
    raw = json.loads(path.read_text())
    base = parse_recipe({k: v for k, v in raw.items() if k != "small"}, path)
    if "small" not in raw:
        return [base]
    small_raw = {k: v for k, v in raw.items() if k != "small"} | raw["small"]
    small_raw["name"] = base.name + SMALL_SUFFIX
    if isinstance(base.render_from, str) and "render_from" not in raw["small"]:
        source, version = paths.parse_name(base.render_from)
        small_raw["render_from"] = source + SMALL_SUFFIX + (f"-v{version}" if version else "")
    return [base, parse_recipe(small_raw, path)]


def _load_versions() -> dict[str, dict[int, Recipe]]:
    out: dict[str, dict[int, Recipe]] = {}
    for path in _recipe_files():
        for recipe in _parse_file(path):
            versions = out.setdefault(recipe.name, {})
            if recipe.version in versions:
                raise ValueError(
                    f"{path}: {recipe.name} version {recipe.version} is declared twice; an "
                    "older version belongs in datasets/v<N>/, the latest in datasets/"
                )
            versions[recipe.version] = recipe
    return out


def _load_all() -> dict[str, Recipe]:
    """The latest version of every recipe."""
    return {name: versions[max(versions)] for name, versions in _load_versions().items()}


def versions(name: str) -> list[int]:
    """The versions of ``name`` that have a recipe, oldest first."""
    found = _load_versions().get(name)
    if not found:
        get_recipe(name)  # raises the error that lists the known names
    return sorted(found)


def all_recipes() -> list[Recipe]:
    """Every version of every recipe (frozen older versions included), by name then version."""
    return [r for _, v in sorted(_load_versions().items()) for _, r in sorted(v.items())]


def recipe_file(name: str, version: int | None = None) -> Path:
    """The file that declares ``name`` (latest version unless ``version``); a ``_small``
    variant lives in its base's file."""
    base = name.removesuffix(SMALL_SUFFIX)
    found = _load_versions().get(name)
    if version is None or not found or version == max(found):
        return recipe_dir() / f"{base}.json"
    return recipe_dir() / f"v{version}" / f"{base}.json"


def write_recipe_file(path: Path, raw: dict[str, Any]) -> None:
    """Write a recipe file atomically, in the files' own layout (2-space JSON, final newline)."""
    parse_recipe({k: v for k, v in raw.items() if k != "small"}, path)  # never write a bad one
    fileio.atomic_write(path, json.dumps(raw, indent=2, ensure_ascii=False) + "\n", mkdir=False)


def known_names() -> list[str]:
    """Every dataset name that has a recipe (paper scale and ``_small`` variants)."""
    return sorted(_load_all())


def get_recipe(name: str, version: int | None = None) -> Recipe:
    """The recipe called ``name`` (``"name-vN"`` or ``version=N`` pins a version; default: the
    latest); an unknown name raises an error that lists the known ones."""
    if version is None:
        name, version = paths.parse_name(name)
    recipes = _load_versions()
    if name not in recipes:
        raise KeyError(
            f"no dataset recipe named {name!r}. Known datasets: {', '.join(sorted(recipes))}"
        )
    found = recipes[name]
    if version is None:
        return found[max(found)]
    if version not in found:
        raise KeyError(
            f"dataset {name!r} has no version {version}; its recipes: "
            f"{', '.join(f'v{v}' for v in sorted(found))}"
        )
    return found[version]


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
    from laeo_data import fingerprint as fp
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
            root / ".shards" / recipe.file_name, workers, progress, backend, ray_address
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
    from laeo_data import fingerprint as fp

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


def _collect_jobs(recipe: Recipe, episodes: int, seed: int) -> list[collect.ShardJob]:
    noise = policy_model(recipe)
    return [
        collect.ShardJob("collect", recipe.env_id, recipe.env_kwargs, seed, rng_range, noise)
        for rng_range in collect.shard_ranges(episodes, recipe.shard_episodes)
    ]


def policy_model(recipe: Recipe) -> collect.PolicyModel:
    """What decides a recipe's actions: v1 noise around the expert or v2 checkpoints."""
    return collect.policy_model(recipe.noise, recipe.behaviour)


def _build_collect(recipe: Recipe, runner: _Runner):
    jobs = _collect_jobs(recipe, recipe.episodes, recipe.seed)
    shards = runner.run(jobs, "episodes", f"{recipe.name}: episodes")
    flat = collect.concat_shards(shards)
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


def render_source(recipe: Recipe) -> Recipe:
    """The collect recipe a render recipe re-renders: an inline dict, ``name-vN``, or a name,
    which means that recipe's version equal to the render recipe's own (image v2 renders the
    v2 state stream), so an older image version keeps rendering its own stream."""
    src = recipe.render_from
    if isinstance(src, dict):
        return parse_recipe(src)
    name, version = paths.parse_name(str(src))
    return get_recipe(name, version if version is not None else recipe.version)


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
    splits = {}
    for split_name, split in (("train", train), ("val", val)):
        images = _render(recipe, split, runner, f"render-{split_name}")
        splits[split_name] = replace(split, images=images)
    if source.success_examples.source != "dataset":
        raise ValueError(f"{recipe.name}: image recipes need success examples from the dataset")
    rows = train.obs_starts[examples.source_episode] + examples.source_step
    examples = replace(examples, images=splits["train"].images[rows])
    return splits["train"], splits["val"], examples, judged + "; images re-rendered", streams


def _render(recipe: Recipe, split: Split, runner: _Runner, subdir: str) -> np.ndarray:
    frames_per_shard = recipe.shard_episodes * FRAMES_PER_EPISODE
    ranges = collect.shard_ranges(len(split.observations), frames_per_shard)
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


#: Recipe keys written after a build from its measurements (left out of v2 files' metadata).
_RECORDED_AFTER_BUILD = ("measured_success_rate", "measured_by", "fingerprint", "calibration")

#: Recipe fields that record measurements, not how to build: editing them keeps shards.
_MEASUREMENT_FIELDS = ("raw", "reference_scores", *_RECORDED_AFTER_BUILD)


def _shard_fingerprint(recipe: Recipe) -> dict[str, Any]:
    """What finished shards depend on: the recipe, a render's source recipe, the package."""

    def fields(r: Recipe) -> dict[str, Any]:
        return {
            f: getattr(r, f) for f in Recipe.__dataclass_fields__ if f not in _MEASUREMENT_FIELDS
        }

    source = fields(render_source(recipe)) if recipe.kind == "render" else None
    return {"recipe": fields(recipe), "source": source, "laeo_data": __version__}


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
