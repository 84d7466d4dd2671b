"""Atomic file writes, locks and temp names: the one place laeo writes a file in place.

Every writer (dataset files, image caches, collection shards, recipe files, checkpoints and
run records) writes a temporary file in the target's directory, fsyncs it and renames it over
the target, so a reader sees the old file or the new one, never half of one; on any error the
temporary file is removed. Temporary names are ``.<final name>.<pid>.<random>.tmp``: hidden,
without the final suffix (name resolution can never pick one up), and with the writer's pid,
so :func:`clean_stale_temps` can remove those of killed writers.

This module imports nothing of laeo's, so every package may use it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_path",
    "atomic_write",
    "clean_stale_temps",
    "commit_temp",
    "file_lock",
    "fsync_dir",
    "temp_path_for",
]


def temp_path_for(path: str | os.PathLike[str]) -> Path:
    """A unique temporary name in the same directory as ``path`` (same filesystem: atomic rename)."""
    path = Path(path)
    return path.parent / f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp"


def clean_stale_temps(directory: Path) -> list[Path]:
    """Remove temp files left by writers that were killed (their process no longer exists)."""
    removed: list[Path] = []
    if not directory.is_dir():
        return removed
    for entry in directory.glob(".*.tmp"):
        parts = entry.name.rsplit(".", 3)  # ['.name.h5', pid, random, 'tmp']
        if len(parts) != 4 or not parts[1].isdigit():
            continue
        pid = int(parts[1])
        if pid == os.getpid() or _pid_alive(pid):
            continue
        with contextlib.suppress(OSError):
            entry.unlink()
            removed.append(entry)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """Exclusive advisory lock on ``.<name>.lock`` next to ``path`` (fcntl), held for the block.

    Serialises the final rename of concurrent writers of one file (and creation of caches), so
    two processes never interleave; each still writes its own temp file, so neither can corrupt
    the other.
    """
    lock_path = path.parent / f".{path.name}.lock"
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def fsync_dir(directory: Path) -> None:
    """fsync a directory so a rename inside it survives a crash."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def commit_temp(tmp: Path, target: Path, *, lock: bool = False, overwrite: bool = True) -> Path:
    """fsync the finished ``tmp``, rename it over ``target`` and fsync the directory.

    ``lock``: rename under :func:`file_lock` (``target``). ``overwrite=False``: raise
    ``FileExistsError`` (and keep ``target``) if it appeared meanwhile. ``tmp`` is left in place
    on an error: the caller removes it.
    """
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    with file_lock(target) if lock else contextlib.nullcontext():
        if not overwrite and target.exists():
            raise FileExistsError(f"{target} appeared while writing; not replaced")
        os.replace(tmp, target)
    fsync_dir(target.parent)
    return target


@contextlib.contextmanager
def atomic_path(
    target: str | os.PathLike[str], *, lock: bool = False, overwrite: bool = True
) -> Iterator[Path]:
    """A temp path to write ``target``'s new content to; committed when the block succeeds.

    >>> with atomic_path("out.npy") as tmp:  # doctest: +SKIP
    ...     np.save(tmp, array)

    On an exception inside the block (or while committing) the temp file is removed and
    ``target`` is untouched.
    """
    target = Path(target)
    tmp = temp_path_for(target)
    try:
        yield tmp
        commit_temp(tmp, target, lock=lock, overwrite=overwrite)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write(
    target: str | os.PathLike[str],
    data: bytes | str | Callable[[IO[bytes]], Any],
    *,
    mkdir: bool = True,
) -> Path:
    """Write ``target`` all or nothing and return it.

    ``data``: the bytes (a ``str`` is written as UTF-8), or a function that writes them to the
    open binary file it is given (e.g. ``lambda f: np.savez(f, **arrays)``).
    """
    target = Path(target)
    if mkdir:
        target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp, open(tmp, "xb") as handle:
        if callable(data):
            data(handle)
        else:
            handle.write(data.encode() if isinstance(data, str) else data)
        handle.flush()
    return target


def available_ram() -> int:
    """Bytes of memory available to new allocations now (``MemAvailable``), 0 if unknown."""
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except ImportError:  # pragma: no cover - psutil is a common dependency but optional here
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    return 0  # pragma: no cover


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes, read in chunks."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            digest.update(block)
    return digest.hexdigest()
