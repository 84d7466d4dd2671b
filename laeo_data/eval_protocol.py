"""The evaluation protocol, in one place: every evaluator, report and reference score uses it.

* **Reset seeds.** Evaluation resets with consecutive seeds from :data:`EVAL_SEED`; the range
  ``[EVAL_SEED, EVAL_SEED + EVAL_SEED_SPAN)`` is reserved for it: no named dataset resets an
  episode with a seed in it (a test checks every recipe's stream), and the online trainer's
  actors never draw one.
* **Pre-solved resets** (:data:`SKIP_SOLVED`): a reset whose initial state already satisfies the
  task would count a success the policy did nothing for; it is skipped, counted, and the next
  seed is taken in order.
* **Success**: an episode succeeds if ``info["is_success"]`` holds after any action, up to the
  env's time limit; the policy acts deterministically.
* **Reference scores** of the named datasets (random, expert, BC) use
  :data:`REFERENCE_EPISODES` episodes.

It sits in the lowest layer that needs it (``laeo_data``, beside the datasets whose seeds it
constrains); ``laeo_algo.evaluate`` implements it.
"""

from __future__ import annotations

#: First reset seed of every evaluation (training-time, experiments, quickstart, references).
EVAL_SEED = 10_000
#: Width of the seed range reserved for evaluation (the first dataset seed above 10,000 is
#: 12,797, an episode of the FetchPush stream).
EVAL_SEED_SPAN = 2_500
#: Skip resets that already satisfy the task (and count them).
SKIP_SOLVED = True
#: Episodes behind each reference score of a named dataset.
REFERENCE_EPISODES = 100

__all__ = ["EVAL_SEED", "EVAL_SEED_SPAN", "REFERENCE_EPISODES", "SKIP_SOLVED"]
