"""bf16-in / f32-out matmuls: f32 path unchanged, bf16 close to f32, f32 state, real gradients."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent, nce_logits
from laeo_algo.networks import SMALL_TORSO, Dense, conv_im2col, matmul
from laeo_algo.registry import get_config
from laeo_algo.sampling import sample_batch

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


# bf16 keeps 8 significant bits (relative rounding 2^-9 = 0.2%). Through the small critic (3
# layers of 256 units, after a 2-layer conv torso for images) the NCE logits of a fixed batch stay within these fractions of the f32
# logits' standard deviation: the largest deviation, and the root-mean-square one (measured:
# max 3.7% / RMS 0.6% for states, RMS 1.0% for images).
LOGIT_MAX_TOL = 0.05
LOGIT_RMS_TOL = 0.02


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

    y16 = matmul(x, w, "bfloat16")
    assert y16.dtype == jnp.float32
    assert _relerr(y16, x @ w) < 0.02
    dx16, dw16 = jax.grad(loss("bfloat16"), (0, 1))(x, w)
    dx32, dw32 = jax.grad(loss("float32"), (0, 1))(x, w)
    assert dx16.dtype == dw16.dtype == jnp.float32
    assert _relerr(dx16, dx32) < 0.02 and _relerr(dw16, dw32) < 0.02
    # The custom backward is the exact bf16 product of rounded operands (f32 accumulation).
    xb, wb, gb = (a.astype(jnp.bfloat16).astype(jnp.float32) for a in (x, w, g))
    np.testing.assert_allclose(dw16, xb.T @ gb, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(dx16, gb @ wb.T, rtol=1e-5, atol=1e-4)


@pytest.mark.slow
def test_bf16_matmul_under_vmap_and_leading_dims() -> None:
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 5, 8))
    w = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 4))
    y = jax.vmap(lambda a, b: matmul(a, b, "bfloat16"))(x, w)
    assert y.shape == (2, 3, 5, 4)
    assert _relerr(y, jnp.einsum("hijk,hkl->hijl", x, w)) < 0.02
    gw = jax.grad(lambda w: jnp.sum(jax.vmap(lambda a, b: matmul(a, b, "bfloat16"))(x, w)))(w)
    assert _relerr(gw, jax.grad(lambda w: jnp.sum(jnp.einsum("hijk,hkl->hijl", x, w)))(w)) < 0.02


@pytest.mark.slow
def test_bf16_im2col_conv_close_to_f32() -> None:
    x = jax.random.uniform(jax.random.PRNGKey(0), (2, 16, 16, 3))
    k = jax.random.normal(jax.random.PRNGKey(1), (4, 4, 3, 8)) * 0.1
    b = jnp.zeros(8)
    y32 = conv_im2col(x, k, b, 2)
    y16 = conv_im2col(x, k, b, 2, "bfloat16")
    assert y16.dtype == jnp.float32 and y16.shape == y32.shape
    assert _relerr(y16, y32) < 0.02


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
