"""Strict JSON for metadata and the content hash of a dataset file.

The content hash covers decompressed bytes, so it does not depend on compression or chunking,
and leaves out :data:`HASH_EXCLUDED_KEYS`, so two builds of one recipe and seed hash equal.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data.dataset import DatasetError
from laeo_data.format.schema import FORMAT_NAME, FORMAT_VERSION, METADATA_ATTR

#: Metadata keys that describe *how* or *when* a file was built rather than *what* it holds.
#: They are left out of ``content_sha256`` so that two builds of one recipe and seed hash equal.
HASH_EXCLUDED_KEYS = frozenset(
    {
        "content_sha256",
        "created",
        "package_versions",
        "storage",
        "build_seconds",
        "build_host",
        "lazy_mode",
        # Where a file was converted from (e.g. a Minari import): provenance, not content, so
        # a round trip through another format keeps the content hash.
        "imported_from",
        # A build's fingerprint compared with its recipe's recorded one (v2 files): recording a
        # fingerprint in the recipe after a build must not change the data's hash.
        "fingerprint_check",
    }
)

READ_BLOCK_BYTES = 64 << 20  # verify and cache building stream this much at a time


def _json_default(obj: Any) -> Any:
    """Turn numpy scalars/arrays, paths and tuples into JSON values (strict JSON only)."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON serialisable")


def strict_json(obj: Any, *, canonical: bool = False) -> str:
    """Strict JSON (no NaN/Infinity); ``canonical``: sorted keys, no whitespace (for hashing)."""
    try:
        if canonical:
            return json.dumps(
                obj,
                default=_json_default,
                allow_nan=False,
                sort_keys=True,
                separators=(",", ":"),
                ensure_ascii=True,
            )
        return json.dumps(obj, default=_json_default, allow_nan=False, indent=1)
    except ValueError as err:  # NaN/inf
        raise DatasetError(
            f"metadata must be strict JSON (no NaN or infinity): {err}",
            fix="replace NaN/inf metadata values with null or a number",
        ) from None
    except TypeError as err:
        raise DatasetError(
            f"metadata is not JSON serialisable: {err}",
            fix="use only dicts, lists, strings, numbers, booleans and null in metadata",
        ) from None


def reject_constant(name: str) -> Any:
    """``json.loads(parse_constant=...)``: refuse NaN and Infinity (strict JSON)."""
    raise ValueError(f"non-standard JSON constant {name}")


def _canonical_dtype(dtype: np.dtype) -> np.dtype:
    """The little-endian form of ``dtype``: hashes must not depend on the machine's byte order."""
    dtype = np.dtype(dtype)
    return dtype.newbyteorder("<") if dtype.byteorder not in ("|", "<", "=") else dtype


def update_hash(hasher: Any, array: np.ndarray) -> None:
    """Feed ``array``'s C-order bytes, in canonical byte order, to ``hasher``."""
    array = np.asarray(array)
    canon = _canonical_dtype(array.dtype)
    if sys.byteorder == "big" and canon.byteorder != "|":  # pragma: no cover - big-endian hosts
        array = array.astype(canon.newbyteorder(">").newbyteorder("<"))
    hasher.update(np.ascontiguousarray(array).data)


def _attrs_for_hash(obj: h5py.HLObject) -> dict[str, str]:
    out = {}
    for key in sorted(obj.attrs):
        if obj.name == "/" and key == METADATA_ATTR:
            continue
        value = obj.attrs[key]
        if isinstance(value, bytes):
            value = value.decode()
        out[key] = value if isinstance(value, str) else strict_json(value, canonical=True)
    return out


def combine_hash(
    metadata: Mapping[str, Any], f: h5py.File, digest_of: Callable[[str, h5py.Dataset], str]
) -> str:
    """sha256 over metadata (less :data:`HASH_EXCLUDED_KEYS`) and every dataset and attribute.

    Each dataset contributes its path, canonical dtype, shape, attributes and the sha256 of its
    decompressed C-order bytes (``digest_of``), in sorted path order. Per-dataset digests let the
    writer hash while streaming and verify re-hash one dataset at a time.
    """
    hasher = hashlib.sha256()
    hasher.update(f"{FORMAT_NAME}/{FORMAT_VERSION}\n".encode())
    content_meta = {k: v for k, v in metadata.items() if k not in HASH_EXCLUDED_KEYS}
    hasher.update(strict_json(content_meta, canonical=True).encode())
    entries: list[tuple[str, h5py.HLObject]] = [("/", f)]
    f.visititems(lambda name, obj: entries.append(("/" + name, obj)))
    for name, obj in sorted(entries, key=lambda e: e[0]):
        record: dict[str, Any] = {"path": name, "attrs": _attrs_for_hash(obj)}
        if isinstance(obj, h5py.Dataset):
            record["dtype"] = _canonical_dtype(obj.dtype).str
            record["shape"] = list(obj.shape)
            record["sha256"] = digest_of(name, obj)
        hasher.update(b"\n" + strict_json(record, canonical=True).encode())
    return hasher.hexdigest()


def rehash_dataset(ds: h5py.Dataset) -> str:
    """sha256 of a stored dataset's decompressed bytes, read in chunk-aligned blocks."""
    hasher = hashlib.sha256()
    if ds.shape == () or ds.size == 0:
        if ds.shape == ():
            update_hash(hasher, np.asarray(ds[()]))
        return hasher.hexdigest()
    for lo, hi in blocks(ds):
        update_hash(hasher, ds[lo:hi])
    return hasher.hexdigest()


def blocks(ds: h5py.Dataset) -> Iterator[tuple[int, int]]:
    """Row ranges of about ``READ_BLOCK_BYTES`` that start and end on chunk boundaries."""
    n = ds.shape[0]
    row_bytes = max(1, ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64)))
    step = max(1, READ_BLOCK_BYTES // row_bytes)
    if ds.chunks:
        step = max(ds.chunks[0], step // ds.chunks[0] * ds.chunks[0])
    for lo in range(0, n, step):
        yield lo, min(n, lo + step)
