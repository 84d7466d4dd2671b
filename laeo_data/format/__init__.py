"""The LAEO dataset file format, version 1 (HDF5): write, load, verify.

This package is the only code that imports h5py. The layout is documented in
``docs/format.md`` and declared once, as a field table, in :mod:`laeo_data.format.schema`::

    /                      attrs["laeo_metadata"]: one strict-JSON string (format, version, ...)
    /train, /val           observations (N_obs, d) f4, actions (N_act, a) f4, success (N_obs,) bool,
                           episode_starts / episode_lengths (E,) i8, terminals / timeouts (N_act,)
                           bool, optional images (N_obs, H, W, C) u1, qpos / qvel (N_obs, .) f8,
                           reset_seeds (E,) i8, policy_params (E, P) f8 (attrs["names"])
    /success_examples      observations (N, d) f4, optional images (N, H, W, C) u1,
                           source_split (N,) S8 or wider, source_episode / source_step (N,) i8,
                           attrs["judged_by"]

Design choices (measured on this machine, see ``benchmarks/bench_load.py``):

* flat arrays per split, not a group per episode: loading is a handful of contiguous reads;
* gzip level 4 everywhere (byte-shuffle for the multi-byte arrays): rendered 64x64 Fetch frames
  compress ~10x and decompress at ~400 MB/s, faster than lzf (~5x, ~200 MB/s), and gzip is in every
  HDF5 build, so non-h5py readers can open the files;
* images chunked 32 frames at a time, never splitting a frame or its channels;
* the content hash covers decompressed bytes, so it does not depend on compression or chunking.

Modules: ``schema`` (the field table), ``hashing`` (strict JSON, content hash), ``checks``
(validation), ``files`` (opening files, reading metadata), ``writer``, ``reader`` and ``verify``.
Loading *by name* (and building on first use) is :mod:`laeo_data.catalog`'s job, not this package's.
"""

import os  # noqa: F401  (tests patch ``format.os`` / ``format.h5py`` module attributes)

import h5py  # noqa: F401

from laeo_data.dataset import Dataset, DatasetError, Split, SuccessExamples, merge_splits
from laeo_data.format.hashing import HASH_EXCLUDED_KEYS, combine_hash, rehash_dataset
from laeo_data.format.reader import (
    AUTO_LAZY_RAM_FRACTION,
    LazyArray,
    content_hash,
    load_dataset_file,
    read_metadata,
)
from laeo_data.format.schema import (
    ACTION_BOUND,
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_CHUNK_FRAMES,
    METADATA_ATTR,
    SPLITS,
    SUCCESS_GROUP,
)
from laeo_data.format.verify import verify_file
from laeo_data.format.writer import DatasetWriter, merge, write_dataset

# The names these had when the format was one module (tests re-hash files they tamper with).
_combine_hash = combine_hash
_rehash_dataset = rehash_dataset

__all__ = [
    "ACTION_BOUND",
    "AUTO_LAZY_RAM_FRACTION",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "HASH_EXCLUDED_KEYS",
    "IMAGE_CHUNK_FRAMES",
    "METADATA_ATTR",
    "SPLITS",
    "SUCCESS_GROUP",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "LazyArray",
    "Split",
    "SuccessExamples",
    "content_hash",
    "load_dataset_file",
    "merge",
    "merge_splits",
    "read_metadata",
    "verify_file",
    "write_dataset",
]
