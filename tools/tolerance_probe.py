"""pytest plugin: how much of each numeric tolerance a test run uses (docs/testing.md).

Wraps ``numpy.testing.assert_allclose`` and ``tests/numerics.assert_within`` and records, per
call site (``test_file.py:line``), the largest ``|got - want| / tolerance`` seen; writes them
as JSON at the end of the session (one file per xdist worker, ``$TOLPROBE_OUT.<worker>``).
Sites whose test expects a comparison to fail (``tests/test_numerics.py``) record more than 1.
::

    PYTHONPATH=tools python -m pytest -p tolerance_probe tests/test_online.py
    XLA_FLAGS=--xla_cpu_max_isa=AVX2 TOLPROBE_OUT=/tmp/avx2.json \\
        PYTHONPATH=tools python -m pytest -p tolerance_probe tests/test_online.py
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from pathlib import Path
from typing import Any

import numpy as np

_RECORD: dict[str, float] = {}
_assert_allclose = np.testing.assert_allclose


def _site() -> str:
    for frame in reversed(traceback.extract_stack()[:-2]):
        name = Path(frame.filename).name
        if "tests" in Path(frame.filename).parts and name not in ("numerics.py",):
            return f"{name}:{frame.lineno}"
    return "?"


def _note(used: float) -> None:
    site = _site()
    _RECORD[site] = max(_RECORD.get(site, 0.0), used)


def _used(got: Any, want: Any, tolerance: Any) -> float | None:
    g, w = np.broadcast_arrays(np.asarray(got, np.float64), np.asarray(want, np.float64))
    tol = np.broadcast_to(np.asarray(tolerance, np.float64), g.shape)
    ok = np.isfinite(g) & np.isfinite(w)
    diff, tol = np.abs(g - w)[ok], tol[ok]
    if not diff.size:
        return None
    ratio = np.where(tol > 0, diff / np.where(tol > 0, tol, 1.0), np.where(diff > 0, np.inf, 0.0))
    return float(ratio.max())


def _wrapped_allclose(actual, desired, rtol=1e-7, atol=0, *args, **kwargs):
    try:
        used = _used(actual, desired, atol + rtol * np.abs(np.asarray(desired, np.float64)))
        if used is not None:
            _note(used)
    except (TypeError, ValueError):  # shapes numpy itself will reject below
        pass
    return _assert_allclose(actual, desired, rtol, atol, *args, **kwargs)


np.testing.assert_allclose = _wrapped_allclose


def pytest_configure(config: Any) -> None:
    sys.path.insert(0, str(Path(config.rootpath) / "tests"))
    import numerics

    assert_within = numerics.assert_within

    def recorded(got, want, tolerance, what=""):
        used = _used(got, want, tolerance)
        if used is not None:
            _note(used)
        return assert_within(got, want, tolerance, what)

    numerics.assert_within = recorded


def pytest_sessionfinish(session: Any) -> None:
    out = Path(os.environ.get("TOLPROBE_OUT", "tolerance_probe.json"))
    path = out.with_name(f"{out.name}.{os.environ.get('PYTEST_XDIST_WORKER', 'main')}")
    previous = json.loads(path.read_text()) if path.exists() else {}
    for site, used in _RECORD.items():
        previous[site] = max(previous.get(site, 0.0), used)
    path.write_text(json.dumps(previous, indent=1, sort_keys=True) + "\n")
