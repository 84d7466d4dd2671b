"""The device-resident data and the hindsight sampler: the core of LAEO's training data.

Device data. The whole split lives on the device as flat arrays (the ``laeo_data`` layout:
:class:`DeviceData`, built by :func:`device_data`); a batch is drawn with ``jax.random`` inside
the jitted update, so training never round-trips to the host per step. The one exception is a
memory-mapped image split: its frames stay in the map on the host (a :class:`HostFrames` entry
that lives as long as the data that uses it) and each batch's frames are read from it through a
``jax.pure_callback`` (:func:`take_obs`).

The hindsight law. A hindsight row picks an episode ``e`` (length ``T``) and a start step ``t``
uniform in ``{0..T-1}``; the future observation is ``t + k`` with ``k`` in ``{1..T-t}`` and
``P(k) = g^(k-1) (1-g) / (1 - g^M)``, ``M = T - t`` (the discounted state-occupancy truncated at
the episode end and renormalised; ``k = M`` is the final observation). ``k`` is drawn by
inverting the CDF ``F(k) = (1 - g^k) / (1 - g^M)``.

:func:`sample_batch` draws hindsight batches (LAEO, GCRL); :func:`sample_transitions` draws
one-step transitions (the TD3+BC family, BC). The agent interface that consumes them is
:mod:`laeo_algo.agents.base`.
"""

from __future__ import annotations

import contextlib
import itertools
import mmap
import threading
import weakref
from collections.abc import Callable
from functools import partial
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np


# ================================================================================ host frames
class HostFrames:
    """Memory-mapped frame arrays that stay on the host, each an entry with a lifetime.

    A :class:`DeviceData` names its entry by an integer token (a static field: hashable, part
    of the tree structure, so jit caches hold only the number, never the frames). Tokens are
    never reused. Every live :class:`DeviceData` that names a token (the one
    :func:`device_data` returned and every copy of it: ``replace``, ``tree_map``,
    ``device_put``, the traced copies inside ``jit``) holds a use of the entry; the entry is
    released (the store drops its reference to the map) when the last of them is garbage
    collected, or at once by :meth:`release` (:meth:`DeviceData.close`). So a long process that
    trains on many datasets keeps only the maps of the data still alive.
    """

    def __init__(self) -> None:
        self._frames: dict[int, np.ndarray] = {}
        self._uses: dict[int, int] = {}
        self._tokens = itertools.count(1)
        self._lock = threading.Lock()

    def add(self, frames: np.ndarray) -> int:
        """Store ``frames``; returns its new token (no use yet: a :class:`DeviceData` naming the
        token takes one)."""
        with self._lock:
            token = next(self._tokens)
            self._frames[token] = frames
            self._uses[token] = 0
        return token

    def use(self, token: int, owner: object) -> None:
        """Count ``owner`` as a user of the entry until it is garbage collected (no-op for a
        released or unknown token)."""
        with self._lock:
            if token not in self._frames:
                return
            self._uses[token] += 1
        weakref.finalize(owner, self._drop_use, token)

    def _drop_use(self, token: int) -> None:
        with self._lock:
            if token not in self._uses:
                return
            self._uses[token] -= 1
            if self._uses[token] <= 0:
                self._frames.pop(token, None)
                self._uses.pop(token, None)

    def release(self, token: int) -> None:
        """Drop the entry now, whatever still names it (idempotent)."""
        with self._lock:
            self._frames.pop(token, None)
            self._uses.pop(token, None)

    def get(self, token: int) -> np.ndarray:
        try:
            return self._frames[token]
        except KeyError:
            raise KeyError(
                f"host frames {token} were released (the DeviceData was closed or dropped)"
            ) from None

    def __contains__(self, token: object) -> bool:
        return token in self._frames

    def __len__(self) -> int:
        return len(self._frames)

    def gather(self, token: int, rows: np.ndarray) -> np.ndarray:
        """``frames[rows]`` as an in-memory array."""
        frames = self.get(token)
        out = np.asarray(frames[np.asarray(rows, dtype=np.int64)])
        # Drop this process's mapped pages again: a random batch touches pages all over the
        # file, and without this the mapped pages count in RSS until the whole cache (19.6 GB
        # for a 1x image set) is resident. They stay in the page cache, so the next read is
        # cheap.
        handle = getattr(frames, "_mmap", None)
        if handle is not None and hasattr(mmap, "MADV_DONTNEED"):
            with contextlib.suppress(OSError, ValueError):
                handle.madvise(mmap.MADV_DONTNEED)
        return out


#: The process's host-frame entries (each lives as long as the :class:`DeviceData` using it).
HOST_FRAMES = HostFrames()


def _gather_host_frames(token: int, rows: np.ndarray) -> np.ndarray:
    return HOST_FRAMES.gather(token, rows)


# ================================================================================ device data
@flax.struct.dataclass
class DeviceData:
    """A split (plus success examples) as device arrays.

    ``obs`` is float32 states ``(N_obs, d)`` or uint8 images ``(N_obs, H, W, C)``; ``examples``
    has the same trailing shape.
    """

    obs: jax.Array
    actions: jax.Array  # (N_act, a) float32
    lengths: jax.Array  # (E,) int32, actions per episode
    obs_starts: jax.Array  # (E,) int32
    act_starts: jax.Array  # (E,) int32
    examples: jax.Array  # (N_ex, ...) success examples
    # (N_obs,) bool ORACLE success flags: only uploaded for td3bc_oracle (``with_success``); every
    # other method trains on data where this is None, so it cannot read them.
    success: jax.Array | None = None
    # Memory-mapped frames that stay on the host (see :func:`device_data`): ``obs`` is then a
    # ``(0, H, W, C)`` placeholder and each batch's frames are read from the map. A token of
    # :data:`HOST_FRAMES`, static under jit (part of the tree structure).
    host_frames: int | None = flax.struct.field(pytree_node=False, default=None)

    def __post_init__(self) -> None:
        # Every instance (copies and traced copies included) keeps its host-frame entry alive.
        if self.host_frames is not None:
            HOST_FRAMES.use(self.host_frames, self)

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])

    def close(self) -> None:
        """Release the host-frame entry now (no-op without one); batches of this data (or any
        copy of it) cannot be drawn afterwards. Dropping the last copy releases it too."""
        if self.host_frames is not None:
            HOST_FRAMES.release(self.host_frames)


def take_obs(data: DeviceData, rows: jax.Array) -> jax.Array:
    """``data.obs[rows]``, read from the host map when the frames stay on the host."""
    if data.host_frames is None:
        return data.obs[rows]
    frames = HOST_FRAMES.get(data.host_frames)
    shape = jax.ShapeDtypeStruct((*rows.shape, *frames.shape[1:]), frames.dtype)
    return jax.pure_callback(
        partial(_gather_host_frames, data.host_frames), shape, rows, vmap_method="sequential"
    )


def device_data(
    split: Any,
    examples: Any,
    *,
    use_images: bool,
    with_success: bool = False,
    normalizer: Callable[[np.ndarray], np.ndarray] | None = None,
) -> DeviceData:
    """Upload a ``laeo_data`` ``Split`` and ``SuccessExamples`` (images if ``use_images``).

    ``with_success`` also uploads the split's oracle ``success`` flags; only the oracle-reward
    baseline asks for them (``split.success`` is not touched otherwise). ``normalizer`` (state
    observations only) standardises the observations and the success examples once, on the
    host, so every batch state, hindsight future and example the networks see is standardised.
    A memory-mapped image split stays mapped (a :data:`HOST_FRAMES` entry, released when the
    returned data and its copies are dropped, or by :meth:`DeviceData.close`).
    """
    lengths = np.asarray(split.lengths)
    if lengths.min(initial=1) < 1:
        raise ValueError("every episode needs at least one action for hindsight sampling")
    mapped = None
    if use_images:
        if split.images is None or examples.images is None:
            raise ValueError("image training needs images in the split and in the success examples")
        if isinstance(split.images, np.memmap) and split.images.dtype == np.uint8:
            # A memory-mapped split (``load(..., lazy="mmap")``, or "auto" when the frames
            # do not fit in memory) stays mapped: each batch's frames are read from the map.
            mapped = split.images
            obs = np.zeros((0, *split.images.shape[1:]), np.uint8)
        else:
            obs = np.asarray(split.images, dtype=np.uint8)
        ex = np.asarray(examples.images, dtype=np.uint8)
    else:
        obs = np.asarray(split.observations, dtype=np.float32)
        ex = np.asarray(examples.observations, dtype=np.float32)
        if normalizer is not None:
            obs, ex = normalizer(obs), normalizer(ex)
    if len(ex) == 0:
        raise ValueError("no success examples")
    if not np.all(np.isfinite(np.asarray(split.actions))):
        raise ValueError("dataset actions contain NaN/inf")
    success = None
    if with_success:
        if split.success is None:
            raise ValueError("the oracle-reward baseline needs the split's success flags")
        success = jnp.asarray(np.asarray(split.success, dtype=bool))
    arrays = {
        "obs": jnp.asarray(obs),
        "actions": jnp.asarray(split.actions, dtype=jnp.float32),
        "lengths": jnp.asarray(lengths, dtype=jnp.int32),
        "obs_starts": jnp.asarray(split.obs_starts, dtype=jnp.int32),
        "act_starts": jnp.asarray(split.act_starts, dtype=jnp.int32),
        "examples": jnp.asarray(ex),
        "success": success,
    }
    # Registered last, once nothing can fail: the returned data takes the entry's first use.
    host_frames = None if mapped is None else HOST_FRAMES.add(mapped)
    return DeviceData(**arrays, host_frames=host_frames)


# ================================================================================ samplers
def sample_episodes(key: jax.Array, lengths: jax.Array, batch: int, distinct: bool) -> jax.Array:
    """``batch`` episode indices drawn with probability proportional to length.

    With ``distinct`` (and enough episodes) they are drawn without replacement (Gumbel top-k),
    so in-batch negatives come from other episodes. Otherwise with replacement, which makes the
    start index exactly uniform over transitions.
    """
    logits = jnp.log(lengths.astype(jnp.float32))
    if distinct and lengths.shape[0] >= batch:
        g = jax.random.gumbel(key, lengths.shape)
        return jax.lax.top_k(logits + g, batch)[1]
    # Inverse CDF over the cumulative lengths: O(B log E). (jax.random.categorical would draw a
    # Gumbel per (row, episode), B x E numbers per step.)
    cum = jnp.cumsum(lengths)
    u = jax.random.randint(key, (batch,), 0, cum[-1])  # a uniform transition index
    return jnp.searchsorted(cum, u, side="right").astype(jnp.int32)


def sample_offsets(key: jax.Array, horizon: jax.Array, discount: float) -> jax.Array:
    """Future offsets ``k`` in ``{1..horizon}``, truncated geometric (see module doc)."""
    u = jax.random.uniform(key, horizon.shape, minval=0.0, maxval=1.0)
    tail = 1.0 - discount ** horizon.astype(jnp.float32)  # 1 - g^M
    # Smallest k with F(k) >= u: k = ceil(log(1 - u (1 - g^M)) / log g).
    k = jnp.ceil(jnp.log1p(-u * tail) / np.log(discount))
    return jnp.clip(k.astype(jnp.int32), 1, horizon)


class Batch(flax.struct.PyTreeNode):
    """One hindsight minibatch."""

    obs: jax.Array  # (B, ...) state at t
    actions: jax.Array  # (B, a) action at t
    future: jax.Array  # (B, ...) observation at t + k
    episode: jax.Array  # (B,) episode index (for tests/diagnostics)
    offset: jax.Array  # (B,) k
    # (B, ...) observation at t + 1 (the TD critic's one-step positive); None unless asked for.
    next_obs: jax.Array | None = None


def sample_batch(
    key: jax.Array,
    data: DeviceData,
    batch: int,
    discount: float,
    distinct: bool = True,
    with_next: bool = False,
) -> Batch:
    """Draw a hindsight batch (jittable; ``batch``, ``discount``, ``distinct``, ``with_next``
    static). ``with_next`` also gathers each row's next observation (``Batch.next_obs``)."""
    k_ep, k_t, k_f = jax.random.split(key, 3)
    ep = sample_episodes(k_ep, data.lengths, batch, distinct)
    length = data.lengths[ep]
    t = jax.random.randint(k_t, (batch,), 0, length)  # per-row upper bound
    k = sample_offsets(k_f, length - t, discount)
    obs_i = data.obs_starts[ep] + t
    return Batch(
        obs=take_obs(data, obs_i),
        actions=data.actions[data.act_starts[ep] + t],
        future=take_obs(data, obs_i + k),
        episode=ep,
        offset=k,
        next_obs=take_obs(data, obs_i + 1) if with_next else None,
    )


def truncated_geometric_pmf(horizon: int, discount: float) -> np.ndarray:
    """Reference pmf of ``k = 1..horizon`` (numpy; for tests and docs)."""
    k = np.arange(1, horizon + 1)
    w = discount ** (k - 1)
    return w / w.sum()


class Transitions(flax.struct.PyTreeNode):
    """One minibatch of one-step transitions (s, a, s') for TD learning and BC."""

    obs: jax.Array  # (B, ...) s_t
    actions: jax.Array  # (B, a) a_t
    next_obs: jax.Array  # (B, ...) s_{t+1} of the same episode
    next_success: jax.Array | None  # (B,) bool oracle flag of s_{t+1}; None unless uploaded


def sample_transitions(key: jax.Array, data: DeviceData, batch: int) -> Transitions:
    """``batch`` transitions drawn uniformly (with replacement) over all of the split's actions.

    ``s'`` is the next observation of the same episode, so the last step of an episode pairs with
    its final observation (episodes end only by time limit: no terminal cut is needed).
    """
    k_ep, k_t = jax.random.split(key)
    ep = sample_episodes(k_ep, data.lengths, batch, distinct=False)  # uniform over transitions
    t = jax.random.randint(k_t, (batch,), 0, data.lengths[ep])
    obs_i = data.obs_starts[ep] + t
    return Transitions(
        obs=take_obs(data, obs_i),
        actions=data.actions[data.act_starts[ep] + t],
        next_obs=take_obs(data, obs_i + 1),
        next_success=None if data.success is None else data.success[obs_i + 1],
    )
