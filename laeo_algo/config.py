"""Typed configurations of every method (LAEO and the baselines), with named presets.

Each method has a frozen config dataclass (:data:`CONFIG_CLASSES`) and the same presets
(:data:`METHOD_PRESETS`): ``paper`` is the paper's hyper-parameters (docs/algorithm.md, "Presets") (it runs unchanged on a GPU);
``small`` (one shared set of overrides, applied to the fields a method has) learns in minutes on
a 2-core CPU. Configs hash, compare and round-trip through JSON (checkpoints store them with
:func:`config_to_dict`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

ActorVariant = Literal["jensen", "logsumexp"]
GoalAverage = Literal["policy", "pre_tanh"]
ConvImpl = Literal["auto", "xla", "im2col"]
#: Matmul/conv input precision (see laeo_algo.networks.matmul); accumulation is always f32.
ComputeDtype = Literal["float32", "bfloat16"]

#: (features, kernel size, stride) of each conv layer; SAME padding, ReLU after every layer.
ConvLayers = tuple[tuple[int, int, int], ...]

NATURE_TORSO: ConvLayers = ((32, 8, 4), (64, 4, 2), (64, 3, 1))  # flatten 8*8*64 = 4096 at 64x64
SMALL_TORSO: ConvLayers = ((16, 8, 4), (32, 4, 2))  # flatten 8*8*32 = 2048 at 64x64


C = TypeVar("C", bound="ConfigMixin")


class ConfigMixin:
    """Methods every config dataclass shares (batch choice, validated ``replace``)."""

    batch_size: int
    image_batch_size: int

    def batch_for(self, is_image: bool) -> int:
        """Batch size used for a dataset of this kind."""
        return self.image_batch_size if is_image else self.batch_size

    def replace(self: C, **changes: Any) -> C:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def _normalise(self) -> None:
        # JSON round trips give lists; keep tuples so configs stay hashable.
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if f.name == "conv_layers":
                object.__setattr__(self, f.name, tuple(tuple(x) for x in v))
            elif f.name.endswith("_hidden"):
                object.__setattr__(self, f.name, tuple(v))
        impl = getattr(self, "conv_impl", "auto")
        if impl not in ("auto", "xla", "im2col"):
            raise ValueError(f"conv_impl must be 'auto', 'xla' or 'im2col', got {impl!r}")
        dt = getattr(self, "compute_dtype", "float32")
        if dt not in ("float32", "bfloat16"):
            raise ValueError(f"compute_dtype must be 'float32' or 'bfloat16', got {dt!r}")
        if getattr(self, "steps_per_call", 1) < 1:
            raise ValueError("steps_per_call must be >= 1")
        d = getattr(self, "discount", 0.5)
        if not 0.0 < d < 1.0:
            raise ValueError(f"discount must be in (0, 1), got {d}")


@dataclass(frozen=True)
class LAEOConfig(ConfigMixin):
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
    # Matmul inputs in bf16 with f32 accumulation; parameters, optimiser state, losses, logits
    # and log-probs stay f32 (laeo_algo.networks). The paper preset uses bf16: 2.1-2.4x the f32
    # steps/s on this CPU's bf16 matrix units (and the fast path on a GPU). On the CPU the
    # im2col conv torso stays f32 either way (bf16 measured 1.4-3x slower there: 16-64 output
    # channels). The small preset keeps f32, see SMALL_OVERRIDES.
    compute_dtype: ComputeDtype = "bfloat16"
    # Training length and how many gradient steps one jitted call runs (lax.scan).
    steps: int = 500_000
    steps_per_call: int = 10
    # The first N examples of the pool (nested prefixes); None: every example of the pool. The
    # paper uses 200.
    num_success_examples: int | None = 200
    # Standardise state observations with train-split mean/std (laeo_algo.normalization);
    # False is the paper's raw inputs. Images are unaffected (/255 in the torso).
    normalize_obs: bool = True

    def __post_init__(self) -> None:
        if self.actor_variant not in ("jensen", "logsumexp"):
            raise ValueError(
                f"actor_variant must be 'jensen' or 'logsumexp', got {self.actor_variant!r}"
            )
        if not 0.0 <= self.bc_coef <= 1.0:
            raise ValueError(f"bc_coef must be in [0, 1], got {self.bc_coef}")
        if self.num_critics < 1 or self.steps_per_call < 1:
            raise ValueError("num_critics and steps_per_call must be >= 1")
        self._normalise()


@dataclass(frozen=True)
class GCRLConfig(LAEOConfig):
    """Goal-conditioned contrastive RL (Eysenbach et al. 2022) as the paper's baseline.

    The same critic, sampler, optimiser and BC regulariser as LAEO; the actor is conditioned on
    (s, g) with hindsight goals g (the sampled future state), so ``actor_variant`` is unused. At
    test time the action averages the goal-conditioned policy over the success examples:

    * ``"policy"`` (default): ``mean_k tanh(mu(s, s*_k))``, the mean of the deterministic
      actions of ``pi(.|s, s*_k)`` over all N examples (the paper's E_{s*}[pi(a|s, s*)] reduced
      to one action);
    * ``"pre_tanh"``: ``tanh(mean_k mu(s, s*_k))``, the mode of the tanh-Gaussian whose pre-tanh
      mean is the average of the per-example means.
    """

    goal_average: GoalAverage = "policy"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.goal_average not in ("policy", "pre_tanh"):
            raise ValueError(
                f"goal_average must be 'policy' or 'pre_tanh', got {self.goal_average!r}"
            )


@dataclass(frozen=True)
class BCConfig(ConfigMixin):
    """Behaviour cloning: LAEO's tanh-Gaussian actor trained on -log pi(a_data|s) alone."""

    actor_hidden: tuple[int, ...] = (1024, 1024)
    min_std: float = 0.1
    log_prob_clip: float = 0.999
    actor_lr: float = 3e-4
    adam_eps: float = 1e-7
    batch_size: int = 1024
    image_batch_size: int = 256
    conv_layers: ConvLayers = NATURE_TORSO
    conv_impl: ConvImpl = "auto"
    compute_dtype: ComputeDtype = "bfloat16"  # as LAEOConfig.compute_dtype
    steps: int = 500_000
    steps_per_call: int = 10
    num_success_examples: int | None = None  # examples are not used; kept for a uniform fit()
    normalize_obs: bool = True  # as LAEOConfig.normalize_obs

    def __post_init__(self) -> None:
        self._normalise()


@dataclass(frozen=True)
class TD3BCConfig(ConfigMixin):
    """TD3+BC (Fujimoto & Gu 2021), the offline RL core of the reward-learning baselines.

    Used as is by ``td3bc_oracle`` (dataset success flag as reward: an upper bound). Critics are
    twin LayerNorm-MLPs Q(s, a); the actor is a deterministic tanh MLP. Actor loss
    ``-(alpha / mean|Q|) * mean Q(s, pi(s)) + mean (pi(s) - a)^2``; ``alpha`` 0.5 as the reference
    scripts (TD3+BC's own default is 2.5).
    """

    critic_hidden: tuple[int, ...] = (1024, 1024)
    actor_hidden: tuple[int, ...] = (1024, 1024)
    num_critics: int = 2
    layer_norm: bool = True  # LayerNorm after each hidden Dense of the critics
    discount: float = 0.99
    tau: float = 0.005  # Polyak rate of the target networks
    policy_noise: float = 0.2  # std of the target policy smoothing noise
    noise_clip: float = 0.5
    policy_delay: int = 2  # actor and targets update every policy_delay critic steps
    alpha: float = 0.5
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    adam_eps: float = 1e-7
    batch_size: int = 1024
    image_batch_size: int = 256
    conv_layers: ConvLayers = NATURE_TORSO
    conv_impl: ConvImpl = "auto"
    compute_dtype: ComputeDtype = "bfloat16"  # as LAEOConfig.compute_dtype
    steps: int = 500_000
    steps_per_call: int = 10
    num_success_examples: int | None = 200  # as LAEOConfig (the oracle ignores them)
    normalize_obs: bool = True  # as LAEOConfig.normalize_obs

    def __post_init__(self) -> None:
        self._normalise()
        if self.num_critics < 1 or self.policy_delay < 1:
            raise ValueError("num_critics and policy_delay must be >= 1")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")


@dataclass(frozen=True)
class ORILConfig(TD3BCConfig):
    """ORIL (Zolna et al. 2020): a reward classifier trained by BCE, then TD3+BC on its reward.

    The classifier (MLP ``reward_hidden`` -> 1 logit, sigmoid) separates success examples
    (positives) from dataset states (negatives); it trains jointly with TD3+BC (same update step,
    lr ``reward_lr``) and its stop-gradient sigmoid probability is the reward in the TD target.
    """

    reward_hidden: tuple[int, ...] = (1024, 1024)
    reward_lr: float = 1e-4


@dataclass(frozen=True)
class PURLConfig(ORILConfig):
    """PURL (Xu & Denil 2019): ORIL with the positive-unlabeled loss, class prior ``pu_eta``."""

    pu_eta: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.pu_eta < 1.0:
            raise ValueError(f"pu_eta must be in (0, 1), got {self.pu_eta}")


#: method name -> its config class (the agents registry uses the same names).
CONFIG_CLASSES: dict[str, type[Any]] = {
    "laeo": LAEOConfig,
    "gcrl": GCRLConfig,
    "bc": BCConfig,
    "td3bc_oracle": TD3BCConfig,
    "oril": ORILConfig,
    "purl": PURLConfig,
}

#: Shared overrides of the ``small`` preset; each method takes the fields it has.
SMALL_OVERRIDES: dict[str, Any] = {
    "critic_hidden": (256, 256),
    "actor_hidden": (256, 256),
    "reward_hidden": (256, 256),
    "repr_dim": 64,
    "batch_size": 256,
    "image_batch_size": 64,
    "conv_layers": SMALL_TORSO,
    "conv_impl": "im2col",
    "steps": 20_000,
    "steps_per_call": 50,
    # f32: bf16 measured faster here too (small state 1.97x, small image 1.11x, under load), but
    # the small preset's recorded results and calibrated tests were measured in f32; pass
    # compute_dtype="bfloat16" to use it (learning check in docs/algorithm.md).
    "compute_dtype": "float32",
    # The small datasets are small: use their whole example pool.
    "num_success_examples": None,
}


def _presets(cls: type[Any]) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    return {
        "paper": cls(),
        # Learns FetchReach-sized problems in minutes on 2 CPU cores (~10x cheaper per step).
        "small": cls(**{k: v for k, v in SMALL_OVERRIDES.items() if k in names}),
        # The paper's networks with the faster (mathematically identical) conv implementation.
        "paper_im2col": cls(conv_impl="im2col"),
    }


#: method -> preset name -> config.
METHOD_PRESETS: dict[str, dict[str, Any]] = {m: _presets(c) for m, c in CONFIG_CLASSES.items()}
#: LAEO's presets (kept as the historical name).
PRESETS: dict[str, LAEOConfig] = METHOD_PRESETS["laeo"]


def get_config(preset: Any = None, method: str | None = None, **overrides: Any) -> Any:
    """Resolve a preset name (or a config, or ``None`` = ``paper``) of ``method`` and apply overrides.

    ``method`` defaults to ``"laeo"``, or to the method of ``preset`` when that is a config
    instance. A config of another method's class is an error.
    """
    if isinstance(preset, ConfigMixin):
        inferred = next(m for m, c in CONFIG_CLASSES.items() if type(preset) is c)
        method = method or inferred
        if CONFIG_CLASSES.get(method) is not type(preset):
            raise TypeError(
                f"method {method!r} needs a {CONFIG_CLASSES[method].__name__}, got {type(preset).__name__}"
            )
        cfg = preset
    else:
        method = method or "laeo"
        if method not in METHOD_PRESETS:
            raise KeyError(f"unknown method {method!r}; known: {sorted(METHOD_PRESETS)}")
        presets = METHOD_PRESETS[method]
        name = "paper" if preset is None else preset
        if name not in presets:
            raise KeyError(f"unknown preset {name!r}; known: {sorted(presets)}")
        cfg = presets[name]
    return cfg.replace(**overrides) if overrides else cfg


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-able dict of a config."""
    return dataclasses.asdict(cfg)
