"""What LAEO's critic and actor do on a dataset: the diagnostics of docs/algorithm.md
("Why LAEO fails on low-quality data").

:func:`critic_diagnostics` measures, for a trained LAEO agent (any critic variant), on one
split of its dataset:

* ``spread``: per state, the standard deviation of q(s, a) over the data's actions (actions
  drawn from the whole split) and over samples of the policy, for the early, middle and late
  fifth of succeeding and failing episodes, and ``own_action_gap``: q of the action the episode
  took minus the mean q of the other data actions (does the critic prefer what was done?);
* ``grad_norm``: the global norms of the gradients that the q term and the BC term of the actor
  loss send to the actor's parameters, each with its weight;
* ``action_distance``: the mean Euclidean distance between the policy's mode action and the
  data's action, for succeeding and failing episodes, and the BC negative log-likelihood;
* ``auc``: how well q at an episode's first steps (mean over them) predicts whether the
  episode succeeds (area under the ROC curve; 0.5 is chance), with the data's action and with
  the policy's mode action.

:func:`q_by_episode_outcome` (``laeo investigate --diagnose``) scores, on the validation split,
the data's actions and the policy's own actions in the states of succeeding and of failing
episodes with the log-sum-exp-normalised critic ``Q(s, a) = logsumexp_k f(s, a, s*_k) - log N``
over the N success examples: a critic that tells good data from bad scores the data's actions
higher in succeeding episodes; a policy that exploits the critic's errors scores its own actions
far above the data's while failing.

q(s, a) is the actor's objective with the Jensen readout averaged over the examples: the mean
over up to ``max_examples`` success examples of min over heads of f(s, a, s*). Every draw takes
the ``numpy.random.Generator`` (or seed) given; the success flags of the split are read here
only to group the numbers, never by training.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

#: The parts of an episode the spread is reported for: (name, first fraction, last fraction).
EPISODE_PARTS = (("early", 0.0, 0.2), ("middle", 0.4, 0.6), ("late", 0.8, 1.0))


def roc_auc(scores: Any, labels: Any) -> float | None:
    """Area under the ROC curve of ``scores`` for boolean ``labels`` (ties count one half);
    ``None`` when one class is empty."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(labels, dtype=bool)
    pos, neg = int(y.sum()), int((~y).sum())
    if pos == 0 or neg == 0:
        return None
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s), dtype=np.float64)
    ranks[order] = np.arange(1, len(s) + 1)
    # Average ranks over ties (Mann-Whitney U).
    _, inv, counts = np.unique(s, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks)
    ranks = (sums / counts)[inv]
    return float((ranks[y].sum() - pos * (pos + 1) / 2) / (pos * neg))


@functools.lru_cache(maxsize=8)  # one jitted program per agent, not per call
def _q_fn(impl: Any) -> Any:
    """jitted q(params, obs (N, d), actions (N, a), examples (K, d)) -> (N,) as described above."""
    from laeo_algo.networks import ContrastiveCritic

    def q(params: Any, obs: jax.Array, actions: jax.Array, examples: jax.Array) -> jax.Array:
        c = params["critic"]
        sa = impl.critic.apply(c, impl.encode(c, obs), actions, method=ContrastiveCritic.phi)
        g = impl.critic.apply(c, impl.encode(c, examples), method=ContrastiveCritic.psi)
        scores = jnp.einsum("hnr,hkr->hnk", sa, g)  # (H, N, K)
        return jnp.mean(jnp.min(scores, axis=0), axis=-1)

    return jax.jit(q)


def critic_diagnostics(
    agent: Any,
    dataset: Any,
    *,
    split: str = "val",
    rng: np.random.Generator | int = 0,
    max_episodes: int = 400,
    states_per_part: int = 256,
    action_samples: int = 32,
    first_steps: int = 5,
    max_examples: int = 256,
    grad_batch: int = 256,
) -> dict[str, Any]:
    """The diagnostics of the module doc for a trained LAEO ``agent`` (a ``laeo_algo.Agent``)
    on ``dataset``'s ``split`` (``"val"`` or ``"train"``). Returns a JSON-able dict."""
    impl = agent.impl
    if getattr(impl, "name", None) != "laeo":
        raise ValueError(f"critic diagnostics need a LAEO agent, got {agent.method!r}")
    if dataset.is_image:
        raise ValueError("critic diagnostics read state observations; this dataset holds images")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    data = getattr(dataset, split)
    n_ex = agent.meta.get("num_success_examples")
    examples = np.asarray(dataset.select_success_examples(n_ex).observations)
    if len(examples) > max_examples:
        examples = examples[np.sort(gen.choice(len(examples), max_examples, replace=False))]
    ex = agent.normalize(examples)
    params = agent.params
    q = _q_fn(impl)

    episodes = np.arange(data.num_episodes)
    if len(episodes) > max_episodes:
        episodes = np.sort(gen.choice(len(episodes), max_episodes, replace=False))
    sub = data.select_episodes(episodes)
    succeeded = sub.episode_success()
    lengths = np.asarray(sub.lengths)
    obs_all = np.asarray(sub.observations, dtype=np.float32)
    act_all = np.asarray(sub.actions, dtype=np.float32)
    obs_of_action = sub.transition_obs_index()
    episode_of_action = np.repeat(np.arange(sub.num_episodes), lengths)
    step_of_action = np.arange(sub.num_transitions) - np.repeat(sub.act_starts, lengths)
    frac = step_of_action / np.maximum(np.repeat(lengths, lengths), 1)
    ok_action = succeeded[episode_of_action]

    def policy(obs: np.ndarray) -> Any:
        return impl.actor.apply(params["actor"], agent.normalize(obs))

    out: dict[str, Any] = {
        "split": split,
        "episodes": int(sub.num_episodes),
        "succeeding_episodes": int(succeeded.sum()),
        "examples": len(examples),
    }

    # 1. Spread of q over data actions and over policy samples, by part and outcome.
    spread: dict[str, Any] = {}
    pool = act_all[gen.choice(len(act_all), action_samples, replace=len(act_all) < action_samples)]
    for part, lo, hi in EPISODE_PARTS:
        for outcome, mask in (("succeeding", ok_action), ("failing", ~ok_action)):
            rows = np.flatnonzero(mask & (frac >= lo) & (frac < hi if hi < 1 else frac <= hi))
            if len(rows) == 0:
                continue
            rows = gen.choice(rows, min(states_per_part, len(rows)), replace=False)
            s = obs_all[obs_of_action[rows]]
            s_rep = np.repeat(s, action_samples, axis=0)
            q_data = np.asarray(q(params, agent.normalize(s_rep), jnp.tile(pool, (len(s), 1)), ex))
            q_data = q_data.reshape(len(s), action_samples)
            dist = policy(s)
            key = jax.random.PRNGKey(int(gen.integers(2**31)))
            samples = jax.vmap(dist.sample)(jax.random.split(key, action_samples))  # (M, S, a)
            samples = jnp.swapaxes(samples, 0, 1).reshape(-1, act_all.shape[1])
            q_pi = np.asarray(q(params, agent.normalize(s_rep), samples, ex))
            q_pi = q_pi.reshape(len(s), action_samples)
            q_own = np.asarray(q(params, agent.normalize(s), act_all[rows], ex))
            spread[f"{part}/{outcome}"] = {
                "states": len(rows),
                "q_std_data_actions": float(np.mean(q_data.std(axis=1))),
                "q_std_policy_samples": float(np.mean(q_pi.std(axis=1))),
                "q_mean_data_actions": float(np.mean(q_data)),
                "q_mean_policy_samples": float(np.mean(q_pi)),
                "own_action_gap": float(np.mean(q_own - q_data.mean(axis=1))),
            }
    out["spread"] = spread

    # 2. Gradient norms of the two actor terms (with their weights), on one batch.
    cfg = impl.config
    rows = gen.choice(len(act_all), min(grad_batch, len(act_all)), replace=False)
    s_b = agent.normalize(obs_all[obs_of_action[rows]])
    a_b = jnp.asarray(act_all[rows])
    ex_idx = jnp.asarray(gen.integers(0, len(examples), len(rows)))
    key = jax.random.PRNGKey(int(gen.integers(2**31)))

    def q_term(actor_params: Any) -> jax.Array:
        a_pi = impl.actor.apply(actor_params, s_b).sample(key)
        return (1.0 - cfg.bc_coef) * -jnp.mean(impl.score(params, s_b, a_pi, ex[ex_idx]))

    def bc_term(actor_params: Any) -> jax.Array:
        dist = impl.actor.apply(actor_params, s_b)
        return cfg.bc_coef * jnp.mean(-dist.log_prob(a_b, cfg.log_prob_clip))

    g_q = jax.grad(q_term)(params["actor"])
    g_bc = jax.grad(bc_term)(params["actor"])
    norm = lambda g: float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree_util.tree_leaves(g))))  # noqa: E731
    out["grad_norm"] = {"q_term": norm(g_q), "bc_term": norm(g_bc)}
    out["grad_norm"]["ratio_q_to_bc"] = out["grad_norm"]["q_term"] / max(
        out["grad_norm"]["bc_term"], 1e-12
    )

    # 3. Distance of the policy's actions from the data's, and the BC NLL.
    dist = policy(obs_all[obs_of_action])
    mode = np.asarray(dist.mode())
    d = np.linalg.norm(mode - act_all, axis=1)
    nll = -np.asarray(dist.log_prob(jnp.asarray(act_all), cfg.log_prob_clip))
    out["action_distance"] = {
        "succeeding": float(d[ok_action].mean()) if ok_action.any() else None,
        "failing": float(d[~ok_action].mean()) if (~ok_action).any() else None,
        "bc_nll": float(nll.mean()),
    }

    # 4. AUC of q at the first steps for the episode's success.
    first = step_of_action < first_steps
    s_first = agent.normalize(obs_all[obs_of_action[first]])
    q_first_data = np.asarray(q(params, s_first, act_all[first], ex))
    q_first_pi = np.asarray(q(params, s_first, mode[first], ex))
    ep_first = episode_of_action[first]
    count = np.bincount(ep_first, minlength=sub.num_episodes)
    per_ep_data = np.bincount(ep_first, q_first_data, sub.num_episodes) / np.maximum(count, 1)
    per_ep_pi = np.bincount(ep_first, q_first_pi, sub.num_episodes) / np.maximum(count, 1)
    has = count > 0
    out["auc"] = {
        "data_action": roc_auc(per_ep_data[has], succeeded[has]),
        "policy_action": roc_auc(per_ep_pi[has], succeeded[has]),
        "first_steps": first_steps,
    }
    return out


def q_by_episode_outcome(
    agent: Any, dataset: Any, rng: np.random.Generator, rows: int = 2_000
) -> dict[str, float]:
    """Mean log-sum-exp-normalised critic score (module docstring) of the data's and the
    policy's actions over up to ``rows`` states of the validation split's succeeding and
    failing episodes (drawn with ``rng``): ``{"Q(data actions, succeeding episodes)": ...}``."""
    val = dataset.val
    examples = np.asarray(dataset.success_examples.observations)
    obs = np.asarray(val.observations)[val.transition_obs_index()]
    actions = np.asarray(val.actions)
    succeeded = np.repeat(val.episode_success(), np.asarray(val.lengths))
    result = {}
    for group, mask in (("succeeding episodes", succeeded), ("failing episodes", ~succeeded)):
        idx = np.flatnonzero(mask)
        idx = rng.choice(idx, size=min(rows, len(idx)), replace=False)
        for who, act in (("data", actions[idx]), ("policy", agent.act(obs[idx]))):
            # (rows, N) scores of every (row, example) pair, in chunks of examples.
            scores = np.stack(
                [agent.critic(obs[idx], act, np.broadcast_to(e, obs[idx].shape)) for e in examples],
                axis=1,
            )
            top = scores.max(axis=1, keepdims=True)
            q = top[:, 0] + np.log(np.mean(np.exp(scores - top), axis=1))
            result[f"Q({who} actions, {group})"] = round(float(q.mean()), 3)
    return result


__all__ = ["EPISODE_PARTS", "critic_diagnostics", "q_by_episode_outcome", "roc_auc"]
