"""ORIL (Zolna et al. 2020, "Offline Learning from Demonstrations and Unlabeled Experience"):
TD3+BC whose reward part is a success classifier trained by balanced binary cross-entropy
(success examples vs dataset states); see :mod:`laeo_algo.agents.td3bc`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp

from laeo_algo.agents.base import DataSpec, make_presets, resolved_config
from laeo_algo.agents.td3bc import SMALL_NETWORKS, ClassifierReward, TD3BCAgent, TD3BCConfig


# ----------------------------------------------------------------------------- config
@dataclass(frozen=True)
class ORILConfig(TD3BCConfig):
    """ORIL (Zolna et al. 2020): a reward classifier trained by BCE, then TD3+BC on its reward.

    The classifier (MLP ``reward_hidden`` -> 1 logit, sigmoid) separates success examples
    (positives) from dataset states (negatives); it trains jointly with TD3+BC (same update step,
    lr ``reward_lr``) and its stop-gradient sigmoid probability is the reward in the TD target.
    """

    reward_hidden: tuple[int, ...] = (1024, 1024)
    reward_lr: float = 1e-4


#: Network sizes of ORIL's ``small`` preset (PURL's too).
SMALL_REWARD_NETWORKS: dict[str, Any] = {**SMALL_NETWORKS, "reward_hidden": (256, 256)}
#: ORIL's named presets (see :func:`make_presets`).
PRESETS: dict[str, ORILConfig] = make_presets(ORILConfig, SMALL_REWARD_NETWORKS)


# ----------------------------------------------------------------------------- loss
def bce_loss(pos_logits: jax.Array, neg_logits: jax.Array) -> jax.Array:
    """Balanced binary cross-entropy of a sigmoid classifier D = sigmoid(logit):

    ``L = 1/2 E_P[-log D(x)] + 1/2 E_N[-log(1 - D(x))]``

    (positives P = success examples, negatives N = dataset states; with equal batch sizes this is
    the plain BCE of the concatenated batch). ``-log D = softplus(-z)``, ``-log(1-D) = softplus(z)``.
    """
    return 0.5 * (jnp.mean(jax.nn.softplus(-pos_logits)) + jnp.mean(jax.nn.softplus(neg_logits)))


# ----------------------------------------------------------------------------- agent
class ORILAgent(TD3BCAgent):
    """ORIL: :class:`TD3BCAgent` with a :class:`ClassifierReward` trained on :func:`bce_loss`."""

    name: ClassVar[str] = "oril"
    config_class: ClassVar[type[ORILConfig]] = ORILConfig
    presets: ClassVar[dict[str, ORILConfig]] = PRESETS
    config: ORILConfig

    def __init__(self, config: ORILConfig, spec: DataSpec) -> None:
        config = resolved_config(config, spec)  # the classifier is built before the base
        super().__init__(config, spec, ClassifierReward(config, spec, bce_loss))
