"""Learned-reward TD3+BC: the shared core of ORIL and PURL (docs/algorithm.md, "Baselines").

A reward classifier D(s) = sigmoid(MLP(s)) (paper: 1024-1024-1, ReLU) is trained to separate
success examples (positives, drawn uniformly with replacement, B per step) from dataset states
(negatives: the batch's next states s', i.e. where the reward is evaluated). It trains jointly
with TD3+BC, in the same update step, with its own Adam (lr 1e-4), and the TD target uses its
stop-gradient probability ``r = D(s')`` computed from the pre-update classifier. The dataset's
oracle success flag is never read (the device data of these methods does not carry it).

Subclasses choose the classifier loss: :class:`~laeo_algo.agents.oril.ORILAgent` (binary
cross-entropy) and :class:`~laeo_algo.agents.purl.PURLAgent` (positive-unlabeled).
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.common import adam_step, dummy_obs
from laeo_algo.agents.td3bc import TD3BCAgent
from laeo_algo.config import ORILConfig
from laeo_algo.networks import RewardClassifier
from laeo_algo.sampler import DeviceData, Transitions


class ClassifierRewardAgent(TD3BCAgent):
    """TD3+BC whose reward is a jointly trained success classifier (see module doc)."""

    name: ClassVar[str] = "classifier_reward"
    config: ORILConfig

    def __init__(self, config: ORILConfig, spec: DataSpec) -> None:
        super().__init__(config, spec)
        self.reward_net = RewardClassifier(
            hidden=config.reward_hidden,
            conv_layers=config.conv_layers if spec.is_image else None,
            conv_impl=config.conv_impl,
            compute_dtype=config.compute_dtype,
        )
        self.reward_opt = optax.adam(config.reward_lr, eps=config.adam_eps)

    def classifier_loss(self, pos_logits: jax.Array, neg_logits: jax.Array) -> jax.Array:
        """Scalar loss from the logits of positives (success examples) and negatives (states)."""
        raise NotImplementedError

    def reward_logits(self, params: dict[str, Any], obs: jax.Array) -> jax.Array:
        """Classifier logits of observations (leading dims kept)."""
        return self.reward_net.apply(params["reward"], obs)

    def init_reward(self, key: jax.Array) -> tuple[dict[str, Any], dict[str, Any]]:
        p = self.reward_net.init(key, dummy_obs(self.spec))
        return {"reward": p}, {"reward": self.reward_opt.init(p)}

    def reward(self, params: dict[str, Any], batch: Transitions) -> jax.Array:
        return jax.nn.sigmoid(self.reward_logits(params, batch.next_obs))

    def reward_update(
        self,
        params: dict[str, Any],
        opt_state: dict[str, Any],
        batch: Transitions,
        data: DeviceData,
        key: jax.Array,
    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, jax.Array]]:
        b = batch.next_obs.shape[0]
        positives = data.examples[jax.random.randint(key, (b,), 0, data.examples.shape[0])]

        def loss_fn(rp: Any) -> tuple[jax.Array, dict[str, jax.Array]]:
            pos = self.reward_net.apply(rp, positives)
            neg = self.reward_net.apply(rp, batch.next_obs)
            loss = self.classifier_loss(pos, neg)
            return loss, {
                "reward_loss": loss,
                "reward_pos": jnp.mean(jax.nn.sigmoid(pos)),
                "reward_neg": jnp.mean(jax.nn.sigmoid(neg)),
            }

        grads, metrics = jax.grad(loss_fn, has_aux=True)(params["reward"])
        rp, ro = adam_step(self.reward_opt, grads, opt_state["reward"], params["reward"])
        return {"reward": rp}, {"reward": ro}, metrics
