"""What a writer counts while it streams: rows per split and the measured success rates.

They end up in the file's metadata (``counts``, ``measured_success_rate``, the default
``success_rate``), computed from the shards as they were appended, never by re-reading them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from laeo_data.dataset import Split
from laeo_data.format.schema import SPLITS


class WriteStats:
    """Running totals over the shards appended to each split."""

    def __init__(self) -> None:
        #: Rows written so far: observations, actions (transitions) and episodes, per split.
        self.rows = {s: {"obs": 0, "act": 0, "episode": 0} for s in SPLITS}
        self._episode_success = {s: [0, 0] for s in SPLITS}  # successful, total
        self._step_success = {s: [0, 0] for s in SPLITS}

    def add(self, split: str, s: Split) -> None:
        """Count one appended shard."""
        rows = self.rows[split]
        rows["obs"] += s.num_observations
        rows["act"] += s.num_transitions
        rows["episode"] += s.num_episodes
        ep = s.episode_success()
        self._episode_success[split][0] += int(ep.sum())
        self._episode_success[split][1] += len(ep)
        self._step_success[split][0] += int(np.count_nonzero(s.success))
        self._step_success[split][1] += len(s.success)

    def measured_success_rate(self) -> dict[str, Any]:
        """``{"episodes": {train, val, all}, "steps": {train, val}}`` (``None`` where empty)."""

        def rate(pair: list[int]) -> float | None:
            return pair[0] / pair[1] if pair[1] else None

        ep_all = [sum(self._episode_success[s][i] for s in SPLITS) for i in range(2)]
        episodes = {s: rate(self._episode_success[s]) for s in SPLITS} | {"all": rate(ep_all)}
        return {"episodes": episodes, "steps": {s: rate(self._step_success[s]) for s in SPLITS}}

    def counts(self, success_examples: int) -> dict[str, int]:
        """The metadata's ``counts`` (the reader checks the episode counts against the file)."""
        return {
            **{f"{s}_episodes": self.rows[s]["episode"] for s in SPLITS},
            **{f"{s}_transitions": self.rows[s]["act"] for s in SPLITS},
            **{f"{s}_observations": self.rows[s]["obs"] for s in SPLITS},
            "success_examples": success_examples,
        }
