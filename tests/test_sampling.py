"""laeo_algo.sampling: the host-frame entries' lifetime and the deprecated names in agents.base."""

from __future__ import annotations

import dataclasses
import gc
import warnings
import weakref

import jax
import numpy as np
import pytest
from algo_helpers import point_dataset

import laeo_algo.sampling
from laeo_algo.sampling import HOST_FRAMES, HostFrames, device_data, sample_batch, take_obs

pytestmark = pytest.mark.fast  # lane: fast


def _mapped(tmp_path, seed: int = 2):
    """A point split whose frames are an ``np.memmap`` (as ``load(lazy="mmap")`` gives) and the
    same split in memory, with their success examples."""
    made = point_dataset(seed=seed, episodes=12, horizon=6, images=True, n_examples=4)
    frames = np.asarray(made.train.images)
    mm = np.memmap(tmp_path / f"frames{seed}.u8", np.uint8, "w+", shape=frames.shape)
    mm[:] = frames
    mm.flush()
    mm = np.memmap(tmp_path / f"frames{seed}.u8", np.uint8, "r", shape=frames.shape)
    return dataclasses.replace(made.train, images=mm), made.train, made.success_examples


def test_the_entry_lives_while_any_copy_of_the_data_does(tmp_path) -> None:
    mapped, eager, examples = _mapped(tmp_path)
    frames_ref = weakref.ref(mapped.images)
    host = device_data(mapped, examples, use_images=True)
    token = host.host_frames
    assert token is not None and token in HOST_FRAMES
    assert HOST_FRAMES.get(token) is mapped.images
    # A gather works while the data are alive (the sampler's bit-for-bit equality with
    # in-memory frames: tests/test_algo_train.py).
    rows = jax.numpy.asarray([0, 5, len(eager.images) - 1, 5], jax.numpy.int32)
    want = np.asarray(eager.images)[np.asarray(rows)]
    gather = jax.jit(take_obs)
    np.testing.assert_array_equal(np.asarray(gather(host, rows)), want)

    # A copy (tree_map, replace, ...) keeps the entry alive after the original is dropped.
    copy = jax.tree_util.tree_map(lambda x: x, host)
    del host
    gc.collect()
    assert token in HOST_FRAMES
    np.testing.assert_array_equal(np.asarray(gather(copy, rows)), want)

    # The last one dropped releases the entry; the store (and the jit cache, which holds only
    # the token) no longer keeps the memory map alive.
    del copy
    gc.collect()
    assert token not in HOST_FRAMES
    del mapped
    gc.collect()
    assert frames_ref() is None


def test_close_releases_the_entry_at_once(tmp_path) -> None:
    mapped, _, examples = _mapped(tmp_path, seed=3)
    data = device_data(mapped, examples, use_images=True)
    token = data.host_frames
    copy = data.replace(examples=data.examples)
    rows = jax.numpy.arange(3)
    np.testing.assert_array_equal(np.asarray(take_obs(data, rows)), mapped.images[:3])
    data.close()
    assert token not in HOST_FRAMES
    data.close()  # idempotent
    with pytest.raises(KeyError, match="released"):
        take_obs(copy, rows)
    # Data without host frames: close is a no-op and sampling is unaffected.
    ds = point_dataset(seed=0, episodes=4, horizon=5)
    state = device_data(ds.train, ds.success_examples, use_images=False)
    assert state.host_frames is None
    state.close()


def test_each_data_gets_its_own_entry_and_tokens_are_never_reused(tmp_path) -> None:
    mapped, _, examples = _mapped(tmp_path, seed=4)
    a = device_data(mapped, examples, use_images=True)
    b = device_data(mapped, examples, use_images=True)
    assert a.host_frames != b.host_frames
    a.close()
    assert b.host_frames in HOST_FRAMES  # closing one leaves the other alone
    token = b.host_frames
    del b
    gc.collect()
    c = device_data(mapped, examples, use_images=True)
    assert c.host_frames not in (a.host_frames, token)


def test_host_frames_store_counts_its_users() -> None:
    class Owner:
        pass

    store = HostFrames()
    frames = np.arange(12, dtype=np.uint8).reshape(6, 2)
    token = store.add(frames)
    one, two = Owner(), Owner()
    store.use(token, one)
    store.use(token, two)
    np.testing.assert_array_equal(store.gather(token, np.array([5, 0])), frames[[5, 0]])
    del one
    gc.collect()
    assert token in store and len(store) == 1
    del two
    gc.collect()
    assert token not in store and len(store) == 0
    store.use(token, Owner())  # a released token takes no new users
    assert token not in store
    with pytest.raises(KeyError, match="released"):
        store.gather(token, np.array([0]))
    assert store.add(frames) != token


MOVED = [
    "DeviceData",
    "device_data",
    "take_obs",
    "sample_episodes",
    "sample_offsets",
    "Batch",
    "sample_batch",
    "truncated_geometric_pmf",
    "Transitions",
    "sample_transitions",
]


@pytest.mark.parametrize("name", MOVED)
def test_the_old_names_in_agents_base_warn_and_forward(name: str) -> None:
    import laeo_algo.agents.base as base

    with pytest.warns(DeprecationWarning, match=f"laeo_algo.sampling.{name}"):
        got = getattr(base, name)
    assert got is getattr(laeo_algo.sampling, name)


def test_from_import_of_an_old_name_warns_and_the_interface_does_not() -> None:
    with pytest.warns(DeprecationWarning, match="moved to laeo_algo.sampling"):
        from laeo_algo.agents.base import sample_batch as old
    assert old is sample_batch
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from laeo_algo.agents.base import AgentBase, DataSpec, TrainState, run_steps  # noqa: F401
    import laeo_algo.agents.base as base

    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        base.no_such_name  # noqa: B018


def test_sampling_imports_nothing_of_the_package() -> None:
    """The data and the samplers stand below the agents (docs/architecture.md)."""
    from test_import_graph import GRAPH

    ours = {
        t
        for t in GRAPH.edges["laeo_algo.sampling"]
        if t.split(".")[0] in ("laeo_algo", "laeo_data")
    }
    assert not ours, ours
    assert "laeo_algo.sampling" in GRAPH.edges["laeo_algo.agents.base"]  # the forwarding shim
