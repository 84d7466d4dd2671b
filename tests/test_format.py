"""The HDF5 dataset format v1: round trips, hashing, verify, atomicity, validation, names, lazy."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import laeo_data
from laeo_data import catalog, fileio, paths
from laeo_data import format as fmt
from laeo_data.dataset import (
    DatasetError,
    Split,
    SuccessExamples,
    concat_episodes,
    merge_splits,
)

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def make_episodes(
    n: int,
    *,
    seed: int = 0,
    obs_dim: int = 5,
    act_dim: int = 4,
    image: tuple | None = None,
    sim: bool = True,
    params: bool = True,
    t_range: tuple[int, int] = (3, 9),
) -> list[dict]:
    rng = np.random.default_rng(seed)
    episodes = []
    for e in range(n):
        t = int(rng.integers(*t_range))
        ep = {
            "observations": rng.normal(size=(t + 1, obs_dim)).astype(np.float32),
            "actions": rng.uniform(-1, 1, size=(t, act_dim)).astype(np.float32),
            "success": rng.random(t + 1) < 0.3,
        }
        if image is not None:
            ep["images"] = rng.integers(0, 256, size=(t + 1, *image), dtype=np.uint8)
        if sim:
            ep["qpos"] = rng.normal(size=(t + 1, 7))
            ep["qvel"] = rng.normal(size=(t + 1, 6))
        if params:
            ep["reset_seed"] = 1000 + e
            ep["policy_params"] = rng.random(2)
        episodes.append(ep)
    return episodes


def make_examples(split: Split, n: int = 12, seed: int = 0) -> SuccessExamples:
    rng = np.random.default_rng(seed)
    rows = rng.choice(split.num_observations, size=n, replace=False)
    episode = np.searchsorted(split.obs_starts, rows, side="right") - 1
    return SuccessExamples(
        observations=split.observations[rows],
        images=None if split.images is None else split.images[rows],
        source_episode=episode,
        source_step=rows - split.obs_starts[episode],
        source_split=np.array(["train"] * n),
    )


def make_data(image: tuple | None = None, n_train: int = 10, n_val: int = 3, seed: int = 0):
    train = concat_episodes(make_episodes(n_train, seed=seed, image=image))
    train.policy_param_names = ("noise", "eps")
    val = concat_episodes(make_episodes(n_val, seed=seed + 1, image=image))
    val.policy_param_names = ("noise", "eps")
    return train, val, make_examples(train)


META = {
    "env_id": "LAEO/FetchPush-v0",
    "env_kwargs": {"a": 1},
    "recipe": {"seed": 3},
    "success_examples_judged_by": "info['is_success'] of the env",
}


def write(
    path: Path, image: tuple | None = None, **kwargs
) -> tuple[Path, Split, Split, SuccessExamples]:
    train, val, ex = make_data(image)
    out = laeo_data.write_dataset(
        path,
        train=train,
        val=val,
        success_examples=ex,
        metadata=kwargs.pop("metadata", META),
        **kwargs,
    )
    return out, train, val, ex


def assert_split_equal(a: Split, b: Split) -> None:
    for key in (
        "observations",
        "actions",
        "success",
        "lengths",
        "images",
        "qpos",
        "qvel",
        "reset_seeds",
        "policy_params",
    ):
        x, y = getattr(a, key), getattr(b, key)
        assert (x is None) == (y is None), key
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=key)
            assert np.asarray(x).dtype == np.asarray(y).dtype, key
    assert tuple(a.policy_param_names) == tuple(b.policy_param_names)


# --------------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize("image", [None, (8, 6, 1), (8, 8, 3), (5, 7, 4)])
def test_round_trip_every_field(tmp_path, image):
    path, train, val, ex = write(tmp_path / "toy-v1.h5", image=image)
    ds = laeo_data.load(path, lazy=False, quiet=True)
    assert_split_equal(ds.train, train)
    assert_split_equal(ds.val, val)
    np.testing.assert_array_equal(ds.success_examples.observations, ex.observations)
    np.testing.assert_array_equal(ds.success_examples.source_episode, ex.source_episode)
    np.testing.assert_array_equal(ds.success_examples.source_step, ex.source_step)
    assert list(ds.success_examples.source_split) == ["train"] * len(ex)
    if image is None:
        assert ds.success_examples.images is None and not ds.is_image
    else:
        np.testing.assert_array_equal(ds.success_examples.images, ex.images)
        assert ds.train.images.shape[1:] == image
    m = ds.metadata
    assert m["format"] == "laeo-dataset" and m["format_version"] == 1
    assert m["dataset_name"] == "toy" and m["dataset_version"] == 1
    assert ds.env_id == "LAEO/FetchPush-v0" and ds.env_kwargs == {"a": 1}
    assert m["recipe"] == {"seed": 3}
    assert m["counts"]["train_episodes"] == 10 and m["counts"]["val_episodes"] == 3
    assert m["counts"]["success_examples"] == len(ex)
    expected_rate = np.concatenate([train.episode_success(), val.episode_success()]).mean()
    assert m["success_rate"] == pytest.approx(expected_rate)
    assert m["success_examples_judged_by"] == META["success_examples_judged_by"]
    assert "numpy" in m["package_versions"] and "created" in m
    assert len(m["content_sha256"]) == 64
    assert ds.path == str(path.absolute())
    assert "toy" in ds.summary()


def test_d4rl_names_and_layout(tmp_path):
    path, train, _val, _ex = write(tmp_path / "toy-v1.h5")
    with h5py.File(path, "r") as f:
        g = f["train"]
        np.testing.assert_array_equal(g["episode_starts"][()], train.obs_starts)
        np.testing.assert_array_equal(g["episode_lengths"][()], train.lengths)
        assert not g["terminals"][()].any()
        timeouts = g["timeouts"][()]
        assert timeouts.sum() == train.num_episodes
        assert timeouts[train.act_starts + train.lengths - 1].all()
        assert json.loads(g["policy_params"].attrs["names"]) == ["noise", "eps"]
        meta = json.loads(f.attrs["laeo_metadata"])  # strict JSON, one string attribute
        assert meta["format"] == "laeo-dataset"
        assert f["success_examples"].attrs["judged_by"].startswith("info[")


def test_image_chunks_are_whole_frames(tmp_path):
    path, *_ = write(tmp_path / "img-v1.h5", image=(8, 8, 3))
    with h5py.File(path, "r") as f:
        ds = f["train/images"]
        assert ds.chunks == (32, 8, 8, 3)
        assert ds.compression == "gzip"


def test_val_none_and_episode_dicts(tmp_path):
    episodes = make_episodes(4, sim=False, params=False)
    train = concat_episodes(episodes)
    path = laeo_data.write_dataset(
        tmp_path / "mine.h5",
        train=episodes,
        success_examples=SuccessExamples(train.observations[:3]),
        metadata={"env_id": None},
    )
    ds = laeo_data.load(path, quiet=True)
    assert_split_equal(ds.train, train)
    assert ds.val.num_episodes == 0 and ds.val.observations.shape == (0, 5)
    assert ds.env_id is None and ds.metadata["dataset_name"] == "mine"
    # no provenance given: recorded as unknown, never claimed to be a scripted expert's
    assert list(ds.success_examples.source_split) == ["unknown"] * 3
    assert (ds.success_examples.source_episode == -1).all()


def test_shards_are_appended_like_one_split(tmp_path):
    train, val, ex = make_data((4, 4, 3), n_train=9)
    shards = [train.select_episodes(np.arange(0, 4)), train.select_episodes(np.arange(4, 9))]
    meta = {**META, "dataset_name": "same", "dataset_version": 1}
    a = laeo_data.write_dataset(
        tmp_path / "a.h5", train=train, val=val, success_examples=ex, metadata=meta
    )
    b = laeo_data.write_dataset(
        tmp_path / "b.h5", train=shards, val=val, success_examples=ex, metadata=meta
    )
    assert fmt.content_hash(a) == fmt.content_hash(b)
    assert_split_equal(merge_splits(shards), train)
    with fmt.DatasetWriter(tmp_path / "c.h5", metadata=meta) as w:
        for shard in shards:
            w.append("train", shard)
        w.append("val", val)
        w.set_success_examples(ex)
    assert fmt.content_hash(tmp_path / "c.h5") == fmt.content_hash(a)


def test_merge_files(tmp_path):
    train, val, ex = make_data(n_train=8)
    one = laeo_data.write_dataset(
        tmp_path / "one.h5",
        train=train.select_episodes(range(5)),
        val=val,
        success_examples=ex,
        metadata=META,
    )
    two = laeo_data.write_dataset(
        tmp_path / "two.h5",
        train=train.select_episodes(range(5, 8)),
        success_examples=ex,
        metadata=META,
    )
    out = fmt.merge([one, two], tmp_path / "all-v2.h5")
    ds = laeo_data.load(out, quiet=True)
    assert_split_equal(ds.train, train)
    assert_split_equal(ds.val, val)
    laeo_data.verify(out)


# --------------------------------------------------------------------------------------------
# hashing and verify


def test_content_hash_stable_across_writes_and_compression(tmp_path):
    a, *_ = write(tmp_path / "a-v1.h5", image=(8, 8, 3))
    b, *_ = write(tmp_path / "b-v1.h5", image=(8, 8, 3), compression="lzf")
    c, *_ = write(tmp_path / "c-v1.h5", image=(8, 8, 3), compression=None)
    meta_a, meta_b = fmt.read_metadata(a), fmt.read_metadata(b)
    # dataset_name comes from the file name; with the same name the hashes must agree.
    assert meta_a["dataset_name"] != meta_b["dataset_name"]
    meta = {**META, "dataset_name": "same", "dataset_version": 1}
    hashes = set()
    for i, comp in enumerate(["gzip", "lzf", None, "gzip"]):
        p, *_ = write(tmp_path / f"h{i}.h5", image=(8, 8, 3), compression=comp, metadata=meta)
        hashes.add(fmt.content_hash(p))
        assert laeo_data.verify(p)["ok"]
    assert len(hashes) == 1
    other, *_ = write(
        tmp_path / "other.h5", image=(8, 8, 3), metadata={**meta, "recipe": {"seed": 4}}
    )
    assert fmt.content_hash(other) not in hashes
    assert c.exists()


def test_verify_detects_changed_array(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    laeo_data.verify(path)
    with h5py.File(path, "r+") as f:
        f["train/actions"][0, 0] += 0.5
    with pytest.raises(DatasetError, match="checksum mismatch") as err:
        laeo_data.verify(path)
    assert str(path) in str(err.value)
    with pytest.raises(DatasetError, match="checksum"):
        laeo_data.load(path, verify=True, quiet=True)


@pytest.mark.parametrize("compression", [None, "gzip"])
def test_verify_detects_flipped_byte(tmp_path, compression):
    path, *_ = write(tmp_path / "toy-v1.h5", compression=compression, image=(8, 8, 3))
    with h5py.File(path, "r") as f:
        info = f["train/images"].id.get_chunk_info(0)
    raw = bytearray(path.read_bytes())
    raw[info.byte_offset + info.size // 2] ^= 0x01
    path.write_bytes(bytes(raw))
    # Raw data: the hash catches it. Compressed data: usually the inflate fails first.
    with pytest.raises(DatasetError, match=r"checksum mismatch|cannot read") as err:
        laeo_data.verify(path)
    assert str(path) in str(err.value)


def test_verify_detects_changed_metadata(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["laeo_metadata"])
        meta["env_id"] = "LAEO/FetchReach-v0"
        f.attrs["laeo_metadata"] = json.dumps(meta)
    with pytest.raises(DatasetError, match="checksum mismatch"):
        laeo_data.verify(path)


# --------------------------------------------------------------------------------------------
# atomic, concurrent writes


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    train, val, ex = make_data((8, 8, 3))
    target = tmp_path / "toy-v1.h5"
    original = fmt.DatasetWriter.set_success_examples

    def boom(self, *a, **k):
        raise KeyboardInterrupt("simulated interrupt mid-write")

    monkeypatch.setattr(fmt.DatasetWriter, "set_success_examples", boom)
    with pytest.raises(KeyboardInterrupt):
        laeo_data.write_dataset(target, train=train, val=val, success_examples=ex, metadata=META)
    assert not target.exists()
    assert [p for p in tmp_path.iterdir() if not p.name.endswith(".lock")] == []
    monkeypatch.setattr(fmt.DatasetWriter, "set_success_examples", original)
    # an existing good file survives a failed overwrite untouched
    laeo_data.write_dataset(target, train=train, val=val, success_examples=ex, metadata=META)
    before = fmt.content_hash(target)
    with pytest.raises(DatasetError):
        laeo_data.write_dataset(
            target,
            train=train,
            val=val,
            metadata=META,
            success_examples=SuccessExamples(np.full((2, 5), np.nan)),
        )
    assert fmt.content_hash(target) == before


def test_killed_writer_temp_is_never_loaded(tmp_path, monkeypatch):
    """A writer killed before commit leaves a hidden temp file without metadata: rejected."""
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    train, _val, _ex = make_data()
    w = fmt.DatasetWriter(tmp_path / "toy-v1.h5", metadata=META)
    w.append("train", train)
    w._file.flush()
    tmp = w.tmp_path
    assert tmp.exists() and paths.local_datasets() == {}
    with pytest.raises(DatasetError, match=r"never\s+finished|not a laeo dataset"):
        fmt.load_dataset_file(tmp)
    w.abort()
    assert not tmp.exists()


@pytest.mark.slow
def test_concurrent_writers_do_not_corrupt(tmp_path):
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_format import write
        from pathlib import Path
        for _ in range(3):
            write(Path({str(tmp_path)!r}) / "same-v1.h5", image=(16, 16, 3))
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script]) for _ in range(3)]
    assert all(p.wait(timeout=120) == 0 for p in procs)
    laeo_data.verify(tmp_path / "same-v1.h5")
    assert not list(tmp_path.glob("*.tmp"))


# --------------------------------------------------------------------------------------------
# bad files -> one clear DatasetError naming the file


def _expect(path: Path, pattern: str) -> DatasetError:
    with pytest.raises(DatasetError, match=pattern) as err:
        laeo_data.load(path, quiet=True)
    assert str(path) in str(err.value)
    assert isinstance(err.value, ValueError)
    return err.value


def test_truncated_file(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    err = _expect(path, "truncated or corrupt")
    assert "rebuild" in str(err)


def test_not_hdf5(tmp_path):
    path = tmp_path / "junk-v1.h5"
    path.write_text("hello, I am not HDF5")
    _expect(path, "not an HDF5 file")


def test_missing_file(tmp_path):
    _expect(tmp_path / "nothing.h5", "no such file")


def test_wrong_format_version(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["laeo_metadata"])
        meta["format_version"] = 2
        f.attrs["laeo_metadata"] = json.dumps(meta)
    err = _expect(path, "format_version 2")
    assert "upgrade" in str(err)
    with h5py.File(path, "r+") as f:
        meta["format"] = "something-else"
        f.attrs["laeo_metadata"] = json.dumps(meta)
    _expect(path, "format is 'something-else'")


def test_missing_group_and_field(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    other = tmp_path / "toy2-v1.h5"
    shutil.copy(path, other)
    with h5py.File(path, "r+") as f:
        del f["val"]
    _expect(path, "missing group /val")
    with h5py.File(other, "r+") as f:
        del f["train/actions"]
    _expect(other, "missing field /train/actions")


def test_shape_mismatch(tmp_path):
    path, train, *_ = write(tmp_path / "toy-v1.h5")
    with h5py.File(path, "r+") as f:
        lengths = f["train/episode_lengths"][()]
        lengths[0] += 1
        f["train/episode_lengths"][...] = lengths
    _expect(path, "shape mismatch.*episode_lengths")
    # in-memory: T+1 observations per episode are enforced when writing
    bad = Split(
        observations=train.observations[:-1],
        actions=train.actions,
        success=train.success[:-1],
        lengths=train.lengths,
    )
    with pytest.raises(DatasetError, match="T\\+1 observations"):
        laeo_data.write_dataset(tmp_path / "x.h5", train=bad, success_examples=make_examples(train))


def test_image_dims_mismatch(tmp_path):
    train, val, ex = make_data((8, 8, 3))
    ex.images = ex.images[:, :4]
    with pytest.raises(DatasetError, match="image dims"):
        laeo_data.write_dataset(tmp_path / "x.h5", train=train, val=val, success_examples=ex)
    assert not (tmp_path / "x.h5").exists()


def test_nan_rejected_on_write_and_load(tmp_path):
    train, val, ex = make_data()
    train.observations[3, 1] = np.nan
    with pytest.raises(DatasetError, match="NaN"):
        laeo_data.write_dataset(tmp_path / "x.h5", train=train, val=val, success_examples=ex)
    path, *_ = write(tmp_path / "toy-v1.h5")
    with h5py.File(path, "r+") as f:
        f["val/actions"][1, 0] = np.inf
    _expect(path, "/val/actions holds 1 NaN/inf")


def test_too_few_success_examples(tmp_path):
    path, _train, _val, ex = write(tmp_path / "toy-v1.h5")
    ds = laeo_data.load(path, quiet=True)
    assert len(ds.select_success_examples(5)) == 5
    with pytest.raises(
        DatasetError, match=f"asked for 200 success examples, the pool holds {len(ex)}"
    ) as err:
        ds.select_success_examples(200)
    assert str(path.absolute()) in str(err.value)
    _ = err
    with pytest.raises(DatasetError, match="200 success examples requested"):
        laeo_data.load(path, min_success_examples=200, quiet=True)


def test_success_example_prefixes_are_nested(tmp_path):
    path, *_ = write(tmp_path / "toy-v1.h5")
    ds = laeo_data.load(path, quiet=True)
    a, b = ds.select_success_examples(3), ds.select_success_examples(7)
    np.testing.assert_array_equal(a.observations, b.observations[:3])
    assert list(a.source_split) == list(b.source_split[:3])


# --------------------------------------------------------------------------------------------
# names


def test_name_resolution(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    for version in (1, 3, 2):
        write(paths.dataset_path("toy", version))
    write(paths.dataset_path("other_set", 1))
    assert laeo_data.load("toy", quiet=True).metadata["dataset_version"] == 3
    assert laeo_data.load("toy-v2", quiet=True).metadata["dataset_version"] == 2
    ds = laeo_data.load("toy-v1")
    assert ds.metadata["dataset_version"] == 1
    assert str(tmp_path / "toy-v1.h5") in capsys.readouterr().err  # says where the file is
    with pytest.raises(DatasetError, match="local versions: \\[1, 2, 3\\]"):
        laeo_data.load("toy-v9", quiet=True)
    with pytest.raises(DatasetError, match="unknown dataset 'nope'") as err:
        laeo_data.load("nope", quiet=True)
    assert "other_set" in str(err.value) and "toy" in str(err.value)
    assert laeo_data.verify("toy")["ok"]


def test_recipe_names_build_hook(tmp_path, monkeypatch):
    """Names with a recipe but no file: build=False says how to build; build=True builds."""
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    import types

    built = []

    def build(name, progress=True):
        built.append(name)
        return write(paths.dataset_path(name, 1))[0]

    fake = types.SimpleNamespace(
        known_names=lambda: ["fetch_fake"],
        versions=lambda n: [1] if n == "fetch_fake" else [],
        get_recipe=lambda n: types.SimpleNamespace(version=1),
    )
    monkeypatch.setattr(catalog, "recipes", fake)
    monkeypatch.setattr(catalog, "builder", types.SimpleNamespace(build=build))
    with pytest.raises(DatasetError, match="laeo-data build fetch_fake"):
        laeo_data.load("fetch_fake", build=False, quiet=True)
    with pytest.raises(DatasetError, match="fetch_fake"):
        laeo_data.load("unknown_thing", quiet=True)
    ds = laeo_data.load("fetch_fake", quiet=True)
    assert built == ["fetch_fake-v1"] and ds.train.num_episodes == 10


def test_a_name_means_its_latest_recipe_version(tmp_path, monkeypatch, capsys):
    """load(name) builds the latest recipe version, says which older ones are on disk;
    load(name, version=N) and ``name-vN`` pin one; a version with neither recipe nor file fails."""
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    import types

    built = []

    def build(name, progress=True):
        built.append(name)
        return write(paths.dataset_path(*paths.parse_name(name)))[0]

    fake = types.SimpleNamespace(
        known_names=lambda: ["versioned"],
        versions=lambda n: [1, 2] if n == "versioned" else [],
    )
    monkeypatch.setattr(catalog, "recipes", fake)
    monkeypatch.setattr(catalog, "builder", types.SimpleNamespace(build=build))
    write(paths.dataset_path("versioned", 1))
    capsys.readouterr()
    ds = laeo_data.load("versioned")
    assert built == ["versioned-v2"] and ds.metadata["dataset_version"] == 2
    err = capsys.readouterr().err
    assert "'versioned' v2 is the latest; v1 also on disk" in err
    assert "load('versioned', version=1)" in err
    assert laeo_data.load("versioned", version=1, quiet=True).metadata["dataset_version"] == 1
    assert laeo_data.load("versioned-v1", quiet=True).metadata["dataset_version"] == 1
    laeo_data.load("versioned", quiet=True)
    assert capsys.readouterr().err == ""  # quiet: no notice, no location
    assert built == ["versioned-v2"]  # built once
    with pytest.raises(DatasetError, match="pins version 1 but version=2"):
        laeo_data.load("versioned-v1", version=2, quiet=True)
    with pytest.raises(DatasetError, match=r"version 7 is not in .* and has no recipe"):
        laeo_data.load("versioned", version=7, quiet=True)
    assert catalog.resolve_path("versioned", version=2) == paths.dataset_path("versioned", 2)


def test_parse_name():
    assert paths.parse_name("fetch_push_hard") == ("fetch_push_hard", None)
    assert paths.parse_name("fetch_push_hard-v12") == ("fetch_push_hard", 12)
    assert paths.parse_name("a-b-v2") == ("a-b", 2)
    assert paths.looks_like_path("x/y.h5") and paths.looks_like_path("y.h5")
    assert not paths.looks_like_path("fetch_push")


def test_default_data_dir(monkeypatch):
    monkeypatch.delenv("LAEO_DATA_DIR", raising=False)
    assert paths.data_dir() == Path("~/.laeo/datasets").expanduser()


# --------------------------------------------------------------------------------------------
# lazy mode


@pytest.mark.parametrize("mode", ["chunked", "mmap"])
def test_lazy_matches_eager(tmp_path, mode):
    path, *_ = write(tmp_path / "img-v1.h5", image=(6, 5, 3))
    eager = laeo_data.load(path, lazy=False, quiet=True)
    lazy = laeo_data.load(path, lazy=mode, quiet=True)
    assert lazy.metadata["lazy_mode"] == mode
    assert not isinstance(lazy.train.images, np.ndarray) or mode == "mmap"
    img = lazy.train.images
    assert img.shape == eager.train.images.shape and img.dtype == np.uint8
    assert len(img) == len(eager.train.images)
    rng = np.random.default_rng(0)
    n = len(img)
    for _ in range(20):
        idx = rng.integers(0, n, size=int(rng.integers(1, 40)))  # unsorted, with repeats
        np.testing.assert_array_equal(img[idx], eager.train.images[idx])
    idx2 = rng.integers(0, n, size=(4, 3))
    np.testing.assert_array_equal(img[idx2], eager.train.images[idx2])
    np.testing.assert_array_equal(img[5], eager.train.images[5])
    np.testing.assert_array_equal(img[-1], eager.train.images[-1])
    np.testing.assert_array_equal(img[3:40], eager.train.images[3:40])
    np.testing.assert_array_equal(img[1:50:7], eager.train.images[1:50:7])
    np.testing.assert_array_equal(img[idx, 2:4, :, 0], eager.train.images[idx, 2:4, :, 0])
    mask = rng.random(n) < 0.2
    np.testing.assert_array_equal(img[mask], eager.train.images[mask])
    np.testing.assert_array_equal(
        img[np.array([], dtype=np.int64)], eager.train.images[np.array([], dtype=np.int64)]
    )
    np.testing.assert_array_equal(np.asarray(lazy.val.images), eager.val.images)
    np.testing.assert_array_equal(np.asarray(lazy.train.qpos), eager.train.qpos)
    with pytest.raises(IndexError):
        img[np.array([n])]
    # lazy arrays survive pickling (multiprocessing workers)
    copy = pickle.loads(pickle.dumps(img))
    np.testing.assert_array_equal(copy[idx], eager.train.images[idx])


def test_lazy_auto_picks_by_ram(tmp_path, monkeypatch):
    path, *_ = write(tmp_path / "img-v1.h5", image=(6, 5, 3))
    assert laeo_data.load(path, quiet=True).metadata["lazy_mode"] == "eager"
    monkeypatch.setattr(fileio, "available_ram", lambda: 100)
    ds = laeo_data.load(path, quiet=True, cache_dir=tmp_path / "cache")
    assert ds.metadata["lazy_mode"] in ("mmap", "chunked")
    state_path, *_ = write(tmp_path / "state-v1.h5")
    assert laeo_data.load(state_path, quiet=True).metadata["lazy_mode"] == "eager"


def test_mmap_cache_is_keyed_by_content(tmp_path):
    path, *_ = write(tmp_path / "img-v1.h5", image=(6, 5, 3))
    laeo_data.load(path, lazy="mmap", quiet=True)
    caches = sorted(p.name for p in tmp_path.glob("*.npy"))
    assert len(caches) == 2 and all(fmt.content_hash(path)[:16] in c for c in caches)
    assert paths.local_datasets(tmp_path).keys() == {"img"}  # caches are not datasets


def test_select_episodes_and_episode():
    train = concat_episodes(make_episodes(6, image=(4, 4, 1)))
    sub = train.select_episodes([4, 1])
    ep = train.episode(4)
    np.testing.assert_array_equal(sub.episode(0)["observations"], ep["observations"])
    np.testing.assert_array_equal(sub.episode(1)["images"], train.episode(1)["images"])
    assert sub.reset_seeds.tolist() == [1004, 1001]
    assert train.episode_index()[train.obs_starts[3]] == 3


def test_metadata_must_be_strict_json(tmp_path):
    train, _val, ex = make_data()
    with pytest.raises(ValueError, match="strict JSON"):
        laeo_data.write_dataset(
            tmp_path / "x.h5",
            train=train,
            success_examples=ex,
            metadata={"success_rate": float("nan")},
        )
    assert os.listdir(tmp_path) == []


def test_the_old_hub_module_warns_and_forwards_to_the_catalog():
    import importlib
    import sys
    import warnings

    sys.modules.pop("laeo_data.hub", None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = importlib.import_module("laeo_data.hub")
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    assert old.load is catalog.load and old.verify is catalog.verify
    assert old.resolve_path is catalog.resolve_path
