"""Build and load named datasets on a fresh data root and record every warning raised.

    LAEO_DATA_DIR=$(mktemp -d) python benchmarks/fresh_load.py [NAME ...]

Default: ``fetch_push_hard`` and ``sawyer_window_open_medium`` (the two recipes whose streams
moved between calibration and the v1 freeze). Prints each build's success rate, fingerprint
check and the warnings, and writes ``benchmarks/results/fresh_load.json``.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path

import laeo_data

RESULTS = Path(__file__).parent / "results" / "fresh_load.json"


def main() -> None:
    names = sys.argv[1:] or ["fetch_push_hard", "sawyer_window_open_medium"]
    # Earlier runs (other versions, other names) are kept: results are keyed by name-vN.
    out: dict = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for name in names:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            started = time.time()
            ds = laeo_data.load(name)
        key = f"{ds.name}-v{ds.metadata['dataset_version']}"
        out[key] = {
            "success_rate": ds.metadata["success_rate"],
            "fingerprint": ds.metadata["fingerprint"],
            "fingerprint_check": ds.metadata.get("fingerprint_check"),
            "episodes": ds.train.num_episodes + ds.val.num_episodes,
            "seconds": time.time() - started,
            "package_versions": ds.metadata["package_versions"],
            "content_sha256": ds.metadata.get("content_sha256"),
            "warnings": [f"{w.category.__name__}: {w.message}" for w in caught],
        }
        print(key, json.dumps(out[key]), flush=True)
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
