"""Device-resident trajectory data and the jitted hindsight sampler.

The whole split lives on the device as flat arrays (the ``laeo_data`` layout); a batch is drawn
with ``jax.random`` inside the jitted update, so training never round-trips to the host per step.

Hindsight law. A row picks an episode ``e`` (length ``T``) and a start step ``t`` uniform in
``{0..T-1}``; the future observation is ``t + k`` with ``k`` in ``{1..T-t}`` and
``P(k) = g^(k-1) (1-g) / (1 - g^M)``, ``M = T - t`` (the discounted state-occupancy truncated at
the episode end and renormalised; ``k = M`` is the final observation). ``k`` is drawn by inverting
the CDF ``F(k) = (1 - g^k) / (1 - g^M)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np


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

    @property
    def num_episodes(self) -> int:
        return int(self.lengths.shape[0])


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
    if use_images:
        if split.images is None or examples.images is None:
            raise ValueError("image training needs images in the split and in the success examples")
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
    )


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


def sample_batch(
    key: jax.Array, data: DeviceData, batch: int, discount: float, distinct: bool = True
) -> Batch:
    """Draw a hindsight batch (jittable; ``batch``, ``discount``, ``distinct`` static)."""
    k_ep, k_t, k_f = jax.random.split(key, 3)
    ep = sample_episodes(k_ep, data.lengths, batch, distinct)
    length = data.lengths[ep]
    t = jax.random.randint(k_t, (batch,), 0, length)  # per-row upper bound
    k = sample_offsets(k_f, length - t, discount)
    obs_i = data.obs_starts[ep] + t
    return Batch(
        obs=data.obs[obs_i],
        actions=data.actions[data.act_starts[ep] + t],
        future=data.obs[obs_i + k],
        episode=ep,
        offset=k,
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
        obs=data.obs[obs_i],
        actions=data.actions[data.act_starts[ep] + t],
        next_obs=data.obs[obs_i + 1],
        next_success=None if data.success is None else data.success[obs_i + 1],
    )
