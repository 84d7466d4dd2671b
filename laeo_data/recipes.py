"""Named datasets: what a recipe is, its versions and lookup.

A recipe file ``datasets/<name>.json`` defines one named dataset and, optionally, a ``small``
variant (``<name>_small``) used by the tests and the quickstart. Two kinds exist:

* ``collect``: roll out a behaviour model (the scripted expert with per-episode noise from a
  schedule, or emulated checkpoints) on seeded resets;
* ``render``: take the trajectories of another (state) recipe and re-render their stored
  simulator states with an image env's camera, so both hold the same episodes.

Building a recipe into a dataset file is :mod:`laeo_data.build`'s job; this module only parses,
versions and finds recipes, so everything below the build (the fingerprint included) can read
a recipe without importing the build.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from laeo_data import collect, fileio, paths

SMALL_SUFFIX = "_small"
#: A build reproduces a recipe's frozen success rate if it lands within this many binomial
#: standard errors of it (and never closer than :data:`MIN_TOLERANCE`): an identical stream
#: gives the identical rate; the slack is for builds on other dependency versions.
TOLERANCE_SE = 3.0
MIN_TOLERANCE = 0.01


#: Where the recipe files are (also used below the recipes, by the shipped agent runs).
recipe_dir = paths.recipe_dir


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


def policy_model(recipe: Recipe) -> collect.PolicyModel:
    """What decides a recipe's actions: v1 noise around the expert or v2 checkpoints."""
    return collect.policy_model(recipe.noise, recipe.behaviour)


def render_source(recipe: Recipe) -> Recipe:
    """The collect recipe a render recipe re-renders: an inline dict, ``name-vN``, or a name,
    which means that recipe's version equal to the render recipe's own (image v2 renders the
    v2 state stream), so an older image version keeps rendering its own stream."""
    src = recipe.render_from
    if isinstance(src, dict):
        return parse_recipe(src)
    name, version = paths.parse_name(str(src))
    return get_recipe(name, version if version is not None else recipe.version)


#: Recipe keys written after a build from its measurements (left out of v2 files' metadata).
_RECORDED_AFTER_BUILD = ("measured_success_rate", "measured_by", "fingerprint", "calibration")
