"""Network building blocks shared by every agent: MLP, conv torso, contrastive critic, actors,
TD3 Q-critic and the reward classifier of ORIL/PURL.

Conventions: observations are either float state vectors ``(..., d)`` or uint8 images
``(..., H, W, C)``; images stay uint8 until the torso divides them by 255, so the dataset lives
on the device at a quarter of the float32 size.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from laeo_algo.config import ConvLayers

glorot = nn.initializers.glorot_uniform()
zeros = nn.initializers.zeros


class MLP(nn.Module):
    """Dense layers with ReLU between them; Glorot-uniform weights and zero biases.

    With ``layer_norm`` every activated Dense is followed by LayerNorm before its ReLU (the
    "LayerNorm-MLP" of the TD3+BC critics); without it the parameters are exactly as before.
    """

    features: Sequence[int]
    activate_final: bool = False
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.features):
            x = nn.Dense(width, kernel_init=glorot, bias_init=zeros)(x)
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


def conv_im2col(x: jax.Array, kernel: jax.Array, bias: jax.Array, stride: int) -> jax.Array:
    """SAME-padded NHWC convolution computed as strided slices + one matmul.

    Mathematically identical to ``lax.conv_general_dilated`` with an HWIO kernel, but XLA:CPU
    runs it as a large GEMM, several times faster than its direct convolution kernels.
    """
    k = kernel.shape[0]
    _, h, w, c = x.shape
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
    return patches @ kernel.reshape(k * k * c, -1) + bias


class ConvTorso(nn.Module):
    """uint8 NHWC images -> /255 -> conv layers (ReLU, SAME) -> flatten."""

    layers: ConvLayers
    impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        lead = x.shape[:-3]
        x = x.reshape((-1, *x.shape[-3:])).astype(jnp.float32) / 255.0
        impl = self.impl
        if impl == "auto":  # same function either way; pick the fast kernel for the backend
            impl = "im2col" if jax.default_backend() == "cpu" else "xla"
        for i, (feat, k, s) in enumerate(self.layers):
            if impl == "im2col":
                kern = self.param(
                    f"conv{i}_kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], feat)
                )
                bias = self.param(f"conv{i}_bias", zeros, (feat,))
                x = conv_im2col(x, kern, bias, s)
            else:
                # Same parameter names/shapes as the im2col path, so the two are interchangeable.
                kern = self.param(
                    f"conv{i}_kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], feat)
                )
                bias = self.param(f"conv{i}_bias", zeros, (feat,))
                x = (
                    jax.lax.conv_general_dilated(
                        x, kern, (s, s), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC")
                    )
                    + bias
                )
            x = nn.relu(x)
        return x.reshape((*lead, -1))


class Encoder(nn.Module):
    """Identity on state vectors; conv torso on uint8 images."""

    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        if self.conv_layers is None:
            return x.astype(jnp.float32)
        return ConvTorso(self.conv_layers, self.conv_impl)(x)


def _heads(num: int, features: Sequence[int], layer_norm: bool = False) -> nn.Module:
    """``num`` independent MLPs evaluated as one batched matmul (params stacked on axis 0)."""
    stacked = nn.vmap(
        MLP,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=0,
        out_axes=0,
        axis_size=num,
    )
    return stacked(features=tuple(features), layer_norm=layer_norm)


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

    def setup(self) -> None:
        self.encoder = Encoder(self.conv_layers, self.conv_impl)
        self.phi_net = _heads(self.num_critics, (*self.hidden, self.repr_dim))
        self.psi_net = _heads(self.num_critics, (*self.hidden, self.repr_dim))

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

    @nn.compact
    def __call__(self, obs: jax.Array) -> TanhGaussian:
        h = Encoder(self.conv_layers, self.conv_impl)(obs)
        h = MLP(tuple(self.hidden), activate_final=True)(h)
        out = nn.Dense(2 * self.action_dim, kernel_init=glorot, bias_init=zeros)(h)
        mean, raw_std = jnp.split(out, 2, axis=-1)
        return TanhGaussian(mean, nn.softplus(raw_std) + self.min_std)


class DeterministicActor(nn.Module):
    """obs -> (own torso) -> MLP -> tanh: the deterministic actor of TD3+BC."""

    hidden: Sequence[int]
    action_dim: int
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = Encoder(self.conv_layers, self.conv_impl)(obs)
        h = MLP(tuple(self.hidden), activate_final=True)(h)
        return jnp.tanh(nn.Dense(self.action_dim, kernel_init=glorot, bias_init=zeros)(h))


class QCritic(nn.Module):
    """Twin Q(s, a) critics (LayerNorm-MLPs, stacked heads) after one shared torso.

    Returns ``(num_critics, ...)`` values.
    """

    hidden: Sequence[int]
    num_critics: int = 2
    layer_norm: bool = True
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        h = Encoder(self.conv_layers, self.conv_impl)(obs)
        x = jnp.concatenate([h, action], axis=-1)
        x = jnp.broadcast_to(x, (self.num_critics, *x.shape))
        q = _heads(self.num_critics, (*self.hidden, 1), self.layer_norm)(x)
        return q[..., 0]


class RewardClassifier(nn.Module):
    """State -> success logit (ORIL/PURL reward model: MLP hidden -> 1; sigmoid gives r(s))."""

    hidden: Sequence[int]
    conv_layers: ConvLayers | None = None
    conv_impl: str = "auto"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        h = Encoder(self.conv_layers, self.conv_impl)(obs)
        return MLP((*self.hidden, 1))(h)[..., 0]
