"""Reference scores of named datasets (D4RL style) and normalised scores: reading them, and
recording measured ones in the recipe files.

Every named dataset's recipe file records, under ``reference_scores``, the success rates of a
uniformly random policy and of the noise-free scripted expert, measured in the dataset's env
(an image set's image env) with the learners' evaluation protocol
(:func:`laeo_algo.evaluate.evaluate`: an episode succeeds if ``info["is_success"]`` holds after
any action; reset seeds from ``laeo_data.eval_protocol.EVAL_SEED`` on), and behavioural
cloning's score over training seeds (``bc_mean`` / ``bc_se``). ``laeo reference scores NAME
--write`` and ``laeo reference bc NAME --write`` measure them (with
:mod:`laeo_algo.measure_reference`) and record them here (:func:`record_scores`,
:func:`record_bc`); nothing here is typed in.

Import names from this module (``from laeo_data.reference_scores import normalized_score``):
the package attribute ``laeo_data.reference_scores`` is the function of that name.

>>> scores = reference_scores("fetch_push_medium")  # doctest: +SKIP
>>> normalized_score("fetch_push_medium", 0.8)  # 100 * (0.8 - random) / (expert - random)  # doctest: +SKIP
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from laeo_data import eval_protocol, recipes

#: How to measure a dataset's random/expert scores (the errors below name it).
SCORES_COMMAND = "laeo reference scores {name} --write"
#: How to measure BC's score.
BC_COMMAND = "laeo reference bc {name} --write"

#: The learners' evaluation protocol (laeo_data.eval_protocol): first reset seed, episodes.
EVAL_SEED = eval_protocol.EVAL_SEED
EVAL_EPISODES = eval_protocol.REFERENCE_EPISODES


@dataclass(frozen=True)
class ReferenceScores:
    """A named dataset's reference success rates (fractions in [0, 1]).

    ``random`` and ``expert``: measured policies on the evaluation protocol; ``data``: the
    dataset's own episode success rate (its recipe's frozen rate; ``None`` where the full set
    was never built); ``bc_mean`` / ``bc_se``: behavioural cloning over training seeds (``None``
    until measured); ``protocol``: how the numbers were measured. ``random_return`` /
    ``expert_return``: the same episodes' mean return in the env's reward (the per-step success
    flag that Minari exports), the units of Minari's ``ref_min_score`` / ``ref_max_score``.
    """

    random: float
    expert: float
    data: float | None
    bc_mean: float | None
    bc_se: float | None
    protocol: str
    random_return: float | None = None
    expert_return: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The fields as a JSON-able dict."""
        return asdict(self)


def reference_scores(name: str | recipes.Recipe) -> ReferenceScores:
    """The reference scores recorded for the named dataset (``_small`` variants included)."""
    recipe = name if isinstance(name, recipes.Recipe) else recipes.get_recipe(name)
    name = recipe.name
    stored = recipe.reference_scores
    if not stored or stored.get("random") is None or stored.get("expert") is None:
        raise KeyError(
            f"{name}: no reference scores recorded in {recipes.recipe_file(name, recipe.version)}; "
            f"measure them with `{SCORES_COMMAND.format(name=name)}`"
        )
    return ReferenceScores(
        random=float(stored["random"]),
        expert=float(stored["expert"]),
        data=recipe.frozen_success_rate,
        bc_mean=stored.get("bc_mean"),
        bc_se=stored.get("bc_se"),
        protocol=str(stored.get("protocol", "")),
        random_return=stored.get("random_return"),
        expert_return=stored.get("expert_return"),
    )


def normalized_score(name: str | recipes.Recipe, success_rate: float) -> float:
    """``100 * (success_rate - random) / (expert - random)`` with the dataset's references."""
    scores = reference_scores(name)
    span = scores.expert - scores.random
    if span <= 0:
        raise ValueError(
            f"{getattr(name, 'name', name)}: the expert ({scores.expert:.3f}) does not beat random ({scores.random:.3f}); "
            "a normalised score is undefined"
        )
    return 100.0 * (float(success_rate) - scores.random) / span


def record_scores(name: str, scores: dict[str, Any], measured_by: str) -> Path:
    """Record measured random/expert scores (what :func:`laeo_algo.measure_reference.measure`
    returns) under ``reference_scores`` in ``name``'s recipe file (its latest version), keeping
    the BC fields already there; returns the file written (atomically)."""
    path = recipes.recipe_file(name)
    raw = json.loads(path.read_text())
    old = raw.get("reference_scores") or {}
    raw["reference_scores"] = {
        "random": scores["random"],
        "random_se": round(scores["random_se"], 4),
        "expert": scores["expert"],
        "expert_se": round(scores["expert_se"], 4),
        "random_return": scores["random_return"],
        "expert_return": scores["expert_return"],
        "episodes": scores["episodes"],
        "reset_successes": scores["reset_successes"],
        "bc_mean": old.get("bc_mean"),
        "bc_se": old.get("bc_se"),
        "protocol": scores["protocol"],
        "measured_by": measured_by,
    }
    recipes.write_recipe_file(path, raw)
    return path


def record_bc(name: str, row: dict[str, Any]) -> Path:
    """Record BC's measured score (a row of :func:`laeo_algo.measure_reference.measure_bc`:
    ``version``, ``bc_mean``, ``bc_se``, ``bc_rates``, ``bc_protocol``, ``dataset_sha256``) in
    the recipe file of the version it was measured on; returns the file written (atomically).

    Raises:
        ValueError: ``name`` is a ``_small`` variant (BC is recorded for the paper-size
            dataset), or its random/expert scores are not recorded yet.
    """
    if name.endswith(recipes.SMALL_SUFFIX):
        raise ValueError(f"{name}: record BC for the paper-size dataset, not a _small variant")
    path = recipes.recipe_file(name, row["version"])
    raw = json.loads(path.read_text())
    if not raw.get("reference_scores"):
        raise ValueError(
            f"{name}: measure random/expert first (`{SCORES_COMMAND.format(name=name)}`)"
        )
    raw["reference_scores"].update(
        bc_mean=row["bc_mean"],
        bc_se=row["bc_se"],
        bc_rates=row["bc_rates"],
        bc_protocol=f"{row['bc_protocol']}; dataset content sha256 {row['dataset_sha256']}",
    )
    recipes.write_recipe_file(path, raw)
    return path
