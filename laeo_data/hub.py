"""Deprecated alias of :mod:`laeo_data.catalog` (renamed: it resolves and builds datasets by
name; "hub" said nothing of that). Importing it warns; it goes in the next release."""

from __future__ import annotations

import warnings

from laeo_data.catalog import load, resolve_path, verify

warnings.warn(
    "laeo_data.hub is now laeo_data.catalog; the old module goes in the next release",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = ["load", "resolve_path", "verify"]
