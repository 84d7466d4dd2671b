"""A fixed-capacity replay buffer of whole episodes, on the host and on the device.

Layout. Slot ``i`` of ``capacity`` holds one episode of at most ``horizon`` actions: its
observations at rows ``i * (horizon + 1) ...`` of ``obs`` and its actions at rows
``i * horizon ...`` of ``actions``; ``lengths[i]`` is its number of actions (0: an empty slot).
That is exactly :class:`laeo_algo.sampling.DeviceData`'s flat layout, so the hindsight
sampler of offline training (:func:`laeo_algo.sampling.sample_batch`) runs unchanged over
the growing buffer: an empty slot has length 0, so it has zero probability under the
with-replacement draw and logit ``-inf`` under the distinct-episode draw (Gumbel top-k), which
therefore needs at least ``batch`` stored episodes (the trainer waits for them). Every array
keeps its shape as the buffer fills, so the jitted update compiles once.

New episodes overwrite the oldest slot (FIFO). The host copy holds raw observations (it is
what a checkpoint saves); the device copy holds them after the observation transform (identity
or a frozen standardisation) and is updated in place, one slot per episode, by a jitted,
donated ``dynamic_update_slice``.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from laeo_algo.sampling import DeviceData

ObsTransform = Callable[[np.ndarray], np.ndarray]


def _identity(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, np.float32)


@partial(jax.jit, donate_argnums=(0,))
def _write_slot(
    data: DeviceData,
    slot: jax.Array,
    obs: jax.Array,
    actions: jax.Array,
    length: jax.Array,
) -> DeviceData:
    """``data`` with slot ``slot`` replaced by one padded episode (in place: donated)."""
    horizon = actions.shape[0]
    zero = jnp.zeros((), jnp.int32)
    return data.replace(
        obs=jax.lax.dynamic_update_slice(data.obs, obs, (slot * (horizon + 1), zero)),
        actions=jax.lax.dynamic_update_slice(data.actions, actions, (slot * horizon, zero)),
        lengths=data.lengths.at[slot].set(length),
    )


class EpisodeBuffer:
    """``capacity`` episodes of up to ``horizon`` steps of ``obs_dim``-D states.

    ``examples`` (``(N, obs_dim)``, raw) rides along as :attr:`DeviceData.examples` (the online
    trainer stores its fixed goal there).
    """

    def __init__(
        self,
        capacity: int,
        horizon: int,
        obs_dim: int,
        action_dim: int,
        examples: np.ndarray,
    ) -> None:
        if capacity < 1 or horizon < 1:
            raise ValueError(f"capacity and horizon must be >= 1, got {capacity}, {horizon}")
        self.capacity, self.horizon = int(capacity), int(horizon)
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.obs = np.zeros((capacity * (horizon + 1), obs_dim), np.float32)
        self.actions = np.zeros((capacity * horizon, action_dim), np.float32)
        self.lengths = np.zeros(capacity, np.int32)
        self.examples = np.asarray(examples, np.float32).reshape(-1, obs_dim)
        self.added = 0  # episodes added so far (the next slot is added % capacity)
        self._transform: ObsTransform = _identity
        self._device: DeviceData | None = None

    # ----------------------------------------------------------------------------- filling
    @property
    def num_episodes(self) -> int:
        """Episodes stored now (at most ``capacity``)."""
        return min(self.added, self.capacity)

    @property
    def num_transitions(self) -> int:
        """Actions stored now."""
        return int(self.lengths.sum())

    def add(self, obs: np.ndarray, actions: np.ndarray) -> int:
        """Store one episode (``obs (T+1, d)``, ``actions (T, a)``, ``1 <= T <= horizon``) in
        the next slot, overwriting the oldest episode when full; returns the slot."""
        obs = np.asarray(obs, np.float32)
        actions = np.asarray(actions, np.float32)
        t = actions.shape[0]
        if not 1 <= t <= self.horizon or obs.shape != (t + 1, self.obs_dim):
            raise ValueError(
                f"an episode needs 1..{self.horizon} actions of dim {self.action_dim} and one "
                f"more observation of dim {self.obs_dim}; got obs {obs.shape}, "
                f"actions {actions.shape}"
            )
        if actions.shape[1] != self.action_dim:
            raise ValueError(f"actions must have dim {self.action_dim}, got {actions.shape[1]}")
        slot = self.added % self.capacity
        o0, a0 = slot * (self.horizon + 1), slot * self.horizon
        self.obs[o0 : o0 + self.horizon + 1] = 0.0
        self.actions[a0 : a0 + self.horizon] = 0.0
        self.obs[o0 : o0 + t + 1] = obs
        self.actions[a0 : a0 + t] = actions
        self.lengths[slot] = t
        self.added += 1
        if self._device is not None:
            self._device = _write_slot(
                self._device,
                jnp.int32(slot),
                jnp.asarray(self._transform(self.obs[o0 : o0 + self.horizon + 1])),
                jnp.asarray(self.actions[a0 : a0 + self.horizon]),
                jnp.int32(t),
            )
        return slot

    def episode(self, slot: int) -> tuple[np.ndarray, np.ndarray]:
        """``(obs, actions)`` of the episode in ``slot`` (raw, copies)."""
        t = int(self.lengths[slot])
        o0, a0 = slot * (self.horizon + 1), slot * self.horizon
        return self.obs[o0 : o0 + t + 1].copy(), self.actions[a0 : a0 + t].copy()

    # ----------------------------------------------------------------------------- device
    def set_transform(self, transform: ObsTransform | None) -> None:
        """Use ``transform`` (raw -> network input, numpy) for the device copy from now on;
        the whole device buffer is uploaded again with it."""
        self._transform = transform or _identity
        self._device = None

    def device_data(self) -> DeviceData:
        """The buffer as :class:`DeviceData` (uploaded once, then updated per episode)."""
        if self._device is None:
            h = self.horizon
            self._device = DeviceData(
                obs=jnp.asarray(self._transform(self.obs)),
                actions=jnp.asarray(self.actions),
                lengths=jnp.asarray(self.lengths),
                obs_starts=jnp.arange(self.capacity, dtype=jnp.int32) * (h + 1),
                act_starts=jnp.arange(self.capacity, dtype=jnp.int32) * h,
                examples=jnp.asarray(self._transform(self.examples)),
            )
        return self._device

    # ----------------------------------------------------------------------------- save
    def to_bytes(self) -> bytes:
        """The host buffer as npz bytes (:meth:`from_bytes` restores it)."""
        f = io.BytesIO()
        np.savez(
            f,
            obs=self.obs,
            actions=self.actions,
            lengths=self.lengths,
            examples=self.examples,
            meta=np.asarray([self.capacity, self.horizon, self.added], np.int64),
        )
        return f.getvalue()

    def load_bytes(self, blob: bytes) -> None:
        """Restore the host buffer saved by :meth:`to_bytes` (same sizes, else ``ValueError``)."""
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            capacity, horizon, added = (int(x) for x in z["meta"])
            if (capacity, horizon) != (self.capacity, self.horizon) or z["obs"].shape != (
                self.obs.shape
            ):
                raise ValueError(
                    f"saved buffer has capacity {capacity} x horizon {horizon}, obs "
                    f"{z['obs'].shape}; this run needs {self.capacity} x {self.horizon}, "
                    f"{self.obs.shape}"
                )
            self.obs[:], self.actions[:], self.lengths[:] = z["obs"], z["actions"], z["lengths"]
            self.examples = np.asarray(z["examples"], np.float32)
        self.added = added
        self._device = None

    def summary(self) -> dict[str, Any]:
        """Sizes for logs."""
        return {
            "capacity": self.capacity,
            "horizon": self.horizon,
            "episodes": self.num_episodes,
            "transitions": self.num_transitions,
            "added": self.added,
        }
