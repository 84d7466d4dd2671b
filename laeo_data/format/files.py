"""Opening dataset files and reading their metadata, with one clear error per problem.

Every read of array data (eager loads, ``LazyArray`` reads, cache building, verify) runs inside
:func:`reading`, so a damaged file gives the same error whenever it is found.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from laeo_data.dataset import DatasetError
from laeo_data.format.hashing import reject_constant
from laeo_data.format.schema import FORMAT_NAME, FORMAT_VERSION, METADATA_ATTR, REBUILD

# Readers go chunk by chunk or jump around at random: a big chunk cache only adds resident
# memory (measured: +64 MB peak for eager image loads), so keep it small.
READ_CACHE_BYTES = 4 << 20


@contextlib.contextmanager
def reading(path: Path, what: str | None = None) -> Iterator[None]:
    """Turn HDF5 read errors (a corrupt compressed chunk, a short file) into a DatasetError.

    Every read of array data (eager loads, ``LazyArray`` reads, cache building, verify) runs
    inside this wrapper, so a damaged file gives the same error whenever it is found.
    """
    try:
        yield
    except PermissionError:
        raise permission_error(path) from None
    except OSError as err:
        where = f" {what}" if what else ""
        raise DatasetError(
            f"cannot read{where}: the file is corrupt ({err})", path=path, fix=REBUILD
        ) from None


def read(ds: h5py.Dataset, path: Path, sel: Any = ()) -> np.ndarray:
    """``ds[sel]``, a read error naming the file and the array (one DatasetError)."""
    with reading(path, ds.name):
        return ds[sel]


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
        return permission_error(path)
    return None


def permission_error(path: Path) -> DatasetError:
    return DatasetError(
        "permission denied: this user cannot read the file",
        path=path,
        fix="give read permission (`chmod u+r FILE`) or run as a user who can read it; "
        "the file itself may be fine, do not delete it",
    )


def open_file(path: Path) -> h5py.File:
    """Open read-only, turning h5py's low-level errors into one clear DatasetError."""
    problem = _path_problem(path)
    if problem is not None:
        raise problem
    try:
        return h5py.File(path, "r", rdcc_nbytes=READ_CACHE_BYTES, rdcc_nslots=1009)
    except PermissionError:
        raise permission_error(path) from None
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
            raise permission_error(path) from None
        except OSError as second:
            raise DatasetError(
                f"cannot read the file ({second.strerror or second}; h5py: {err})", path=path
            ) from None
        if head == b"\x89HDF\r\n\x1a\n":
            problem_text = f"truncated or corrupt HDF5 file ({size} bytes; h5py: {err})"
        else:
            problem_text = f"not an HDF5 file ({size} bytes, starts with {head!r})"
        raise DatasetError(problem_text, path=path, fix=REBUILD) from None


def read_metadata_of(f: h5py.File, path: Path) -> dict[str, Any]:
    raw = f.attrs.get(METADATA_ATTR)
    if raw is None:
        raise DatasetError(
            f"no '{METADATA_ATTR}' root attribute: not a laeo dataset, or a write that never "
            "finished",
            path=path,
            fix=REBUILD,
        )
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        meta = json.loads(str(raw), parse_constant=reject_constant)
    except ValueError as err:
        raise DatasetError(f"metadata is not strict JSON ({err})", path=path, fix=REBUILD) from None
    if not isinstance(meta, dict):
        raise DatasetError("metadata is not a JSON object", path=path, fix=REBUILD)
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
            fix="upgrade laeo (`pip install -U laeo`)" if newer else REBUILD,
        )
    return meta
