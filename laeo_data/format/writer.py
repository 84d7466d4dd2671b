"""Writing dataset files: :class:`DatasetWriter` (streamed, atomic), :func:`write_dataset`, :func:`merge`.

The layout comes from :mod:`laeo_data.format.schema`; chunking and compression choices are
explained in ``docs/format.md``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data import fileio, paths
from laeo_data.dataset import DatasetError, Split, SuccessExamples, concat_episodes
from laeo_data.format.checks import check_finite, check_split_in_memory, check_structure
from laeo_data.format.hashing import (
    HASH_EXCLUDED_KEYS,
    combine_hash,
    rehash_dataset,
    strict_json,
    update_hash,
)
from laeo_data.format.reader import load_dataset_file
from laeo_data.format.schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_CHUNK_FRAMES,
    METADATA_ATTR,
    SOURCE_SPLIT_DTYPE,
    SPLIT_FIELDS,
    SPLITS,
    SUCCESS_FIELDS,
    SUCCESS_GROUP,
)
from laeo_data.format.stats import WriteStats
from laeo_data.versions import package_versions

_STATE_CHUNK_BYTES = 1 << 20  # ~1 MiB chunks for the state arrays
_CHUNK_CACHE_BYTES = 64 << 20  # writer: keeps partially written chunks in memory
#: Fields written straight from a Split attribute (the others derive from the lengths).
_STORED_FIELDS = tuple(fld for fld in SPLIT_FIELDS if fld.attr is not None)


def _package_versions() -> dict[str, str]:
    """What a file written without ``package_versions`` metadata records."""
    return {
        "python": platform.python_version(),
        "hdf5": h5py.version.hdf5_version,
        **package_versions(),
    }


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
            strict_json(self.metadata)
        except DatasetError as err:
            raise DatasetError(err.problem, path=self.path, fix=err.fix) from None
        if compression not in ("gzip", "lzf", None):
            raise ValueError(f"compression must be 'gzip', 'lzf' or None, not {compression!r}")
        self.compression = compression
        self.compression_level = compression_level if compression == "gzip" else None
        self.overwrite = overwrite
        if not overwrite and self.path.exists():
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        self.tmp_path = fileio.temp_path_for(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fileio.clean_stale_temps(self.path.parent)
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
        self._stats = WriteStats()
        self._rows = self._stats.rows
        self._fields: dict[str, set[str]] = {s: set() for s in SPLITS}
        self._appended = dict.fromkeys(SPLITS, False)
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
        update_hash(self._hashers[name], array)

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
        check_split_in_memory(s, f"{split} shard", self.path)
        present = {
            fld.name
            for fld in _STORED_FIELDS
            if fld.attr != "lengths" and getattr(s, fld.attr) is not None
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
        derived = {
            "episode_starts": s.obs_starts + rows["obs"],
            "terminals": s.terminals(),
            "timeouts": s.timeouts(),
        }
        for fld in SPLIT_FIELDS:
            value = derived[fld.name] if fld.attr is None else getattr(s, fld.attr)
            if value is None:  # an optional field this split does not have
                continue
            if fld.name == "images":
                # Stream big image arrays in blocks so a lazy source is never read whole.
                for lo in range(0, len(value), 4096):
                    self._append_rows(
                        g + fld.name, np.asarray(value[lo : lo + 4096], dtype=fld.dtype)
                    )
            else:
                self._append_rows(g + fld.name, np.asarray(value, dtype=fld.dtype))
        self._stats.add(split, s)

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
        check_finite(obs, "success_examples/observations", self.path)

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

        images = None
        if examples.images is not None:
            images = np.asarray(examples.images, dtype=np.uint8)
            if images.ndim != 4 or len(images) != n:
                raise DatasetError(
                    f"success example images must be (N={n}, H, W, C), got {images.shape}",
                    path=self.path,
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
            width = max(SOURCE_SPLIT_DTYPE.itemsize, *(len(x) for x in labels.tolist()))
            split_names = labels.astype(f"S{width}")
        except UnicodeEncodeError:
            raise DatasetError(
                "success example source_split labels must be ASCII text",
                path=self.path,
                fix="use labels like 'train', 'val', 'scripted' or your own ASCII name",
            ) from None
        arrays: dict[str, np.ndarray | None] = {
            "observations": obs,
            "images": images,
            "source_split": split_names,
            "source_episode": provenance(examples.source_episode, -1, np.int64),
            "source_step": provenance(examples.source_step, -1, np.int64),
        }
        # The schema's field table decides what is written, in its order (optional fields only
        # when given); frame fields are chunked and filtered like the splits' images.
        g = self._file.create_group(SUCCESS_GROUP)
        for fld in SUCCESS_FIELDS:
            value = arrays[fld.name]
            if value is None:  # an optional field not given (required ones always have one)
                continue
            if fld.ndim == 4:
                g.create_dataset(
                    fld.name,
                    data=value,
                    chunks=(min(IMAGE_CHUNK_FRAMES, n), *value.shape[1:]),
                    **self._filters(value.dtype),
                )
            else:
                g.create_dataset(fld.name, data=value)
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

        measured = self._stats.measured_success_rate()
        meta.setdefault("success_rate", measured["episodes"]["all"])
        meta["measured_success_rate"] = measured
        f = self._file
        meta["counts"] = self._stats.counts(int(f[SUCCESS_GROUP]["observations"].shape[0]))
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
                f[f"{split}/policy_params"].attrs["names"] = strict_json(
                    list(names), canonical=True
                )
            for split in SPLITS:  # policy_params present but never named: still record []
                if "policy_params" in f[split] and "names" not in f[f"{split}/policy_params"].attrs:
                    f[f"{split}/policy_params"].attrs["names"] = "[]"
            meta = self._build_metadata()
            check_structure(f, meta, self.path)  # never write a file that load would reject
            meta["content_sha256"] = combine_hash(meta, f, self._digest)
            # The metadata attribute is written last: it is what marks the file complete.
            f.attrs[METADATA_ATTR] = strict_json(meta)
            f.flush()
            f.close()
            self._file = None
            fileio.commit_temp(self.tmp_path, self.path, lock=True, overwrite=self.overwrite)
            self.metadata = meta
            return self.path
        except BaseException:
            self.abort()
            raise

    def _digest(self, name: str, ds: h5py.Dataset) -> str:
        # Streamed arrays were hashed while appending; the small ones are re-read here.
        hasher = self._hashers.get(name.lstrip("/"))
        return hasher.hexdigest() if hasher is not None else rehash_dataset(ds)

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
