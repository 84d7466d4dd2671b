"""Error types raised by ``laeo_algo`` for runs and checkpoints.

One error type per layer: data problems raise :class:`laeo_data.DatasetError`;
problems with a training run or a saved checkpoint raise a subclass of
:class:`LaeoAlgoError`. The ``laeo`` CLI catches both and prints one line.
"""

from __future__ import annotations

__all__ = ["CheckpointError", "LaeoAlgoError", "RunError"]


class LaeoAlgoError(Exception):
    """Base class of every error ``laeo_algo`` raises about a run or a checkpoint.

    The message says what is wrong, which file or argument, and how to fix it.
    """


class CheckpointError(LaeoAlgoError):
    """A run directory or checkpoint file is missing, unreadable or not a checkpoint."""


class RunError(LaeoAlgoError):
    """A training or evaluation run cannot start or continue (bad config, unwritable output...)."""
