"""Reading dataset files: eager, chunked (:class:`LazyArray`) and memory-mapped loading.

``lazy`` decides how images (and qpos/qvel) are held; states and actions are always in RAM.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import shutil
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data import fileio
from laeo_data.dataset import Dataset, DatasetError, Split, SuccessExamples
from laeo_data.format.checks import (
    check_actions,
    check_finite,
    check_structure,
    policy_param_names,
    source_split,
)
from laeo_data.format.files import (
    READ_CACHE_BYTES,
    open_file,
    read,
    read_metadata_of,
    reading,
)
from laeo_data.format.hashing import blocks
from laeo_data.format.schema import (
    OPTIONAL_SPLIT_FIELDS,
    REBUILD,
    SPLIT_FIELDS,
    SPLITS,
    SUCCESS_GROUP,
)
from laeo_data.format.verify import verify_file

#: Fraction of available RAM the images may take before ``lazy="auto"`` stops loading them eagerly.
AUTO_LAZY_RAM_FRACTION = 0.5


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
        with reading(Path(self.path), f"/{name}"), h5py.File(self.path, "r") as f:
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
            self._file = h5py.File(self.path, "r", rdcc_nbytes=READ_CACHE_BYTES, rdcc_nslots=1009)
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
        with reading(Path(self.path), f"/{self.name}"):
            out = self._ds()[()]
        return out if dtype is None else out.astype(dtype)

    def __getitem__(self, key: Any) -> np.ndarray:
        # Every read of array data goes through the same wrapper as eager loads: a corrupt
        # chunk found later, during training, is still one DatasetError naming the file.
        with reading(Path(self.path), f"/{self.name}"):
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
        with fileio.file_lock(target):
            if not target.exists():
                _build_npy_cache(path, f"{split}/{name}", target)
    try:
        array = np.load(target, mmap_mode="r")
    except ValueError:  # a damaged cache (e.g. truncated by hand): it is only a copy, rebuild it
        with fileio.file_lock(target):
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
    print(f"laeo_data: writing uncompressed cache {target} (once)", file=sys.stderr)
    with fileio.atomic_path(target) as tmp, h5py.File(path, "r") as f:
        ds = f[dataset]
        # Plain sequential writes after the .npy header, not a writable memmap: written pages
        # of a memmap count in this process's RSS (17 GB for a 1x image set), written file
        # blocks do not.
        header = {"descr": np.lib.format.dtype_to_descr(ds.dtype), "fortran_order": False}
        with open(tmp, "wb") as out:
            np.lib.format.write_array_header_1_0(out, {**header, "shape": ds.shape})
            for lo, hi in blocks(ds):
                if hi > lo:
                    # Read errors are the dataset's fault (DatasetError, not OSError), so they
                    # are not mistaken for "cannot write the cache" by the caller.
                    with reading(path, f"/{dataset}"):
                        block = ds[lo:hi]
                    out.write(np.ascontiguousarray(block, dtype=ds.dtype).tobytes())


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
    if lazy == "auto" and image_bytes <= AUTO_LAZY_RAM_FRACTION * fileio.available_ram():
        return "eager"
    # Memory-mapping an uncompressed cache is ~free per sample; chunked reads decompress 32 frames
    # per index. Prefer the cache when the disk has room for it (plus 5% headroom).
    directory = cache_dir if cache_dir is not None else path.parent
    try:
        free = shutil.disk_usage(directory).free
    except OSError:
        free = 0
    return "mmap" if free > 1.05 * image_bytes else "chunked"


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
    """Load one dataset file (no name resolution); see :func:`laeo_data.load` for the arguments."""
    path = Path(path).expanduser().absolute()
    if verify:
        verify_file(path)
    cache = Path(cache_dir).expanduser() if cache_dir is not None else None
    with open_file(path) as f, reading(path):
        meta = read_metadata_of(f, path)
        info = check_structure(f, meta, path)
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
            return read(ds, path)

        splits = {}
        for split in SPLITS:
            g = f[split]
            # Required fields are read first (and checked), then the optional ones.
            arrays: dict[str, Any] = {
                fld.attr: read(g[fld.name], path)
                for fld in SPLIT_FIELDS
                if fld.required and fld.attr is not None
            }
            for fld in SPLIT_FIELDS:
                if fld.required and fld.finite:
                    check_finite(arrays[fld.attr], f"/{split}/{fld.name}", path)
            check_actions(arrays["actions"], f"/{split}/actions", path, fix=REBUILD)
            for fld in OPTIONAL_SPLIT_FIELDS:
                if fld.name not in g or (fld.sim_state and not sim_state):
                    continue
                value = big(split, fld.name) if fld.lazy else read(g[fld.name], path)
                if fld.finite and isinstance(value, np.ndarray):
                    check_finite(value, f"/{split}/{fld.name}", path)
                arrays[fld.attr] = value
            names: tuple[str, ...] = ()
            if "policy_params" in g:
                names = policy_param_names(g["policy_params"], path)
            splits[split] = Split(**arrays, policy_param_names=names)
        g = f[SUCCESS_GROUP]
        ex_obs = read(g["observations"], path)
        check_finite(ex_obs, f"/{SUCCESS_GROUP}/observations", path)
        examples = SuccessExamples(
            observations=ex_obs,
            images=read(g["images"], path) if "images" in g else None,
            source_episode=read(g["source_episode"], path),
            source_step=read(g["source_step"], path),
            source_split=source_split(g["source_split"], path),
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


def content_hash(path: str | os.PathLike[str]) -> str:
    """The ``content_sha256`` recorded in a file (cheap: reads only the metadata)."""
    path = Path(path)
    with open_file(path) as f:
        return str(read_metadata_of(f, path).get("content_sha256"))


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The root metadata of a file without loading any array."""
    path = Path(path)
    with open_file(path) as f:
        return read_metadata_of(f, path)
