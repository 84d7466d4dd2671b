"""Typed configurations of the LAEO agent, with named presets.

``paper`` is SPEC section 4 verbatim (it runs unchanged on a GPU); ``small`` is tuned to learn in
minutes on a 2-core CPU. Configs are frozen dataclasses so they hash, compare and round-trip
through JSON (checkpoints store them with :func:`config_to_dict`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

ActorVariant = Literal["jensen", "logsumexp"]
ConvImpl = Literal["auto", "xla", "im2col"]

#: (features, kernel size, stride) of each conv layer; SAME padding, ReLU after every layer.
ConvLayers = tuple[tuple[int, int, int], ...]

NATURE_TORSO: ConvLayers = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # flatten 8*8*64 = 4096 at 64x64
SMALL_TORSO: ConvLayers = ((16, 8, 4), (32, 4, 2))  # flatten 8*8*32 = 2048 at 64x64


@dataclass(frozen=True)
class LAEOConfig:
    """Hyper-parameters of LAEO (critic, actor, optimiser, sampler, batching).

    Defaults are the ``paper`` preset.
    """

    # Critic f(s, a, s_f) = phi(s, a) . psi(s_f); hidden layers of phi and psi, then repr_dim.
    critic_hidden: tuple[int, ...] = (1024, 1024)
    repr_dim: int = 256
    num_critics: int = 2  # twin (phi, psi) pairs; scores take the min over them
    # Actor: MLP -> tanh-Gaussian with softplus scale + min_std.
    actor_hidden: tuple[int, ...] = (1024, 1024)
    min_std: float = 0.1
    log_prob_clip: float = 0.999  # dataset actions are clipped to +-this before atanh
    actor_variant: ActorVariant = "jensen"
    bc_coef: float = 0.5  # lambda: weight of -log pi(a_data|s); (1 - lambda) weighs -q
    # Optimiser (Adam for both networks).
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    adam_eps: float = 1e-7
    # Hindsight relabelling.
    discount: float = 0.99
    distinct_episodes: bool = True  # rows of a batch from distinct episodes when possible
    # Batching: state datasets use batch_size, image datasets image_batch_size.
    batch_size: int = 1024
    image_batch_size: int = 256
    # Image torso (critic: one torso shared by state image, future image and both heads; actor:
    # its own torso).
    conv_layers: ConvLayers = NATURE_TORSO
    # "im2col": the same function computed as patch matmuls (25x faster than XLA:CPU's conv
    # gradients here); "auto": im2col on CPU, XLA convolutions on GPU/TPU.
    conv_impl: ConvImpl = "auto"
    # Training length and how many gradient steps one jitted call runs (lax.scan).
    steps: int = 500_000
    steps_per_call: int = 10
    num_success_examples: int | None = None  # None: every example of the pool

    def batch_for(self, is_image: bool) -> int:
        """Batch size used for a dataset of this kind."""
        return self.image_batch_size if is_image else self.batch_size

    def replace(self, **changes: Any) -> LAEOConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def __post_init__(self) -> None:
        if self.actor_variant not in ("jensen", "logsumexp"):
            raise ValueError(
                f"actor_variant must be 'jensen' or 'logsumexp', got {self.actor_variant!r}"
            )
        if self.conv_impl not in ("auto", "xla", "im2col"):
            raise ValueError(f"conv_impl must be 'auto', 'xla' or 'im2col', got {self.conv_impl!r}")
        if not 0.0 < self.discount < 1.0:
            raise ValueError(f"discount must be in (0, 1), got {self.discount}")
        if not 0.0 <= self.bc_coef <= 1.0:
            raise ValueError(f"bc_coef must be in [0, 1], got {self.bc_coef}")
        if self.num_critics < 1 or self.steps_per_call < 1:
            raise ValueError("num_critics and steps_per_call must be >= 1")
        # JSON round trips give lists; keep tuples so configs stay hashable.
        object.__setattr__(self, "critic_hidden", tuple(self.critic_hidden))
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))
        object.__setattr__(self, "conv_layers", tuple(tuple(x) for x in self.conv_layers))


PRESETS: dict[str, LAEOConfig] = {
    "paper": LAEOConfig(),
    # Learns FetchReach-sized problems in minutes on 2 CPU cores (~10x cheaper per step).
    "small": LAEOConfig(
        critic_hidden=(256, 256),
        repr_dim=64,
        actor_hidden=(256, 256),
        batch_size=256,
        image_batch_size=64,
        conv_layers=SMALL_TORSO,
        conv_impl="im2col",
        steps=20_000,
        steps_per_call=50,
    ),
    # The paper's networks with the faster (mathematically identical) conv implementation for CPU.
    "paper_im2col": LAEOConfig(conv_impl="im2col"),
}


def get_config(preset: str | LAEOConfig | None = None, **overrides: Any) -> LAEOConfig:
    """Resolve a preset name (or a config, or ``None`` = ``paper``) and apply overrides."""
    if preset is None:
        cfg = PRESETS["paper"]
    elif isinstance(preset, LAEOConfig):
        cfg = preset
    else:
        if preset not in PRESETS:
            raise KeyError(f"unknown preset {preset!r}; known: {sorted(PRESETS)}")
        cfg = PRESETS[preset]
    return cfg.replace(**overrides) if overrides else cfg


def config_to_dict(cfg: LAEOConfig) -> dict[str, Any]:
    """JSON-able dict of a config."""
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict[str, Any]) -> LAEOConfig:
    """Inverse of :func:`config_to_dict` (unknown keys are an error)."""
    return LAEOConfig(**d)
