"""The reproduction scales (``tiny``, ``cpu``, ``paper``: how big every run of an experiment
is) and the kinds of evaluation policy (how each runs at a scale).

:mod:`laeo_algo.experiments.specs` re-exports everything here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from laeo_algo.cem_config import CEMConfig
from laeo_data.eval_protocol import EVAL_SEED
from laeo_data.recipes import get_recipe


@dataclass(frozen=True)
class Scale:
    """How big every run of an experiment is."""

    name: str
    preset: str  # config preset of every method
    dataset_suffix: str  # appended to recipe names ("_small" or "") not in ``datasets``
    seeds: tuple[int, ...]
    multitask_seeds: tuple[int, ...]
    state_steps: int  # gradient steps on state datasets
    image_steps: int  # gradient steps on image datasets
    eval_episodes: int  # per seed and evaluation
    eval_seed: int  # reset seed of the first evaluation episode (same for every method)
    num_examples: tuple[int, ...]  # success-example counts of the examples study
    cem: CEMConfig
    cem_episodes: int
    max_eval_steps: int | None = None  # cut evaluation episodes short (tiny scale only)
    # Gradient steps of the critics CEM plans over (None: state_steps). CEM needs a sharper
    # critic than the actor does: at 1,500 or 4,000 small steps it succeeded on no drawer task.
    cem_critic_steps: int | None = None
    max_groups: int | None = None  # only the first rows of each experiment (tiny scale only)
    # Evaluations of the trained policy along each run, evenly spaced, the last at the end
    # (4: at 25/50/75/100% of the steps). Kept in each record's ``curve``; 1: the end only.
    # The spacing must be a multiple of the preset's ``steps_per_call`` (50 for ``small``).
    curve_points: int = 1
    # The recipe a paper dataset is replaced by at this scale (None: its rows are left out); the
    # paper datasets not named here get ``dataset_suffix``.
    datasets: Mapping[str, str | None] = field(default_factory=dict)
    # The size study's datasets, smallest first (None: the paper's three, with the suffix).
    size_study: tuple[str, ...] | None = None
    # Seeds and methods of runs on image datasets (None: ``seeds`` and every method of the
    # experiment); an experiment marked ``headline`` always gets ``seeds``.
    image_seeds: tuple[int, ...] | None = None
    image_methods: tuple[str, ...] | None = None
    # Seeds of an experiment's rows where they are not ``seeds`` (image rows: at most these).
    experiment_seeds: Mapping[str, tuple[int, ...]] = field(default_factory=dict)
    compute_dtype: str | None = None  # overrides the preset's (None: keep it)
    description: str = ""
    # The newest dataset version the scale's runs use (None: the latest of each recipe). The
    # reproduction was made on v1/v2 data: a v3 recipe must not move its rows silently; records
    # keep the plain names, and the build each was measured on is checked by its content hash.
    data_version: int | None = 2
    # Resources of one training run as a Ray task (``laeo reproduce --backend ray``): how it
    # runs, not what it computes, so no fit key, record key or results file depends on them
    # (:data:`EXECUTION_FIELDS`).
    ray_num_cpus: float = 1.0
    ray_num_gpus: float = 0.0

    def steps_for(self, dataset: str) -> int:
        """Gradient steps of a run on ``dataset`` (a recipe name): image or state steps."""
        return self.image_steps if is_image_dataset(dataset) else self.state_steps

    def episodes_for(self, policy: str) -> int:
        """Evaluation episodes per seed of an ``EvalTarget.policy`` (planners get fewer)."""
        return policy_kind(policy).episodes(self)

    def dataset_ref(self, name: str) -> str:
        """``name`` pinned to the newest version <= :attr:`data_version` (``name-vN``), or
        ``name`` itself when its latest version is within the pin (or there is no pin); a name
        that pins its own version (``name-vN``) stays as it is."""
        from laeo_data.paths import parse_name
        from laeo_data.recipes import versions

        if self.data_version is None or parse_name(name)[1] is not None:
            return name
        found = versions(name)
        usable = [v for v in found if v <= self.data_version]
        if not usable:
            raise ValueError(
                f"scale {self.name!r} uses dataset versions <= {self.data_version}, and "
                f"{name} has only {', '.join(f'v{v}' for v in found)}"
            )
        return name if max(found) == max(usable) else f"{name}-v{max(usable)}"

    def dataset(self, base: str) -> str | None:
        """The recipe that stands for the paper's dataset ``base`` at this scale (None: none)."""
        if base in self.datasets:
            return self.datasets[base]
        return base + self.dataset_suffix

    def to_dict(self) -> dict[str, Any]:
        """The scale as its results files record it (what the runs compute: without the
        :data:`EXECUTION_FIELDS`)."""
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in EXECUTION_FIELDS}
        d["cem"] = dataclasses.asdict(self.cem)
        d["datasets"] = dict(self.datasets)
        d["experiment_seeds"] = {k: list(v) for k, v in self.experiment_seeds.items()}
        return d


#: ``Scale`` fields that say how runs execute, not what they compute: left out of
#: :meth:`Scale.to_dict` (and never part of a fit key), so results do not depend on them.
EXECUTION_FIELDS = frozenset({"ray_num_cpus", "ray_num_gpus"})


SCALES: dict[str, Scale] = {
    "tiny": Scale(
        name="tiny",
        preset="small",
        dataset_suffix="_small",
        seeds=(0,),
        multitask_seeds=(0,),
        state_steps=100,  # two jitted calls of 50 steps: the curve's two points
        image_steps=100,
        eval_episodes=1,
        eval_seed=EVAL_SEED,
        num_examples=(1,),
        cem=CEMConfig(iterations=2, population=64, elites=8),
        cem_episodes=1,
        max_eval_steps=3,
        max_groups=1,
        curve_points=2,
        description="smoke test of the pipeline; the numbers mean nothing",
    ),
    "cpu": Scale(
        name="cpu",
        preset="small",
        dataset_suffix="",
        seeds=(0, 1, 2, 3, 4),
        multitask_seeds=(0, 1, 2),
        state_steps=20_000,
        image_steps=5_000,
        eval_episodes=50,
        eval_seed=EVAL_SEED,
        num_examples=(1,),
        cem=CEMConfig(iterations=5, population=1_000, elites=200),
        cem_episodes=10,
        curve_points=4,
        # The paper's 31,271-episode FetchPush image sets take 71 min to build here and more
        # memory than the machine has; their first 3,966 episodes (the paper's 0.1x) stand in.
        datasets={
            "fetch_push_image_medium": "fetch_push_image_0.1x",
            "fetch_push_occluded_medium": "fetch_push_occluded_0.1x",
        },
        size_study=("fetch_push_image_10x_small", "fetch_push_image_0.1x"),
        image_seeds=(0, 1, 2),
        image_methods=("laeo", "oril"),
        # 3 seeds (a comparison, not a headline claim) keep the total near the 8-hour budget.
        experiment_seeds={
            "data_quality": (0, 1, 2),
            "low_quality_data": (0, 1, 2),
            "v3_first_look": (0, 1, 2),
            "v3_low_quality_data": (0, 1, 2),
        },
        # bf16 in, f32 accumulate: 1.4x the f32 steps/s of a small run pinned to one core.
        compute_dtype="bfloat16",
        description=(
            "2-core CPU, about 9 h with --jobs 2: small presets (hidden 256, repr 64, batch 256 state / 64 "
            "image, bf16); the paper-size state datasets (4,000 episodes), 20,000 steps, 5 "
            "seeds (data quality 3); image sets of 3,966-4,000 episodes, 5,000 steps, LAEO and "
            "ORIL, 3 seeds (the occluded camera 5); 50 evaluation episodes at 25/50/75/100% of "
            "each run"
        ),
    ),
    "paper": Scale(
        name="paper",
        preset="paper",
        dataset_suffix="",
        seeds=(0, 1, 2, 3, 4),
        multitask_seeds=(0, 1, 2, 3, 4, 5, 6, 7),
        state_steps=500_000,
        image_steps=500_000,
        eval_episodes=100,
        eval_seed=EVAL_SEED,
        num_examples=(1, 10, 50, 100, 200),
        cem=CEMConfig(),
        cem_episodes=20,
        description="the paper's datasets and networks (docs/algorithm.md); for a GPU machine",
        ray_num_gpus=1.0,  # the GPU scale: one GPU per training run on a cluster
    ),
}


@dataclass(frozen=True)
class PolicyKind:
    """How one kind of evaluation policy runs (see :data:`POLICY_KINDS`)."""

    #: Plans over the trained critic: the cell's critic trains ``Scale.cem_critic_steps``.
    plans: bool
    #: Evaluation episodes per seed at a scale.
    episodes: Callable[[Scale], int]
    #: The policy is the trained agent itself: its records carry the trained method's name
    #: (the others carry the policy's name).
    is_trained_agent: bool = False


#: ``EvalTarget.policy`` -> how it runs (the runner builds each kind's policy).
POLICY_KINDS: dict[str, PolicyKind] = {
    # The trained policy.
    "agent": PolicyKind(plans=False, episodes=lambda s: s.eval_episodes, is_trained_agent=True),
    # CEM over the trained critic towards one success example of ``example_dataset``.
    "cem": PolicyKind(plans=True, episodes=lambda s: s.cem_episodes),
    # Uniform random actions: the floor of the CEM study, on as many episodes as CEM.
    "random": PolicyKind(plans=False, episodes=lambda s: s.cem_episodes),
}


def policy_kind(policy: str) -> PolicyKind:
    """The :class:`PolicyKind` of an ``EvalTarget.policy``; an unknown name is a ``ValueError``."""
    if policy not in POLICY_KINDS:
        raise ValueError(f"unknown evaluation policy {policy!r}; known: {sorted(POLICY_KINDS)}")
    return POLICY_KINDS[policy]


def is_image_dataset(dataset: str) -> bool:
    """Whether the recipe ``dataset`` holds images (it trains for ``Scale.image_steps``): render
    recipes are the camera images of a state recipe."""
    return get_recipe(dataset).kind == "render"
