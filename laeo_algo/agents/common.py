"""Small pieces the baseline agents share (optimiser step, Polyak averaging, dummy inputs)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import DataSpec


def dummy_obs(spec: DataSpec, channels_factor: int = 1) -> jax.Array:
    """A ``(1, *obs_shape)`` zero observation for ``init`` (last axis scaled by ``channels_factor``,
    e.g. 2 for an (s, g) concatenation)."""
    dtype = jnp.uint8 if spec.is_image else jnp.float32
    shape = (*spec.obs_shape[:-1], spec.obs_shape[-1] * channels_factor)
    return jnp.zeros((1, *shape), dtype)


def dummy_action(spec: DataSpec) -> jax.Array:
    """A ``(1, action_dim)`` zero action for ``init``."""
    return jnp.zeros((1, spec.action_dim), jnp.float32)


def adam_step(
    opt: optax.GradientTransformation, grads: Any, opt_state: Any, params: Any
) -> tuple[Any, Any]:
    """Apply one optimiser update; returns ``(new_params, new_opt_state)``."""
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def soft_update(target: Any, online: Any, tau: float) -> Any:
    """Polyak averaging ``target <- (1 - tau) target + tau online``."""
    return jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
