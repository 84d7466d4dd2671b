"""Full check of a dataset file: structure, every load check, D4RL flags, content hash."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data.dataset import DatasetError, Split
from laeo_data.format.checks import (
    check_actions,
    check_finite,
    check_structure,
    policy_param_names,
    source_split,
)
from laeo_data.format.files import open_file, read, read_metadata_of, reading
from laeo_data.format.hashing import blocks, combine_hash, rehash_dataset
from laeo_data.format.schema import (
    FINITE_FIELDS,
    REBUILD,
    SPLITS,
    SUCCESS_FINITE_FIELDS,
    SUCCESS_GROUP,
)


def verify_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Full check of one file: structure, finiteness, D4RL flags and ``content_sha256``."""
    path = Path(path).expanduser().absolute()
    with open_file(path) as f, reading(path):
        meta = read_metadata_of(f, path)
        info = check_structure(f, meta, path)
        for split in SPLITS:
            g = f[split]
            lengths = g["episode_lengths"][()]
            s = Split(
                observations=np.zeros((0, 0)),
                actions=np.zeros((0, 0)),
                success=np.zeros(0, bool),
                lengths=lengths,
            )
            if not np.array_equal(read(g["terminals"], path), s.terminals()) or not np.array_equal(
                read(g["timeouts"], path), s.timeouts()
            ):
                raise DatasetError(
                    f"/{split}/terminals or timeouts disagree with the episode lengths",
                    path=path,
                    fix=REBUILD,
                )
            for name in FINITE_FIELDS:
                if name in g:
                    for lo, hi in blocks(g[name]):
                        block = read(g[name], path, np.s_[lo:hi])
                        check_finite(block, f"/{split}/{name}", path)
                        if name == "actions":
                            check_actions(block, f"/{split}/actions", path, fix=REBUILD)
            if "policy_params" in g:
                policy_param_names(g["policy_params"], path)
        # The same checks load makes on the success examples (verify checks all load checks).
        g = f[SUCCESS_GROUP]
        for name in SUCCESS_FINITE_FIELDS:
            for lo, hi in blocks(g[name]):
                block = read(g[name], path, np.s_[lo:hi])
                check_finite(block, f"/{SUCCESS_GROUP}/{name}", path)
        source_split(g["source_split"], path)
        recorded = meta.get("content_sha256")
        if not recorded:
            raise DatasetError("no content_sha256 recorded", path=path, fix=REBUILD)

        def rehash(_name: str, ds: h5py.Dataset) -> str:
            with reading(path, ds.name):
                return rehash_dataset(ds)

        actual = combine_hash(meta, f, rehash)
    if actual != recorded:
        raise DatasetError(
            f"checksum mismatch: content sha256 is {actual}, the file records {recorded}; "
            "the file was modified or corrupted",
            path=path,
            fix=REBUILD,
        )
    return {"path": str(path), "content_sha256": actual, "ok": True, **info}
