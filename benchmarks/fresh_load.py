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
    out: dict = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for name in names:
            started = time.time()
            ds = laeo_data.load(name)
            out[name] = {
                "success_rate": ds.metadata["success_rate"],
                "fingerprint": ds.metadata["fingerprint"],
                "episodes": ds.train.num_episodes + ds.val.num_episodes,
                "seconds": time.time() - started,
                "package_versions": ds.metadata["package_versions"],
                "content_sha256": ds.metadata.get("content_sha256"),
            }
            print(name, json.dumps(out[name]), flush=True)
    out["warnings"] = [f"{w.category.__name__}: {w.message}" for w in caught]
    print("warnings:", out["warnings"] or "none")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
