"""PURL (Xu & Denil 2019, "Positive-Unlabeled Reward Learning"): TD3+BC whose reward part is a
success classifier trained by a positive-unlabeled loss (the dataset states are unlabeled, not
negative); see :mod:`laeo_algo.agents.td3bc`."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar

import jax
import jax.numpy as jnp

from laeo_algo.agents.base import DataSpec, make_presets, resolved_config
from laeo_algo.agents.oril import SMALL_REWARD_NETWORKS, ORILConfig
from laeo_algo.agents.td3bc import ClassifierReward, TD3BCAgent


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class PURLConfig(ORILConfig):
    """PURL (Xu & Denil 2019): ORIL with the positive-unlabeled loss, class prior ``pu_eta``."""

    pu_eta: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.pu_eta < 1.0:
            raise ValueError(f"pu_eta must be in (0, 1), got {self.pu_eta}")


#: PURL's named presets: ORIL's network sizes (see :func:`make_presets`).
PRESETS: dict[str, PURLConfig] = make_presets(PURLConfig, SMALL_REWARD_NETWORKS)


# ----------------------------------------------------------------------------- loss
def pu_loss(pos_logits: jax.Array, unl_logits: jax.Array, eta: float = 0.5) -> jax.Array:
    """Non-negative positive-unlabeled risk of a sigmoid classifier D = sigmoid(logit).

    Xu & Denil 2019, "Positive-Unlabeled Reward Learning" (arXiv:1911.00459), eq. for the PU
    discriminator loss, which uses the non-negative estimator of Kiryo et al. 2017:

    ``L = eta E_P[-log D(x)] + max(0, E_U[-log(1 - D(x))] - eta E_P[-log(1 - D(x))])``

    P = positives (success examples), U = unlabeled (dataset states), ``eta`` the positive class
    prior (paper: 0.5). The second term estimates the negative-class risk of the unlabeled data
    with the positives' share removed; clamping it at 0 stops the classifier from overfitting
    positives by driving that estimate negative (no gradient flows from it while clamped).
    """
    pos_as_pos = jnp.mean(jax.nn.softplus(-pos_logits))  # E_P[-log D]
    pos_as_neg = jnp.mean(jax.nn.softplus(pos_logits))  # E_P[-log(1 - D)]
    unl_as_neg = jnp.mean(jax.nn.softplus(unl_logits))  # E_U[-log(1 - D)]
    return eta * pos_as_pos + jnp.maximum(0.0, unl_as_neg - eta * pos_as_neg)


# ----------------------------------------------------------------------------- agent
class PURLAgent(TD3BCAgent):
    """PURL: :class:`TD3BCAgent` with a :class:`ClassifierReward` trained on :func:`pu_loss`
    (``eta = config.pu_eta``)."""

    name: ClassVar[str] = "purl"
    config_class: ClassVar[type[PURLConfig]] = PURLConfig
    presets: ClassVar[dict[str, PURLConfig]] = PRESETS
    config: PURLConfig

    def __init__(self, config: PURLConfig, spec: DataSpec) -> None:
        config = resolved_config(config, spec)  # the classifier is built before the base
        loss = partial(pu_loss, eta=config.pu_eta)
        super().__init__(config, spec, ClassifierReward(config, spec, loss))
