"""The paper's seven experiments (docs/results/README.md), and studies beyond the paper (the
low-quality-data study, the datasets-v3 first look), as
lists of cells, at three scales (:mod:`laeo_algo.experiments.scales`, re-exported here).

A *cell* is one training run (dataset, method, seed, number of success examples) and the
evaluations made with the trained agent. Experiments share cells where the paper's do (the
FetchPush-image LAEO run of the benchmark is also the "all examples" point of the examples
study and the 1x point of the size study); the runner trains each distinct cell once.

Scales: ``tiny`` (a smoke test: seconds per cell), ``cpu`` (sized so that learning happens on a
2-core CPU machine in about 9 hours: small presets, the paper-size state datasets at 20,000
steps and 5 seeds, the 3,966-episode image sets at 5,000 steps and 3 seeds) and ``paper`` (the
paper's datasets and presets, 5 seeds, 8 for the multitask study; for a GPU machine).

Facts about the datasets (which are images, how many episodes, how many success examples) come
from their recipes (``laeo_data.recipes.get_recipe``); how each kind of evaluation policy runs
comes from :data:`POLICY_KINDS`.
"""

from __future__ import annotations

import dataclasses

from laeo_algo.experiments.cells import (
    VARIANTS,
    Cell,
    Comparison,
    EvalTarget,
    Experiment,
    _grid,
    _name,
    _rows,
    _versus,
    settings_label,
)
from laeo_algo.experiments.scales import (
    POLICY_KINDS,
    SCALES,
    PolicyKind,
    Scale,
    is_image_dataset,
    policy_kind,
)
from laeo_data.recipes import get_recipe

__all__ = [
    "EXPERIMENTS",
    "POLICY_KINDS",
    "SCALES",
    "VARIANTS",
    "Cell",
    "Comparison",
    "EvalTarget",
    "Experiment",
    "PolicyKind",
    "Scale",
    "experiment_cells",
    "is_image_dataset",
    "policy_kind",
    "settings_label",
    "v3_rows_waiting",
    "v3_study_rows_waiting",
]


#: The benchmark's claim: LAEO above ORIL and PURL, and every example-based method above BC.
_BENCHMARK_PAIRS = [
    ("laeo", "oril"),
    ("laeo", "purl"),
    ("laeo", "bc"),
    ("oril", "bc"),
    ("purl", "bc"),
]


BASELINES = ("laeo", "oril", "purl", "bc")

BENCHMARK_TASKS = [
    ("FetchReach", "fetch_reach_medium", None),
    ("FetchPush", "fetch_push_medium", None),
    ("FetchReach-image", "fetch_reach_image_medium", None),
    ("FetchPush-image", "fetch_push_image_medium", None),
    ("SawyerWindowOpen", "sawyer_window_open_medium", None),
    ("SawyerDrawerClose", "sawyer_drawer_close_medium", None),
]

HARD_TASKS = [
    ("FetchReach (hard)", "fetch_reach_hard", None),
    ("FetchPush (hard)", "fetch_push_hard", None),
    ("FetchReach-image (hard)", "fetch_reach_image_hard", None),
]

SIZE_TASKS = [
    ("0.1x", "fetch_push_image_0.1x"),
    ("1x", "fetch_push_image_medium"),
    ("10x", "fetch_push_image_10x"),
]

RANDOM_X_SPLITS = ("train", "interpolation", "extrapolation")
MULTITASK_TASKS = ("close", "half_closed", "open", "reach_near", "reach_medium", "reach_far")


def _examples_cells(scale: Scale) -> list[Cell]:
    groups = [(str(n), "fetch_push_image_medium", n) for n in scale.num_examples]
    groups.append(("all", "fetch_push_image_medium", None))
    return _grid("success_examples", groups, ("laeo", "oril"), scale)


def _examples_x(scale: Scale) -> dict[str, float]:
    # "all": the whole example pool the recipe keeps.
    pool = get_recipe(scale.dataset_ref(_name("fetch_push_image_medium", scale)))
    pool = pool.success_examples.pool
    return {**{str(n): float(n) for n in scale.num_examples}, "all": float(pool)}


def _size_datasets(scale: Scale) -> list[str]:
    """The size study's datasets at ``scale``, smallest first."""
    if scale.size_study is not None:
        return list(scale.size_study)
    return [_name(base, scale) for _, base in SIZE_TASKS]


def size_label(dataset: str, scale: Scale) -> str:
    """A size-study row: the dataset's episode count, plus the paper's 0.1x/1x/10x where the
    count is the paper's (both of the versions ``scale`` uses)."""
    episodes = get_recipe(scale.dataset_ref(dataset)).total_episodes
    paper = {
        get_recipe(scale.dataset_ref(base)).total_episodes: factor for factor, base in SIZE_TASKS
    }
    return f"{episodes:,} episodes" + (f" ({paper[episodes]})" if episodes in paper else "")


def _size_cells(scale: Scale) -> list[Cell]:
    # Every dataset of the size study is its own row, named by it (not by a paper base).
    groups = [(size_label(ds, scale), ds, None) for ds in _size_datasets(scale)]
    return _rows("dataset_size", groups, ("laeo", "oril"), scale)


def _size_x(scale: Scale) -> dict[str, float]:
    # The plot's x axis: the episodes each dataset of the size study holds at this scale.
    return {
        size_label(ds, scale): float(get_recipe(scale.dataset_ref(ds)).total_episodes)
        for ds in _size_datasets(scale)
    }


def _random_x_cells(scale: Scale) -> list[Cell]:
    evals = tuple(
        EvalTarget(
            split, env_id="LAEO/SawyerDrawerRandomX-v0", env_kwargs=(("x_positions", split),)
        )
        for split in RANDOM_X_SPLITS
    )
    return [
        Cell(
            "random_x",
            "RandomX drawer",
            _name("sawyer_drawer_random_x_medium", scale),
            m,
            s,
            None,
            evals,
        )
        for m in ("laeo", "gcrl")
        for s in scale.seeds
    ]


def _multitask_cells(
    scale: Scale, experiment: str = "multitask", version: int | None = None
) -> list[Cell]:
    """CEM and random actions on the six drawer tasks over the RandomX LAEO critic (of recipe
    ``version`` when given, else the scale's)."""
    evals = tuple(
        EvalTarget(
            task,
            policy=policy,
            env_id="LAEO/SawyerDrawerMultitask-v0",
            env_kwargs=(("task", task),),
            example_dataset=_name(f"sawyer_drawer_multitask_{task}", scale),
        )
        for task in MULTITASK_TASKS
        for policy in ("cem", "random")
    )
    dataset = _name("sawyer_drawer_random_x_medium", scale)
    return [
        Cell(
            experiment,
            "multitask",
            dataset if version is None else f"{dataset}-v{version}",
            "laeo",
            s,
            None,
            evals,
        )
        for s in scale.multitask_seeds
    ]


#: The low-quality-data study (beyond the paper): every LAEO variant on the hard sets and on
#: the medium sets where the paper's LAEO does well, beside ORIL and BC on the succeeding
#: episodes (a reference that reads the oracle flags).
STUDY_TASKS = [
    ("FetchPush (hard)", "fetch_push_hard", None),
    ("FetchReach (hard)", "fetch_reach_hard", None),
    ("FetchPush", "fetch_push_medium", None),
    ("SawyerWindowOpen", "sawyer_window_open_medium", None),
    ("SawyerDrawerClose", "sawyer_drawer_close_medium", None),
]
# laeo_td_examples (VARIANTS) is an option the study does not run: a TD run costs 1.4 diagnosed
# paper runs here, and a second TD variant did not fit this machine's budget.
STUDY_VARIANTS = ("laeo_td", "laeo_action_neg")
STUDY_METHODS = ("laeo", *STUDY_VARIANTS, "oril", "bc_success")
#: Rows whose LAEO runs record the critic diagnostics along the curve (a hard set and its
#: medium set: the mechanism is read from the difference): every variant run, and the paper's
#: LAEO on seed 0 (its other seeds are the benchmark / data-quality runs, shared).
STUDY_DIAGNOSED_ROWS = ("FetchPush (hard)", "FetchPush")
STUDY_HARD_ROWS = ("FetchPush (hard)", "FetchReach (hard)")


def _study_cells(scale: Scale) -> list[Cell]:
    """The study's cells in the order the runner trains them (cheap runs first, see below)."""
    grid = _grid("low_quality_data", STUDY_TASKS, ("laeo", "oril", "bc_success"), scale)
    return _study_order(grid, STUDY_DIAGNOSED_ROWS)


def _study_order(grid: list[Cell], diagnosed_rows: tuple[str, ...]) -> list[Cell]:
    """The study's grid of (row, paper LAEO / ORIL / bc_success, seed) with every variant added,
    in the order the runner trains them (cheap runs first, see below). On ``diagnosed_rows``
    every variant run and the paper's LAEO on seed 0 record the critic diagnostics."""
    cells = []
    for cell in grid:
        if cell.method != "laeo":
            cells.append(cell)
            continue
        diagnose = cell.group in diagnosed_rows
        cells.append(dataclasses.replace(cell, diagnose=diagnose and cell.seed == 0))
    variants = [
        dataclasses.replace(c, variant=v, diagnose=c.group in diagnosed_rows)
        for v in reversed(STUDY_VARIANTS)
        for c in cells
        if c.method == "laeo" and not c.variant
    ]
    order = {label: i for i, label in enumerate(dict.fromkeys(c.group for c in grid))}
    # Row by row: the paper's LAEO, bc_success and ORIL (cheap or shared), then the variants,
    # cheapest first; the TD critic's runs (the costliest) come after every row's.
    rank = {m: i for i, m in enumerate(("laeo", "bc_success", "oril", *reversed(STUDY_VARIANTS)))}
    return sorted(
        cells + variants,
        key=lambda c: (c.label == "laeo_td", order[c.group], rank[c.label], c.seed),
    )


def _study_comparisons(rows: list[str]) -> list[Comparison]:
    """Each variant against the paper's LAEO on every row, and against ORIL on the hard rows."""
    out = [Comparison(r, v, r, "laeo") for r in rows for v in STUDY_VARIANTS]
    out += [
        Comparison(r, v, r, "oril") for r in rows if r in STUDY_HARD_ROWS for v in STUDY_VARIANTS
    ]
    return out


#: The v3 first look (datasets v3, beyond the reproduction): the paper's LAEO, ORIL and BC on
#: the v3 sets where the v2 reproduction broke, each pinned to its v3 recipe (``name-v3``, so
#: the cpu scale's v2 pin does not apply and the records never mix with the v2 ones). A row
#: whose v3 recipe does not exist yet is left out, and the plan says so
#: (:func:`v3_rows_waiting`); no verdict is claimed.
V3 = 3
V3_FIRST_LOOK_TASKS = [
    ("FetchPush (hard)", "fetch_push_hard", None),
    ("SawyerWindowOpen", "sawyer_window_open_medium", None),
]
V3_FIRST_LOOK_METHODS = ("laeo", "oril", "bc")


def _v3_groups(
    tasks: list[tuple[str, str, int | None]], scale: Scale
) -> tuple[list[tuple[str, str, int | None]], list[str]]:
    """Of ``tasks``' rows at ``scale``: (label, pinned v3 dataset, examples) of those whose v3
    recipe exists, and why each other row is left out."""
    from laeo_data.recipes import versions

    present, waiting = [], []
    for label, base, n in tasks:
        name = _name(base, scale)
        if V3 in versions(name):
            present.append((label, f"{name}-v{V3}", n))
        else:
            waiting.append(f"{label} (no {name} v{V3} yet)")
    return present, waiting


def v3_rows_waiting(scale: Scale) -> list[str]:
    """The first look's rows left out at ``scale`` because their v3 recipe does not exist."""
    return _v3_groups(V3_FIRST_LOOK_TASKS, scale)[1]


def _v3_first_look_cells(scale: Scale) -> list[Cell]:
    groups = _v3_groups(V3_FIRST_LOOK_TASKS, scale)[0]
    return _rows("v3_first_look", groups, V3_FIRST_LOOK_METHODS, scale)


#: The low-quality-data study's hard rows rerun on datasets v3 (issue 26: "when datasets v3
#: lands, rerun the hard rows on it"), each pinned to its v3 recipe like the first look; a row
#: whose v3 recipe does not exist yet is left out and the plan says so.
V3_STUDY_TASKS = [t for t in STUDY_TASKS if t[0] in STUDY_HARD_ROWS]


def v3_study_rows_waiting(scale: Scale) -> list[str]:
    """The v3 study's hard rows left out at ``scale`` because their v3 recipe does not exist."""
    return _v3_groups(V3_STUDY_TASKS, scale)[1]


def _v3_study_cells(scale: Scale) -> list[Cell]:
    groups = _v3_groups(V3_STUDY_TASKS, scale)[0]
    grid = _rows("v3_low_quality_data", groups, ("laeo", "oril", "bc_success"), scale)
    # The mechanism was read on v2 (docs/algorithm.md); the v3 rerun records no diagnostics.
    return _study_order(grid, diagnosed_rows=())


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in [
        Experiment(
            "benchmark",
            1,
            "Benchmark tasks",
            "LAEO >= ORIL/PURL on every task, clearest on FetchPush, FetchPush-image and "
            "SawyerWindowOpen; all example-based methods above BC.",
            BASELINES,
            lambda s: _grid("benchmark", BENCHMARK_TASKS, BASELINES, s),
            comparisons=lambda rows: _versus(rows, _BENCHMARK_PAIRS),
        ),
        Experiment(
            "data_quality",
            2,
            "Data quality: hard datasets (8-12% successful episodes)",
            "LAEO still matches or beats the baselines on the hard datasets.",
            BASELINES,
            lambda s: _grid("data_quality", HARD_TASKS, BASELINES, s),
            comparisons=lambda rows: _versus(rows, [("laeo", m) for m in ("oril", "purl", "bc")]),
        ),
        Experiment(
            "success_examples",
            3,
            "Number of success examples (FetchPush-image)",
            "LAEO's success stays flat from 200 down to 1 success example; ORIL degrades.",
            ("laeo", "oril"),
            _examples_cells,
            plot="lines",
            x_label="success examples",
            x_values=_examples_x,
            # With one example LAEO above ORIL; ORIL with all examples above ORIL with one.
            comparisons=lambda rows: [
                Comparison(rows[0], "laeo", rows[0], "oril"),
                Comparison(rows[-1], "oril", rows[0], "oril"),
            ],
        ),
        Experiment(
            "dataset_size",
            4,
            "Dataset size (FetchPush-image episodes)",
            "LAEO keeps improving with more data; ORIL plateaus.",
            ("laeo", "oril"),
            _size_cells,
            plot="lines",
            x_label="dataset episodes",
            x_values=_size_x,
            # LAEO improves from the smallest to the largest set, and beats ORIL on the largest.
            comparisons=lambda rows: [
                Comparison(rows[-1], "laeo", rows[0], "laeo"),
                Comparison(rows[-1], "laeo", rows[-1], "oril"),
            ],
        ),
        Experiment(
            "partial_observability",
            5,
            "Partial observability (FetchPush, occluding camera)",
            "LAEO 51.9% vs ORIL 33.9% success.",
            ("laeo", "oril"),
            lambda s: _grid(
                "partial_observability",
                [("FetchPush-occluded", "fetch_push_occluded_medium", None)],
                ("laeo", "oril"),
                s,
                headline=True,
            ),
            comparisons=lambda rows: _versus(rows, [("laeo", "oril")]),
        ),
        Experiment(
            "random_x",
            6,
            "RandomX drawer: generalisation over the drawer's X position",
            "LAEO above goal-conditioned contrastive RL on in-distribution, interpolation and "
            "extrapolation X positions.",
            ("laeo", "gcrl"),
            _random_x_cells,
            comparisons=lambda rows: _versus(rows, [("laeo", "gcrl")]),
        ),
        Experiment(
            "multitask",
            7,
            "Multitask critic: CEM over the RandomX critic on six drawer tasks",
            "CEM over one critic reaches non-zero success on all six tasks; random actions 0%.",
            ("cem", "random"),
            _multitask_cells,
            comparisons=lambda rows: _versus(rows, [("cem", "random")]),
        ),
        Experiment(
            "low_quality_data",
            8,
            "Beyond the paper: LAEO's critic variants on low-quality data",
            "The default of fit and the presets, fixed before the runs, is the variant "
            "best on the hard rows that is never below the paper's LAEO by more than 2 s.e. of "
            "the difference on a medium row; if none qualifies, the paper's LAEO stays.",
            STUDY_METHODS,
            _study_cells,
            comparisons=_study_comparisons,
            claim_label="Rule",
        ),
        Experiment(
            "v3_first_look",
            9,
            "Beyond the paper: a first look at datasets v3 (an online agent's checkpoints)",
            "None yet: a first look at the paper's LAEO, ORIL and BC on the v3 sets, beside the "
            "v2 tables; the v3 reproduction is later work.",
            V3_FIRST_LOOK_METHODS,
            _v3_first_look_cells,
            claim_label="Claim",
            waiting=v3_rows_waiting,
        ),
        Experiment(
            "v3_multitask",
            10,
            "Beyond the paper: CEM over the v3 RandomX critic on six drawer tasks (first look)",
            "None yet: a first look beside the v2 multitask table.",
            ("cem", "random"),
            lambda s: _multitask_cells(s, "v3_multitask", V3),
            claim_label="Claim",
        ),
        Experiment(
            "v3_low_quality_data",
            11,
            "Beyond the paper: the low-quality-data study's hard rows on datasets v3",
            "Experiment 8's rule, judged again on the v3 hard sets: does the paper's LAEO keep "
            "its place as the default when the data come from an online agent's checkpoints?",
            STUDY_METHODS,
            _v3_study_cells,
            comparisons=_study_comparisons,
            claim_label="Question",
            waiting=v3_study_rows_waiting,
        ),
    ]
}


def experiment_cells(names: list[str], scale: Scale) -> list[Cell]:
    """Every cell of the named experiments at ``scale`` (in experiment order)."""
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise KeyError(f"unknown experiment(s) {unknown}; known: {list(EXPERIMENTS)}")
    return [c for n in names for c in EXPERIMENTS[n].cells(scale)]
