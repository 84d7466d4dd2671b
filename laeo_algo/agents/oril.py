"""ORIL (Zolna et al. 2020, "Offline Learning from Demonstrations and Unlabeled Experience"):
a BCE reward classifier (success examples vs dataset states) + TD3+BC on its reward."""

from __future__ import annotations

from typing import ClassVar

import jax
import jax.numpy as jnp

from laeo_algo.agents.reward import ClassifierRewardAgent


def bce_loss(pos_logits: jax.Array, neg_logits: jax.Array) -> jax.Array:
    """Balanced binary cross-entropy of a sigmoid classifier D = sigmoid(logit):

    ``L = 1/2 E_P[-log D(x)] + 1/2 E_N[-log(1 - D(x))]``

    (positives P = success examples, negatives N = dataset states; with equal batch sizes this is
    the plain BCE of the concatenated batch). ``-log D = softplus(-z)``, ``-log(1-D) = softplus(z)``.
    """
    return 0.5 * (jnp.mean(jax.nn.softplus(-pos_logits)) + jnp.mean(jax.nn.softplus(neg_logits)))


class ORILAgent(ClassifierRewardAgent):
    """ORIL: :class:`ClassifierRewardAgent` with :func:`bce_loss`."""

    name: ClassVar[str] = "oril"

    def classifier_loss(self, pos_logits: jax.Array, neg_logits: jax.Array) -> jax.Array:
        return bce_loss(pos_logits, neg_logits)
