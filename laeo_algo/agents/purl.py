"""PURL (Xu & Denil 2019, "Positive-Unlabeled Reward Learning"): the ORIL pipeline with a
positive-unlabeled classifier loss (the dataset states are unlabeled, not negative)."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from laeo_algo.agents.reward import ClassifierRewardAgent
from laeo_algo.config import PURLConfig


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


class PURLAgent(ClassifierRewardAgent):
    """PURL: :class:`ClassifierRewardAgent` with :func:`pu_loss` (``eta = config.pu_eta``)."""

    name: ClassVar[str] = "purl"
    config: PURLConfig

    def classifier_loss(self, pos_logits: jax.Array, neg_logits: jax.Array) -> jax.Array:
        return pu_loss(pos_logits, neg_logits, self.config.pu_eta)
