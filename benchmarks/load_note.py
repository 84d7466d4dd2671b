"""What the timing benchmarks record about the machine's load, in one place.

Imported at the top of a benchmark script, so :data:`LOAD_AT_START` is the load before the
benchmark started anything.
"""

from __future__ import annotations

import os
from typing import Any

#: The 1-, 5- and 15-minute load averages when the importing benchmark started.
LOAD_AT_START = os.getloadavg()


def load_record() -> dict[str, Any]:
    """The load now and at the start, and a note saying whether the machine was idle then (a
    1-minute load under half the cores) or shared; the ratios are side by side either way."""
    idle = LOAD_AT_START[0] < 0.5 * (os.cpu_count() or 1)
    return {
        "load_average": os.getloadavg(),
        "load_average_at_start": LOAD_AT_START,
        "note": ("idle at the start" if idle else "shared machine")
        + ": ratios are side by side (interleaved calls)",
    }
