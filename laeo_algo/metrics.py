"""Streamed training metrics: one JSON line per logged step in ``RUN_DIR/metrics.jsonl``.

Every ``log_every`` steps the training loop hands :class:`MetricsStream` one record (the step,
the mean of every loss and metric since the last record and, at an evaluation, its results
under ``eval_...`` keys); the stream adds the wall time and appends one line, flushed at once,
so a killed run keeps every line written before the kill.

Resuming: the stream keeps the lines up to the checkpoint's step and drops the ones after it
(they were logged after the last checkpoint and are logged again by the resumed run), so the
file of a resumed run has every logged step exactly once, in increasing order, with no gap.
Its ``wall_time`` continues from the last kept line. A half-written last line (a kill in the
middle of a write) is dropped the same way.

``tensorboard_dir`` also writes TensorBoard event files through ``tensorboardX`` (the optional
extra ``pip install 'laeo[tensorboard]'``); a resumed run purges the events after its start.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

from laeo_algo.errors import RunError

#: File name of the stream inside a run directory.
METRICS_FILE = "metrics.jsonl"
#: Prefix of the evaluation results in a record (``eval_success_rate``, ``eval_stderr``, ...).
EVAL_PREFIX = "eval_"


def read_metrics(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The records of a ``metrics.jsonl`` file (or of the one in a run directory).

    A last line cut short by a kill is left out; a bad line elsewhere is an error.

    Raises:
        RunError: the file is missing or a line before the last is not a JSON object.
    """
    p = Path(path)
    if p.is_dir():
        p = p / METRICS_FILE
    if not p.is_file():
        raise RunError(
            f"{p}: no such metrics file; pass a run directory written by `laeo train` "
            "(it holds metrics.jsonl)"
        )
    return _parse(p.read_text(encoding="utf-8"), p)


def _parse(text: str, path: Path) -> list[dict[str, Any]]:
    lines = text.split("\n")
    records: list[dict[str, Any]] = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            if not isinstance(record, dict) or "step" not in record:
                raise ValueError("not a record with a step")
        except ValueError:
            if i == len(lines) - 1:  # no newline after it: cut short by a kill
                break
            raise RunError(
                f"{path}: line {i + 1} is not a metrics record; delete that line or the file"
            ) from None
        records.append(record)
    return records


def _finite(value: Any) -> Any:
    """A JSON-able copy: numpy scalars as Python numbers, NaN/inf (which JSON lacks) as null."""
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class MetricsStream:
    """Append-only ``metrics.jsonl`` writer of one training run (see the module docstring).

    Args:
        path: the ``.jsonl`` file.
        start_step: the step training starts from (0, or a resumed checkpoint's step): lines
            with a larger step are dropped.
        tensorboard_dir: also write TensorBoard events there (needs ``tensorboardX``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        start_step: int = 0,
        tensorboard_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        kept: list[dict[str, Any]] = []
        if self.path.exists() and start_step > 0:
            kept = [
                r
                for r in _parse(self.path.read_text("utf-8"), self.path)
                if r["step"] <= start_step
            ]
        text = "".join(json.dumps(r, allow_nan=False) + "\n" for r in kept)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, self.path)  # the kept lines, atomically
        self._offset = float(kept[-1].get("wall_time") or 0.0) if kept else 0.0
        self._t0 = time.perf_counter()
        self._file = self.path.open("a", encoding="utf-8")
        self._tb: Any = None
        if tensorboard_dir is not None:
            self._tb = open_tensorboard(
                tensorboard_dir, purge_step=start_step + 1 if kept else None
            )

    def write(self, record: dict[str, Any]) -> dict[str, Any]:
        """Append one record (it must hold ``step``); returns it with ``wall_time`` added."""
        full = {
            "step": int(record["step"]),
            "wall_time": round(self._offset + time.perf_counter() - self._t0, 3),
            "time": round(time.time(), 3),
            **{k: _finite(v) for k, v in record.items() if k != "step"},
        }
        self._file.write(json.dumps(full, allow_nan=False) + "\n")
        self._file.flush()
        if self._tb is not None:
            for key, value in full.items():
                if key not in ("step", "time") and isinstance(value, int | float):
                    tag = (
                        f"eval/{key[len(EVAL_PREFIX) :]}"
                        if key.startswith(EVAL_PREFIX)
                        else f"train/{key}"
                    )
                    self._tb.add_scalar(tag, value, full["step"])
            self._tb.flush()
        return full

    def close(self) -> None:
        """Close the file (and the TensorBoard writer)."""
        self._file.close()
        if self._tb is not None:
            self._tb.close()
            self._tb = None


def open_tensorboard(logdir: str | os.PathLike[str], purge_step: int | None = None) -> Any:
    """A ``tensorboardX.SummaryWriter``; a clear error when the extra is not installed."""
    require_tensorboard()
    from tensorboardX import SummaryWriter

    return SummaryWriter(logdir=str(logdir), purge_step=purge_step)


def require_tensorboard() -> None:
    """Raise :class:`RunError` now (before training) when ``tensorboardX`` is missing."""
    try:
        import tensorboardX  # noqa: F401
    except ImportError:
        raise RunError(
            "--tensorboard needs tensorboardX, which is not installed; pip install "
            "'laeo[tensorboard]' (or drop --tensorboard: metrics.jsonl is written anyway)"
        ) from None


__all__ = ["EVAL_PREFIX", "METRICS_FILE", "MetricsStream", "read_metrics", "require_tensorboard"]
