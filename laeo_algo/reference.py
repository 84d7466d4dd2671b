"""Deprecated alias of :mod:`laeo_algo.measure_reference` (renamed: it measures the reference
scores that :mod:`laeo_data.reference_scores` reads). Importing it warns; it goes in the next
release."""

from __future__ import annotations

import warnings

from laeo_algo.measure_reference import measure

warnings.warn(
    "laeo_algo.reference is now laeo_algo.measure_reference; the old module goes in the next "
    "release",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = ["measure"]
