"""Every ``_small`` dataset (every recipe version) rebuilds to its stored content sha256, so a
refactor cannot move data silently; the record script only ever adds missing keys."""

from __future__ import annotations

import json

import pytest
from algo_helpers import point_dataset
from record_small_hashes import STORED, load_stored, made_with, record_missing, small_keys

import laeo_data
from laeo_data import fingerprint
from laeo_data.format import content_hash

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


HASHES = load_stored()
KEYS = small_keys()


def _environment_note(dataset_path) -> str:
    """Which dependency versions differ from the ones the stored values were made with."""
    recorded = HASHES.get("$made_with", {})
    now = made_with(dataset_path)
    moved = [
        f"{dist} {now.get(dist, 'missing')} (stored with {want})"
        for dist, want in recorded.items()
        if dist in now and now[dist] != want
    ]
    pins = fingerprint.version_differences()
    return "; ".join(
        [
            "versions differ from the stored values': " + ", ".join(moved)
            if moved
            else "same versions as the stored values",
            f"pins: {pins}" if pins else "versions match the pins",
        ]
    )


@pytest.mark.slow
@pytest.mark.parametrize("key", KEYS)
def test_small_dataset_rebuilds_to_its_stored_hash(key, build_small):
    path = build_small(key)
    if key not in HASHES:
        pytest.fail(
            f"no stored content sha256 for {key}: record it with "
            f"`python -m tests.record_small_hashes` (adds missing keys to {STORED.name} only)"
        )
    actual = laeo_data.verify(path)["content_sha256"]  # re-hashes the whole file
    assert actual == HASHES[key], (
        f"{key}: content sha256 {actual} differs from the stored {HASHES[key]}; the data moved "
        f"({_environment_note(path)}). A change that moves data needs a new recipe version."
    )


def test_every_stored_key_is_a_known_recipe_version():
    stale = sorted(k for k in HASHES if not k.startswith("$") and k not in KEYS)
    assert not stale, f"stored hashes for name-versions with no recipe: {stale}"
    assert all(len(v) == 64 for k, v in HASHES.items() if not k.startswith("$"))
    assert "$comment" in HASHES and HASHES["$made_with"]["mujoco"]


def test_record_adds_only_missing_keys(tmp_path):
    key = "fetch_push_hard_small-v1"
    kept = "fetch_reach_medium_small-v1"
    stored = json.loads(STORED.read_text())
    stored.pop(key)
    stored[kept] = "0" * 64  # a value already there is never replaced, even a wrong one
    target = tmp_path / "hashes.json"
    target.write_text(json.dumps(stored))
    built = []

    def build(name):  # stands in for laeo_data.build.build: any dataset file will do
        built.append(name)
        ds = point_dataset(seed=0, episodes=4, horizon=5, n_examples=3)
        return laeo_data.write_dataset(
            tmp_path / f"{name}.h5",
            train=ds.train,
            val=ds.val,
            success_examples=ds.success_examples,
        )

    assert record_missing(build, target) == [key]
    assert built == [key]
    again = json.loads(target.read_text())
    assert again[key] == content_hash(tmp_path / f"{key}.h5")
    assert again[kept] == "0" * 64
    assert {k: v for k, v in again.items() if k not in (key, kept)} == {
        k: v for k, v in HASHES.items() if k not in (key, kept)
    }
    assert record_missing(build, target) == [] and built == [key]  # nothing left to add
