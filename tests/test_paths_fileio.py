"""laeo_data.fileio: every writer's atomic write, temp names, stale-temp cleanup, locks."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from laeo_data import fileio, paths

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _entries(directory):
    return sorted(p.name for p in directory.iterdir())


def test_atomic_write_bytes_text_and_a_writer_function(tmp_path):
    fileio.atomic_write(tmp_path / "a.bin", b"\x00\x01")
    fileio.atomic_write(tmp_path / "b.json", '{"é": 1}\n')  # text is UTF-8
    arrays = {"x": np.arange(5)}
    fileio.atomic_write(tmp_path / "sub" / "c.npz", lambda f: np.savez(f, **arrays))
    assert (tmp_path / "a.bin").read_bytes() == b"\x00\x01"
    assert (tmp_path / "b.json").read_bytes() == '{"é": 1}\n'.encode()
    with np.load(tmp_path / "sub" / "c.npz") as data:
        np.testing.assert_array_equal(data["x"], arrays["x"])
    assert _entries(tmp_path) == ["a.bin", "b.json", "sub"]  # no temp file left
    assert _entries(tmp_path / "sub") == ["c.npz"]


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "record.json"
    fileio.atomic_write(target, "old")

    def half_then_crash(handle):
        handle.write(b"new, but only half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        fileio.atomic_write(target, half_then_crash)
    assert target.read_text() == "old"
    assert _entries(tmp_path) == ["record.json"]
    with pytest.raises(KeyboardInterrupt), fileio.atomic_path(target) as tmp:
        tmp.write_text("interrupted")
        raise KeyboardInterrupt
    assert target.read_text() == "old" and _entries(tmp_path) == ["record.json"]


def test_atomic_path_commits_and_can_refuse_to_overwrite(tmp_path):
    target = tmp_path / "cache.npy"
    with fileio.atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".cache.npy.")
        np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float64, shape=(3,))[:] = 1.0
    np.testing.assert_array_equal(np.load(target), np.ones(3))
    with pytest.raises(FileExistsError, match="appeared while writing"):
        with fileio.atomic_path(target, overwrite=False, lock=True) as tmp:
            tmp.write_bytes(b"other")
    np.testing.assert_array_equal(np.load(target), np.ones(3))
    assert [n for n in _entries(tmp_path) if n.endswith(".tmp")] == []


def test_temp_names_are_hidden_and_stale_ones_are_cleaned(tmp_path):
    target = tmp_path / "toy-v1.h5"
    name = fileio.temp_path_for(target).name
    assert name.startswith(".toy-v1.h5.") and name.endswith(".tmp")
    assert name.split(".")[-3] == str(os.getpid())
    assert paths.local_datasets(tmp_path) == {}  # a temp name is never a dataset
    # A temp of a process that has exited, and one of this (live) process.
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / f".toy-v1.h5.{int(dead.stdout)}.abcd1234.tmp"
    live = fileio.temp_path_for(target)
    stale.write_bytes(b"x")
    live.write_bytes(b"y")
    assert fileio.clean_stale_temps(tmp_path) == [stale]
    assert not stale.exists() and live.exists()
    # paths re-exports the same helpers
    assert paths.temp_path_for is fileio.temp_path_for and paths.file_lock is fileio.file_lock
