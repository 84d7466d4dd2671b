"""Rounding-error bounds for the suite's numeric comparisons, derived rather than measured.

Two float32 programs that compute the same dot product may sum its terms in different orders
(numpy's BLAS, XLA's AVX2 and AVX-512 kernels each block and vectorise differently), so their
results differ by rounding however correct both are. A tolerance read off one machine's output
fails on another (issue: `test_every_shipped_actor_matches_the_jax_actor` on AVX-512). The
bounds here hold for *any* summation order, with or without fused multiply-adds:

* a dot product of ``n`` terms computed in floating point with unit roundoff ``u`` is within
  ``gamma(n) * sum_i |x_i * y_i|`` of the exact value, ``gamma(n) = n u / (1 - n u)``
  (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., eq. 3.5);
* a ReLU is 1-Lipschitz, so it passes an input error on unchanged; a tanh is increasing, so an
  input within ``e`` of ``z`` gives an output within ``[tanh(z - e), tanh(z + e)]``;
* two programs each within ``e`` of the exact value are within ``2 e`` of each other.

:func:`mlp_error_bound` runs these rules through a ReLU MLP, in float64, per element. The
bound is worst-case (every rounding the same way, no cancellation), so it sits 2-3 orders
above the differences actually seen: on the shipped actors, at observations 2 standard
deviations out, 2e-6 on saturated actions and a median 1e-3 to 2e-3 elsewhere (up to 0.27 on
a FetchPush actor whose last layer cancels terms of magnitude ~300). A wrong forward pass (a
wrong standardisation, goal or layer) moves actions by 0.1-1 at most elements, so it still
fails.

The suite's other tolerances, and why each holds on every CPU: docs/testing.md.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

F32_UNIT_ROUNDOFF = 2.0**-24  # u of float32: half its machine epsilon
F16_UNIT_ROUNDOFF = 2.0**-11  # u of float16 (weights stored as float16)
BF16_UNIT_ROUNDOFF = 2.0**-8  # u of bfloat16 (8 significand bits)

# tanh is not correctly rounded: measured over 2,000,001 points in [-12, 12], numpy's float32
# tanh is within 1.4 ulp and XLA's CPU tanh (a rational approximation) within 4.4 ulp of the
# float64 value, identically on XLA's AVX2 and AVX-512 paths (XLA_FLAGS=--xla_cpu_max_isa=AVX2).
# Allowed: 8 ulp of 1.0 for each implementation, about twice the worse measured.
TANH_ERROR = 8 * 2.0**-23


def gamma(n: int, u: float = F32_UNIT_ROUNDOFF) -> float:
    """Higham's ``gamma_n``: the relative error bound of an ``n``-term sum of products."""
    if n * u >= 1:
        raise ValueError(f"gamma({n}) is unbounded at u={u}")
    return n * u / (1 - n * u)


def mlp_error_bound(
    x: np.ndarray,
    kernels: Sequence[np.ndarray],
    biases: Sequence[np.ndarray],
    *,
    u: float = F32_UNIT_ROUNDOFF,
    weight_error: float = 0.0,
    input_error: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Per-element bound on ``|computed - exact|`` of a ReLU MLP's last pre-activation.

    ``x`` ``(..., d)``: the network's input; ``kernels``/``biases``: its layers, ReLU between
    them. ``u``: the unit roundoff the layers compute in. ``weight_error``: a relative error of
    every weight and bias of the computed network against the exact one (e.g.
    ``F16_UNIT_ROUNDOFF`` when one side holds the weights rounded to float16).
    ``input_error``: a bound on the error already in ``x``. First order in ``u``; the exact
    forward is taken in float64.
    """
    h = np.asarray(x, np.float64)
    err = np.broadcast_to(np.asarray(input_error, np.float64), h.shape)
    last = len(kernels) - 1
    for i, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        k = np.asarray(k, np.float64)
        b = np.asarray(b, np.float64)
        magnitude = np.abs(h) @ np.abs(k) + np.abs(b)  # sum_i |x_i w_i| + |b|, per output
        # a k-term dot product plus its bias: k + 1 roundings' worth, in any order
        err = err @ np.abs(k) + (gamma(k.shape[0] + 1, u) + weight_error) * magnitude
        h = h @ k + b
        if i < last:
            h = np.maximum(h, 0.0)  # 1-Lipschitz: the error bound passes unchanged
    return err


def mlp_exact(
    x: np.ndarray, kernels: Sequence[np.ndarray], biases: Sequence[np.ndarray]
) -> np.ndarray:
    """The exact (float64) last pre-activation of the ReLU MLP of :func:`mlp_error_bound`."""
    h = np.asarray(x, np.float64)
    for i, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        h = h @ np.asarray(k, np.float64) + np.asarray(b, np.float64)
        if i < len(kernels) - 1:
            h = np.maximum(h, 0.0)
    return h


def tanh_mlp_tolerance(
    x: np.ndarray,
    kernels: Sequence[np.ndarray],
    biases: Sequence[np.ndarray],
    *,
    columns: int | None = None,
    weight_error: float = 0.0,
) -> np.ndarray:
    """Per-element tolerance between two float32 programs computing ``tanh`` of a ReLU MLP's
    output (first ``columns`` outputs). Side A's pre-activation is within ``a`` (float32
    rounding) of the exact ``z``, side B's within ``b = a + `` the ``weight_error`` term; tanh
    is increasing, so the outputs differ by at most ``max(tanh(z + a) - tanh(z - b),
    tanh(z + b) - tanh(z - a))`` (where tanh saturates, far less than ``a + b``), plus each
    tanh's own error. ``weight_error`` as in :func:`mlp_error_bound`, for side B."""
    z = mlp_exact(x, kernels, biases)
    a = mlp_error_bound(x, kernels, biases)
    b = a + mlp_error_bound(x, kernels, biases, u=0.0, weight_error=weight_error)
    spread = np.maximum(np.tanh(z + a) - np.tanh(z - b), np.tanh(z + b) - np.tanh(z - a))
    if columns is not None:
        spread = spread[..., :columns]
    # float64 tanh of nearby arguments: a few 1e-16 of cancellation, far below TANH_ERROR
    return spread + 2 * TANH_ERROR


def assert_within(got: np.ndarray, want: np.ndarray, tolerance: np.ndarray, what: str = "") -> None:
    """``|got - want| <= tolerance`` element by element, with the worst element in the message."""
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    tolerance = np.broadcast_to(np.asarray(tolerance, np.float64), got.shape)
    excess = np.abs(got - want) - tolerance
    if got.shape != want.shape or not np.all(excess <= 0):
        if got.shape != want.shape:
            raise AssertionError(f"{what}: shapes {got.shape} vs {want.shape}")
        i = np.unravel_index(int(np.argmax(excess)), got.shape)
        raise AssertionError(
            f"{what}: {int(np.sum(excess > 0))} of {got.size} elements beyond the rounding bound; "
            f"worst at {i}: {got[i]!r} vs {want[i]!r}, |diff| {abs(got[i] - want[i]):.3g} > "
            f"bound {tolerance[i]:.3g}"
        )


def npz_actor_tolerance(policy, obs: np.ndarray, goal=None, *, weight_error: float = 0.0):
    """:func:`tanh_mlp_tolerance` for an npz actor (``laeo_data.policy_npz.NpzPolicy``) acting
    on ``obs``: its network input is ``[standardised obs, standardised goal]``, computed the same
    way (elementwise, correctly rounded) by both sides of every comparison here."""
    s = policy.standardise(obs)
    g = np.broadcast_to(policy.standardise(policy.episode_goal(goal)), s.shape)
    return tanh_mlp_tolerance(
        np.concatenate([s, g], axis=-1),
        policy.kernels,
        policy.biases,
        columns=policy.action_dim,
        weight_error=weight_error,
    )
