"""Builds reuse what the data root holds (laeo_data.reuse): a donor file's episodes read back
in stream order equal the collected ones, its frames equal the rendered ones, and a build from
donors is the same file, byte for byte, as one from scratch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from record_small_hashes import load_stored

import laeo_data
from laeo_data import collect, reuse
from laeo_data.assemble import split_train_val
from laeo_data.build import build
from laeo_data.dataset import SuccessExamples
from laeo_data.format import load_dataset_file
from laeo_data.recipes import get_recipe, parse_recipe

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def _flat(rng: np.random.Generator, lengths: list[int], images: bool) -> dict[str, np.ndarray]:
    obs_rows = sum(n + 1 for n in lengths)
    flat = {
        "observations": rng.normal(size=(obs_rows, 3)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(sum(lengths), 2)).astype(np.float32),
        "success": rng.random(obs_rows) < 0.3,
        "qpos": rng.normal(size=(obs_rows, 4)),
        "qvel": rng.normal(size=(obs_rows, 4)),
        "lengths": np.asarray(lengths, np.int64),
        "reset_seeds": rng.integers(0, 2**31, size=len(lengths)),
        "policy_params": rng.normal(size=(len(lengths), 2)),
    }
    if images:
        flat["images"] = rng.integers(0, 255, size=(obs_rows, 4, 4, 3), dtype=np.uint8)
    return flat


def _write(path: Path, flat: dict[str, np.ndarray], val_every: int) -> None:
    train, val = split_train_val(flat, val_every, images=flat.get("images"), param_names=("a", "b"))
    examples = SuccessExamples(
        observations=train.observations[:2],
        images=None if train.images is None else train.images[:2],
        source_episode=np.zeros(2, np.int64),
        source_step=np.arange(2, dtype=np.int64),
    )
    laeo_data.write_dataset(path, train=train, val=val, success_examples=examples)


def _recipe(val_every: int):
    raw = {"name": "toy", "version": 2, "kind": "collect", "env_id": "LAEO/FetchReach-v0"}
    return parse_recipe({**raw, "episodes": 9, "val_every": val_every})


@pytest.mark.parametrize("val_every", [2, 3, 4])
def test_a_donor_gives_back_the_stream_it_was_split_from(tmp_path, val_every):
    rng = np.random.default_rng(0)
    lengths = [int(n) for n in rng.integers(1, 6, size=9)]
    flat = _flat(rng, lengths, images=True)
    path = tmp_path / "toy-v2.h5"
    _write(path, flat, val_every)
    donor = reuse.Donor(path, _recipe(val_every), episodes=9)
    for k in (9, 5, 1):
        got = donor.stream(k)
        rows = sum(n + 1 for n in lengths[:k])
        assert list(got) == [
            "observations",
            "actions",
            "success",
            "qpos",
            "qvel",
            "lengths",
            "reset_seeds",
            "policy_params",
        ]
        for key, value in got.items():
            want = flat[key]
            if key == "actions":
                want = want[: sum(lengths[:k])]
            elif key in ("lengths", "reset_seeds", "policy_params"):
                want = want[:k]
            else:
                want = want[:rows]
            assert value.dtype == want.dtype, key
            np.testing.assert_array_equal(value, want, err_msg=key)
    starts = np.concatenate([[0], np.cumsum(np.asarray(lengths) + 1)])
    picked = np.array([0, 2, 3, 7])
    want = np.concatenate([flat["images"][starts[e] : starts[e + 1]] for e in picked])
    np.testing.assert_array_equal(donor.frames(picked), want)


def test_a_donor_split_another_way_is_refused(tmp_path):
    rng = np.random.default_rng(1)
    flat = _flat(rng, [2] * 9, images=False)
    path = tmp_path / "toy-v2.h5"
    _write(path, flat, 3)
    with pytest.raises(ValueError, match="val_every=4"):
        reuse.Donor(path, _recipe(4), episodes=9).stream(9)


def test_stream_key_ignores_size_and_name_not_the_stream():
    medium = get_recipe("fetch_push_medium_small", 2)
    image = get_recipe("fetch_push_image_0.1x_small", 2)
    assert reuse.stream_key(medium) == reuse.stream_key(image)  # a render holds its source's
    assert reuse.stream_key(medium) != reuse.stream_key(get_recipe("fetch_push_hard_small", 2))
    assert reuse.stream_key(medium) != reuse.stream_key(get_recipe("fetch_push_medium_small", 1))


def _spans(monkeypatch) -> list[tuple[str, tuple[int, int]]]:
    seen: list[tuple[str, tuple[int, int]]] = []
    run = collect.run_shards

    def spy(jobs, *args, **kwargs):
        seen.extend((job.kind, job.span) for job in jobs)
        return run(jobs, *args, **kwargs)

    monkeypatch.setattr(collect, "run_shards", spy)
    return seen


@pytest.mark.slow
def test_builds_from_donors_equal_their_stored_hashes(tmp_path, monkeypatch):
    stored = load_stored()
    root = tmp_path / "root"
    build("fetch_push_image_0.1x_small", root=root, progress=False, workers=1)
    seen = _spans(monkeypatch)
    # 200 episodes: the donor's first 100 (states and frames) read back, 100 collected and
    # rendered; then the state set, wholly from the 200-episode image set.
    for name in ("fetch_push_image_medium_small", "fetch_push_medium_small"):
        path = build(name, root=root, progress=False, workers=1)
        key = path.name.removesuffix(".h5")
        assert laeo_data.verify(path)["content_sha256"] == stored[key], key
    collected = [span for kind, span in seen if kind == "collect"]
    assert collected and min(lo for lo, _ in collected) == 100
    assert max(hi for _, hi in collected) == 200
    rendered = [span for kind, span in seen if kind == "render"]
    medium = get_recipe("fetch_push_image_medium_small")
    built = load_dataset_file(root / medium.file_name, lazy="chunked")
    frames = len(built.train.observations) + len(built.val.observations)
    assert 0 < sum(hi - lo for lo, hi in rendered) < frames  # some frames were read back
    assert len(seen) == len(collected) + len(rendered)  # the state set collected nothing


@pytest.mark.slow
def test_a_corrupt_or_stale_donor_is_skipped(tmp_path, monkeypatch):
    root = tmp_path / "root"
    state = get_recipe("fetch_reach_medium_small", 2)  # the stream the v2 image set renders
    path = build(state, root=root, progress=False, workers=1)
    image = get_recipe("fetch_reach_image_medium_small", 2)
    assert reuse.find_donor(image, root) is not None
    monkeypatch.setenv(reuse.REUSE_ENV, "0")
    assert reuse.find_donor(image, root) is None
    monkeypatch.delenv(reuse.REUSE_ENV)
    stale = json.loads(json.dumps(state.raw))
    stale["seed"] = stale.get("seed", 0) + 1  # as if the recipe changed after the build
    assert reuse.find_donor(parse_recipe(stale), root) is None
    # One build checks each donor's checksum once: a second lookup (a render build's frames
    # donor, often the state donor's file) reads the set the first one filled.
    from laeo_data import format as fmt

    calls = []
    with monkeypatch.context() as patch:
        patch.setattr(fmt, "verify_file", calls.append)
        verified: set = set()
        assert reuse.find_donor(image, root, verified=verified) is not None
        assert reuse.find_donor(image, root, verified=verified) is not None
    assert calls == [path] and verified == {path}
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    path.write_bytes(bytes(data))
    assert reuse.find_donor(image, root) is None
