"""Record the content sha256 of every ``_small`` dataset that ``tests/data/small_sha256.json``
does not hold yet (every version of every recipe); values already stored are never changed.

Run from the repository root after adding a recipe or a recipe version::

    python -m tests.record_small_hashes            # builds into a temporary folder
    python -m tests.record_small_hashes --root DIR # or reuses / keeps the builds in DIR

A stored value is the promise that a name-version's data never move: a change that moves them
is a new recipe version (a new key), not a new value for an old one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

STORED = Path(__file__).resolve().parent / "data" / "small_sha256.json"
COMMENT = (
    "content_sha256 of every _small dataset, keyed '<name>-v<version>'; "
    "tests/test_stored_hashes.py rebuilds each and asserts it is unchanged. The v1 values were "
    "built at commit f51cda0 (builder.build(name, workers=1), one fresh data folder) on the "
    "machine and versions in '$made_with'. Add missing keys with "
    "`python -m tests.record_small_hashes`; never edit a stored value (a change that moves a "
    "dataset's data is a new recipe version)."
)


def small_keys() -> list[str]:
    """``"<name>-v<version>"`` of every ``_small`` recipe of every version (a build name too)."""
    from laeo_data import recipes

    return [
        f"{r.name}-v{r.version}"
        for r in recipes.all_recipes()
        if r.name.endswith(recipes.SMALL_SUFFIX)
    ]


def load_stored(path: Path = STORED) -> dict[str, Any]:
    """The stored file's mapping (``$``-keys included); an empty one if there is no file."""
    return json.loads(path.read_text()) if path.exists() else {}


def made_with(dataset_path: Path) -> dict[str, Any]:
    """The dependency (and, for image sets, OpenGL) versions a built dataset records."""
    from laeo_data.format import read_metadata

    versions = dict(read_metadata(dataset_path)["package_versions"])
    versions.pop("laeo", None)  # the project's own version says nothing about the data
    return versions


def record_missing(
    build: Callable[[str], Path], path: Path = STORED, keys: list[str] | None = None
) -> list[str]:
    """Build each key of ``keys`` (default: every ``_small`` name-version) missing from ``path``
    with ``build``, store its content sha256 and return the keys added (values kept as they are).
    """
    from laeo_data.format import content_hash

    stored = load_stored(path)
    added = []
    for key in keys if keys is not None else small_keys():
        if key in stored:
            continue
        dataset = build(key)
        stored[key] = content_hash(dataset)
        added.append(key)
        # The versions of the first recording; later keys may come from other versions.
        stored.setdefault("$made_with", made_with(dataset))
    if added:
        stored.setdefault("$comment", COMMENT)
        _write_atomic(path, stored)
    return added


def _write_atomic(path: Path, data: dict[str, Any]) -> None:
    ordered = {k: data[k] for k in sorted(data, key=lambda k: (not k.startswith("$"), k))}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(json.dumps(ordered, indent=2) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    """Build and record every missing key; print what was added."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--root", type=Path, help="data folder for the builds (default: a temp one)"
    )
    parser.add_argument("--workers", type=int, default=1, help="build processes (default 1)")
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from laeo_data import build as builder

    with tempfile.TemporaryDirectory() as tmp:
        root = args.root or Path(tmp)

        def build(name: str) -> Path:
            return builder.build(name, root=root, workers=args.workers, progress=False)

        added = record_missing(build)
    for key in added:
        print(f"recorded {key}")
    print(f"{len(added)} added to {STORED}" if added else f"{STORED}: nothing missing")
    return 0


if __name__ == "__main__":
    sys.exit(main())
