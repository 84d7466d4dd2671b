"""The device-resident data and the hindsight sampler: the core of LAEO's training data.

Device data. The whole split lives on the device as flat arrays (the ``laeo_data`` layout:
:class:`DeviceData`, built by :func:`device_data`); a batch is drawn with ``jax.random`` inside
the jitted update, so training never round-trips to the host per step. The one exception is a
memory-mapped image split: its frames stay in the map on the host and each batch's frames are
read from it through a ``jax.pure_callback`` (:func:`take_obs`).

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
import mmap
from collections.abc import Callable
from functools import partial
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np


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
    # ``(0, H, W, C)`` placeholder and each batch's frames are read from the map. A key of
    # ``_HOST_FRAMES``, static under jit (part of the tree structure).
    host_frames: int | None = flax.struct.field(pytree_node=False, default=None)

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])


#: Memory-mapped frame arrays of :class:`DeviceData` that stay on the host, by key.
_HOST_FRAMES: dict[int, np.ndarray] = {}


def _gather_host_frames(key: int, rows: np.ndarray) -> np.ndarray:
    frames = _HOST_FRAMES[key]
    out = np.asarray(frames[np.asarray(rows, dtype=np.int64)])
    # Drop this process's mapped pages again: a random batch touches pages all over the file,
    # and without this the mapped pages count in RSS until the whole cache (19.6 GB for a
    # 1x image set) is resident. They stay in the page cache, so the next read is cheap.
    handle = getattr(frames, "_mmap", None)
    if handle is not None and hasattr(mmap, "MADV_DONTNEED"):
        with contextlib.suppress(OSError, ValueError):
            handle.madvise(mmap.MADV_DONTNEED)
    return out


def take_obs(data: DeviceData, rows: jax.Array) -> jax.Array:
    """``data.obs[rows]``, read from the host map when the frames stay on the host."""
    if data.host_frames is None:
        return data.obs[rows]
    frames = _HOST_FRAMES[data.host_frames]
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
    """
    lengths = np.asarray(split.lengths)
    if lengths.min(initial=1) < 1:
        raise ValueError("every episode needs at least one action for hindsight sampling")
    host_frames = None
    if use_images:
        if split.images is None or examples.images is None:
            raise ValueError("image training needs images in the split and in the success examples")
        if isinstance(split.images, np.memmap) and split.images.dtype == np.uint8:
            # A memory-mapped split (``load(..., lazy="mmap")``, or "auto" when the frames
            # do not fit in memory) stays mapped: each batch's frames are read from the map.
            host_frames = id(split.images)
            _HOST_FRAMES[host_frames] = split.images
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
    return DeviceData(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(split.actions, dtype=jnp.float32),
        lengths=jnp.asarray(lengths, dtype=jnp.int32),
        obs_starts=jnp.asarray(split.obs_starts, dtype=jnp.int32),
        act_starts=jnp.asarray(split.act_starts, dtype=jnp.int32),
        examples=jnp.asarray(ex),
        success=success,
        host_frames=host_frames,
    )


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
