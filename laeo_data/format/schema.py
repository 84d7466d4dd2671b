"""The file layout of format v1 as one table: every field, its dtype, rows and rules.

The writer, the structure checks and the reader all iterate :data:`SPLIT_FIELDS` and
:data:`SUCCESS_FIELDS`; a new field is one row here (plus its Split attribute).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FORMAT_NAME = "laeo-dataset"
FORMAT_VERSION = 1
METADATA_ATTR = "laeo_metadata"
SPLITS = ("train", "val")
SUCCESS_GROUP = "success_examples"
ACTION_BOUND = 1.0  # actions are stored normalised to [-ACTION_BOUND, ACTION_BOUND]

IMAGE_CHUNK_FRAMES = 32
#: Minimum width of ``source_split`` (fixed-width ASCII); longer labels widen the field.
SOURCE_SPLIT_DTYPE = np.dtype("S8")

REBUILD = "rebuild it (`laeo-data build NAME --force` for a named dataset) or re-download it"


@dataclass(frozen=True)
class SplitField:
    """One array of a ``/train`` or ``/val`` group.

    ``rows``: what one row is (``"obs"``: an observation, T+1 per episode; ``"act"``: an action,
    T per episode; ``"episode"``: one per episode). ``attr``: the :class:`~laeo_data.Split`
    attribute it is written from and read into (``None``: derived from the episode lengths,
    written but not read back). ``finite``: NaN/inf are refused. ``lazy``: follows the ``lazy``
    load mode (big per-observation arrays). ``sim_state``: skipped by ``load(sim_state=False)``.
    """

    name: str
    dtype: np.dtype
    rows: str
    ndim: int
    required: bool
    attr: str | None
    finite: bool = False
    lazy: bool = False
    sim_state: bool = False

    @property
    def optional(self) -> bool:
        """Written only when the Split has it (the same in every shard of a split)."""
        return not self.required


#: Every split field, in the order the writer creates them.
SPLIT_FIELDS: tuple[SplitField, ...] = (
    SplitField("observations", np.dtype(np.float32), "obs", 2, True, "observations", finite=True),
    SplitField("actions", np.dtype(np.float32), "act", 2, True, "actions", finite=True),
    SplitField("success", np.dtype(bool), "obs", 1, True, "success"),
    SplitField("episode_starts", np.dtype(np.int64), "episode", 1, True, None),
    SplitField("episode_lengths", np.dtype(np.int64), "episode", 1, True, "lengths"),
    SplitField("terminals", np.dtype(bool), "act", 1, True, None),
    SplitField("timeouts", np.dtype(bool), "act", 1, True, None),
    SplitField("images", np.dtype(np.uint8), "obs", 4, False, "images", lazy=True),
    SplitField(
        "qpos", np.dtype(np.float64), "obs", 2, False, "qpos", True, lazy=True, sim_state=True
    ),
    SplitField(
        "qvel", np.dtype(np.float64), "obs", 2, False, "qvel", True, lazy=True, sim_state=True
    ),
    SplitField("reset_seeds", np.dtype(np.int64), "episode", 1, False, "reset_seeds"),
    SplitField("policy_params", np.dtype(np.float64), "episode", 2, False, "policy_params"),
)
SPLIT_FIELD = {f.name: f for f in SPLIT_FIELDS}
#: Optional fields: present in a split iff its Split attribute is not ``None``.
OPTIONAL_SPLIT_FIELDS = tuple(f for f in SPLIT_FIELDS if f.optional)
#: Fields whose rows have a shape (compared between train and val, and across shards).
SHAPED_SPLIT_FIELDS = tuple(f.name for f in SPLIT_FIELDS if f.ndim > 1)
FINITE_FIELDS = tuple(f.name for f in SPLIT_FIELDS if f.finite)


@dataclass(frozen=True)
class SuccessField:
    """One array of the ``/success_examples`` group (one row per example)."""

    name: str
    dtype: np.dtype
    ndim: int
    required: bool
    finite: bool = False


SUCCESS_FIELDS: tuple[SuccessField, ...] = (
    SuccessField("observations", np.dtype(np.float32), 2, True, finite=True),
    SuccessField("images", np.dtype(np.uint8), 4, False),
    SuccessField("source_split", SOURCE_SPLIT_DTYPE, 1, True),  # any width of "S"
    SuccessField("source_episode", np.dtype(np.int64), 1, True),
    SuccessField("source_step", np.dtype(np.int64), 1, True),
)
SUCCESS_FINITE_FIELDS = tuple(f.name for f in SUCCESS_FIELDS if f.finite)
