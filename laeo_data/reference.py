"""Reference scores of named datasets (D4RL style) and normalised scores.

Every named dataset's recipe file records, under ``reference_scores``, the success rates of a
uniformly random policy and of the noise-free scripted expert, measured in the dataset's env
(an image set's image env) with the learners' evaluation protocol
(:func:`laeo_algo.evaluate.evaluate`: an episode succeeds if ``info["is_success"]`` holds after
any action; reset seeds from ``laeo_data.eval_protocol.EVAL_SEED`` on). ``benchmarks/reference_scores.py`` measures them
(with :func:`laeo_algo.reference.measure`) and
records them; nothing here is typed in.

>>> scores = reference_scores("fetch_push_medium")  # doctest: +SKIP
>>> normalized_score("fetch_push_medium", 0.8)  # 100 * (0.8 - random) / (expert - random)  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from laeo_data import eval_protocol, recipes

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
            "measure them "
            f"with `python benchmarks/reference_scores.py --write {name}`"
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
