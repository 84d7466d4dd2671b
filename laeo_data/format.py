"""The LAEO dataset file format, version 1 (HDF5): write, load, verify.

This is the only module that imports h5py. The layout is documented in ``docs/format.md``::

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
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import hashlib
import importlib.metadata
import json
import mmap
import os
import platform
import shutil
import stat
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data import paths
from laeo_data.dataset import (
    Dataset,
    DatasetError,
    Split,
    SuccessExamples,
    concat_episodes,
    merge_splits,
)

FORMAT_NAME = "laeo-dataset"
FORMAT_VERSION = 1
METADATA_ATTR = "laeo_metadata"
SPLITS = ("train", "val")
SUCCESS_GROUP = "success_examples"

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
    }
)

#: Fraction of available RAM the images may take before ``lazy="auto"`` stops loading them eagerly.
AUTO_LAZY_RAM_FRACTION = 0.5

IMAGE_CHUNK_FRAMES = 32
_STATE_CHUNK_BYTES = 1 << 20  # ~1 MiB chunks for the state arrays
_READ_BLOCK_BYTES = 64 << 20  # verify and cache building stream this much at a time
_CHUNK_CACHE_BYTES = 64 << 20  # writer: keeps partially written chunks in memory
# Readers go chunk by chunk or jump around at random: a big chunk cache only adds resident
# memory (measured: +64 MB peak for eager image loads), so keep it small.
_READ_CACHE_BYTES = 4 << 20

# name -> (dtype, rows per: "obs" | "act" | "episode", ndim, required)
_SPLIT_FIELDS: dict[str, tuple[np.dtype, str, int, bool]] = {
    "observations": (np.dtype(np.float32), "obs", 2, True),
    "actions": (np.dtype(np.float32), "act", 2, True),
    "success": (np.dtype(bool), "obs", 1, True),
    "episode_starts": (np.dtype(np.int64), "episode", 1, True),
    "episode_lengths": (np.dtype(np.int64), "episode", 1, True),
    "terminals": (np.dtype(bool), "act", 1, True),
    "timeouts": (np.dtype(bool), "act", 1, True),
    "images": (np.dtype(np.uint8), "obs", 4, False),
    "qpos": (np.dtype(np.float64), "obs", 2, False),
    "qvel": (np.dtype(np.float64), "obs", 2, False),
    "reset_seeds": (np.dtype(np.int64), "episode", 1, False),
    "policy_params": (np.dtype(np.float64), "episode", 2, False),
}
# Optional split fields that come straight from a Split attribute of the same name.
_OPTIONAL_SPLIT_FIELDS = ("images", "qpos", "qvel", "reset_seeds", "policy_params")
_PER_EPISODE_OPTIONAL = ("reset_seeds", "policy_params")

#: Minimum width of ``source_split`` (fixed-width ASCII); longer labels widen the field.
_SOURCE_SPLIT_DTYPE = np.dtype("S8")
_SUCCESS_FIELDS: dict[str, tuple[np.dtype, int, bool]] = {
    "observations": (np.dtype(np.float32), 2, True),
    "images": (np.dtype(np.uint8), 4, False),
    "source_split": (_SOURCE_SPLIT_DTYPE, 1, True),
    "source_episode": (np.dtype(np.int64), 1, True),
    "source_step": (np.dtype(np.int64), 1, True),
}
_FINITE_FIELDS = ("observations", "actions", "qpos", "qvel")
_SUCCESS_FINITE_FIELDS = ("observations",)
ACTION_BOUND = 1.0  # actions are stored normalised to [-ACTION_BOUND, ACTION_BOUND]

_REBUILD = "rebuild it (`laeo-data build NAME --force` for a named dataset) or re-download it"


# --------------------------------------------------------------------------------------------
# JSON and hashing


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


def _strict_json(obj: Any, *, canonical: bool = False) -> str:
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


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-standard JSON constant {name}")


def _canonical_dtype(dtype: np.dtype) -> np.dtype:
    """The little-endian form of ``dtype``: hashes must not depend on the machine's byte order."""
    dtype = np.dtype(dtype)
    return dtype.newbyteorder("<") if dtype.byteorder not in ("|", "<", "=") else dtype


def _update_hash(hasher: Any, array: np.ndarray) -> None:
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
        out[key] = value if isinstance(value, str) else _strict_json(value, canonical=True)
    return out


def _combine_hash(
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
    hasher.update(_strict_json(content_meta, canonical=True).encode())
    entries: list[tuple[str, h5py.HLObject]] = [("/", f)]
    f.visititems(lambda name, obj: entries.append(("/" + name, obj)))
    for name, obj in sorted(entries, key=lambda e: e[0]):
        record: dict[str, Any] = {"path": name, "attrs": _attrs_for_hash(obj)}
        if isinstance(obj, h5py.Dataset):
            record["dtype"] = _canonical_dtype(obj.dtype).str
            record["shape"] = list(obj.shape)
            record["sha256"] = digest_of(name, obj)
        hasher.update(b"\n" + _strict_json(record, canonical=True).encode())
    return hasher.hexdigest()


def _rehash_dataset(ds: h5py.Dataset) -> str:
    """sha256 of a stored dataset's decompressed bytes, read in chunk-aligned blocks."""
    hasher = hashlib.sha256()
    if ds.shape == () or ds.size == 0:
        if ds.shape == ():
            _update_hash(hasher, np.asarray(ds[()]))
        return hasher.hexdigest()
    for lo, hi in _blocks(ds):
        _update_hash(hasher, ds[lo:hi])
    return hasher.hexdigest()


def _blocks(ds: h5py.Dataset) -> Iterator[tuple[int, int]]:
    """Row ranges of about ``_READ_BLOCK_BYTES`` that start and end on chunk boundaries."""
    n = ds.shape[0]
    row_bytes = max(1, ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64)))
    step = max(1, _READ_BLOCK_BYTES // row_bytes)
    if ds.chunks:
        step = max(ds.chunks[0], step // ds.chunks[0] * ds.chunks[0])
    for lo in range(0, n, step):
        yield lo, min(n, lo + step)


# --------------------------------------------------------------------------------------------
# Writing


def _package_versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "hdf5": h5py.version.hdf5_version}
    for dist in ("laeo", "numpy", "h5py", "gymnasium", "gymnasium-robotics", "mujoco", "metaworld"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[dist] = importlib.metadata.version(dist)
    return out


def _as_split(
    data: Split | Sequence[dict[str, Any]] | None,
    what: str,
    policy_param_names: Sequence[str] | None = None,
) -> list[Split]:
    """Normalise writer input into a list of Split shards (possibly empty)."""
    if data is None:
        return []
    if isinstance(data, Split):
        return [data]
    items = list(data)
    if not items:
        return []
    if all(isinstance(x, Split) for x in items):
        return items
    if all(isinstance(x, Mapping) for x in items):
        return [concat_episodes(items, policy_param_names=policy_param_names, what=what)]
    raise DatasetError(
        f"{what}: expected a Split, a list of Splits or a list of episode dicts, got "
        f"{type(data).__name__}",
        fix="see laeo_data.dataset.concat_episodes for the episode dict layout",
    )


class DatasetWriter:
    """Streams one dataset file: append episode shards, set success examples, commit atomically.

    Everything goes to a hidden temporary file next to ``path``; :meth:`commit` writes the
    metadata last (a file without it is never accepted by :func:`load`), fsyncs, and renames it
    into place under a lock. :meth:`abort` (or an exception inside ``with``) deletes it, so an
    interrupted write never leaves a file that loads.

    >>> with DatasetWriter("my_task-v1.h5", metadata={"env_id": None}) as w:  # doctest: +SKIP
    ...     for shard in shards:
    ...         w.append("train", shard)
    ...     w.append("val", val_split)
    ...     w.set_success_examples(examples, judged_by="info['is_success']")
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, Any] | None = None,
        compression: str | None = "gzip",
        compression_level: int | None = 4,
        overwrite: bool = True,
    ) -> None:
        self._file: h5py.File | None = None
        self.path = Path(path).expanduser().absolute()
        self.metadata = dict(metadata or {})
        try:  # fail early on NaN / unserialisable values
            _strict_json(self.metadata)
        except DatasetError as err:
            raise DatasetError(err.problem, path=self.path, fix=err.fix) from None
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression must be 'gzip', 'lzf' or None, not {compression!r}")
        self.compression = compression
        self.compression_level = compression_level if compression == "gzip" else None
        self.overwrite = overwrite
        if not overwrite and self.path.exists():
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        self.tmp_path = paths.temp_path_for(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            paths.clean_stale_temps(self.path.parent)
            self._file = h5py.File(
                self.tmp_path, "w", rdcc_nbytes=_CHUNK_CACHE_BYTES, rdcc_nslots=10007
            )
        except OSError as err:  # unwritable directory, a file where a directory should be, ...
            raise DatasetError(
                f"cannot write a dataset into {self.path.parent} "
                f"({getattr(err, 'strerror', None) or err})",
                path=self.path,
                fix="choose a writable directory (check its permissions, free space and "
                "$LAEO_DATA_DIR)",
            ) from None
        self._hashers: dict[str, Any] = {}
        self._rows = {s: {"obs": 0, "act": 0, "episode": 0} for s in SPLITS}
        self._fields: dict[str, set[str]] = {s: set() for s in SPLITS}
        self._appended = dict.fromkeys(SPLITS, False)
        self._episode_success = {s: [0, 0] for s in SPLITS}  # successful, total
        self._step_success = {s: [0, 0] for s in SPLITS}
        self._param_names: dict[str, tuple[str, ...]] = {}
        self._examples_written = False

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()

    def __del__(self) -> None:  # a writer dropped without commit leaves no temp file behind
        with contextlib.suppress(Exception):
            if self._file is not None:
                self.abort()

    # -- datasets ----------------------------------------------------------------------------
    def _filters(self, dtype: np.dtype) -> dict[str, Any]:
        if self.compression is None:
            return {}
        return {
            "compression": self.compression,
            "compression_opts": self.compression_level,
            # Byte-shuffle helps floats/ints (~1.3x on states); it does nothing for 1-byte data.
            "shuffle": dtype.itemsize > 1,
        }

    def _append_rows(self, name: str, array: np.ndarray) -> None:
        assert self._file is not None
        array = np.ascontiguousarray(array)
        if name not in self._file:
            trailing = array.shape[1:]
            row_bytes = max(1, array.dtype.itemsize * int(np.prod(trailing, dtype=np.int64)))
            if name.endswith("/images"):
                chunk_rows = IMAGE_CHUNK_FRAMES  # whole frames, all channels, ~32 per chunk
            else:
                # ~1 MiB chunks, but no bigger than the first shard: an uncompressed file stores
                # whole chunks, so a 1 MiB chunk for 400 episode seeds would waste ~1 MiB.
                chunk_rows = min(max(1, _STATE_CHUNK_BYTES // row_bytes), max(64, len(array)))
            self._file.create_dataset(
                name,
                shape=(0, *trailing),
                maxshape=(None, *trailing),
                dtype=array.dtype,
                chunks=(chunk_rows, *trailing),
                **self._filters(array.dtype),
            )
            self._hashers[name] = hashlib.sha256()
        ds = self._file[name]
        if ds.shape[1:] != array.shape[1:]:
            raise DatasetError(
                f"{name}: shard rows have shape {array.shape[1:]}, earlier ones {ds.shape[1:]}",
                path=self.path,
            )
        n = ds.shape[0]
        if len(array):
            ds.resize(n + len(array), axis=0)
            ds[n:] = array
        _update_hash(self._hashers[name], array)

    def append(
        self,
        split: str,
        data: Split | Sequence[dict[str, Any]],
        *,
        policy_param_names: Sequence[str] | None = None,
    ) -> None:
        """Append episodes (a Split, a list of Splits or a list of episode dicts) to a split.

        ``policy_param_names`` names the columns of the episode dicts' ``policy_params``.
        """
        if split not in SPLITS:
            raise DatasetError(f"split must be one of {SPLITS}, not {split!r}", path=self.path)
        try:
            shards = _as_split(data, split, policy_param_names)
        except DatasetError as err:
            raise DatasetError(err.problem, path=self.path, fix=err.fix) from None
        for shard in shards:
            self._append_split(split, shard)

    def _append_split(self, split: str, s: Split) -> None:
        if self._file is None:
            raise RuntimeError("writer already committed or aborted")
        _check_split_in_memory(s, f"{split} shard", self.path)
        present = {"observations", "actions", "success"} | {
            k for k in _OPTIONAL_SPLIT_FIELDS if getattr(s, k) is not None
        }
        if self._appended[split] and present != self._fields[split]:
            raise DatasetError(
                f"{split}: shard has fields {sorted(present)}, earlier shards "
                f"{sorted(self._fields[split])}; every shard of a split needs the same fields",
                path=self.path,
            )
        if s.policy_params is not None:
            names = tuple(s.policy_param_names)
            if self._param_names.setdefault(split, names) != names:
                raise DatasetError(
                    f"{split}: shards disagree on policy_param_names", path=self.path
                )
        self._fields[split] = present
        self._appended[split] = True
        rows = self._rows[split]
        g = split + "/"
        self._append_rows(g + "observations", np.asarray(s.observations, dtype=np.float32))
        self._append_rows(g + "actions", np.asarray(s.actions, dtype=np.float32))
        self._append_rows(g + "success", np.asarray(s.success, dtype=bool))
        self._append_rows(g + "episode_starts", s.obs_starts + rows["obs"])
        self._append_rows(g + "episode_lengths", s.lengths.astype(np.int64))
        self._append_rows(g + "terminals", s.terminals())
        self._append_rows(g + "timeouts", s.timeouts())
        for key in _OPTIONAL_SPLIT_FIELDS:
            value = getattr(s, key)
            if value is not None:
                dtype = _SPLIT_FIELDS[key][0]
                if key == "images":
                    # Stream big image arrays in blocks so a lazy source is never read whole.
                    for lo in range(0, len(value), 4096):
                        self._append_rows(g + key, np.asarray(value[lo : lo + 4096], dtype=dtype))
                else:
                    self._append_rows(g + key, np.asarray(value, dtype=dtype))
        rows["obs"] += s.num_observations
        rows["act"] += s.num_transitions
        rows["episode"] += s.num_episodes
        ep = s.episode_success()
        self._episode_success[split][0] += int(ep.sum())
        self._episode_success[split][1] += len(ep)
        self._step_success[split][0] += int(np.count_nonzero(s.success))
        self._step_success[split][1] += len(s.success)

    def set_success_examples(
        self, examples: SuccessExamples, *, judged_by: str | None = None
    ) -> None:
        """Write the success-example pool (stored in the given order: prefixes are nested)."""
        if self._file is None:
            raise RuntimeError("writer already committed or aborted")
        if self._examples_written:
            raise RuntimeError("success examples were already set")
        if not isinstance(examples, SuccessExamples):
            raise DatasetError(
                f"success_examples must be a SuccessExamples, got {type(examples).__name__}",
                path=self.path,
                fix="wrap the observations: laeo_data.SuccessExamples(observations=obs)",
            )
        n = len(examples)
        if n < 1:
            raise DatasetError(
                "no success examples given; a dataset needs at least one", path=self.path
            )
        obs = np.asarray(examples.observations, dtype=np.float32)
        if obs.ndim != 2:
            raise DatasetError(
                f"success example observations must be (N, d), got {obs.shape}", path=self.path
            )
        _check_finite(obs, "success_examples/observations", self.path)

        def provenance(value: np.ndarray | None, fill: Any, dtype: Any) -> np.ndarray:
            if value is None:
                return np.full(n, fill, dtype=dtype)
            value = np.asarray(value)
            if value.shape != (n,):
                raise DatasetError(
                    f"success example provenance has shape {value.shape}, expected ({n},)",
                    path=self.path,
                )
            return value.astype(dtype)

        g = self._file.create_group(SUCCESS_GROUP)
        g.create_dataset("observations", data=obs)
        if examples.images is not None:
            images = np.asarray(examples.images, dtype=np.uint8)
            if images.ndim != 4 or len(images) != n:
                raise DatasetError(
                    f"success example images must be (N={n}, H, W, C), got {images.shape}",
                    path=self.path,
                )
            g.create_dataset(
                "images",
                data=images,
                chunks=(min(IMAGE_CHUNK_FRAMES, n), *images.shape[1:]),
                **self._filters(images.dtype),
            )
        if examples.source_split is not None:
            labels = np.asarray(examples.source_split)
            if labels.shape != (n,):
                raise DatasetError(
                    f"success example source_split has shape {labels.shape}, expected ({n},)",
                    path=self.path,
                )
            labels = labels.astype(str)
        elif examples.source_episode is None:
            # No provenance at all: say so, rather than claim a scripted expert made them.
            labels = np.full(n, "unknown")
        else:  # -1 marks scripted rollouts; other rows came from the data, split not recorded
            episode = provenance(examples.source_episode, -1, np.int64)
            labels = np.where(episode < 0, "scripted", "unknown")
        try:
            # Fixed-width ASCII, at least 8 bytes (so the built datasets keep their hash) and
            # wide enough for the longest label: labels are never cut.
            width = max(_SOURCE_SPLIT_DTYPE.itemsize, *(len(x) for x in labels.tolist()))
            split_names = labels.astype(f"S{width}")
        except UnicodeEncodeError:
            raise DatasetError(
                "success example source_split labels must be ASCII text",
                path=self.path,
                fix="use labels like 'train', 'val', 'scripted' or your own ASCII name",
            ) from None
        g.create_dataset("source_split", data=split_names)
        g.create_dataset("source_episode", data=provenance(examples.source_episode, -1, np.int64))
        g.create_dataset("source_step", data=provenance(examples.source_step, -1, np.int64))
        judged = (
            judged_by
            or getattr(examples, "judged_by", None)
            or self.metadata.get("success_examples_judged_by")
            or ""
        )
        g.attrs["judged_by"] = str(judged)
        self._examples_written = True

    # -- finishing -----------------------------------------------------------------------------
    def _finish_empty_split(self, split: str, like: str) -> None:
        """Create zero-length datasets for a split that got no episodes (e.g. ``val=None``)."""
        assert self._file is not None
        for name in self._file[like]:
            src = self._file[f"{like}/{name}"]
            self._append_rows(f"{split}/{name}", np.zeros((0, *src.shape[1:]), dtype=src.dtype))
        self._fields[split] = set(self._fields[like])

    def _build_metadata(self) -> dict[str, Any]:
        assert self._file is not None
        meta = {k: v for k, v in self.metadata.items() if k != "lazy_mode"}
        name, version = _name_version_from_path(self.path)
        meta.setdefault("dataset_name", name)
        meta.setdefault("dataset_version", version)
        meta.setdefault("env_id", None)
        meta.setdefault("env_kwargs", None)
        meta.setdefault("recipe", None)

        def rate(pair: list[int]) -> float | None:
            return pair[0] / pair[1] if pair[1] else None

        ep_all = [sum(self._episode_success[s][i] for s in SPLITS) for i in range(2)]
        measured = {s: rate(self._episode_success[s]) for s in SPLITS} | {"all": rate(ep_all)}
        meta.setdefault("success_rate", measured["all"])
        meta["measured_success_rate"] = {
            "episodes": measured,
            "steps": {s: rate(self._step_success[s]) for s in SPLITS},
        }
        f = self._file
        meta["counts"] = {
            **{f"{s}_episodes": self._rows[s]["episode"] for s in SPLITS},
            **{f"{s}_transitions": self._rows[s]["act"] for s in SPLITS},
            **{f"{s}_observations": self._rows[s]["obs"] for s in SPLITS},
            "success_examples": int(f[SUCCESS_GROUP]["observations"].shape[0]),
        }
        meta["shapes"] = {
            "observation": list(f["train/observations"].shape[1:]),
            "action": list(f["train/actions"].shape[1:]),
            "image": list(f["train/images"].shape[1:]) if "images" in f["train"] else None,
        }
        meta["format"] = FORMAT_NAME
        meta["format_version"] = FORMAT_VERSION
        meta.setdefault("package_versions", _package_versions())
        meta["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        meta["storage"] = {
            "compression": self.compression,
            "compression_level": self.compression_level,
            "image_chunk_frames": IMAGE_CHUNK_FRAMES,
        }
        return meta

    def commit(self) -> Path:
        """Finish the file and move it atomically to ``path``; returns ``path``."""
        if self._file is None:
            raise RuntimeError("writer already committed or aborted")
        try:
            f = self._file
            if not self._appended["train"] or self._rows["train"]["episode"] == 0:
                raise DatasetError(
                    "the train split has no episodes",
                    path=self.path,
                    fix="give train= at least one episode",
                )
            if self._rows["train"]["act"] == 0:
                raise DatasetError(
                    "the train split has no transitions (every episode has 0 actions)",
                    path=self.path,
                    fix="give train= episodes with at least one action each",
                )
            if not self._examples_written:
                raise DatasetError(
                    "no success examples were set (set_success_examples)", path=self.path
                )
            if not self._appended["val"]:
                self._finish_empty_split("val", "train")
            if self._fields["val"] != self._fields["train"]:
                raise DatasetError(
                    f"train has fields {sorted(self._fields['train'])} but val has "
                    f"{sorted(self._fields['val'])}",
                    path=self.path,
                )
            for split, names in self._param_names.items():
                f[f"{split}/policy_params"].attrs["names"] = _strict_json(
                    list(names), canonical=True
                )
            for split in SPLITS:  # policy_params present but never named: still record []
                if "policy_params" in f[split] and "names" not in f[f"{split}/policy_params"].attrs:
                    f[f"{split}/policy_params"].attrs["names"] = "[]"
            meta = self._build_metadata()
            _check_structure(f, meta, self.path)  # never write a file that load would reject
            meta["content_sha256"] = _combine_hash(meta, f, self._digest)
            # The metadata attribute is written last: it is what marks the file complete.
            f.attrs[METADATA_ATTR] = _strict_json(meta)
            f.flush()
            f.close()
            self._file = None
            with open(self.tmp_path, "rb+") as handle:
                os.fsync(handle.fileno())
            with paths.file_lock(self.path):
                if not self.overwrite and self.path.exists():
                    raise FileExistsError(f"{self.path} appeared while writing; not replaced")
                os.replace(self.tmp_path, self.path)
            paths.fsync_dir(self.path.parent)
            self.metadata = meta
            return self.path
        except BaseException:
            self.abort()
            raise

    def _digest(self, name: str, ds: h5py.Dataset) -> str:
        # Streamed arrays were hashed while appending; the small ones are re-read here.
        hasher = self._hashers.get(name.lstrip("/"))
        return hasher.hexdigest() if hasher is not None else _rehash_dataset(ds)

    def abort(self) -> None:
        """Discard the temporary file (nothing is left behind)."""
        if self._file is not None:
            with contextlib.suppress(Exception):
                self._file.close()
            self._file = None
        with contextlib.suppress(FileNotFoundError):
            self.tmp_path.unlink()


def write_dataset(
    path: str | os.PathLike[str],
    *,
    train: Split | Sequence[Split] | Sequence[dict[str, Any]],
    val: Split | Sequence[Split] | Sequence[dict[str, Any]] | None = None,
    success_examples: SuccessExamples,
    metadata: Mapping[str, Any] | None = None,
    success_judged_by: str | None = None,
    policy_param_names: Sequence[str] | None = None,
    compression: str | None = "gzip",
    compression_level: int | None = 4,
    overwrite: bool = True,
) -> Path:
    """Write a dataset file (format v1) atomically and return its path.

    Args:
        path: target file, conventionally ``<data root>/<name>-v<version>.h5``.
        train, val: a :class:`Split`, a list of Splits (shards, appended one by one without
            concatenating them in memory) or a list of episode dicts (see
            :func:`laeo_data.dataset.concat_episodes`). ``val=None`` writes an empty val split.
        success_examples: the pool, stored in the given order (``take(n)`` gives prefixes).
        metadata: free JSON metadata; the recognised keys are ``dataset_name``,
            ``dataset_version`` (default: parsed from ``<name>-v<N>.h5``), ``env_id`` and
            ``env_kwargs`` (``None`` for data of an env laeo does not know), ``recipe``,
            ``success_rate`` (default: measured), ``success_examples_judged_by``. Counts, shapes,
            package versions, creation time and ``content_sha256`` are added.
        success_judged_by: how success of the examples was judged (stored on the group).
        policy_param_names: names of the ``policy_params`` columns of episode dicts (Splits
            carry their own ``policy_param_names``).
        compression: ``"gzip"`` (default, level ``compression_level``), ``"lzf"`` or ``None``.
        overwrite: replace an existing file (atomically) or raise ``FileExistsError``.

    Raises:
        DatasetError: input that breaks the writer's contract (``docs/format.md``): a missing
            or unknown episode key, an optional key in only some episodes, not T+1
            observations for T actions, actions outside [-1, 1], NaN/inf, metadata that is not
            strict JSON, an empty train split, no success examples, or a directory that cannot
            be written. Nothing is written then, and an existing file at ``path`` is kept.
    """
    writer = DatasetWriter(
        path,
        metadata=metadata,
        compression=compression,
        compression_level=compression_level,
        overwrite=overwrite,
    )
    try:
        writer.append("train", train, policy_param_names=policy_param_names)
        if val is not None:
            writer.append("val", val, policy_param_names=policy_param_names)
        writer.set_success_examples(success_examples, judged_by=success_judged_by)
    except BaseException:
        writer.abort()
        raise
    return writer.commit()


def _name_version_from_path(path: Path) -> tuple[str, int | None]:
    stem = path.name.removesuffix(paths.SUFFIX)
    name, version = paths.parse_name(stem)
    return name, version


# --------------------------------------------------------------------------------------------
# Validation


def _check_finite(array: Any, what: str, path: Any) -> None:
    if isinstance(array, np.ndarray) and array.dtype.kind == "f" and array.size:
        finite = np.isfinite(array)
        if not finite.all():
            bad = np.argwhere(~finite)[0]
            raise DatasetError(
                f"{what} holds {int((~finite).sum())} NaN/inf values (first at row {bad[0]})",
                path=path,
                fix="the data are corrupt or a collection diverged; " + _REBUILD,
            )


def _check_actions(array: Any, what: str, path: Any, *, fix: str | None = None) -> None:
    """Actions are normalised to [-1, 1] (the format's contract; the LAEO envs' action space)."""
    if isinstance(array, np.ndarray) and array.size:
        outside = np.abs(array) > ACTION_BOUND
        if outside.any():
            row = int(np.argwhere(outside)[0][0])
            raise DatasetError(
                f"{what} has {int(outside.sum())} values outside [-1, 1] (first at row {row}, "
                f"max |a| = {float(np.abs(array).max()):.4g})",
                path=path,
                fix=fix
                or "scale the actions to [-1, 1] (divide by the action bound) and write the "
                "file again",
            )


def _policy_param_names(ds: h5py.Dataset, path: Any) -> tuple[str, ...]:
    raw = ds.attrs.get("names", "[]")
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    try:
        names = json.loads(str(raw))
    except ValueError:
        names = None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise DatasetError(
            f"{ds.name} attrs['names'] is not a JSON list of strings ({str(raw)[:60]!r})",
            path=path,
            fix=_REBUILD,
        )
    if names and len(names) != ds.shape[1]:
        raise DatasetError(
            f"{ds.name} has {ds.shape[1]} columns but attrs['names'] lists {len(names)} names",
            path=path,
            fix=_REBUILD,
        )
    return tuple(names)


def _source_split(ds: h5py.Dataset, path: Any) -> np.ndarray:
    try:
        return ds[()].astype(str)
    except UnicodeDecodeError:
        raise DatasetError(
            f"{ds.name} holds bytes that are not ASCII text", path=path, fix=_REBUILD
        ) from None


def _check_split_in_memory(s: Split, what: str, path: Any) -> None:
    """Shape checks on a Split before writing it."""
    e, n_act = s.num_episodes, s.num_transitions
    n_obs = n_act + e
    if (s.lengths < 0).any():
        raise DatasetError(f"{what}: negative episode lengths", path=path)
    checks = [
        ("observations", s.observations, n_obs, 2),
        ("actions", s.actions, n_act, 2),
        ("success", s.success, n_obs, 1),
        ("images", s.images, n_obs, 4),
        ("qpos", s.qpos, n_obs, 2),
        ("qvel", s.qvel, n_obs, 2),
        ("reset_seeds", s.reset_seeds, e, 1),
        ("policy_params", s.policy_params, e, 2),
    ]
    for name, value, rows, ndim in checks:
        if value is None:
            continue
        shape = tuple(value.shape)
        if len(shape) != ndim or shape[0] != rows:
            raise DatasetError(
                f"{what}: {name} has shape {shape}, expected {ndim}-D with {rows} rows "
                f"({e} episodes, {n_act} actions, T+1 observations per episode)",
                path=path,
            )
    for name in _FINITE_FIELDS:
        _check_finite(getattr(s, name), f"{what} {name}", path)
    _check_actions(np.asarray(s.actions), f"{what} actions", path)
    if s.policy_params is not None:
        _check_finite(np.asarray(s.policy_params, dtype=np.float64), f"{what} policy_params", path)
        names = tuple(s.policy_param_names)
        if names and len(names) != s.policy_params.shape[1]:
            raise DatasetError(
                f"{what}: policy_params has {s.policy_params.shape[1]} columns but "
                f"policy_param_names lists {len(names)} names {list(names)}",
                path=path,
                fix="give one name per policy parameter",
            )


def _missing(path: Any, what: str) -> DatasetError:
    return DatasetError(
        f"missing {what}",
        path=path,
        fix="the file is incomplete or was not written by laeo_data; " + _REBUILD,
    )


def _check_structure(f: h5py.File, meta: Mapping[str, Any], path: Any) -> dict[str, Any]:
    """Check groups, fields, dtypes and every shape relation without reading bulk data."""
    info: dict[str, Any] = {}
    dims: dict[str, tuple[int, ...]] = {}
    for split in SPLITS:
        if split not in f or not isinstance(f[split], h5py.Group):
            raise _missing(path, f"group /{split}")
        g = f[split]
        for name, (dtype, _per, ndim, required) in _SPLIT_FIELDS.items():
            if name not in g:
                if required:
                    raise _missing(path, f"field /{split}/{name}")
                continue
            ds = g[name]
            if not isinstance(ds, h5py.Dataset) or ds.ndim != ndim:
                raise DatasetError(
                    f"/{split}/{name} must be a {ndim}-D array, got shape "
                    f"{getattr(ds, 'shape', '?')}",
                    path=path,
                    fix=_REBUILD,
                )
            if ds.dtype != dtype:
                raise DatasetError(
                    f"/{split}/{name} has dtype {ds.dtype}, expected {dtype}",
                    path=path,
                    fix=_REBUILD,
                )
        lengths = g["episode_lengths"][()]
        e = len(lengths)
        if (lengths < 0).any():
            raise DatasetError(
                f"/{split}/episode_lengths has negative entries", path=path, fix=_REBUILD
            )
        n_act = int(lengths.sum())
        n_obs = n_act + e
        rows = {"obs": n_obs, "act": n_act, "episode": e}
        for name, (_dtype, per, _ndim, _req) in _SPLIT_FIELDS.items():
            if name in g and g[name].shape[0] != rows[per]:
                raise DatasetError(
                    f"shape mismatch: /{split}/{name} has {g[name].shape[0]} rows but the "
                    f"episode_lengths ({e} episodes, sum {n_act}) imply {rows[per]} "
                    f"({'T+1 observations' if per == 'obs' else 'T actions' if per == 'act' else 'one row'} per episode)",
                    path=path,
                    fix=_REBUILD,
                )
        starts = g["episode_starts"][()]
        expected = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]) if e else starts
        if not np.array_equal(starts, expected):
            raise DatasetError(
                f"/{split}/episode_starts disagree with episode_lengths", path=path, fix=_REBUILD
            )
        for name in ("observations", "actions", "images", "qpos", "qvel", "policy_params"):
            if name in g:
                key = f"{split}:{name}"
                dims[key] = tuple(g[name].shape[1:])
        info[split] = rows
    if info["train"]["episode"] == 0 or info["train"]["act"] == 0:
        raise DatasetError(
            "the train split has no transitions (every dataset needs at least one train "
            "episode with at least one action; the writer never writes such a file)",
            path=path,
            fix="write the file again with train episodes; " + _REBUILD,
        )
    for name in ("observations", "actions", "images", "qpos", "qvel", "policy_params"):
        a, b = dims.get(f"train:{name}"), dims.get(f"val:{name}")
        if (a is None) != (b is None) or (a is not None and a != b):
            raise DatasetError(
                f"shape mismatch: /train/{name} rows are {a}, /val/{name} {b}",
                path=path,
                fix=_REBUILD,
            )
    if SUCCESS_GROUP not in f:
        raise _missing(path, f"group /{SUCCESS_GROUP}")
    g = f[SUCCESS_GROUP]
    for name, (dtype, ndim, required) in _SUCCESS_FIELDS.items():
        if name not in g:
            if required:
                raise _missing(path, f"field /{SUCCESS_GROUP}/{name}")
            continue
        ok_dtype = g[name].dtype.kind == "S" if name == "source_split" else g[name].dtype == dtype
        if g[name].ndim != ndim or not ok_dtype:
            raise DatasetError(
                f"/{SUCCESS_GROUP}/{name} has shape {g[name].shape} dtype "
                f"{g[name].dtype}, expected {ndim}-D {dtype}",
                path=path,
                fix=_REBUILD,
            )
    n_ex = g["observations"].shape[0]
    if n_ex < 1:
        raise DatasetError("the success-example pool is empty", path=path, fix=_REBUILD)
    for name in _SUCCESS_FIELDS:
        if name in g and g[name].shape[0] != n_ex:
            raise DatasetError(
                f"shape mismatch: /{SUCCESS_GROUP}/{name} has "
                f"{g[name].shape[0]} rows, observations {n_ex}",
                path=path,
                fix=_REBUILD,
            )
    if g["observations"].shape[1:] != dims["train:observations"]:
        raise DatasetError(
            f"shape mismatch: success example observations are {g['observations'].shape[1:]}, "
            f"dataset observations {dims['train:observations']}",
            path=path,
            fix=_REBUILD,
        )
    image_dims = dims.get("train:images")
    ex_images = tuple(g["images"].shape[1:]) if "images" in g else None
    if ex_images is not None and image_dims is not None and ex_images != image_dims:
        raise DatasetError(
            f"image dims mismatch: success example images are {ex_images}, "
            f"dataset images {image_dims}",
            path=path,
            fix=_REBUILD,
        )
    if image_dims is not None and ex_images is None:
        raise _missing(path, f"field /{SUCCESS_GROUP}/images (the dataset has images)")
    info["success_examples"] = n_ex
    counts = meta.get("counts") or {}
    for split in SPLITS:
        recorded = counts.get(f"{split}_episodes")
        if recorded is not None and recorded != info[split]["episode"]:
            raise DatasetError(
                f"metadata counts {recorded} {split} episodes, the file holds "
                f"{info[split]['episode']}",
                path=path,
                fix=_REBUILD,
            )
    return info


def _path_problem(path: Path) -> DatasetError | None:
    """Why ``path`` cannot be opened as a file, judged from ``stat`` alone (``None``: it can)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            return DatasetError(
                f"dangling symbolic link (it points to {os.readlink(path)!r}, which does not "
                "exist)",
                path=path,
                fix="point the link at the dataset file, or pass the file's own path",
            )
        return DatasetError(
            "no such file", path=path, fix="check the path, or load a dataset by name"
        )
    except NotADirectoryError:
        return DatasetError(
            "a parent of this path is a regular file, not a directory",
            path=path,
            fix="check the path (and $LAEO_DATA_DIR)",
        )
    except PermissionError:
        return DatasetError(
            "permission denied: a directory on the path cannot be searched",
            path=path,
            fix="check the directories' permissions, or run as a user who can read them",
        )
    except OSError as err:
        if err.errno == errno.ELOOP:
            return DatasetError(
                "symbolic link loop (the link resolves to itself)",
                path=path,
                fix="repoint the link at the dataset file, or pass the file's own path",
            )
        return DatasetError(f"cannot access the file ({err.strerror})", path=path)
    if stat.S_ISDIR(st.st_mode):
        return DatasetError(
            "is a directory, not a dataset file", path=path, fix="pass the path of a .h5 file"
        )
    if not os.access(path, os.R_OK):
        return _permission_error(path)
    return None


def _permission_error(path: Path) -> DatasetError:
    return DatasetError(
        "permission denied: this user cannot read the file",
        path=path,
        fix="give read permission (`chmod u+r FILE`) or run as a user who can read it; "
        "the file itself may be fine, do not delete it",
    )


def _open(path: Path) -> h5py.File:
    """Open read-only, turning h5py's low-level errors into one clear DatasetError."""
    problem = _path_problem(path)
    if problem is not None:
        raise problem
    try:
        return h5py.File(path, "r", rdcc_nbytes=_READ_CACHE_BYTES, rdcc_nslots=1009)
    except PermissionError:
        raise _permission_error(path) from None
    except OSError as err:
        text = str(err)
        if "unable to lock file" in text or err.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
            # HDF5 locks a file while a writer has it open; the file itself may be fine.
            raise DatasetError(
                f"the file is locked: another process has it open for writing (h5py: {err})",
                path=path,
                fix="wait for that writer to finish (or close it) and try again; if no process "
                "is writing it, set HDF5_USE_FILE_LOCKING=FALSE. Do not delete or rebuild it",
            ) from None
        try:
            size = path.stat().st_size
            with open(path, "rb") as handle:
                head = handle.read(8)
        except PermissionError:
            raise _permission_error(path) from None
        except OSError as second:
            raise DatasetError(
                f"cannot read the file ({second.strerror or second}; h5py: {err})", path=path
            ) from None
        if head == b"\x89HDF\r\n\x1a\n":
            problem_text = f"truncated or corrupt HDF5 file ({size} bytes; h5py: {err})"
        else:
            problem_text = f"not an HDF5 file ({size} bytes, starts with {head!r})"
        raise DatasetError(problem_text, path=path, fix=_REBUILD) from None


def _read_metadata(f: h5py.File, path: Path) -> dict[str, Any]:
    raw = f.attrs.get(METADATA_ATTR)
    if raw is None:
        raise DatasetError(
            f"no '{METADATA_ATTR}' root attribute: not a laeo dataset, or a write that never "
            "finished",
            path=path,
            fix=_REBUILD,
        )
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        meta = json.loads(str(raw), parse_constant=_reject_constant)
    except ValueError as err:
        raise DatasetError(
            f"metadata is not strict JSON ({err})", path=path, fix=_REBUILD
        ) from None
    if not isinstance(meta, dict):
        raise DatasetError("metadata is not a JSON object", path=path, fix=_REBUILD)
    if meta.get("format") != FORMAT_NAME:
        raise DatasetError(
            f"format is {meta.get('format')!r}, expected {FORMAT_NAME!r}",
            path=path,
            fix="this is not a laeo dataset file",
        )
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        newer = isinstance(version, int) and version > FORMAT_VERSION
        raise DatasetError(
            f"format_version {version!r}; this laeo_data reads version {FORMAT_VERSION}",
            path=path,
            fix="upgrade laeo (`pip install -U laeo`)" if newer else _REBUILD,
        )
    return meta


# --------------------------------------------------------------------------------------------
# Lazy arrays


class LazyArray:
    """A read-only, numpy-like view of one on-disk HDF5 array (first-axis indexing).

    ``a[idx]`` with an integer, a slice, a boolean mask or an integer array of any shape returns
    a numpy array, like numpy. Integer arrays are sorted and de-duplicated, then every touched
    chunk is read once as one contiguous hyperslab (HDF5 decompresses whole chunks anyway), so a
    random minibatch costs one chunk read per distinct chunk. The file is opened on first use
    and re-opened after pickling (``multiprocessing`` workers get their own handle).
    """

    def __init__(self, path: str | os.PathLike[str], name: str) -> None:
        self.path = str(path)
        self.name = name
        with _reading(Path(self.path), f"/{name}"), h5py.File(self.path, "r") as f:
            ds = f[name]
            self.shape: tuple[int, ...] = tuple(ds.shape)
            self.dtype = np.dtype(ds.dtype)
            self.chunk_rows = int(ds.chunks[0]) if ds.chunks else max(1, self.shape[0])
        self._file: h5py.File | None = None

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"LazyArray({self.path!r}, {self.name!r}, shape={self.shape}, dtype={self.dtype})"

    def _ds(self) -> h5py.Dataset:
        if self._file is None:
            self._file = h5py.File(self.path, "r", rdcc_nbytes=_READ_CACHE_BYTES, rdcc_nslots=1009)
        return self._file[self.name]

    def close(self) -> None:
        """Close the file handle (it is re-opened on the next read)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_file"] = None  # h5py handles do not pickle; the copy re-opens the file
        return state

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        with _reading(Path(self.path), f"/{self.name}"):
            out = self._ds()[()]
        return out if dtype is None else out.astype(dtype)

    def __getitem__(self, key: Any) -> np.ndarray:
        # Every read of array data goes through the same wrapper as eager loads: a corrupt
        # chunk found later, during training, is still one DatasetError naming the file.
        with _reading(Path(self.path), f"/{self.name}"):
            return self._getitem(key)

    def _getitem(self, key: Any) -> np.ndarray:
        if isinstance(key, tuple):
            if not key:
                return np.asarray(self)
            first, rest = key[0], key[1:]
            head = self[first]
            if isinstance(first, (int, np.integer)):
                return head[rest]
            return head[(slice(None), *rest)]
        if key is Ellipsis:
            return np.asarray(self)
        if isinstance(key, (int, np.integer)):
            i = int(key)
            if not -self.shape[0] <= i < self.shape[0]:
                raise IndexError(f"index {i} out of range for {self.shape[0]} rows")
            return self._ds()[i % self.shape[0]]
        if isinstance(key, slice):
            lo, hi, step = key.indices(self.shape[0])
            if step == 1:
                return self._ds()[lo:hi] if hi > lo else np.zeros((0, *self.shape[1:]), self.dtype)
            return self._take(np.arange(lo, hi, step))
        idx = np.asarray(key)
        if idx.dtype == bool:
            if idx.shape != (self.shape[0],):
                raise IndexError(f"boolean index of shape {idx.shape} for {self.shape[0]} rows")
            return self._take(np.flatnonzero(idx))
        if idx.dtype.kind not in "iu":
            raise IndexError(f"LazyArray indices must be integers, got dtype {idx.dtype}")
        return self._take(idx)

    def _take(self, idx: np.ndarray) -> np.ndarray:
        flat = idx.astype(np.int64).ravel()
        n = self.shape[0]
        if flat.size and (flat.min() < -n or flat.max() >= n):
            raise IndexError(f"index out of range for {n} rows")
        flat = np.where(flat < 0, flat + n, flat)
        uniq, inverse = np.unique(flat, return_inverse=True)
        out = np.empty((len(uniq), *self.shape[1:]), dtype=self.dtype)
        if len(uniq):
            ds = self._ds()
            chunk_of = uniq // self.chunk_rows
            # Boundaries between runs of indices that fall in the same chunk.
            cuts = np.flatnonzero(np.diff(chunk_of)) + 1
            for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(uniq)], strict=True):
                first, last = int(uniq[lo]), int(uniq[hi - 1])
                block = ds[first : last + 1]
                out[lo:hi] = block[uniq[lo:hi] - first]
        return out[inverse].reshape((*idx.shape, *self.shape[1:]))


def _mmap_cache(
    path: Path, split: str, name: str, content_hash: str, cache_dir: Path | None
) -> np.ndarray:
    """A memory-mapped uncompressed ``.npy`` copy of ``/<split>/<name>``, built once.

    The cache file is named by the content hash, so a rebuilt dataset never reuses a stale
    cache; it is written to a temp name and renamed, under a lock, like the dataset itself.
    """
    directory = cache_dir if cache_dir is not None else path.parent
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / f"{path.name}.{split}-{name}.{content_hash[:16]}.npy"
    if not target.exists():
        with paths.file_lock(target):
            if not target.exists():
                _build_npy_cache(path, f"{split}/{name}", target)
    try:
        array = np.load(target, mmap_mode="r")
    except ValueError:  # a damaged cache (e.g. truncated by hand): it is only a copy, rebuild it
        with paths.file_lock(target):
            target.unlink(missing_ok=True)
            _build_npy_cache(path, f"{split}/{name}", target)
        array = np.load(target, mmap_mode="r")
    # Minibatches read random frames: without this hint the kernel's readahead (8 MB on this
    # machine's disk) would pull megabytes from disk for every 12 KB frame of a cold cache.
    handle = getattr(array, "_mmap", None)
    if handle is not None and hasattr(mmap, "MADV_RANDOM"):
        with contextlib.suppress(OSError, ValueError):
            handle.madvise(mmap.MADV_RANDOM)
    return array


def _build_npy_cache(path: Path, dataset: str, target: Path) -> None:
    tmp = paths.temp_path_for(target)
    print(f"laeo_data: writing uncompressed cache {target} (once)", file=sys.stderr)
    try:
        with h5py.File(path, "r") as f:
            ds = f[dataset]
            out = np.lib.format.open_memmap(tmp, mode="w+", dtype=ds.dtype, shape=ds.shape)
            for lo, hi in _blocks(ds):
                if hi > lo:
                    # Read errors are the dataset's fault (DatasetError, not OSError), so they
                    # are not mistaken for "cannot write the cache" by the caller.
                    with _reading(path, f"/{dataset}"):
                        block = ds[lo:hi]
                    out[lo:hi] = block
            out.flush()
            del out
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _available_ram() -> int:
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover - psutil is a common dependency but optional here
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    return 0  # pragma: no cover


def _choose_lazy(lazy: bool | str, image_bytes: int, path: Path, cache_dir: Path | None) -> str:
    """Resolve the ``lazy`` argument to ``"eager"``, ``"chunked"`` or ``"mmap"``."""
    if lazy in (False, "eager", "none"):
        return "eager"
    if lazy in ("chunked", "mmap"):
        return str(lazy)
    if lazy not in (True, "auto"):
        raise ValueError(
            f"lazy must be 'auto', True, False, 'eager', 'chunked' or 'mmap', not {lazy!r}"
        )
    if lazy == "auto" and image_bytes <= AUTO_LAZY_RAM_FRACTION * _available_ram():
        return "eager"
    # Memory-mapping an uncompressed cache is ~free per sample; chunked reads decompress 32 frames
    # per index. Prefer the cache when the disk has room for it (plus 5% headroom).
    directory = cache_dir if cache_dir is not None else path.parent
    try:
        free = shutil.disk_usage(directory).free
    except OSError:
        free = 0
    return "mmap" if free > 1.05 * image_bytes else "chunked"


# --------------------------------------------------------------------------------------------
# Loading


def load_dataset_file(
    path: str | os.PathLike[str],
    *,
    lazy: bool | str = "auto",
    verify: bool = False,
    sim_state: bool = True,
    min_success_examples: int | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    quiet: bool = True,
) -> Dataset:
    """Load one dataset file (no name resolution); see :func:`load` for the arguments."""
    path = Path(path).expanduser().absolute()
    if verify:
        verify_file(path)
    cache = Path(cache_dir).expanduser() if cache_dir is not None else None
    with _open(path) as f, _reading(path):
        meta = _read_metadata(f, path)
        info = _check_structure(f, meta, path)
        image_bytes = sum(f[f"{s}/images"].size for s in SPLITS if "images" in f[s])
        mode = _choose_lazy(lazy, image_bytes, path, cache) if image_bytes else "eager"
        content_hash = str(meta.get("content_sha256") or "nohash")

        def big(split: str, name: str) -> Any:
            """Images (and qpos/qvel) follow the lazy mode; everything else is read eagerly."""
            ds = f[f"{split}/{name}"]
            if mode == "mmap" and name == "images":
                try:
                    return _mmap_cache(path, split, name, content_hash, cache)
                except OSError as err:  # read-only or full disk: chunked reads still work
                    print(
                        f"laeo_data: cannot write the image cache ({err}); reading chunks "
                        "from the file instead (pass cache_dir= to put the cache elsewhere)",
                        file=sys.stderr,
                    )
                    return LazyArray(path, f"{split}/{name}")
            if mode in ("mmap", "chunked"):
                return LazyArray(path, f"{split}/{name}")
            return _read(ds, path)

        splits = {}
        for split in SPLITS:
            g = f[split]
            arrays = {
                name: _read(g[name], path)
                for name in ("observations", "actions", "success", "episode_lengths")
            }
            for name in ("observations", "actions"):
                _check_finite(arrays[name], f"/{split}/{name}", path)
            _check_actions(arrays["actions"], f"/{split}/actions", path, fix=_REBUILD)
            optional: dict[str, Any] = {}
            for name in _OPTIONAL_SPLIT_FIELDS:
                if name not in g or (name in ("qpos", "qvel") and not sim_state):
                    continue
                optional[name] = (
                    big(split, name) if name in ("images", "qpos", "qvel") else _read(g[name], path)
                )
                if isinstance(optional[name], np.ndarray) and name in ("qpos", "qvel"):
                    _check_finite(optional[name], f"/{split}/{name}", path)
            names: tuple[str, ...] = ()
            if "policy_params" in g:
                names = _policy_param_names(g["policy_params"], path)
            splits[split] = Split(
                observations=arrays["observations"],
                actions=arrays["actions"],
                success=arrays["success"],
                lengths=arrays["episode_lengths"],
                policy_param_names=names,
                **optional,
            )
        g = f[SUCCESS_GROUP]
        ex_obs = _read(g["observations"], path)
        _check_finite(ex_obs, f"/{SUCCESS_GROUP}/observations", path)
        examples = SuccessExamples(
            observations=ex_obs,
            images=_read(g["images"], path) if "images" in g else None,
            source_episode=_read(g["source_episode"], path),
            source_step=_read(g["source_step"], path),
            source_split=_source_split(g["source_split"], path),
            judged_by=str(g.attrs.get("judged_by", "")),
        )
        # Only keys the file holds (plus lazy_mode, never hashed): metadata written back out
        # (merge, a Minari round trip) then hashes the same.
        meta["lazy_mode"] = mode
    if min_success_examples is not None and info["success_examples"] < min_success_examples:
        raise DatasetError(
            f"{min_success_examples} success examples requested, the pool holds "
            f"{info['success_examples']}",
            path=path,
            fix="ask for fewer, or rebuild the dataset with a larger success-example pool",
        )
    dataset = Dataset(
        train=splits["train"],
        val=splits["val"],
        success_examples=examples,
        metadata=meta,
        path=str(path),
    )
    if not quiet:
        print(f"laeo_data: loaded {dataset.name!r} from {path} ({mode})", file=sys.stderr)
    return dataset


def _known_names() -> list[str]:
    names = set(paths.local_datasets())
    recipes = _recipes_module()
    if recipes is not None:
        with contextlib.suppress(Exception):
            names.update(recipes.known_names())
    return sorted(names)


def _recipes_module() -> Any:
    """``laeo_data.recipes`` if it exists (it is optional for loading files and local names)."""
    try:
        from laeo_data import recipes
    except ModuleNotFoundError as err:
        if err.name in ("laeo_data.recipes",):
            return None
        raise
    return recipes


def resolve_path(
    name_or_path: str | os.PathLike[str],
    *,
    build: bool = True,
    progress: bool = True,
    version: int | None = None,
    quiet: bool = False,
) -> Path:
    """Turn a dataset name, ``name-vN`` or path into a local file, building it if allowed.

    A name without a version means the latest version that has a recipe (a name without a
    recipe: the latest local file). When older versions of it are on disk, a one-line notice
    says so (unless ``quiet``).
    """
    if paths.looks_like_path(name_or_path):
        return Path(name_or_path).expanduser()
    spec = str(name_or_path)
    name, pinned = paths.parse_name(spec)
    if version is not None:
        if pinned is not None and pinned != version:
            raise DatasetError(
                f"{spec!r} pins version {pinned} but version={version} was passed",
                fix="pin the version once, in the name or as version=",
            )
        pinned = version
    root = paths.data_dir()
    local = paths.local_datasets().get(name, {})
    recipes = _recipes_module()
    recipe_versions: list[int] = []
    if recipes is not None:
        with contextlib.suppress(Exception):
            recipe_versions = list(recipes.versions(name))
    if not recipe_versions:  # a dataset the user made: only what is on disk
        if local and (pinned is None or pinned in local):
            return local[max(local) if pinned is None else pinned]
        if local:
            raise DatasetError(
                f"version {pinned} of dataset {name!r} is not in {root}; local versions: "
                f"{sorted(local)}",
                path=root,
            )
        raise DatasetError(
            f"unknown dataset {spec!r}. Known datasets: {', '.join(_known_names()) or '(none)'}",
            path=root,
            fix="pick one of those names, or pass a path to a .h5 file",
        )
    want = max(recipe_versions) if pinned is None else pinned
    older = sorted(v for v in local if v < want)
    if pinned is None and older and not quiet:
        print(
            f"laeo_data: {name!r} v{want} is the latest; v{', v'.join(map(str, older))} also on "
            f"disk (load({name!r}, version={older[-1]}) to use it)",
            file=sys.stderr,
        )
    if want in local:
        return local[want]
    if want not in recipe_versions:
        raise DatasetError(
            f"dataset {name!r} version {want} is not in {root} and has no recipe; recipe "
            f"versions: {', '.join(f'v{v}' for v in recipe_versions)}",
            path=root,
            fix=f"load {name!r} (latest) or copy the -v{want} file into {root}",
        )
    if not build:
        raise DatasetError(
            f"dataset {name!r} v{want} is not built yet (looked in {root})",
            path=root,
            fix=f"build it with `laeo-data build {name}-v{want}`, or pass build=True",
        )
    print(f"laeo_data: building dataset {name!r} v{want} into {root} ...", file=sys.stderr)
    built = recipes.build(f"{name}-v{want}", progress=progress)
    return Path(built) if built is not None else paths.dataset_path(name, want)


def load(
    name_or_path: str | os.PathLike[str],
    *,
    build: bool = True,
    lazy: bool | str = "auto",
    verify: bool = False,
    sim_state: bool = True,
    min_success_examples: int | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    quiet: bool = False,
    version: int | None = None,
) -> Dataset:
    """Load a dataset by name (``"fetch_push"``, ``"fetch_push-v1"``) or path.

    Args:
        name_or_path: a dataset name (the latest version that has a recipe, built on first
            use; a name without a recipe: the latest local file under ``$LAEO_DATA_DIR``), a
            pinned ``name-vN``, or a path to a ``.h5`` file.
        build: build a named dataset from its recipe when it is not on disk yet.
        lazy: how to hold images: ``"auto"`` (in RAM unless they exceed half the available
            memory), ``False``/``"eager"``, ``"mmap"`` (an uncompressed memory-mapped cache file
            next to the dataset, built once), ``"chunked"`` (:class:`LazyArray` reading HDF5
            chunks on demand), or ``True`` (mmap when the disk has room, else chunked). In lazy
            modes qpos/qvel are :class:`LazyArray` too. States and actions are always in RAM.
        verify: re-hash the whole file against its recorded ``content_sha256`` first.
        sim_state: load qpos/qvel (skip them to save memory when no re-rendering is needed).
        min_success_examples: raise if the success-example pool is smaller than this.
        cache_dir: where ``lazy="mmap"`` puts its cache (default: next to the dataset).
        quiet: do not print the file location (or the notice about older versions on disk).
        version: pin a version (same as the name ``name-vN``), e.g. ``version=1``.

    Raises:
        DatasetError: unknown name, missing or bad file; the message names the file and the fix.
    """
    path = resolve_path(name_or_path, build=build, progress=not quiet, version=version, quiet=quiet)
    return load_dataset_file(
        path,
        lazy=lazy,
        verify=verify,
        sim_state=sim_state,
        min_success_examples=min_success_examples,
        cache_dir=cache_dir,
        quiet=quiet,
    )


@contextlib.contextmanager
def _reading(path: Path, what: str | None = None) -> Iterator[None]:
    """Turn HDF5 read errors (a corrupt compressed chunk, a short file) into a DatasetError.

    Every read of array data (eager loads, ``LazyArray`` reads, cache building, verify) runs
    inside this wrapper, so a damaged file gives the same error whenever it is found.
    """
    try:
        yield
    except PermissionError:
        raise _permission_error(path) from None
    except OSError as err:
        where = f" {what}" if what else ""
        raise DatasetError(
            f"cannot read{where}: the file is corrupt ({err})", path=path, fix=_REBUILD
        ) from None


def _read(ds: h5py.Dataset, path: Path, sel: Any = ()) -> np.ndarray:
    """``ds[sel]``, a read error naming the file and the array (one DatasetError)."""
    with _reading(path, ds.name):
        return ds[sel]


def verify_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Full check of one file: structure, finiteness, D4RL flags and ``content_sha256``."""
    path = Path(path).expanduser().absolute()
    with _open(path) as f, _reading(path):
        meta = _read_metadata(f, path)
        info = _check_structure(f, meta, path)
        for split in SPLITS:
            g = f[split]
            lengths = g["episode_lengths"][()]
            s = Split(
                observations=np.zeros((0, 0)),
                actions=np.zeros((0, 0)),
                success=np.zeros(0, bool),
                lengths=lengths,
            )
            if not np.array_equal(_read(g["terminals"], path), s.terminals()) or not np.array_equal(
                _read(g["timeouts"], path), s.timeouts()
            ):
                raise DatasetError(
                    f"/{split}/terminals or timeouts disagree with the episode lengths",
                    path=path,
                    fix=_REBUILD,
                )
            for name in _FINITE_FIELDS:
                if name in g:
                    for lo, hi in _blocks(g[name]):
                        block = _read(g[name], path, np.s_[lo:hi])
                        _check_finite(block, f"/{split}/{name}", path)
                        if name == "actions":
                            _check_actions(block, f"/{split}/actions", path, fix=_REBUILD)
            if "policy_params" in g:
                _policy_param_names(g["policy_params"], path)
        # The same checks load makes on the success examples (verify checks all load checks).
        g = f[SUCCESS_GROUP]
        for name in _SUCCESS_FINITE_FIELDS:
            for lo, hi in _blocks(g[name]):
                block = _read(g[name], path, np.s_[lo:hi])
                _check_finite(block, f"/{SUCCESS_GROUP}/{name}", path)
        _source_split(g["source_split"], path)
        recorded = meta.get("content_sha256")
        if not recorded:
            raise DatasetError("no content_sha256 recorded", path=path, fix=_REBUILD)

        def rehash(_name: str, ds: h5py.Dataset) -> str:
            with _reading(path, ds.name):
                return _rehash_dataset(ds)

        actual = _combine_hash(meta, f, rehash)
    if actual != recorded:
        raise DatasetError(
            f"checksum mismatch: content sha256 is {actual}, the file records {recorded}; "
            "the file was modified or corrupted",
            path=path,
            fix=_REBUILD,
        )
    return {"path": str(path), "content_sha256": actual, "ok": True, **info}


def verify(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """Verify a local dataset (by name or path): raises :class:`DatasetError` on any problem.

    Returns a small report (path, content hash, row counts) when the file is sound.
    """
    return verify_file(resolve_path(name_or_path, build=False))


def content_hash(path: str | os.PathLike[str]) -> str:
    """The ``content_sha256`` recorded in a file (cheap: reads only the metadata)."""
    path = Path(path)
    with _open(path) as f:
        return str(_read_metadata(f, path).get("content_sha256"))


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The root metadata of a file without loading any array."""
    path = Path(path)
    with _open(path) as f:
        return _read_metadata(f, path)


def merge(
    inputs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    *,
    metadata: Mapping[str, Any] | None = None,
    success_examples: SuccessExamples | None = None,
    **writer_kwargs: Any,
) -> Path:
    """Concatenate dataset files (e.g. shards built separately) into one, episode-wise.

    Splits are streamed shard by shard (images never all in RAM). Success examples default to
    those of the first input; metadata to the first input's, less its computed fields.
    """
    if not inputs:
        raise ValueError("no input files")
    first = load_dataset_file(inputs[0], lazy="chunked")
    meta = {
        k: v
        for k, v in first.metadata.items()
        if k
        not in HASH_EXCLUDED_KEYS
        | {"counts", "shapes", "measured_success_rate", "format", "format_version", "lazy_mode"}
    }
    meta.pop("success_rate", None)
    meta.update(metadata or {})
    with DatasetWriter(output, metadata=meta, **writer_kwargs) as writer:
        for p in inputs:
            ds = first if p == inputs[0] else load_dataset_file(p, lazy="chunked")
            for split in SPLITS:
                s = getattr(ds, split)
                if s.num_episodes:
                    writer.append(split, s)
        writer.set_success_examples(success_examples or first.success_examples)
    return Path(output)


__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "LazyArray",
    "Split",
    "SuccessExamples",
    "content_hash",
    "load",
    "load_dataset_file",
    "merge",
    "merge_splits",
    "read_metadata",
    "resolve_path",
    "verify",
    "verify_file",
    "write_dataset",
]
