"""Network building blocks shared by every agent: MLP, conv torso, contrastive critic, actors,
TD3 Q-critic and the reward classifier of ORIL/PURL.

Conventions: observations are either float state vectors ``(..., d)`` or uint8 images
``(..., H, W, C)``; images stay uint8 until the torso divides them by 255, so the dataset lives
on the device at a quarter of the float32 size.

Mixed precision (``compute_dtype="bfloat16"``): every Dense and conv matmul casts its inputs
and weights to bfloat16 and accumulates in float32 (``preferred_element_type``), forward and
backward (:func:`matmul`). Parameters, gradients, biases, activations between layers, LayerNorm,
the critic's inner products, logits, log-probs and everything after them stay float32. A bf16
matmul that also *outputs* bf16 (``flax.linen.Dense(dtype=bfloat16)``) is slower than float32
on XLA:CPU; bf16-in / f32-out runs on the CPU's bf16 matrix units (AMX / AVX512-BF16) and on a
GPU's tensor cores alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

#: Matmul/conv input precision (see :func:`matmul`); accumulation is always f32.
ComputeDtype = Literal["float32", "bfloat16"]
#: How the conv torso computes its convolutions ("auto": im2col on CPU, XLA elsewhere).
ConvImpl = Literal["auto", "xla", "im2col"]
#: (features, kernel size, stride) of each conv layer; SAME padding, ReLU after every layer.
ConvLayers = tuple[tuple[int, int, int], ...]

NATURE_TORSO: ConvLayers = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # flatten 8*8*64 = 4096 at 64x64
SMALL_TORSO: ConvLayers = ((16, 8, 4), (32, 4, 2))  # flatten 8*8*32 = 2048 at 64x64

glorot = nn.initializers.glorot_uniform()
zeros = nn.initializers.zeros


def _row_major(a: jax.Array) -> jax.Array:
    """``a`` materialised row-major: XLA:CPU's bf16 GEMM (YNNPACK) takes only row-major operands
    contracted on their minor axis, and its fallback (DotThunk) rejects bf16 x bf16 -> f32, so a
    transpose that XLA folds into a dot would make it slow or fail. The barrier keeps XLA from
    folding the flatten (a physical copy when the layout is not row-major) back into the dot."""
    return jax.lax.optimization_barrier(a.reshape(-1)).reshape(a.shape)


def _bf16_dot(x: jax.Array, w: jax.Array, dims: tuple[tuple[int, ...], ...]) -> jax.Array:
    return jax.lax.dot_general(
        x.astype(jnp.bfloat16),
        w.astype(jnp.bfloat16),
        (dims, ((), ())),
        preferred_element_type=jnp.float32,
    )


@jax.custom_vjp
def _bf16_matmul(x: jax.Array, w: jax.Array) -> jax.Array:
    return _bf16_dot(_row_major(x.astype(jnp.bfloat16)), w, ((1,), (0,)))


def _bf16_matmul_fwd(x: jax.Array, w: jax.Array) -> tuple[jax.Array, tuple[jax.Array, ...]]:
    xb, wb = _row_major(x.astype(jnp.bfloat16)), w.astype(jnp.bfloat16)
    # Zero-size marker arrays carry the input dtypes (residuals must be arrays).
    marks = (jnp.zeros((0,), x.dtype), jnp.zeros((0,), w.dtype))
    return _bf16_dot(xb, wb, ((1,), (0,))), (xb, wb, *marks)


def _bf16_matmul_bwd(res: tuple[jax.Array, ...], g: jax.Array) -> tuple[jax.Array, jax.Array]:
    # jax's own transpose of a bf16 x bf16 -> f32 dot multiplies the f32 cotangent by an
    # upcast operand, i.e. runs the backward GEMMs in f32; cast the cotangent down instead.
    xb, wb, x_mark, w_mark = res
    gb = _row_major(g.astype(jnp.bfloat16))
    dx = _bf16_dot(gb, wb, ((1,), (1,)))
    # dw = x^T g: XLA:CPU's bf16 GEMM takes no lhs contracted on its leading axis and falls back
    # to an f32 Eigen GEMM (3-6x slower here); a physical transpose makes it a plain GEMM.
    xt = _row_major(xb.T)
    dw = _bf16_dot(xt, gb, ((1,), (0,)))
    return dx.astype(x_mark.dtype), dw.astype(w_mark.dtype)


_bf16_matmul.defvjp(_bf16_matmul_fwd, _bf16_matmul_bwd)


def matmul(x: jax.Array, w: jax.Array, compute_dtype: ComputeDtype = "float32") -> jax.Array:
    """``x @ w`` for ``x (..., K)`` and ``w (K, N)``, in ``compute_dtype`` with f32 results.

    ``"float32"`` is exactly ``flax.linen.Dense``'s product. ``"bfloat16"`` rounds both operands
    to bf16 and accumulates in f32, in the forward pass and in both backward GEMMs (the
    cotangent is rounded to bf16, the gradients come back in the operands' dtypes).
    """
    if compute_dtype == "float32":
        return jax.lax.dot_general(x, w, (((x.ndim - 1,), (0,)), ((), ())))
    if compute_dtype != "bfloat16":
        hint = (
            " ('auto' is resolved where a run starts: laeo_algo.dtype_choice.resolve_config)"
            if compute_dtype == "auto"
            else ""
        )
        raise ValueError(
            f"compute_dtype must be 'float32' or 'bfloat16', got {compute_dtype!r}{hint}"
        )
    lead = x.shape[:-1]
    y = _bf16_matmul(x.reshape(-1, x.shape[-1]), w)
    return y.reshape((*lead, w.shape[-1]))


class Dense(nn.Module):
    """``flax.linen.Dense`` (same parameter names, shapes and init) with a ``compute_dtype``.

    Parameters stay float32; see :func:`matmul` for the bf16 product.
    """

    features: int
    compute_dtype: ComputeDtype = "float32"
    kernel_init: nn.initializers.Initializer = glorot
    bias_init: nn.initializers.Initializer = zeros

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param("kernel", self.kernel_init, (x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", self.bias_init, (self.features,), jnp.float32)
        return matmul(x, kernel, self.compute_dtype) + bias


class MLP(nn.Module):
    """Dense layers with ReLU between them; Glorot-uniform weights and zero biases.

    With ``layer_norm`` every activated Dense is followed by LayerNorm before its ReLU (the
    "LayerNorm-MLP" of the TD3+BC critics); without it the parameters are exactly as before.
    """

    features: Sequence[int]
    activate_final: bool = False
    layer_norm: bool = False
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            x = Dense(width, self.compute_dtype)(x)
            if i + 1 < len(self.features) or self.activate_final:
                if self.layer_norm:
                    x = nn.LayerNorm()(x)
                x = nn.relu(x)
        return x


def _same_pads(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """Low/high padding of XLA's SAME convention (output = ceil(size / stride))."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def conv_im2col(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array,
    stride: int,
    compute_dtype: ComputeDtype = "float32",
) -> jax.Array:
    """SAME-padded NHWC convolution computed as strided slices + one matmul.

    Mathematically identical to ``lax.conv_general_dilated`` with an HWIO kernel, but XLA:CPU
    runs it as a large GEMM, several times faster than its direct convolution kernels. With
    bf16 the input is rounded to bf16 before the patches are cut, so the patch tensor (k*k times
    the input) and its gradient move half the bytes; the GEMM accumulates in f32.
    """
    k = kernel.shape[0]
    _, h, w, c = x.shape
    if compute_dtype == "bfloat16":
        x = x.astype(jnp.bfloat16)
    (pt, pb), (pl, pr) = _same_pads(h, k, stride), _same_pads(w, k, stride)
    x = jnp.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    oh, ow = -(-h // stride), -(-w // stride)
    # Patch channels in (dy, dx, c) order == row-major flattening of the HWIO kernel.
    cols = [
        x[:, dy : dy + stride * (oh - 1) + 1 : stride, dx : dx + stride * (ow - 1) + 1 : stride, :]
        for dy in range(k)
        for dx in range(k)
    ]
    patches = jnp.concatenate(cols, axis=-1)
    return matmul(patches, kernel.reshape(k * k * c, -1), compute_dtype) + bias


def conv_xla(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array,
    stride: int,
    compute_dtype: ComputeDtype = "float32",
) -> jax.Array:
    """SAME-padded NHWC convolution by ``lax.conv_general_dilated`` (the GPU/TPU kernel).

    With bf16 the convolution takes and gives bf16 (cuDNN and TPUs accumulate in f32 inside);
    the result is cast back to f32 before the bias.
    """
    if compute_dtype == "bfloat16":
        x, kernel = x.astype(jnp.bfloat16), kernel.astype(jnp.bfloat16)
    y = jax.lax.conv_general_dilated(
        x, kernel, (stride, stride), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )
    return y.astype(jnp.float32) + bias


class ConvTorso(nn.Module):
    """uint8 NHWC images -> /255 -> conv layers (ReLU, SAME) -> flatten."""

    layers: ConvLayers
    impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        lead = x.shape[:-3]
        x = x.reshape((-1, *x.shape[-3:])).astype(jnp.float32) / 255.0
        impl = self.impl
        if impl == "auto":  # same function either way; pick the fast kernel for the backend
            impl = "im2col" if jax.default_backend() == "cpu" else "xla"
        conv = conv_im2col if impl == "im2col" else conv_xla
        # The im2col convolutions stay f32 on the CPU: with bf16 the torso's gradient ran 1.4-3x
        # slower (small output channel counts, 16-64, and the patch transposes; measured in
        # docs/algorithm.md). The XLA kernels (GPU/TPU) take the compute dtype.
        dtype = self.compute_dtype if impl == "xla" else "float32"
        for i, (feat, k, s) in enumerate(self.layers):
            # Same parameter names/shapes for every implementation: they are interchangeable.
            kern = self.param(
                f"conv{i}_kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], feat)
            )
            bias = self.param(f"conv{i}_bias", zeros, (feat,))
            x = nn.relu(conv(x, kern, bias, s, dtype))
        return x.reshape((*lead, -1))


class Encoder(nn.Module):
    """Identity on state vectors; conv torso on uint8 images."""

    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        if self.conv_layers is None:
            return x.astype(jnp.float32)
        return ConvTorso(self.conv_layers, self.conv_impl, self.compute_dtype)(x)


def _heads(
    num: int,
    features: Sequence[int],
    layer_norm: bool = False,
    compute_dtype: ComputeDtype = "float32",
) -> nn.Module:
    """``num`` independent MLPs evaluated as one batched matmul (params stacked on axis 0)."""
    stacked = nn.vmap(
        MLP,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=0,
        out_axes=0,
        axis_size=num,
    )
    return stacked(features=tuple(features), layer_norm=layer_norm, compute_dtype=compute_dtype)


class ContrastiveCritic(nn.Module):
    """Twin contrastive critics f_h(s, a, s_f) = phi_h(s, a) . psi_h(s_f), h = 1..num_critics.

    Methods work on encoded inputs so that a loss can encode each image once and reuse the
    features: ``encode`` (torso, shared by state and future images and by all heads), ``phi``
    and ``psi`` (return ``(num_critics, ..., repr_dim)``).
    """

    hidden: Sequence[int]
    repr_dim: int
    num_critics: int = 2
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    def setup(self) -> None:
        dt = self.compute_dtype
        self.encoder = Encoder(self.conv_layers, self.conv_impl, dt)
        self.phi_net = _heads(self.num_critics, (*self.hidden, self.repr_dim), compute_dtype=dt)
        self.psi_net = _heads(self.num_critics, (*self.hidden, self.repr_dim), compute_dtype=dt)

    def _tile(self, x: jax.Array) -> jax.Array:
        return jnp.broadcast_to(x, (self.num_critics, *x.shape))

    def encode(self, obs: jax.Array) -> jax.Array:
        return self.encoder(obs)

    def phi(self, h: jax.Array, action: jax.Array) -> jax.Array:
        return self.phi_net(self._tile(jnp.concatenate([h, action], axis=-1)))

    def psi(self, h_future: jax.Array) -> jax.Array:
        return self.psi_net(self._tile(h_future))

    def __call__(self, obs: jax.Array, action: jax.Array, future: jax.Array) -> jax.Array:
        """Row-wise scores ``(num_critics, ...)`` of matching (obs, action, future) rows."""
        sa = self.phi(self.encode(obs), action)
        g = self.psi(self.encode(future))
        return jnp.sum(sa * g, axis=-1)


class TanhGaussian(NamedTuple):
    """A diagonal Gaussian squashed by tanh (parameters of the pre-tanh Gaussian)."""

    mean: jax.Array
    std: jax.Array

    def mode(self) -> jax.Array:
        return jnp.tanh(self.mean)

    def sample(self, key: jax.Array) -> jax.Array:
        """Reparameterised sample: gradients flow into mean and std."""
        return jnp.tanh(self.mean + self.std * jax.random.normal(key, self.mean.shape))

    def log_prob(self, action: jax.Array, clip: float = 0.999) -> jax.Array:
        """log pi(a|s) summed over action dims; a is clipped to +-clip so saturated data stays finite."""
        a = jnp.clip(action, -clip, clip)
        u = jnp.arctanh(a)
        z = (u - self.mean) / self.std
        gauss = -0.5 * z**2 - jnp.log(self.std) - 0.5 * jnp.log(2.0 * jnp.pi)
        # Change of variables a = tanh(u): log|da/du| = log(1 - a^2).
        return jnp.sum(gauss - jnp.log1p(-(a**2)), axis=-1)


class Actor(nn.Module):
    """obs -> (own torso) -> MLP -> tanh-Gaussian with softplus scale + min_std."""

    hidden: Sequence[int]
    action_dim: int
    min_std: float = 0.1
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array) -> TanhGaussian:
        dt = self.compute_dtype
        h = Encoder(self.conv_layers, self.conv_impl, dt)(obs)
        h = MLP(tuple(self.hidden), activate_final=True, compute_dtype=dt)(h)
        out = Dense(2 * self.action_dim, dt)(h)
        mean, raw_std = jnp.split(out, 2, axis=-1)
        return TanhGaussian(mean, nn.softplus(raw_std) + self.min_std)


class DeterministicActor(nn.Module):
    """obs -> (own torso) -> MLP -> tanh: the deterministic actor of TD3+BC."""

    hidden: Sequence[int]
    action_dim: int
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        dt = self.compute_dtype
        h = Encoder(self.conv_layers, self.conv_impl, dt)(obs)
        h = MLP(tuple(self.hidden), activate_final=True, compute_dtype=dt)(h)
        return jnp.tanh(Dense(self.action_dim, dt)(h))


class QCritic(nn.Module):
    """Twin Q(s, a) critics (LayerNorm-MLPs, stacked heads) after one shared torso.

    Returns ``(num_critics, ...)`` values.
    """

    hidden: Sequence[int]
    num_critics: int = 2
    layer_norm: bool = True
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        dt = self.compute_dtype
        h = Encoder(self.conv_layers, self.conv_impl, dt)(obs)
        x = jnp.concatenate([h, action], axis=-1)
        x = jnp.broadcast_to(x, (self.num_critics, *x.shape))
        q = _heads(self.num_critics, (*self.hidden, 1), self.layer_norm, dt)(x)
        return q[..., 0]


class RewardClassifier(nn.Module):
    """State -> success logit (ORIL/PURL reward model: MLP hidden -> 1; sigmoid gives r(s))."""

    hidden: Sequence[int]
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"
    compute_dtype: ComputeDtype = "float32"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        dt = self.compute_dtype
        h = Encoder(self.conv_layers, self.conv_impl, dt)(obs)
        return MLP((*self.hidden, 1), compute_dtype=dt)(h)[..., 0]
