"""bf16-in / f32-out matmuls: f32 path unchanged, bf16 close to f32, f32 state, real gradients."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numerics import BF16_UNIT_ROUNDOFF, assert_within, gamma

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent, nce_logits
from laeo_algo.networks import SMALL_TORSO, Dense, conv_im2col, matmul
from laeo_algo.registry import get_config
from laeo_algo.sampling import sample_batch

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


# bf16 keeps 8 significant bits (unit roundoff 2^-8 = 0.4%). Through the small critic (3 layers
# of 256 units, after a 2-layer conv torso for images) the NCE logits of a fixed batch stay
# within these fractions of the f32 logits' standard deviation: the largest deviation, and the
# root-mean-square one. Measured max 3.7% / RMS 0.6% for states, max 2.5% / RMS 0.7-1.0% for
# images, the same to 4 digits on an AMD EPYC with AVX2 only, on one with avx512_bf16 and on
# that one under XLA_FLAGS=--xla_cpu_max_isa=AVX2: the deviation is the rounding of the operands
# to bf16 (round to nearest even, the same on every CPU); what the CPU changes, the order of
# the f32 accumulation, moves the logits by ~1e-6 of their spread, four orders below.
LOGIT_MAX_TOL = 0.05
LOGIT_RMS_TOL = 0.02


def _bf16_product_bound(magnitude: np.ndarray, terms: int, *, f32_reference: bool) -> np.ndarray:
    """Per element of a bf16-operand, f32-accumulated product of ``terms`` terms whose
    ``sum |x_i w_i|`` is ``magnitude``: both operands rounded (``(1 + u)^2 - 1``; their
    product is exact in f32, 8 + 8 significant bits), then summed in any order (``gamma``).
    ``f32_reference``: compared with an f32 product (its own ``gamma``), not the exact one."""
    u = BF16_UNIT_ROUNDOFF
    rel = (1 + u) ** 2 - 1 + gamma(terms + 1) * (2 if f32_reference else 1)
    return rel * np.asarray(magnitude, np.float64)


def _relerr(a: jax.Array, b: jax.Array) -> float:
    return float(jnp.max(jnp.abs(a - b)) / jnp.std(b))


@pytest.mark.slow
def test_float32_dense_is_flax_dense_exactly() -> None:
    x = jax.random.normal(jax.random.PRNGKey(0), (5, 3, 7))
    ours, ref = Dense(11), nn.Dense(11)
    params = ref.init(jax.random.PRNGKey(1), x)
    assert jax.tree_util.tree_structure(ours.init(jax.random.PRNGKey(1), x)) == (
        jax.tree_util.tree_structure(params)
    )
    np.testing.assert_array_equal(ours.apply(params, x), ref.apply(params, x))


@pytest.mark.slow
def test_bf16_matmul_forward_and_gradients_close_to_f32() -> None:
    kx, kw, kg = jax.random.split(jax.random.PRNGKey(0), 3)
    x = jax.random.normal(kx, (64, 48))
    w = jax.random.normal(kw, (48, 32))
    g = jax.random.normal(kg, (64, 32))

    def loss(dt: str):
        return lambda x, w: jnp.sum(matmul(x, w, dt) * g)

    x64, w64, g64 = (np.asarray(a, np.float64) for a in (x, w, g))
    y16 = matmul(x, w, "bfloat16")
    assert y16.dtype == jnp.float32
    bound = _bf16_product_bound(np.abs(x64) @ np.abs(w64), 48, f32_reference=False)
    assert_within(y16, x64 @ w64, bound, "bf16 forward vs exact")
    assert not np.array_equal(y16, x @ w)  # bf16 really ran
    dx16, dw16 = jax.grad(loss("bfloat16"), (0, 1))(x, w)
    assert dx16.dtype == dw16.dtype == jnp.float32
    # The backward GEMMs round the cotangent g and the other operand to bf16 too.
    dx_bound = _bf16_product_bound(np.abs(g64) @ np.abs(w64).T, 32, f32_reference=False)
    dw_bound = _bf16_product_bound(np.abs(x64).T @ np.abs(g64), 64, f32_reference=False)
    assert_within(dx16, g64 @ w64.T, dx_bound, "bf16 dx vs exact")
    assert_within(dw16, x64.T @ g64, dw_bound, "bf16 dw vs exact")
    # The custom backward is the f32 product of the rounded operands: the same terms, exact
    # products, so the two sums differ only by their order (2 gamma_n of sum |terms|).
    xb, wb, gb = (np.asarray(a.astype(jnp.bfloat16), np.float64) for a in (x, w, g))
    assert_within(dw16, xb.T @ gb, 2 * gamma(64) * (np.abs(xb).T @ np.abs(gb)), "dw, same terms")
    assert_within(dx16, gb @ wb.T, 2 * gamma(32) * (np.abs(gb) @ np.abs(wb).T), "dx, same terms")


@pytest.mark.slow
def test_bf16_matmul_under_vmap_and_leading_dims() -> None:
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 5, 8))
    w = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 4))
    y = jax.vmap(lambda a, b: matmul(a, b, "bfloat16"))(x, w)
    assert y.shape == (2, 3, 5, 4)
    x64, w64 = np.asarray(x, np.float64), np.asarray(w, np.float64)
    magnitude = np.einsum("hijk,hkl->hijl", np.abs(x64), np.abs(w64))
    assert_within(
        y,
        np.einsum("hijk,hkl->hijl", x64, w64),
        _bf16_product_bound(magnitude, 8, f32_reference=False),
        "vmapped bf16 product",
    )
    gw = jax.grad(lambda w: jnp.sum(jax.vmap(lambda a, b: matmul(a, b, "bfloat16"))(x, w)))(w)
    # d sum / dw[h, k, l] = sum_ij x[h, i, j, k]: 15 terms of |x| (the cotangent, 1, is exact)
    want = np.broadcast_to(x64.sum((1, 2))[..., None], w.shape)
    bound = _bf16_product_bound(
        np.broadcast_to(np.abs(x64).sum((1, 2))[..., None], w.shape), 15, f32_reference=False
    )
    assert_within(gw, want, bound, "vmapped bf16 gradient")


@pytest.mark.slow
def test_bf16_im2col_conv_close_to_f32() -> None:
    x = jax.random.uniform(jax.random.PRNGKey(0), (2, 16, 16, 3))
    k = jax.random.normal(jax.random.PRNGKey(1), (4, 4, 3, 8)) * 0.1
    b = jnp.zeros(8)
    y32 = conv_im2col(x, k, b, 2)
    y16 = conv_im2col(x, k, b, 2, "bfloat16")
    assert y16.dtype == jnp.float32 and y16.shape == y32.shape
    # im2col is one product of 4 * 4 * 3 = 48 terms per output; sum |x_i k_i| is the same
    # convolution of |x| and |k| (in f32: its own relative error, gamma_49, is negligible here).
    magnitude = np.asarray(conv_im2col(jnp.abs(x), jnp.abs(k), b, 2), np.float64) * (1 + gamma(49))
    assert_within(y16, y32, _bf16_product_bound(magnitude, 48, f32_reference=True), "bf16 conv")
    assert not np.array_equal(y16, y32)  # bf16 really ran


def _logits_and_update(dtype: str, is_image: bool):
    rng = np.random.default_rng(0)
    from laeo_algo.sampling import DeviceData

    ep, horizon = 40, 20
    n_obs = ep * (horizon + 1)
    if is_image:
        obs = rng.integers(0, 256, (n_obs, 16, 16, 3), dtype=np.uint8)
        ex = obs[:8]
    else:
        obs = rng.standard_normal((n_obs, 6), dtype=np.float32)
        ex = obs[:8]
    starts = np.arange(ep, dtype=np.int32) * horizon
    data = DeviceData(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(rng.uniform(-1, 1, (ep * horizon, 3)).astype(np.float32)),
        lengths=jnp.full(ep, horizon, jnp.int32),
        obs_starts=jnp.asarray(starts + np.arange(ep, dtype=np.int32)),
        act_starts=jnp.asarray(starts),
        examples=jnp.asarray(ex),
    )
    cfg = get_config("small", compute_dtype=dtype, batch_size=64, image_batch_size=16)
    if is_image:
        cfg = cfg.replace(conv_layers=SMALL_TORSO)
    agent = LAEOAgent(cfg, DataSpec.from_data(data))
    state = agent.init(jax.random.PRNGKey(0))  # same params for both dtypes
    batch = sample_batch(jax.random.PRNGKey(1), data, cfg.batch_for(is_image), cfg.discount)
    cp = state.params["critic"]
    logits = nce_logits(
        agent.critic,
        cp,
        agent.encode(cp, batch.obs),
        batch.actions,
        agent.encode(cp, batch.future),
    )
    new_state, metrics = jax.jit(agent.update)(state, data)
    return state, logits, new_state, metrics


@pytest.mark.slow
@pytest.mark.parametrize("is_image", [False, True])
def test_bf16_logits_match_f32_on_a_fixed_batch(is_image: bool) -> None:
    s32, l32, _, m32 = _logits_and_update("float32", is_image)
    s16, l16, new16, m16 = _logits_and_update("bfloat16", is_image)
    jax.tree_util.tree_map(np.testing.assert_array_equal, s32.params, s16.params)
    assert l16.dtype == jnp.float32
    assert _relerr(l16, l32) < LOGIT_MAX_TOL
    assert float(jnp.sqrt(jnp.mean((l16 - l32) ** 2)) / jnp.std(l32)) < LOGIT_RMS_TOL
    assert not np.array_equal(np.asarray(l16), np.asarray(l32))  # bf16 really ran
    for k in ("critic_loss", "actor_loss"):
        assert m16[k].dtype == jnp.float32
        assert abs(float(m16[k]) - float(m32[k])) < 0.01 * max(1.0, abs(float(m32[k])))
    # Parameters and optimiser state stay f32 after a bf16 update.
    leaves = jax.tree_util.tree_leaves((new16.params, new16.opt_state))
    assert all(leaf.dtype in (jnp.float32, jnp.int32) for leaf in leaves)


def test_compute_dtype_is_validated() -> None:
    with pytest.raises(ValueError, match="compute_dtype must be one of 'auto', 'float32', 'bf"):
        get_config("small", compute_dtype="float16")


def test_preset_dtypes() -> None:
    # Every preset leaves the choice to the machine ("auto", resolved when a run starts).
    from laeo_algo.registry import METHOD_PRESETS

    for method, presets in METHOD_PRESETS.items():
        for name, cfg in presets.items():
            assert cfg.compute_dtype == "auto", (method, name)


@pytest.mark.slow
def test_cpu_im2col_torso_stays_f32_under_bf16() -> None:
    """bf16 im2col convolutions measured slower on the CPU: the torso computes in f32."""
    from laeo_algo.networks import ConvTorso

    x = jnp.asarray(np.random.default_rng(0).integers(0, 256, (2, 16, 16, 3), dtype=np.uint8))
    t32 = ConvTorso(SMALL_TORSO, "im2col", "float32")
    t16 = ConvTorso(SMALL_TORSO, "im2col", "bfloat16")
    p = t32.init(jax.random.PRNGKey(0), x)
    np.testing.assert_array_equal(t16.apply(p, x), t32.apply(p, x))
