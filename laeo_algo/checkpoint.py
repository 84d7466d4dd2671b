"""Atomic, self-describing checkpoints of a whole :class:`TrainState`.

One msgpack file (flax.serialization) holds the agent name, its config, the data spec, the step
and the full state (params, optimiser states, RNG), so a run resumes bit-for-bit and an agent can
be rebuilt without the dataset.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

FORMAT = "laeo_algo.checkpoint"
VERSION = 1
CHECKPOINT_NAME = "checkpoint.msgpack"


def checkpoint_path(path: str | os.PathLike[str]) -> Path:
    """A checkpoint file path: ``path`` itself, or ``path/checkpoint.msgpack`` for a directory."""
    p = Path(path)
    return p / CHECKPOINT_NAME if p.is_dir() or p.suffix == "" else p


def save_checkpoint(path: str | os.PathLike[str], state: Any, meta: dict[str, Any]) -> Path:
    """Write ``state`` + JSON-able ``meta`` atomically (temp file in the same dir, then rename)."""
    target = checkpoint_path(path)
    state_dict = jax.tree_util.tree_map(
        np.asarray, flax.serialization.to_state_dict(jax.device_get(state))
    )
    blob = flax.serialization.msgpack_serialize(
        {"format": FORMAT, "version": VERSION, "meta": json.dumps(meta), "state": state_dict}
    )
    return write_atomic(target, blob)


def write_atomic(target: Path, blob: bytes) -> Path:
    """Write ``blob`` to ``target`` all or nothing: temp file in the same dir, fsync, rename."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def read_checkpoint(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(meta, raw state dict)`` of a checkpoint file; raises a clear error on a bad file."""
    target = checkpoint_path(path)
    try:
        raw = flax.serialization.msgpack_restore(target.read_bytes())
    except FileNotFoundError:
        raise
    except Exception as e:
        raise ValueError(f"{target}: not a readable laeo_algo checkpoint ({e})") from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{target}: not a laeo_algo checkpoint")
    if raw.get("version") != VERSION:
        raise ValueError(f"{target}: checkpoint version {raw.get('version')}, expected {VERSION}")
    return json.loads(raw["meta"]), raw["state"]


def restore_state(template: Any, state_dict: dict[str, Any]) -> Any:
    """Fill a freshly initialised ``template`` state with checkpointed arrays."""
    restored = flax.serialization.from_state_dict(template, state_dict)
    return jax.tree_util.tree_map(jax.numpy.asarray, restored)
