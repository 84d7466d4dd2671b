"""The pieces experiments are made of: a cell (one training run and its evaluations), a claim's
comparison, an experiment, the LAEO variants a study may run, and the grid helpers that lay
cells out by row, method and seed (:mod:`laeo_algo.experiments.specs` builds the experiments
from them and re-exports them)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from laeo_algo.experiments.scales import Scale, is_image_dataset, policy_kind

__all__ = [
    "VARIANTS",
    "Cell",
    "Comparison",
    "EvalTarget",
    "Experiment",
    "settings_label",
]


@dataclass(frozen=True)
class EvalTarget:
    """One evaluation of a trained cell.

    ``policy``: a key of :data:`POLICY_KINDS` (``"agent"``, ``"cem"`` or ``"random"``).
    ``env_id`` ``None`` means the training dataset's env.
    """

    label: str
    policy: str = "agent"
    env_id: str | None = None
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    example_dataset: str | None = None

    def __post_init__(self) -> None:
        policy_kind(self.policy)  # fail when the spec is written, not when the cell runs


#: Named variants of a method beyond the paper, for studies: label -> (method, config
#: overrides). docs/algorithm.md ("Critic variants") says what each one is.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # Temporal-difference InfoNCE critic: Q of the current actor, not of the behaviour.
    "laeo_td": ("laeo", {"critic_variant": "td_infonce"}),
    # The same with 64 success examples among the candidate futures of the TD term, so that
    # the bootstrapped occupancy is learned at the states the readout asks about.
    "laeo_td_examples": ("laeo", {"critic_variant": "td_infonce", "td_example_goals": 64}),
    # The paper's Monte Carlo critic plus negatives that differ from a positive only in the
    # action, so that it must learn how the action changes the future.
    "laeo_action_neg": ("laeo", {"action_negative_weight": 1.0}),
}


@dataclass(frozen=True)
class Cell:
    """One training run and its evaluations; ``group`` is the table row it belongs to."""

    experiment: str
    group: str
    dataset: str
    method: str
    seed: int
    num_success_examples: int | None = None
    evals: tuple[EvalTarget, ...] = (EvalTarget("default"),)
    # A key of VARIANTS: the method's config with that variant's overrides ("": the preset).
    variant: str = ""
    # Record the critic diagnostics (laeo_algo.diagnostics) at every point of the curve.
    diagnose: bool = False
    # Config fields a study changes beyond the variant's, as sorted (field, value) pairs
    # (laeo_algo.experiments.runner.run_cell); the paper's experiments set none.
    settings: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.variant and VARIANTS.get(self.variant, ("",))[0] != self.method:
            raise ValueError(f"{self.variant!r} is not a variant of method {self.method!r}")

    @property
    def label(self) -> str:
        """The table column of this cell: the variant's name, else the method's."""
        return self.variant or self.method

    @property
    def overrides(self) -> dict[str, Any]:
        """Config fields that the variant and the settings change (none without either)."""
        return {**(VARIANTS[self.variant][1] if self.variant else {}), **dict(self.settings)}

    def fit_key(self, scale: Scale) -> str:
        """Identifies the training run: cells with the same key are trained once."""
        n = "all" if self.num_success_examples is None else self.num_success_examples
        key = f"{self.dataset}|{self.label}|{scale.preset}|{self.steps(scale)}|s{self.seed}|n{n}"
        key += f"|{settings_label(dict(self.settings))}" if self.settings else ""
        return key + ("|diag" if self.diagnose else "")

    def steps(self, scale: Scale) -> int:
        """Gradient steps of this run (critics that CEM plans over may train longer)."""
        planned = any(policy_kind(t.policy).plans for t in self.evals)
        if planned and scale.cem_critic_steps is not None:
            return scale.cem_critic_steps
        return scale.steps_for(self.dataset)


def settings_label(settings: dict[str, Any]) -> str:
    """How a study names config overrides: ``"f=v, g=w"`` (values as Python literals, fields
    sorted), or ``"as the scale"`` for none."""
    return ", ".join(f"{k}={v!r}" for k, v in sorted(settings.items())) or "as the scale"


@dataclass(frozen=True)
class Comparison:
    """One point of a claim: the paper says (``row_a``, ``method_a``) succeeds more often than
    (``row_b``, ``method_b``); rows are table rows of the experiment."""

    row_a: str
    method_a: str
    row_b: str
    method_b: str


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments: its cells, its claim, and how to draw it."""

    name: str
    number: int
    title: str
    claim: str  # what the paper states
    methods: tuple[str, ...]
    cells: Callable[[Scale], list[Cell]]
    plot: str = "bars"  # "bars" (groups on x) or "lines" (numeric x from x_values)
    x_label: str = ""
    x_values: Callable[[Scale], dict[str, float]] = field(default=lambda s: {})
    # The claim point by point, from the table rows (in order) of a results file.
    comparisons: Callable[[list[str]], list[Comparison]] = field(default=lambda rows: [])
    # What ``claim`` is: the paper's statement, or a study's own rule.
    claim_label: str = "Paper"
    # Rows the experiment has but leaves out at a scale, and why (the plan lists them).
    waiting: Callable[[Scale], list[str]] = field(default=lambda s: [])


def _versus(rows: list[str], pairs: list[tuple[str, str]]) -> list[Comparison]:
    """``method_a`` above ``method_b`` on every row, for each pair."""
    return [Comparison(r, a, r, b) for r in rows for a, b in pairs]


def _name(base: str, scale: Scale) -> str:
    name = scale.dataset(base)
    if name is None:
        raise ValueError(f"scale {scale.name!r} has no dataset for {base!r}")
    return name


def _grid(
    experiment: str,
    groups: list[tuple[str, str, int | None]],
    methods: tuple[str, ...],
    scale: Scale,
    *,
    headline: bool = False,
) -> list[Cell]:
    """Cells of every (group, method, seed); a group is (label, base dataset, num examples).

    Image groups get the scale's image seeds and methods unless the experiment is a
    ``headline`` claim; groups whose dataset the scale leaves out are skipped."""
    named = [(label, scale.dataset(base), n) for label, base, n in groups]
    return _rows(experiment, [g for g in named if g[1] is not None], methods, scale, headline)


def _rows(
    experiment: str,
    groups: list[tuple[str, str, int | None]],
    methods: tuple[str, ...],
    scale: Scale,
    headline: bool = False,
) -> list[Cell]:
    """Cells of every (group, method, seed); a group is (label, dataset, num examples). An
    image row gets the scale's image seeds and methods unless ``headline``."""
    cells = []
    for label, dataset, n in groups[: scale.max_groups]:
        seeds, kept = scale.experiment_seeds.get(experiment, scale.seeds), methods
        if is_image_dataset(dataset) and not headline:
            seeds = tuple(s for s in scale.image_seeds or seeds if s in seeds)
            kept = tuple(m for m in methods if m in (scale.image_methods or methods))
        cells.extend(
            Cell(experiment, label, dataset, method, seed, n) for method in kept for seed in seeds
        )
    return cells
