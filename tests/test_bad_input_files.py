"""Bad-input corpus, files: every kind of damaged dataset file x load (each lazy mode) / verify.

Each case asserts the exact error class (``DatasetError``), a message that names the file and
the problem, and that the data on disk are untouched (same bytes, no file added or removed).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_format import make_data, write

import laeo_data
from laeo_data import format as fmt
from laeo_data.dataset import DatasetError

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


LOADERS: dict[str, Callable[[Path], object]] = {
    "eager": lambda p: laeo_data.load(p, lazy=False, quiet=True),
    "chunked": lambda p: laeo_data.load(p, lazy="chunked", quiet=True),
    "mmap": lambda p: laeo_data.load(p, lazy="mmap", quiet=True),
    "verify": lambda p: laeo_data.verify(p),
}


def snapshot(directory: Path) -> dict[str, str]:
    """sha256 of every file under ``directory`` (links by their target text).

    Empty ``.<name>.lock`` files (fcntl lock targets, never data) are left out.
    """
    out = {}
    for entry in sorted(directory.rglob("*")):
        if entry.name.endswith(".lock") and entry.is_file() and entry.stat().st_size == 0:
            continue
        if entry.is_symlink():
            out[str(entry)] = "link:" + os.readlink(entry)
        elif entry.is_file():
            out[str(entry)] = hashlib.sha256(entry.read_bytes()).hexdigest()
        else:
            out[str(entry)] = "dir"
    return out


def rehash(path: Path) -> None:
    """Record a correct content hash for a hand-edited file (so only content checks catch it)."""
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs[fmt.METADATA_ATTR])
        meta["content_sha256"] = fmt._combine_hash(meta, f, lambda _n, ds: fmt._rehash_dataset(ds))
        f.attrs[fmt.METADATA_ATTR] = json.dumps(meta)


def set_meta(path: Path, **changes) -> None:
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs[fmt.METADATA_ATTR])
        meta.update(changes)
        f.attrs[fmt.METADATA_ATTR] = json.dumps(meta)


def replace(path: Path, name: str, data: np.ndarray) -> None:
    with h5py.File(path, "r+") as f:
        attrs = dict(f[name].attrs)
        del f[name]
        f.create_dataset(name, data=data)
        f[name].attrs.update(attrs)


def flip_chunk(path: Path, name: str, chunk: int = 1) -> None:
    """Overwrite the middle of one compressed chunk, so decompressing it fails."""
    with h5py.File(path, "r") as f:
        info = f[name].id.get_chunk_info(chunk)
    with open(path, "r+b") as handle:
        handle.seek(info.byte_offset + info.size // 2 - 32)
        handle.write(b"\xff" * 64)


# --------------------------------------------------------------------------------------------
# damage kinds: (make the damaged file in a directory) -> (path, message pattern)


def _base(d: Path, image: tuple | None = None) -> Path:
    path, *_ = write(d / "toy-v1.h5", image=image)
    return path


def missing_file(d):
    return d / "nothing-v1.h5", "no such file"


def directory(d):
    (d / "dir-v1.h5").mkdir()
    return d / "dir-v1.h5", "is a directory"


def not_hdf5(d):
    (d / "junk-v1.h5").write_text("hello, I am not HDF5")
    return d / "junk-v1.h5", "not an HDF5 file"


def empty_file(d):
    (d / "empty-v1.h5").write_bytes(b"")
    return d / "empty-v1.h5", "not an HDF5 file \\(0 bytes"


def truncated(d):
    path = _base(d)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    return path, "truncated or corrupt HDF5 file"


def symlink_loop(d):
    link = d / "loop-v1.h5"
    link.symlink_to(link.name)
    return link, "symbolic link loop"


def dangling_symlink(d):
    link = d / "dangling-v1.h5"
    link.symlink_to(d / "gone.h5")
    return link, "dangling symbolic link"


def parent_is_file(d):
    (d / "afile").write_text("x")
    return d / "afile" / "toy-v1.h5", "parent of this path is a regular file"


def no_metadata(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        del f.attrs[fmt.METADATA_ATTR]
    return path, "no 'laeo_metadata' root attribute"


def metadata_not_json(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f.attrs[fmt.METADATA_ATTR] = "{not json"
    return path, "metadata is not strict JSON"


def metadata_nan(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs[fmt.METADATA_ATTR])
        meta["success_rate"] = float("nan")
        f.attrs[fmt.METADATA_ATTR] = json.dumps(meta)  # json writes NaN, strict readers refuse
    return path, "metadata is not strict JSON.*NaN"


def wrong_format(d):
    path = _base(d)
    set_meta(path, format="something-else")
    return path, "format is 'something-else'"


def newer_version(d):
    path = _base(d)
    set_meta(path, format_version=2)
    return path, "format_version 2.*upgrade laeo"


def missing_group(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        del f["val"]
    return path, "missing group /val"


def missing_field(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        del f["train/actions"]
    return path, "missing field /train/actions"


def wrong_dtype(d):
    path = _base(d)
    with h5py.File(path) as f:
        obs = f["train/observations"][()]
    replace(path, "train/observations", obs.astype(np.float64))
    return path, "/train/observations has dtype float64, expected float32"


def wrong_rank(d):
    path = _base(d)
    with h5py.File(path) as f:
        succ = f["train/success"][()]
    replace(path, "train/success", succ[:, None])
    return path, "/train/success must be a 1-D array"


def lengths_mismatch(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["train/episode_lengths"][0] += 1
    return path, "shape mismatch.*episode_lengths"


def starts_mismatch(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["train/episode_starts"][1] += 1
    return path, "episode_starts disagree"


def nan_observation(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["train/observations"][2, 1] = np.nan
    rehash(path)
    return path, "/train/observations holds 1 NaN/inf"


def inf_action(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["val/actions"][1, 0] = np.inf
    rehash(path)
    return path, "/val/actions holds 1 NaN/inf"


def action_out_of_range(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["train/actions"][3, 2] = 1.5
    rehash(path)
    return path, "/train/actions has 1 values outside \\[-1, 1\\]"


def nan_success_example(d):
    # The hash is correct: only the finiteness check can catch it (verify used to skip it).
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["success_examples/observations"][0, 0] = np.nan
    rehash(path)
    return path, "/success_examples/observations holds 1 NaN/inf"


def empty_train_split(d):
    # Self-consistent (metadata counts, hash): the writer never writes one, load must refuse it.
    path = _base(d)
    with h5py.File(path, "r+") as f:
        for name in list(f["train"]):
            ds = f[f"train/{name}"]
            attrs = dict(ds.attrs)
            empty = np.zeros((0, *ds.shape[1:]), ds.dtype)
            del f[f"train/{name}"]
            f.create_dataset(f"train/{name}", data=empty, maxshape=(None, *empty.shape[1:]))
            f[f"train/{name}"].attrs.update(attrs)
        meta = json.loads(f.attrs[fmt.METADATA_ATTR])
        meta["counts"]["train_episodes"] = 0
        f.attrs[fmt.METADATA_ATTR] = json.dumps(meta)
    rehash(path)
    return path, "the train split has no transitions"


def empty_success_pool(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        for name in list(f["success_examples"]):
            ds = f[f"success_examples/{name}"]
            empty = np.zeros((0, *ds.shape[1:]), ds.dtype)
            del f[f"success_examples/{name}"]
            f.create_dataset(f"success_examples/{name}", data=empty)
    return path, "the success-example pool is empty"


def example_dims(d):
    path = _base(d)
    with h5py.File(path) as f:
        obs = f["success_examples/observations"][()]
    replace(path, "success_examples/observations", obs[:, :3])
    return path, "success example observations are \\(3,\\)"


def image_dims(d):
    path = _base(d, image=(8, 8, 3))
    with h5py.File(path) as f:
        img = f["success_examples/images"][()]
    replace(path, "success_examples/images", img[:, :4])
    return path, "image dims mismatch"


def bad_param_names(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f["train/policy_params"].attrs["names"] = "{oops"
    rehash(path)
    return path, "attrs\\['names'\\] is not a JSON list"


def counts_mismatch(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs[fmt.METADATA_ATTR])
        meta["counts"]["val_episodes"] += 1
        f.attrs[fmt.METADATA_ATTR] = json.dumps(meta)
    return path, "metadata counts 4 val episodes, the file holds 3"


def corrupt_state_chunk(d):
    path = _base(d)
    with h5py.File(path) as f:
        assert f["train/qpos"].id.get_num_chunks() >= 1
    flip_chunk(path, "train/observations", chunk=0)
    return path, "cannot read.*the file is corrupt"


def negative_lengths(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        lengths = f["train/episode_lengths"][()]
        lengths[0], lengths[1] = -lengths[0], lengths[1] + 2 * lengths[0]  # same sum
        f["train/episode_lengths"][...] = lengths
    return path, "/train/episode_lengths has negative entries"


def val_dims_mismatch(d):
    path = _base(d)
    with h5py.File(path) as f:
        qpos = f["val/qpos"][()]
    replace(path, "val/qpos", qpos[:, :3])
    return path, r"shape mismatch: /train/qpos rows are \(7,\), /val/qpos \(3,\)"


def missing_success_group(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        del f["success_examples"]
    return path, "missing group /success_examples"


def example_rows_mismatch(d):
    path = _base(d)
    with h5py.File(path) as f:
        step = f["success_examples/source_step"][()]
    replace(path, "success_examples/source_step", step[:-1])
    return path, "/success_examples/source_step has 11 rows, observations 12"


def example_images_missing(d):
    path = _base(d, image=(8, 8, 3))
    with h5py.File(path, "r+") as f:
        del f["success_examples/images"]
    return path, r"missing field /success_examples/images \(the dataset has images\)"


def metadata_not_object(d):
    path = _base(d)
    with h5py.File(path, "r+") as f:
        f.attrs[fmt.METADATA_ATTR] = "[1, 2]"
    return path, "metadata is not a JSON object"


def source_split_not_ascii(d):
    path = _base(d)
    with h5py.File(path) as f:
        labels = f["success_examples/source_split"][()]
    labels[0] = b"\xff\xfe"
    replace(path, "success_examples/source_split", labels)
    rehash(path)
    return path, "source_split holds bytes that are not ASCII"


DAMAGE = [
    negative_lengths,
    val_dims_mismatch,
    missing_success_group,
    example_rows_mismatch,
    example_images_missing,
    metadata_not_object,
    source_split_not_ascii,
    missing_file,
    directory,
    not_hdf5,
    empty_file,
    truncated,
    symlink_loop,
    dangling_symlink,
    parent_is_file,
    no_metadata,
    metadata_not_json,
    metadata_nan,
    wrong_format,
    newer_version,
    missing_group,
    missing_field,
    wrong_dtype,
    wrong_rank,
    lengths_mismatch,
    starts_mismatch,
    nan_observation,
    inf_action,
    action_out_of_range,
    nan_success_example,
    empty_train_split,
    empty_success_pool,
    example_dims,
    image_dims,
    bad_param_names,
    counts_mismatch,
    corrupt_state_chunk,
]


@pytest.mark.parametrize("mode", list(LOADERS))
@pytest.mark.parametrize("damage", DAMAGE, ids=lambda f: f.__name__)
def test_damaged_file(tmp_path, damage, mode):
    path, pattern = damage(tmp_path)
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match=pattern) as err:
        LOADERS[mode](path)
    assert type(err.value) is DatasetError
    assert str(path) in str(err.value)  # names the file
    assert "Fix:" in str(err.value) or "no such file" in str(err.value)
    assert snapshot(tmp_path) == before  # nothing written, nothing removed


def test_checksum_mismatch_only_verify_reads_it(tmp_path):
    path = _base(tmp_path)
    with h5py.File(path, "r+") as f:
        f["train/observations"][0, 0] += 1.0
    before = snapshot(tmp_path)
    laeo_data.load(path, quiet=True)  # structurally sound: loads
    with pytest.raises(DatasetError, match="checksum mismatch") as err:
        laeo_data.verify(path)
    assert str(path) in str(err.value)
    assert snapshot(tmp_path) == before


def test_empty_train_split_never_reaches_fit(tmp_path):
    """The empty-train file used to load and then crash inside the sampler with IndexError."""
    path, _ = empty_train_split(tmp_path)
    with pytest.raises(DatasetError, match="train split has no transitions"):
        laeo_data.load(path, quiet=True)


# --------------------------------------------------------------------------------------------
# a corrupt image chunk: found at load (eager, mmap cache) or at the first read (chunked)


@pytest.fixture
def corrupt_images(tmp_path):
    path = _base(tmp_path, image=(8, 8, 3))
    flip_chunk(path, "train/images", chunk=1)
    return path


def test_corrupt_image_chunk_eager_and_verify(tmp_path, corrupt_images):
    before = snapshot(tmp_path)
    for mode in ("eager", "verify"):
        with pytest.raises(DatasetError, match="cannot read /train/images: the file is corrupt"):
            LOADERS[mode](corrupt_images)
    assert snapshot(tmp_path) == before


def test_corrupt_image_chunk_chunked_read(tmp_path, corrupt_images):
    before = snapshot(tmp_path)
    ds = laeo_data.load(corrupt_images, lazy="chunked", quiet=True)
    np.asarray(ds.train.images[:32])  # chunk 0 is sound
    for read in (
        lambda: ds.train.images[40],
        lambda: ds.train.images[30:40],
        lambda: ds.train.images[np.array([1, 33, 50])],
        lambda: np.asarray(ds.train.images),
    ):
        with pytest.raises(DatasetError, match="cannot read /train/images: the file is corrupt"):
            read()
    assert snapshot(tmp_path) == before


def test_corrupt_image_chunk_mmap_is_not_a_cache_problem(tmp_path, corrupt_images, capsys):
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match="cannot read /train/images: the file is corrupt"):
        laeo_data.load(corrupt_images, lazy="mmap", quiet=True)
    # it used to say "cannot write the image cache" and fall back to chunked reads
    assert "cannot write the image cache" not in capsys.readouterr().err
    assert snapshot(tmp_path) == before  # no half-written cache left


def test_unwritable_cache_still_falls_back(tmp_path, monkeypatch, capsys):
    """A cache that cannot be written (not a data problem) still falls back to chunked reads."""
    path = _base(tmp_path, image=(8, 8, 3))

    def refuse(*_a, **_k):
        raise PermissionError(errno.EACCES, "Permission denied", "cache")

    monkeypatch.setattr(fmt.reader, "_mmap_cache", refuse)
    ds = laeo_data.load(path, lazy="mmap", quiet=True)
    assert isinstance(ds.train.images, fmt.LazyArray)
    assert "cannot write the image cache" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# permissions and locks: the file is fine, the advice must not be to rebuild it


def test_unreadable_file(tmp_path, monkeypatch):
    path = _base(tmp_path)
    before = snapshot(tmp_path)
    if os.geteuid() == 0:
        # root reads mode-000 files, so simulate what a normal user gets from the OS.
        real_access = os.access
        monkeypatch.setattr(
            fmt.os, "access", lambda p, m: False if Path(p) == path else real_access(p, m)
        )
    else:
        path.chmod(0)
    try:
        for mode in LOADERS:
            with pytest.raises(DatasetError, match="permission denied") as err:
                LOADERS[mode](path)
            assert "chmod" in str(err.value) and "rebuild" not in str(err.value)
    finally:
        path.chmod(0o644)
    assert snapshot(tmp_path) == before


def test_permission_error_from_hdf5(tmp_path, monkeypatch):
    """h5py's own PermissionError (e.g. an ACL the access() check misses) is wrapped too."""
    path = _base(tmp_path)
    real_file = fmt.h5py.File

    def denied(name, *args, **kwargs):
        if Path(name) == path:
            raise PermissionError(errno.EACCES, "Unable to synchronously open file", str(name))
        return real_file(name, *args, **kwargs)

    monkeypatch.setattr(fmt.h5py, "File", denied)
    with pytest.raises(DatasetError, match="permission denied"):
        laeo_data.load(path, quiet=True)


def test_file_locked_by_a_writer(tmp_path):
    path = _base(tmp_path)
    before = snapshot(tmp_path)
    # HDF5 takes an exclusive flock() while a writer has the file open: hold one like it.
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        for mode in LOADERS:
            with pytest.raises(DatasetError, match="locked: another process has it open") as err:
                LOADERS[mode](path)
            message = str(err.value)
            assert "wait for that writer" in message and "HDF5_USE_FILE_LOCKING" in message
            assert "Do not delete or rebuild it" in message
            assert "Fix: rebuild" not in message
    finally:
        os.close(fd)
    laeo_data.load(path, quiet=True)  # the file was fine all along
    assert snapshot(tmp_path) == before


def test_data_root_under_a_file(tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("x")
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path / "afile" / "datasets"))
    train, val, ex = make_data()
    for call in (
        lambda: laeo_data.load("toy", quiet=True),
        lambda: laeo_data.verify("toy"),
    ):
        with pytest.raises(DatasetError, match="afile is a file, not a directory") as err:
            call()
        assert "LAEO_DATA_DIR" in str(err.value)
    with pytest.raises(DatasetError, match="cannot write a dataset into"):
        laeo_data.write_dataset(
            tmp_path / "afile" / "toy-v1.h5", train=train, val=val, success_examples=ex
        )
    assert (tmp_path / "afile").read_text() == "x"


def test_damaged_mmap_cache_is_rebuilt(tmp_path):
    """The cache is only a copy: a truncated one is rebuilt from the (sound) dataset."""
    path = _base(tmp_path, image=(8, 8, 3))
    good = np.array(laeo_data.load(path, lazy="mmap", quiet=True).train.images)  # a copy
    (cache,) = tmp_path.glob("*.train-images.*.npy")
    head = cache.read_bytes()[:200]
    cache.unlink()  # a new file, not the mapped one cut in place (that is SIGBUS for a mapper)
    cache.write_bytes(head)
    dataset_bytes = path.read_bytes()
    again = laeo_data.load(path, lazy="mmap", quiet=True)
    np.testing.assert_array_equal(np.asarray(again.train.images), good)
    assert path.read_bytes() == dataset_bytes


def test_timeouts_disagree_only_verify_reads_them(tmp_path):
    path = _base(tmp_path)
    with h5py.File(path, "r+") as f:
        f["train/timeouts"][0] = not f["train/timeouts"][0]
    rehash(path)
    before = snapshot(tmp_path)
    laeo_data.load(path, quiet=True)  # load derives them from the lengths
    with pytest.raises(DatasetError, match="terminals or timeouts disagree"):
        laeo_data.verify(path)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("mode", ["chunked", "mmap"])
def test_corrupt_qpos_chunk_read_lazily(tmp_path, mode):
    """qpos/qvel of image datasets are LazyArrays in the lazy modes: a bad chunk is reported
    when it is read."""
    path = _base(tmp_path, image=(8, 8, 3))
    # big enough for a second chunk: rewrite qpos with small chunks
    with h5py.File(path) as f:
        qpos = f["train/qpos"][()]
    with h5py.File(path, "r+") as f:
        del f["train/qpos"]
        f.create_dataset("train/qpos", data=qpos, chunks=(8, 7), compression="gzip")
    rehash(path)
    flip_chunk(path, "train/qpos", chunk=1)
    before = snapshot(tmp_path)
    ds = laeo_data.load(path, lazy=mode, quiet=True)
    with pytest.raises(DatasetError, match="cannot read /train/qpos: the file is corrupt"):
        ds.train.qpos[8:16]
    with pytest.raises(DatasetError, match="cannot read /train/qpos"):
        laeo_data.load(path, lazy=False, quiet=True)
    # the dataset is untouched (mmap mode legitimately caches the sound images beside it)
    after = {k: v for k, v in snapshot(tmp_path).items() if not k.endswith(".npy")}
    assert after == before
