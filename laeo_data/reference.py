"""Deprecated alias of :mod:`laeo_data.reference_scores` (renamed: ``laeo_algo`` measures the
scores in :mod:`laeo_algo.measure_reference`; this module only reads and records them).
Importing it warns; it goes in the next release."""

from __future__ import annotations

import warnings

from laeo_data.reference_scores import (
    EVAL_EPISODES,
    EVAL_SEED,
    ReferenceScores,
    normalized_score,
    reference_scores,
)

warnings.warn(
    "laeo_data.reference is now laeo_data.reference_scores; the old module goes in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = ["EVAL_EPISODES", "EVAL_SEED", "ReferenceScores", "normalized_score", "reference_scores"]
